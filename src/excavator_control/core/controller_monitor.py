"""The osc_controller node's book-keeping, ROS-free: joint order, counters and timing windows,
the goal in progress, latched hardware faults, and the figures of /osc/status and /diagnostics.

The node (``nodes/osc_controller.py``) converts messages and calls these; what it publishes is
assembled here as plain values (levels ``OK``/``WARN``/``ERROR`` as ints, as
``diagnostic_msgs/DiagnosticStatus`` numbers them), so it can be tested without ROS.
"""

from __future__ import annotations

import math
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .controller import ControllerCore, GoalResult, Reference
from .stats import RateMeter, StatsWindow

if TYPE_CHECKING:
    from .table import FeedforwardTable

__all__ = [
    "COUNTERS",
    "HW_FAULT_STATUSES",
    "ActiveGoal",
    "ControllerMonitor",
    "GoalSlot",
    "HwFaultLatch",
    "JointOrder",
    "State",
    "StatusFigures",
]

#: hardware_interface's /diagnostics statuses whose ERROR level is a LATCHED fault (spools held
#: neutral until /hardware_interface/reset): goals are refused / aborted with that reason.
HW_FAULT_STATUSES = ("hardware_interface: watchdog",)

#: DiagnosticStatus levels.
OK, WARN, ERROR = 0, 1, 2

#: The node's event counters (``/diagnostics``).
COUNTERS = (
    "cycles", "overruns", "commands", "states", "states_rejected", "repeated_states",
    "stale_cycles", "step_errors", "goals_accepted", "goals_rejected", "goals_succeeded",
    "goals_canceled", "goals_aborted", "gain_updates", "action_thread_errors",
    "publish_failures", "unmatched_endpoints",
)  # fmt: skip


@dataclass
class State:
    """The newest valid joint state: stamp (ns), q (rad), qd (rad/s), wall receive time (s)."""

    stamp_ns: int
    q: np.ndarray
    qd: np.ndarray
    wall: float


@dataclass
class ActiveGoal:
    """Book-keeping of one accepted, valid goal (``handle``: the action's goal handle)."""

    handle: Any
    label: str
    mode: str
    done: threading.Event = field(default_factory=threading.Event)
    result: GoalResult | None = None
    outcome: str = ""  # "succeeded", "canceled", "aborted"

    def summary(self) -> str:
        """One line for the log and ``last_event`` once the goal has ended."""
        res = self.result
        if res is None:
            return f"{self.label} ({self.mode}) {self.outcome or 'ended'}"
        return (
            f"{self.label} ({self.mode}) {self.outcome}: {res.message}; RMS tip error "
            f"{res.rms_tip_error_m * 1000:.1f} mm, max {res.max_tip_error_m * 1000:.1f} mm, "
            f"final {math.hypot(*res.final_error[:2]) * 1000:.1f} mm, {res.duration_s:.2f} s"
        )


    def result_fields(self) -> dict[str, Any]:
        """The fields of the action's result (``FollowTrajectory.Result``) once it has ended."""
        res = self.result
        if res is None:  # shutting down
            return {"success": False, "message": "controller shutting down"}
        return {
            "success": self.outcome == "succeeded",
            "message": res.message,
            "rms_tip_error_m": float(res.rms_tip_error_m),
            "max_tip_error_m": float(res.max_tip_error_m),
            "rms_error": [float(v) for v in res.rms_error],
            "max_abs_error": [float(v) for v in res.max_abs_error],
            "final_error": [float(v) for v in res.final_error],
            "duration_s": float(res.duration_s),
        }


class GoalSlot:
    """The goal in progress of a :class:`ControllerCore`: start (preempting the one before),
    finish, cancel, abort; each end hands the result to the action thread waiting on
    ``goal.done``. The node calls these with its lock held."""

    def __init__(self, core: ControllerCore) -> None:
        self.core = core
        self.active: ActiveGoal | None = None

    def start(
        self, handle: Any, label: str, trajectory: Reference, mode: str, t_s: float,
        table: FeedforwardTable | None = None,
    ) -> ActiveGoal:  # fmt: skip
        """Start following ``trajectory`` at ``t_s`` (the state's time, s)."""
        old = self.active
        if old is not None:
            self.end(old, self.core.cancel(None), "aborted", f"preempted by a new goal ({label})")
        self.core.start_goal(trajectory, mode, t_s, table)
        self.active = ActiveGoal(handle, label, mode)
        return self.active

    def end(self, goal: ActiveGoal, res: GoalResult | None, outcome: str, message: str) -> None:
        """Hand ``goal`` its result (``None``: the core had already finished it)."""
        if res is None:
            res = self.core.result or GoalResult(
                False, message, 0.0, 0.0, np.zeros(3), np.zeros(3), np.zeros(3), 0.0
            )
        res.message = message
        goal.result, goal.outcome = res, outcome
        if self.active is goal:
            self.active = None
        goal.done.set()

    def finished(self, result: GoalResult | None) -> None:
        """After a control step: end the active goal if the step completed it."""
        if result is not None and self.active is not None:
            self.end(self.active, result, "succeeded", "completed")

    def cancel(self, goal: ActiveGoal, q: np.ndarray | None) -> None:
        """The client canceled ``goal``: hold ``q`` (rad; None: the last pose)."""
        if not goal.done.is_set():
            self.end(goal, self.core.cancel(q), "canceled", "canceled")

    def abort(self, q: np.ndarray | None, message: str) -> None:
        """Abort the active goal, if any, holding ``q`` (rad; None: the last pose)."""
        if self.active is not None:
            self.end(self.active, self.core.cancel(q), "aborted", message)


class JointOrder:
    """Maps a joint state's names (any order) onto ours; remembers up to 64 name orders."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = list(names)
        self._cache: dict[tuple[str, ...], np.ndarray | str] = {}

    def reorder(
        self, names: Sequence[str], position: Sequence[float], velocity: Sequence[float]
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(q, qd)`` in our joint order; ValueError with the reason (names, sizes)."""
        key = tuple(names)
        idx = self._cache.get(key)
        if idx is None:
            n = list(key)
            idx = (
                np.array([n.index(j) for j in self.names])
                if sorted(n) == sorted(self.names)
                else f"joint names {n} do not match {self.names}"
            )
            if len(self._cache) < 64:
                self._cache[key] = idx
        if isinstance(idx, str):
            raise ValueError(idx)
        if len(position) != len(idx) or len(velocity) != len(idx):
            raise ValueError(
                f"{len(position)} positions / {len(velocity)} velocities for {len(idx)} joints"
            )
        return np.asarray(position, dtype=float)[idx], np.asarray(velocity, dtype=float)[idx]


class HwFaultLatch:
    """The hardware interface's latched fault, from its /diagnostics statuses."""

    def __init__(self) -> None:
        self.fault = ""  # "<status name>: <message>" while latched

    def update(self, name: str, level: int, message: str) -> str | None:
        """Feed one status: the new fault text when it changed (``""``: cleared), else None."""
        if name not in HW_FAULT_STATUSES:
            return None
        fault = f"{name}: {message}" if level >= ERROR else ""
        if fault == self.fault or (not fault and not self.fault.startswith(name)):
            return None
        self.fault = fault
        return fault


@dataclass(frozen=True)
class StatusFigures:
    """The fields of one ``ControllerStatus`` (``state``: ``fault``, ``following``, ``hold``)."""

    state: str
    mode: str
    trajectory: str
    progress: float
    cycles: int
    overruns: int
    period_dev_s: tuple[float, float, float]  # p50, p99, max
    message: str


class ControllerMonitor:
    """Counters, timing windows and the node's last event / rejection reason.

    Args:
        rate_hz: the control rate (its period bounds the compute time of a cycle).
        stats_window_s: span of the timing windows, s.
        lockstep: timing figures are meaningless in lockstep (the sim waits for the loop).
    """

    def __init__(self, rate_hz: float, stats_window_s: float, lockstep: bool) -> None:
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / rate_hz
        self.lockstep = lockstep
        self.counters = dict.fromkeys(COUNTERS, 0)
        n_win = max(10, int(round(stats_window_s * rate_hz)))
        self.period_dev = StatsWindow(n_win)
        self.compute = StatsWindow(n_win)
        self.validation = StatsWindow(100)  # goal validation times (action thread), s
        self.state_rate = RateMeter(window_s=2.0)
        self.cmd_rate = RateMeter(window_s=2.0)
        self.last_state_reject = ""
        self.last_event = "waiting for the first joint state"
        self.commanding = False
        self.stale_reported = False
        self._last_cycle: tuple[float, int] | None = None  # (wall, stamp ns) of the last cycle
        self._diag_prev: dict[str, int] = {}

    def account_cycle(self, wall: float, stamp_ns: int) -> None:
        """Period statistics of a cycle: the deviation of the wall time between cycles from
        the stamp time between them (the jitter of the answer delay)."""
        if not self.lockstep and self._last_cycle is not None:
            dw = wall - self._last_cycle[0]
            ds = (stamp_ns - self._last_cycle[1]) * 1e-9
            self.period_dev.add(abs(dw - ds))
        self._last_cycle = (wall, stamp_ns)

    def finish_cycle(self, compute_s: float) -> None:
        """A cycle's compute time, s; longer than a period is an overrun (not in lockstep)."""
        self.compute.add(compute_s)
        if compute_s > self.period_s and not self.lockstep:  # lockstep: the sim waits
            self.counters["overruns"] += 1

    def start_refusal(self) -> str | None:
        """Why no goal may start now (not commanding), or None."""
        if self.commanding:
            return None
        if self.stale_reported:
            return "not commanding: joint states stale"
        return f"not commanding ({self.last_state_reject or 'no valid joint state'})"

    def status(self, goal: ActiveGoal | None, progress: float | None, has_state: bool) -> (
        StatusFigures
    ):
        """The figures of ``/osc/status`` (``progress``: of the goal's last step)."""
        dev = self.period_dev.stats() if not self.lockstep else (0.0, 0.0, 0.0)
        if not has_state:
            message = "waiting for the first joint state: not commanding"
        else:
            message = (
                self.last_event if self.commanding else f"not commanding: {self.last_event}"
            )
        return StatusFigures(
            state="fault" if not self.commanding else "following" if goal else "hold",
            mode=goal.mode if goal is not None else "hold",
            trajectory=goal.label if goal is not None else "",
            progress=float(progress) if (progress is not None and goal is not None) else 0.0,
            cycles=self.counters["cycles"],
            overruns=self.counters["overruns"],
            period_dev_s=(_finite(dev[0]), _finite(dev[1]), _finite(dev[2])),
            message=message,
        )

    def diagnostics(
        self,
        now_wall: float,
        state: State | None,
        goal: ActiveGoal | None,
        cycle: str,
        goal_values: dict[str, Any],
    ) -> list[tuple[str, int, str, dict[str, Any]]]:
        """``(name, level, message, values)`` of the loop, joint-state and goal statuses;
        levels WARN on new overruns or rejections since the previous call."""
        c = dict(self.counters)
        prev = self._diag_prev
        dev, comp = self.period_dev.stats(), self.compute.stats()
        level, msgs = OK, []
        if c["overruns"] > prev.get("overruns", 0):
            level = WARN
            msgs.append(
                f"{c['overruns'] - prev.get('overruns', 0)} overruns "
                f"(compute > {self.period_s * 1e3:.2f} ms)"
            )
        if not self.lockstep and math.isfinite(dev[1]) and dev[1] > 0.5 * self.period_s:
            level = WARN
            msgs.append(f"period deviation p99 {dev[1] * 1e3:.2f} ms > half a period")
        loop_vals = {
            "mode": "lockstep" if self.lockstep else "realtime",
            "cycle": cycle,
            "rate_hz": self.rate_hz,
            "achieved_command_rate_hz": self.cmd_rate.rate(now_wall),
            **{k: c[k] for k in ("cycles", "commands", "overruns", "repeated_states",
                                 "stale_cycles", "step_errors", "action_thread_errors",
                                 "publish_failures", "unmatched_endpoints")},
            "period_dev_p50_s": dev[0], "period_dev_p99_s": dev[1], "period_dev_max_s": dev[2],
            "compute_p50_s": comp[0], "compute_p99_s": comp[1], "compute_max_s": comp[2],
            "switch_interval_s": sys.getswitchinterval(),
        }  # fmt: skip
        if state is None:
            ilevel, imsg = WARN, "no joint state yet: not commanding"
        elif not self.commanding:
            ilevel, imsg = ERROR, f"not commanding: {self.last_event}"
        elif c["states_rejected"] > prev.get("states_rejected", 0):
            ilevel, imsg = WARN, f"joint states rejected: {self.last_state_reject}"
        else:
            ilevel, imsg = OK, "ok"
        inputs = {
            "state_rate_hz": self.state_rate.rate(now_wall),
            "states": c["states"],
            "states_rejected": c["states_rejected"],
            "last_reject_reason": self.last_state_reject,
            "state_wall_age_s": -1.0 if state is None else now_wall - state.wall,
        }
        v50, _, vmax = self.validation.stats()
        goals: dict[str, Any] = {
            k: c[k]
            for k in ("goals_accepted", "goals_rejected", "goals_succeeded", "goals_canceled",
                      "goals_aborted", "gain_updates")
        }  # fmt: skip
        goals.update(active=goal.label if goal else "", mode=goal.mode if goal else "hold")
        goals.update(goal_values)
        goals.update(validation_p50_s=v50, validation_max_s=vmax)
        self._diag_prev = c
        return [
            ("osc_controller: loop", level, "; ".join(msgs) or "ok", loop_vals),
            ("osc_controller: joint states", ilevel, imsg, inputs),
            ("osc_controller: goals", OK, self.last_event, goals),
        ]


def _finite(v: float) -> float:
    return v if math.isfinite(v) else 0.0
