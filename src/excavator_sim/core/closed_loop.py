"""Offline closed loop: plant + sensors + hardware-interface core + controller core, in the
exact order the live graph runs in lockstep mode.

Per sensor period ``dt = 1/sensor_rate_hz`` at time ``t_k``:

1. the plant's sensors are read (encoder counts, pressures) -> ``SensorReading(t_k)``;
2. the hardware interface decodes them -> ``/joint_states(t_k)``;
3. if a control period is due (``t_k >= next``), the controller steps on that joint state and
   its torque command reaches the hardware interface (the node answers every joint state in
   lockstep, so the command for ``t_k`` is always the one computed from ``t_k``);
4. the hardware interface computes the spool command -> ``ValveCommand(t_k)``;
5. the plant integrates ``[t_k, t_k + dt]`` with that spool command held.

Deterministic: no wall clock, seeded sensor noise. Used by the experiments, the tests and the
live-vs-offline comparison.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from excavator_control.core.controller import ControllerCore, GoalResult, Reference
from excavator_control.core.hardware import HardwareCore

from .plant import Plant, PlantState
from .sensors import SensorModel

if TYPE_CHECKING:
    from excavator_control.core.table import FeedforwardTable

    from .valves import ValveStage

__all__ = ["RunLog", "run_closed_loop"]


@dataclass
class RunLog:
    """Logged signals at the control rate. Arrays (N, 3) unless noted; ``t`` (N,) s."""

    t: list = field(default_factory=list)
    x_d: list = field(default_factory=list)
    x_true: list = field(default_factory=list)  # true tip pose from the plant
    x_meas: list = field(default_factory=list)  # tip pose from measured (quantised) angles
    error: list = field(default_factory=list)  # controller's error (x_d - x_meas)
    effort: list = field(default_factory=list)
    effort_ff: list = field(default_factory=list)
    effort_fb: list = field(default_factory=list)
    tau_h: list = field(default_factory=list)
    q_true: list = field(default_factory=list)
    spool: list = field(default_factory=list)
    result: GoalResult | None = None
    diverged: bool = False
    diverged_reason: str = ""

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items() if isinstance(v, list)}


def run_closed_loop(
    plant: Plant,
    hw: HardwareCore,
    ctrl: ControllerCore,
    duration_s: float,
    *,
    trajectory: Reference | None = None,
    mode: str = "none",
    table: FeedforwardTable | None = None,
    t_goal: float = 0.0,
    q0: np.ndarray | None = None,
    sensor_rate_hz: float = 500.0,
    control_rate_hz: float = 200.0,
    divergence_m: float = 0.5,
    state: PlantState | None = None,
    valve: ValveStage | None = None,
) -> RunLog:
    """Run the loop for ``duration_s``; start ``trajectory`` in ``mode`` at ``t_goal``.

    Stops early (``diverged``) when the true tip leaves a ``divergence_m`` neighbourhood of
    the reference, or a joint hits a hard limit region, or a value turns non-finite.

    ``valve``: an :class:`excavator_sim.core.valves.ValveStage` between the hardware interface
    and a plant whose own spool is transparent (valve variants, latency); None = the plant's
    own valve, no delay.
    """
    sensors = SensorModel(plant)
    s = state if state is not None else plant.initial_state(q0)
    dt = 1.0 / sensor_rate_hz
    period = 1.0 / control_rate_hz
    n = int(round(duration_s * sensor_rate_hz))
    names = list(hw.names)
    log = RunLog()
    next_ctrl = 0.0
    started = trajectory is None
    arm = plant.arm
    lo, hi = plant.arm_params.lower_rad, plant.arm_params.upper_rad
    for k in range(n):
        t = k * dt
        counts, pa, pb = sensors.read(s)
        est = hw.update_sensors(t, counts, pa, pb)
        if t >= next_ctrl - 1e-9:
            if trajectory is not None and not started and t >= t_goal - 1e-9:
                ctrl.start_goal(trajectory, mode, t, table)
                started = True
            cs = ctrl.step(t, est.position, est.velocity)
            hw.set_command(t, names, cs.out.effort)
            next_ctrl += period
            xt = arm.tip_pose(s.q)
            log.t.append(t)
            log.x_d.append(cs.x_d)
            log.x_true.append(xt)
            log.x_meas.append(cs.out.pose)
            log.error.append(cs.out.error)
            log.effort.append(cs.out.effort)
            log.effort_ff.append(cs.out.effort_ff)
            log.effort_fb.append(cs.out.effort_fb)
            log.tau_h.append(s.tau_h.copy())
            log.q_true.append(s.q.copy())
            if cs.finished is not None:
                log.result = cs.finished
            dev = float(np.hypot(*(xt[:2] - cs.x_d[:2])))
            if not np.all(np.isfinite(xt)) or dev > divergence_m:
                log.diverged = True
                log.diverged_reason = f"tip {dev:.3f} m from the reference at t = {t:.2f} s"
                break
            if np.any(s.q < lo - 0.05) or np.any(s.q > hi + 0.05):
                log.diverged = True
                log.diverged_reason = (
                    f"joint beyond its limit at t = {t:.2f} s: {np.degrees(s.q).round(1)} deg"
                )
                break
        u = hw.compute_spool(t)
        log.spool.append(u)
        s = plant.step(s, u, dt) if valve is None else valve.advance(plant, s, t, u, dt)
    log.final_state = s  # type: ignore[attr-defined]
    return log
