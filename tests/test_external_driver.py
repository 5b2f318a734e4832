"""driver:=external: the graph without valve_sim, driven by a third-party driver.

The driver (tests/contract_driver.py) is written from docs/driver_contract.md alone, with its
own hydraulic arm model (not valve_sim's code; it does not import excavator_sim). The graph is
started with the shipped launch file, ``driver:=external lockstep:=true`` (deterministic: the
driver owns /clock and steps only when the loop has answered), and a goal that starts at the
arm's pose must succeed. driver_wait must first report the wait, then the driver.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ros_helpers

ROOT = Path(__file__).resolve().parents[1]
DRIVER = ROOT / "tests" / "contract_driver.py"


def start_tip() -> tuple[float, float, float]:
    """Tip pose (x m, y m, theta deg) of the driver's start pose, from the controller's model."""
    sys.path.insert(0, str(ROOT / "tests"))
    import contract_driver
    from excavator_control.core.arm import ArmModel, load_arm_params
    from excavator_control.core.paths import config_dir

    arm = ArmModel(load_arm_params(config_dir() / "machine.yaml"))
    x, y, th = arm.tip_pose(np.radians(contract_driver.Q0_DEG))
    return float(x), float(y), float(np.degrees(th))


@pytest.mark.slow
@pytest.mark.timeout(400)
@pytest.mark.lockstep
def test_goal_succeeds_with_an_external_lockstep_driver(tmp_path: Path) -> None:
    g = ros_helpers.RosGraph(tmp_path, cwd=tmp_path)
    try:
        launch = g.start(["excavator_launch", "driver:=external", "lockstep:=true",
                          "record:=false"], name="launch")
        # the wait is visible before any driver runs
        assert launch.wait_for_output(r"\[driver_wait\] driver_wait: waiting for a valve "
                                      r"driver on /valve/sensors", 60), launch.output()
        assert "[valve_sim]" not in launch.output(), launch.output()
        drv = g.start([sys.executable, str(DRIVER), "--lockstep"], name="contract_driver")
        assert launch.wait_for_output(r"driver_wait: driver up after", 90), (
            launch.output()[-3000:] + drv.output()[-2000:])
        x, y, th = start_tip()
        waypoints = f"0,{x:.4f},{y:.4f},{th:.3f}; 2,{x + 0.03:.4f},{y:.4f},{th:.3f}; " \
                    f"2.5,{x + 0.03:.4f},{y:.4f},{th:.3f}"
        goal = subprocess.run(
            [ros_helpers.console_script("excavator_goal"), "--waypoints", waypoints,
             "--mode", "online", "--json", "--timeout", "240"],
            cwd=tmp_path, env=g.env, capture_output=True, text=True, timeout=300,
        )
        assert goal.returncode == 0, (goal.stdout[-2000:] + goal.stderr[-2000:]
                                      + launch.output()[-3000:] + drv.output()[-2000:])
        res = json.loads(goal.stdout.strip().splitlines()[-1])
        assert res["status"] == "succeeded", res
        assert drv.running and launch.running, g.outputs()[-4000:]
        assert launch.stop(timeout=30) == 0, launch.output()[-3000:]
    finally:
        g.close()


_BASELINE: dict[str, float] = {}


def _valve_sim_feedback_only_rms() -> float:
    """valve_sim's excavation RMS with feedback only, offline (= the lockstep graph's, within
    a few %: tests/test_e4_live.py), m."""
    if "rms" not in _BASELINE:
        from excavator_sim.core.experiments import load_setup, run_case

        setup = load_setup(ROOT / "config")
        r = run_case(setup, "E4_feedback_only", setup.excavation, "none")
        _BASELINE["rms"] = float(r.metrics["rms_tip_error_m"])
    return _BASELINE["rms"]


@pytest.mark.slow
@pytest.mark.timeout(400)
@pytest.mark.parametrize(
    ("lockstep", "valve", "latency_ms"),
    [
        pytest.param(True, "second:40:0.5", "4", marks=pytest.mark.lockstep),
        (False, "first:30", "0"),
    ],
    ids=["lockstep-2nd40z05+4ms", "realtime-1st30"],
)
def test_contract_driver_on_a_slow_valve_holds_and_tracks(
    tmp_path: Path, lockstep: bool, valve: str, latency_ms: str
) -> None:
    """Issue 13: a driver that is not valve_sim (its own arm model, oil columns ~12x softer),
    the hardware interface calibrated to it as the contract says (k_t for 12.5 Hz with its
    k_h): the hold stays within 5 mm and the excavation path with feedback only (after the
    approach move) within 1.5x of valve_sim's RMS. Lockstep: the hardest valve of the class
    (second order 40 Hz, damping 0.5, + 4 ms). Real time: the slowest first-order valve (30
    Hz); with the second-order 40 Hz valves, bench_swap's real-time goals held it in 6 of 9 runs
    with the compiled driver step (0.82-0.92x; once an overspeed fault, twice a watchdog latched
    before the goal: docs/driver_contract.md section 5). Real time is skipped, saying so, when
    the machine did not run the driver in real time (the HI received its readings below 450
    Hz, or the load is above 1.5 per CPU) and the goal faulted or missed the bound. On a
    machine that ran it in real time the bound is strict: it was missed (1.03-2.82x) while
    the driver's own plant step took 64 % of a core and saturated the machine; with its
    compiled step (36 %) 0.95-0.96x in 3 of 3 runs (docs/driver_contract.md section 5)."""
    import time

    from diagnostic_msgs.msg import DiagnosticArray

    import contract_driver
    from excavator_control.nodes.qos import STATUS
    from excavator_msgs.msg import TaskSpaceTracking
    from fault_helpers import reset_if_latched
    from test_osc_controller_node import diag_values

    base = _valve_sim_feedback_only_rms()
    cfg = contract_driver.calibrated_config(tmp_path / "config")
    g = ros_helpers.RosGraph(tmp_path, cwd=tmp_path)
    try:
        launch = g.start(["excavator_launch", "driver:=external",
                          f"lockstep:={'true' if lockstep else 'false'}", "record:=false",
                          f"config_dir:={cfg}"], name="launch")
        drv = g.start([sys.executable, str(DRIVER), *(["--lockstep"] if lockstep else []),
                       "--valve", valve, "--latency-ms", latency_ms], name="contract_driver")
        probe = g.probe("swap_probe")
        track = probe.subscribe("/osc/tracking", TaskSpaceTracking, STATUS, maxlen=None)
        diags = probe.subscribe("/diagnostics", DiagnosticArray, STATUS, maxlen=None)
        assert probe.spin_until(lambda: len(track) > 100, 120.0), g.outputs()[-3000:]
        n0 = len(track)

        def stamp_span() -> float:
            s = track[n0:]
            return (ros_helpers.stamp_ns(s[-1]) - ros_helpers.stamp_ns(s[0])) * 1e-9 if s else 0.0

        assert probe.spin_until(lambda: stamp_span() >= 2.0, 60.0), g.outputs()[-3000:]
        xy = np.array([m.actual_pose[:2] for m in track[n0:]])
        hold_mm = float(np.max(np.linalg.norm(xy - xy[0], axis=1))) * 1e3
        # a stall of this machine during start-up (a torque-command gap > 50 ms) latches the
        # watchdog, as it would on a machine: reset it, as its operator would, once
        latched, reset_ok = reset_if_latched(probe, diags)
        assert reset_ok, f"reset of a latched watchdog ({latched}) failed"
        if latched:
            print(f"\nnote: watchdog latched before the goal ({latched}): reset")
        t0 = time.monotonic()
        n_diag = diags.received
        goal = subprocess.run(
            [ros_helpers.console_script("excavator_goal"), "excavation", "--mode", "none",
             "--approach", "--json", "--timeout", "300"],
            cwd=tmp_path, env=g.env, capture_output=True, text=True, timeout=360,
        )
        out = json.loads(goal.stdout.strip().splitlines()[-1]) if goal.stdout.strip() else {}
        res = out.get("result") or {}
        rms = float(res.get("rms_tip_error_m", float("nan")))
        print(f"\ncontract_driver, valve {valve} + {latency_ms} ms, "
              f"{'lockstep' if lockstep else 'real time'}: hold {hold_mm:.2f} mm over "
              f"{stamp_span():.1f} s; excavation feedback only {out.get('status')}: RMS "
              f"{rms * 1e3:.1f} mm = {rms / base:.2f}x valve_sim's {base * 1e3:.1f} mm "
              f"({time.monotonic() - t0:.0f} s wall with the approach)")
        # the rate at which the HI received the driver's readings during the goal (its own
        # 0.5 s windows): a Python driver on a loaded machine falls behind its 500 Hz
        probe.spin_for(0.6)
        rates = [float(d["reading_rate_hz"]) for arr in diags.since(n_diag)
                 if (d := diag_values(arr, "hardware_interface: sensors")) is not None]
        slowest = min(rates) if rates else float("nan")
        print(f"  the HI's reading rate during the goal: min {slowest:.0f} Hz over "
              f"{len(rates)} reports")
        msg = str(res.get("message", "")) + goal.stderr[-500:]
        faulted = out.get("status") != "succeeded" and any(
            k in msg for k in ("hardware fault", "stale"))
        degraded = out.get("status") == "succeeded" and not rms <= 1.5 * base
        if (not lockstep and (faulted or degraded)
                and (ros_helpers.machine_overloaded()[0] or not slowest >= 450.0)):
            pytest.skip(f"real time: the machine did not run the driver in real time (the HI "
                        f"received its readings at {slowest:.0f} Hz at the slowest, 500 Hz "
                        f"sent; {ros_helpers.machine_overloaded()[1]}): "
                        + (f"the loop faulted: {msg[:160]}" if faulted else
                           f"RMS {rms * 1e3:.1f} mm > 1.5x {base * 1e3:.1f} mm"))
        assert hold_mm <= 5.0, hold_mm
        assert out.get("status") == "succeeded", (goal.stdout[-1500:] + goal.stderr[-1500:]
                                                  + launch.output()[-2000:])
        assert drv.running and launch.running, g.outputs()[-3000:]
        assert rms <= 1.5 * base, (rms, base)
    finally:
        g.close()
