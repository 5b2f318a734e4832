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

Deterministic: no wall clock, seeded sensor noise. Used by the experiments, the tests, the
live-vs-offline comparison and ``excavator_make_reference_bag``, which records the run through a
:class:`LoopObserver` (its hooks are called at each of the steps above) and uses the options a
recording needs (a stalled controller, the lockstep repeat of the last command, rejected
commands skipped, no stop on divergence).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from excavator_control.core.controller import ControllerCore, ControlStep, GoalResult, Reference
from excavator_control.core.hardware import CommandRejected, HardwareCore

from .plant import Plant, PlantState
from .sensors import SensorModel

if TYPE_CHECKING:
    from excavator_control.core.table import FeedforwardTable

    from .valves import ValveStage

__all__ = ["LoopObserver", "RunLog", "run_closed_loop"]


class LoopObserver:
    """Hooks of :func:`run_closed_loop`, called in the loop's order within sensor period ``k``
    (``t`` = k dt, s); each does nothing here. The arguments are the loop's own objects: read
    them, do not change them."""

    def sensed(self, k: int, t: float, state: PlantState, counts: np.ndarray, pa: np.ndarray,
               pb: np.ndarray) -> None:  # fmt: skip
        """After the sensor read (the plant's state it was read from, counts, pressures Pa)."""

    def decoded(self, k: int, t: float, est: Any) -> None:
        """After the hardware interface decoded the reading (``est``: the joint state)."""

    def goal_started(self, k: int, t: float) -> None:
        """The goal has just been started (at a control step, before the controller steps)."""

    def repeated(self, k: int, t: float, effort: np.ndarray) -> None:
        """Between control steps with ``repeat_last_command``: the last command, sent again."""

    def controlled(self, k: int, t: float, cs: ControlStep, commanded: bool) -> None:
        """At a control step, after the command reached the hardware interface
        (``commanded`` False: the controller is stalled and sent nothing)."""

    def spool_commanded(self, k: int, t: float, u: np.ndarray) -> None:
        """After the spool command, before the plant integrates the period."""


@dataclass
class RunLog:
    """Logged signals at the control rate. Arrays (N, 3) unless noted; ``t`` (N,) s."""

    t: list[float] = field(default_factory=list)
    x_d: list[np.ndarray] = field(default_factory=list)
    x_true: list[np.ndarray] = field(default_factory=list)  # true tip pose from the plant
    # tip pose from measured (quantised) angles
    x_meas: list[np.ndarray] = field(default_factory=list)
    error: list[np.ndarray] = field(default_factory=list)  # controller's error (x_d - x_meas)
    effort: list[np.ndarray] = field(default_factory=list)
    effort_ff: list[np.ndarray] = field(default_factory=list)
    effort_fb: list[np.ndarray] = field(default_factory=list)
    tau_h: list[np.ndarray] = field(default_factory=list)
    q_true: list[np.ndarray] = field(default_factory=list)
    spool: list[np.ndarray] = field(default_factory=list)
    result: GoalResult | None = None
    diverged: bool = False
    diverged_reason: str = ""
    #: the plant's state at the end of the run (None until it ends)
    final_state: PlantState | None = None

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
    observer: LoopObserver | None = None,
    stall: tuple[float, float] | None = None,
    repeat_last_command: bool = False,
    skip_rejected: bool = False,
    stop_on_divergence: bool = True,
) -> RunLog:
    """Run the loop for ``duration_s``; start ``trajectory`` in ``mode`` at ``t_goal``.

    Stops early (``diverged``) when the true tip leaves a ``divergence_m`` neighbourhood of
    the reference, or a joint hits a hard limit region, or a value turns non-finite.

    ``valve``: an :class:`excavator_sim.core.valves.ValveStage` between the hardware interface
    and a plant whose own spool is transparent (valve variants, latency); None = the plant's
    own valve, no delay.

    Recording options: ``observer`` (hooks, :class:`LoopObserver`); ``stall`` = ``(from_s,
    for_s)`` of goal time (from ``t_goal``) during which the controller still steps but sends
    no command; ``repeat_last_command``: every joint state between control steps is answered
    with the last command again (osc_controller in lockstep); ``skip_rejected``: a command the
    hardware interface rejects (``CommandRejected``, counted there) is skipped, as the live
    node logs it and goes on, instead of raised; ``stop_on_divergence`` False runs the whole
    ``duration_s`` (``diverged`` is then never set).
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
    obs = observer if observer is not None else LoopObserver()
    goal_on = False  # the goal has started (stall windows count from t_goal)
    last_effort: np.ndarray | None = None

    def command(t: float, effort: np.ndarray) -> None:
        try:
            hw.set_command(t, names, effort)
        except CommandRejected:
            if not skip_rejected:
                raise

    for k in range(n):
        t = k * dt
        counts, pa, pb = sensors.read(s)
        obs.sensed(k, t, s, counts, pa, pb)
        est = hw.update_sensors(t, counts, pa, pb)
        obs.decoded(k, t, est)
        control = t >= next_ctrl - 1e-9
        if control and trajectory is not None and not started and t >= t_goal - 1e-9:
            ctrl.start_goal(trajectory, mode, t, table)
            started = goal_on = True
            obs.goal_started(k, t)
        stalled = (stall is not None and goal_on
                   and stall[0] <= t - t_goal < stall[0] + stall[1])  # fmt: skip
        if not control and repeat_last_command and last_effort is not None and not stalled:
            command(t, last_effort)
            obs.repeated(k, t, last_effort)
        if control:
            cs = ctrl.step(t, est.position, est.velocity)
            last_effort = cs.out.effort
            if not stalled:
                command(t, cs.out.effort)
            obs.controlled(k, t, cs, not stalled)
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
            if stop_on_divergence:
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
        obs.spool_commanded(k, t, u)
        s = plant.step(s, u, dt) if valve is None else valve.advance(plant, s, t, u, dt)
    log.final_state = s
    return log
