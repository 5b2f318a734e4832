#!/usr/bin/env python3
"""Benchmark of the per-step costs of the ROS-free cores (a script, not a test).

Prints, per operation, the median and 99th percentile of the wall time of one call
(``time.perf_counter_ns``, >= 10^4 calls each after a warm-up):

- ``ArmModel.terms``: one full model evaluation (tip pose, J, J̇q̇, M, v, g);
- ``Plant.step`` over one sensor period (2 ms, with its sub-steps of ``step_s``) and over one
  sub-step alone;
- ``HardwareCore.update_sensors + compute_spool`` (one sensor sample through the interface);
- ``OscLaw.compute`` (mode ``online``, the most expensive);
- ``MinimumJerkTrajectory.sample`` and ``FeedforwardTable.effort_at`` (a control cycle while
  following: the reference pose and the cached feedforward), against ``sample_many`` /
  ``effort_many`` on one time (the controller's path before 2026-12-18);
- ``ModelSim.step`` over 2 ms (the cacher's model, 4 sub-steps of 0.5 ms);

each for the compiled path (numba, closed-form rigid body) and for the reference path it
replaced (``Plant._step_reference``, ``OscLaw.compute_reference``, ``ModelSim._step_reference``,
pinocchio's ``ArmModel.terms``), with the ratio reference / compiled measured in the same run;
the plant's real-time factor (simulated time / wall time when stepping at the sensor period),
that of the whole offline closed loop (plant + sensors + hardware core + controller core at
500/200 Hz) on both paths, and the first-call time of the compiled kernels in this process
(numba compile, or loading its on-disk cache).

Usage (repo root, venv active): ``python bench/bench_model.py [--calls N] [--config-dir DIR]``
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT / "src"))

from excavator_control.core import fastdyn  # noqa: E402
from excavator_control.core.arm import ArmModel  # noqa: E402
from excavator_control.core.controller import ControllerCore  # noqa: E402
from excavator_control.core.hardware import HardwareCore, HardwareParams  # noqa: E402
from excavator_control.core.model import ModelSim, load_model_params  # noqa: E402
from excavator_control.core.osc import OscLaw, TaskGains  # noqa: E402
from excavator_sim.core.closed_loop import run_closed_loop  # noqa: E402
from excavator_sim.core.plant import Plant, load_plant_params  # noqa: E402
from excavator_sim.core.sensors import SensorModel  # noqa: E402

SENSOR_DT = 2e-3  # s, 500 Hz


def _stats(ns: list[int]) -> tuple[float, float, float]:
    """(median, p99, mean) in microseconds."""
    a = np.asarray(ns, dtype=float) / 1e3
    return float(np.median(a)), float(np.percentile(a, 99)), float(a.mean())


def _time_calls(fn, n: int, warmup: int = 200) -> list[int]:
    for i in range(warmup):
        fn(i)
    out = []
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn(i)
        out.append(clock() - t0)
    return out


def _plant_states(plant: Plant, n: int) -> list:
    """Plant states along a gentle spool excitation (the arm wanders a few degrees)."""
    s = plant.initial_state()
    states = []
    for k in range(n):
        t = k * SENSOR_DT
        u = 0.15 * np.array(
            [np.sin(2 * np.pi * 0.4 * t), np.sin(2 * np.pi * 0.7 * t), np.sin(2 * np.pi * 1.1 * t)]
        )
        s = plant.step(s, u, SENSOR_DT)
        states.append(s)
    return states


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--calls", type=int, default=10_000, help="timed calls per operation (>= 10000 recommended)"
    )
    ap.add_argument("--config-dir", type=Path, default=ROOT / "config")
    a = ap.parse_args(argv)
    n = a.calls

    t_first = time.perf_counter()
    pp, parm = load_plant_params(a.config_dir / "plant.yaml")
    mp, marm = load_model_params(a.config_dir / "model.yaml")
    plant = Plant(pp, parm)
    plant.step(plant.initial_state(), np.zeros(3), SENSOR_DT)
    first_plant = time.perf_counter() - t_first
    t_first = time.perf_counter()
    arm = ArmModel(marm)
    law = OscLaw(
        arm,
        np.asarray(mp.actuator_inertia_kgm2),
        mp.b,
        TaskGains.uniform(3.0),
        np.asarray(marm.joint_effort_limit_nm),
    )
    q_init = plant.initial_state().q
    law.compute("online", q_init, np.zeros(3), arm.tip_pose(q_init), np.zeros(3), np.zeros(3))
    sim = ModelSim(mp, marm)
    sim.step(sim.initial_state(q_init), np.zeros(3), SENSOR_DT)
    first_ctrl = time.perf_counter() - t_first
    n_sub = max(1, int(np.ceil(SENSOR_DT / pp.step_s - 1e-9)))

    states = _plant_states(plant, min(n, 2000))
    qs = [s.q for s in states]
    qds = [s.qd for s in states]
    m = len(states)
    rows: list[tuple[str, list[int], list[int] | None]] = []  # (name, compiled, reference)

    # 1) model evaluation: pinocchio (reference) vs the compiled closed form
    consts, inertia, g0 = fastdyn.arm_consts(marm)
    kin, M, v, g = np.empty((6, 3)), np.empty((3, 3)), np.empty(3), np.empty(3)

    def closed_form(i: int) -> None:
        fastdyn.terms_all(qs[i % m], qds[i % m], consts, inertia, g0, kin)
        fastdyn.rigid_body(qs[i % m], qds[i % m], consts, inertia, g0, M, v, g, True)

    rows.append(
        (
            "model eval (pose, J, Jdot*qd, M, v, g)",
            _time_calls(closed_form, n) if fastdyn.AVAILABLE else None,
            _time_calls(lambda i: arm.terms(qs[i % m], qds[i % m]), n),
        )
    )

    # 2) plant step over one sensor period, and one sub-step; excite with a moving spool
    def plant_stepper(fn):
        box = [plant.initial_state()]

        def f(i: int, dt: float) -> None:
            t = i * dt
            u = 0.15 * np.array(
                [
                    np.sin(2 * np.pi * 0.4 * t),
                    np.sin(2 * np.pi * 0.7 * t),
                    np.sin(2 * np.pi * 1.1 * t),
                ]
            )
            box[0] = fn(box[0], u, dt)

        return f

    fast_step, ref_step = plant_stepper(plant.step), plant_stepper(plant._step_reference)
    step_ns = _time_calls(lambda i: fast_step(i, SENSOR_DT), n)
    step_ref_ns = _time_calls(lambda i: ref_step(i, SENSOR_DT), n)
    rows.append(
        (
            f"Plant.step 2 ms ({n_sub} sub-steps of {pp.step_s * 1e3:g} ms, {pp.friction.model})",
            step_ns,
            step_ref_ns,
        )
    )
    fast_step, ref_step = plant_stepper(plant.step), plant_stepper(plant._step_reference)
    rows.append(
        (
            "Plant.step one sub-step",
            _time_calls(lambda i: fast_step(i, pp.step_s), n),
            _time_calls(lambda i: ref_step(i, pp.step_s), n),
        )
    )

    # 3) hardware interface core: one sensor sample in, one spool command out
    hwp = HardwareParams(
        joint_names=tuple(parm.joint_names),
        encoder_counts_per_rad=pp.sensors.encoder_counts_per_rad,
        cap_area_m2=pp.hydraulics.cap_area_m2,
        rod_area_m2=pp.hydraulics.rod_area_m2,
        moment_arm_m=pp.hydraulics.moment_arm_m,
        flow_gain_rad_s=pp.valve.flow_gain_rad_s,
    )
    hw = HardwareCore(hwp)
    sensors = SensorModel(plant)
    readings = [sensors.read(s) for s in states]
    names = list(hwp.joint_names)

    tick = [0]

    def hw_cycle() -> int:
        """One sensor sample; returns the ns spent in update_sensors + compute_spool."""
        tick[0] += 1
        k = tick[0]
        t = k * SENSOR_DT
        c, pa, pb = readings[k % m]
        hw.set_command(t, names, states[k % m].tau_h)  # keeps the watchdog fed; not timed
        t0 = time.perf_counter_ns()
        hw.update_sensors(t, c, pa, pb)
        hw.compute_spool(t)
        return time.perf_counter_ns() - t0

    for _ in range(200):
        hw_cycle()
    rows.append(
        ("HardwareCore.update_sensors + compute_spool", [hw_cycle() for _ in range(n)], None)
    )

    # 4) OSC law, mode online (model compensation + task-space PD)
    poses = [arm.tip_pose(q) + np.array([0.01, -0.01, 0.02]) for q in qs]
    zero = np.zeros(3)
    rows.append(
        (
            "OscLaw.compute (online)",
            _time_calls(
                lambda i: law.compute("online", qs[i % m], qds[i % m], poses[i % m], zero, zero), n
            ),
            _time_calls(
                lambda i: law.compute_reference(
                    "online", qs[i % m], qds[i % m], poses[i % m], zero, zero
                ),
                n,
            ),
        )
    )

    # 4b) the reference and the feedforward of one control cycle while following a goal:
    # the scalar path the controller calls, against the vectorised one on a 1-element array
    # (the controller's path before 2026-12-18, the same values)
    from excavator_control.core.table import FeedforwardTable
    from excavator_control.core.trajectory import load_trajectory

    traj = load_trajectory(a.config_dir / "trajectories" / "excavation.yaml")
    t_cyc = [k / 500.0 for k in range(int(traj.end_time_s * 500))]
    mc = len(t_cyc)
    rows.append(("MinimumJerkTrajectory.sample (excavation)",
                 _time_calls(lambda i: traj.sample(t_cyc[i % mc]), n),
                 _time_calls(lambda i: traj.sample_many(np.array([t_cyc[i % mc]])), n)))
    n_tab = int(traj.end_time_s * 500) + 1
    tab_t = np.arange(n_tab) / 500.0
    table = FeedforwardTable.create(
        np.column_stack([np.sin(tab_t), np.cos(tab_t), tab_t]), rate_hz=500.0,
        joint_names=tuple(parm.joint_names), trajectory_name=traj.name,
        trajectory_hash=traj.content_hash, model={}, controller={},
        creator_tool="bench_model", creator_version="0", created_utc="2026-01-01T00:00:00Z")
    rows.append(("FeedforwardTable.effort_at",
                 _time_calls(lambda i: table.effort_at(t_cyc[i % mc]), n),
                 _time_calls(lambda i: table.effort_many(np.array([t_cyc[i % mc]])), n)))

    # 5) the cacher's model, 2 ms
    ms0 = sim.initial_state(q_init)
    tau0 = sim.arm.gravity(q_init)
    rows.append(
        (
            f"ModelSim.step 2 ms ({max(1, int(np.ceil(SENSOR_DT / sim.step_s - 1e-9)))} sub-steps)",
            _time_calls(lambda i: sim.step(ms0, tau0, SENSOR_DT), n),
            _time_calls(lambda i: sim._step_reference(ms0, tau0, SENSOR_DT), n),
        )
    )

    # 6) real-time factors, both paths
    rtf_plant = SENSOR_DT / (statistics.fmean(step_ns) / 1e9)
    rtf_plant_ref = SENSOR_DT / (statistics.fmean(step_ref_ns) / 1e9)
    dur = 4.0
    loops = {}
    for label, kernel in (("compiled", True), ("reference", False)):
        ctrl = ControllerCore(
            marm, mp, TaskGains.uniform(3.0), np.asarray(marm.joint_effort_limit_nm)
        )
        ctrl.law.use_kernel = kernel and fastdyn.AVAILABLE
        p2 = Plant(pp, parm)
        p2.use_kernel = kernel and fastdyn.AVAILABLE
        hw2 = HardwareCore(hwp)
        t0 = time.perf_counter()
        log = run_closed_loop(p2, hw2, ctrl, dur)
        loops[label] = (dur / (time.perf_counter() - t0), log.diverged)

    print(
        f"bench_model: {n} calls per operation; Python {platform.python_version()}, "
        f"numpy {np.__version__}, {platform.machine()}, compiled path "
        f"{'numba ' + _numba_version() if fastdyn.AVAILABLE else 'NOT AVAILABLE (no numba)'}"
    )
    w = max(len(r[0]) for r in rows)
    print(
        f"{'operation':<{w}}  {'median us':>10}  {'p99 us':>10}  {'mean us':>10}"
        f"  {'ref median':>10}  {'ref/new':>8}"
    )
    print("-" * (w + 60))
    for name, ns, ref in rows:
        med, p99, mean = _stats(ns) if ns else (float("nan"),) * 3
        if ref is not None:
            rmed = _stats(ref)[0]
            tail = f"  {rmed:>10.1f}  {rmed / med:>7.1f}x"
        else:
            tail = ""
        print(f"{name:<{w}}  {med:>10.1f}  {p99:>10.1f}  {mean:>10.1f}{tail}")
    print("-" * (w + 60))
    print("(ref = the reference path: Python loop / pinocchio terms, measured in this run)")
    print(
        f"plant real-time factor (2 ms steps, mean): {rtf_plant:.1f}x "
        f"(reference {rtf_plant_ref:.1f}x)"
    )
    for label, (rtf, div) in loops.items():
        print(
            f"offline closed loop (plant+sensors+hw+controller, 500/200 Hz), {label}: "
            f"{rtf:.1f}x real time{', diverged' if div else ''}"
        )
    print(
        f"first call in this process (numba compile or cache load): plant {first_plant:.2f} s, "
        f"OSC law + model sim {first_ctrl:.2f} s"
    )
    return 0


def _numba_version() -> str:
    import numba

    return numba.__version__


if __name__ == "__main__":
    sys.exit(main())
