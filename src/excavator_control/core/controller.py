"""Core of ``osc_controller``: hold, trajectory goals, compensation modes, tracking metrics.

ROS-free. The node calls :meth:`ControllerCore.step` once per control period with the latest
measured joint state; the offline closed-loop simulation calls the very same object, so the
live graph and the offline experiments run one control law.

Life cycle: the controller starts in *hold* (the tip pose measured at the first step, held
with the feedback-only law). :meth:`start_goal` begins following a trajectory from its first
pose, aligned to the goal's start time; after the trajectory's end plus ``settle_s`` the goal
finishes (its metrics become :attr:`result`) and the controller holds the final reference
pose. :meth:`cancel` holds the current measured pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from .arm import ArmModel, ArmParams
from .model import ModelParams
from .osc import MODES, OscLaw, OscOutput, TaskGains
from .trajectory_motion import PoseSample

if TYPE_CHECKING:
    from .table import FeedforwardTable


class Reference(Protocol):
    """What the controller needs of a trajectory (any core.trajectory object qualifies)."""

    @property
    def end_time_s(self) -> float:
        """Time after which the reference holds its final pose, s."""
        ...

    def sample(self, t_s: float) -> PoseSample:
        """Pose, velocity and acceleration ``(3,)`` each at ``t_s`` s from the start."""
        ...

__all__ = ["ControllerCore", "GoalResult", "ControlStep", "TrackingMetrics"]


@dataclass
class TrackingMetrics:
    """Running tip-error statistics over a goal (position in m, theta in rad)."""

    n: int = 0
    sum_sq: np.ndarray = field(default_factory=lambda: np.zeros(3))
    max_abs: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sum_sq_norm: float = 0.0
    max_norm: float = 0.0

    def add(self, e: np.ndarray) -> None:
        # in place, and no new arrays (once per control step); the same IEEE operations as before
        self.n += 1
        e2 = e * e
        self.sum_sq += e2
        np.maximum(self.max_abs, np.abs(e), out=self.max_abs)
        nrm = float(math.hypot(e[0], e[1]))
        self.sum_sq_norm += nrm * nrm
        self.max_norm = max(self.max_norm, nrm)

    @property
    def rms(self) -> np.ndarray:
        return np.sqrt(self.sum_sq / max(self.n, 1))

    @property
    def rms_norm(self) -> float:
        return math.sqrt(self.sum_sq_norm / max(self.n, 1))


@dataclass
class GoalResult:
    """Outcome of a goal: tip position error norm RMS/max (m), per-axis RMS/max/final."""

    success: bool
    message: str
    rms_tip_error_m: float
    max_tip_error_m: float
    rms_error: np.ndarray
    max_abs_error: np.ndarray
    final_error: np.ndarray
    duration_s: float


@dataclass
class ControlStep:
    """What one control step produced (for the torque command and the tracking message)."""

    t: float
    mode: str
    time_from_start_s: float
    x_d: np.ndarray
    xd_d: np.ndarray
    out: OscOutput
    progress: float
    finished: GoalResult | None = None


class ControllerCore:
    """See module docstring.

    Args:
        arm: rigid-body model parameters of the controller (may differ from the plant's).
        model: the controller's simple model (actuator inertia, viscous friction).
        gains: task-space PD gains of the live controller.
        effort_limit_nm: output saturation, (3,).
        gravity_compensation: ĝ in mode none as well (hold always has it).
        settle_s: time after the trajectory's end before the goal finishes, s.
        feedback: False = no task-space PD during goals (open-loop replay, experiment E2).
    """

    def __init__(
        self,
        arm: ArmParams,
        model: ModelParams,
        gains: TaskGains,
        effort_limit_nm: np.ndarray,
        gravity_compensation: bool = False,
        settle_s: float = 1.0,
        feedback: bool = True,
    ) -> None:
        self.arm_model = ArmModel(arm)
        self.model = model
        self.law = OscLaw(
            self.arm_model,
            np.asarray(model.actuator_inertia_kgm2),
            model.b,
            gains,
            effort_limit_nm,
            gravity_compensation,
            feedback,
        )
        self.settle_s = settle_s
        self.hold_pose: np.ndarray | None = None
        self.trajectory: Reference | None = None
        self.table: FeedforwardTable | None = None
        self.mode = "hold"
        self.t_start = 0.0
        self.metrics = TrackingMetrics()
        self.result: GoalResult | None = None
        self.last: ControlStep | None = None

    # -- goals ---------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        return self.trajectory is not None

    def start_goal(
        self,
        trajectory: Reference,
        mode: str,
        t_now: float,
        table: FeedforwardTable | None = None,
    ) -> None:
        """Follow ``trajectory`` (a core.trajectory object) from ``t_now`` in ``mode``.

        ``table`` (a FeedforwardTable) is required in mode ``cached``.
        """
        if mode not in MODES:
            raise ValueError(
                f"unknown compensation mode '{mode}' (expected one of {', '.join(MODES)})"
            )
        if mode == "cached" and table is None:
            raise ValueError("mode 'cached' needs a feedforward table")
        self.trajectory = trajectory
        self.table = table if mode == "cached" else None
        self.mode = mode
        self.t_start = t_now
        self.metrics = TrackingMetrics()
        self.result = None

    def cancel(self, q: np.ndarray | None = None) -> GoalResult | None:
        """Stop following; hold the measured pose (or the last reference if ``q`` is None)."""
        if not self.active:
            return None
        res = self._finish(False, "canceled")
        if q is not None:
            self.hold_pose = self.arm_model.tip_pose(q)
        return res

    def hold_at(self, q: np.ndarray) -> None:
        """Hold the tip pose measured at ``q``."""
        self.hold_pose = self.arm_model.tip_pose(q)

    def _finish(self, success: bool, message: str) -> GoalResult:
        m = self.metrics
        last = self.last
        final = last.out.error.copy() if last is not None else np.zeros(3)
        dur = (last.t - self.t_start) if last is not None else 0.0
        res = GoalResult(
            success, message, m.rms_norm, m.max_norm, m.rms, m.max_abs.copy(), final, dur
        )
        if self.trajectory is not None:
            self.hold_pose = self.trajectory.sample(self.trajectory.end_time_s)[0].copy()
        self.trajectory = None
        self.table = None
        self.mode = "hold"
        self.result = res
        return res

    # -- the control step ----------------------------------------------------------------
    def step(self, t: float, q: np.ndarray, qd: np.ndarray) -> ControlStep:
        """One control step at time ``t`` (s) with measured ``q`` (rad), ``qd`` (rad/s)."""
        if self.hold_pose is None:
            self.hold_pose = self.arm_model.tip_pose(q)
        finished = None
        if self.trajectory is not None:
            tau = t - self.t_start
            x_d, xd_d, xdd_d = self.trajectory.sample(tau)
            ff = self.table.effort_at(tau) if self.table is not None else None
            law_mode = self.mode
            progress = min(1.0, max(0.0, tau / max(self.trajectory.end_time_s, 1e-9)))
        else:
            tau = 0.0
            x_d, xd_d, xdd_d = self.hold_pose, np.zeros(3), np.zeros(3)
            ff = None
            law_mode = "hold"
            progress = 0.0
        out = self.law.compute(
            law_mode,
            q,
            qd,
            np.asarray(x_d, dtype=float),
            np.asarray(xd_d, dtype=float),
            np.asarray(xdd_d, dtype=float),
            ff,
        )
        step = ControlStep(
            t,
            self.mode,
            tau,
            np.asarray(x_d, dtype=float).copy(),
            np.asarray(xd_d, dtype=float).copy(),
            out,
            progress,
        )
        self.last = step
        if self.trajectory is not None:
            self.metrics.add(out.error)
            if tau >= self.trajectory.end_time_s + self.settle_s:
                finished = self._finish(True, "completed")
                step.finished = finished
        return step
