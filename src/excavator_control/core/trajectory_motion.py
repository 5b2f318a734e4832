"""Task-space reference trajectories of the bucket tip: the two kinds and their sampling.

A trajectory gives the desired tip pose ``x = (x_m, y_m, theta_rad)`` (frame and angles as in
:mod:`excavator_control.core.kinematics`), its velocity and its acceleration at any time
``t`` (s, measured from the start of the trajectory, i.e. from goal acceptance; feedforward
tables use the same time origin). Two kinds:

- :class:`MinimumJerkTrajectory`: waypoints ``(t, x, y, theta)`` joined by minimum-jerk
  (quintic) segments with zero velocity and acceleration at every waypoint, so position,
  velocity and acceleration are continuous everywhere. Two equal consecutive waypoints give a
  hold. Before the first waypoint's time the first pose is held, after the last the last.
- :class:`StepTrajectory`: hold ``start`` until ``t_step``, then ``end`` until ``duration``
  (and after). Position is discontinuous at ``t_step`` (``sample(t_step)`` is already ``end``);
  velocity and acceleration are zero everywhere.

Files of them: :mod:`.trajectory_file`; feasibility: :mod:`.trajectory_check`.
"""

from __future__ import annotations

import bisect
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .canonical import dict_hash
from .errors import TrajectoryError

__all__ = [
    "FORMAT_VERSION",
    "MAX_DURATION_S",
    "MAX_WAYPOINTS",
    "MinimumJerkTrajectory",
    "PoseSample",
    "StepTrajectory",
    "TaskTrajectory",
    "TrajectoryInfeasibleError",
    "Waypoint",
]

FORMAT_VERSION = 1
#: Longest trajectory (last waypoint time, step duration), s: 1 h. Longer ones are refused
#: (a goal with t = 1e12 s would otherwise fail deep inside sampling / table allocation).
MAX_DURATION_S = 3600.0
#: Most waypoints in one trajectory.
MAX_WAYPOINTS = 100_000
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_COMMON_REQUIRED = ("name", "type", "theta_unit")
_COMMON_OPTIONAL = ("description", "format_version")
_TYPE_KEYS = {
    "waypoints": ("waypoints",),
    "step": ("start", "end", "t_step", "duration"),
}
_WAYPOINT_KEYS = ("t", "x", "y", "theta")
_POSE_KEYS = ("x", "y", "theta")

PoseSample = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


# --------------------------------------------------------------------------- data types
@dataclass(frozen=True)
class Waypoint:
    """One waypoint: tip pose at a time.

    Attributes:
        t_s: time from the trajectory start, s.
        x_m: tip x, m.
        y_m: tip y, m.
        theta_rad: tip orientation, rad.
    """

    t_s: float
    x_m: float
    y_m: float
    theta_rad: float

    @property
    def pose(self) -> NDArray[np.float64]:
        """``(x_m, y_m, theta_rad)``, shape ``(3,)``."""
        return np.array([self.x_m, self.y_m, self.theta_rad])


@runtime_checkable
class TaskTrajectory(Protocol):
    """What every trajectory type provides (read-only: the trajectories are frozen)."""

    @property
    def name(self) -> str:
        """Trajectory name (``[A-Za-z0-9_.-]``)."""
        ...

    @property
    def description(self) -> str:
        """Free text."""
        ...

    @property
    def source(self) -> str | None:
        """File it was loaded from (for error messages), or ``None``."""
        ...

    @property
    def end_time_s(self) -> float:
        """Time after which the trajectory holds its final pose, s."""
        ...

    @property
    def content_hash(self) -> str:
        """sha256 hex digest of the canonical motion (see module docstring)."""
        ...

    @property
    def knot_times_s(self) -> NDArray[np.float64]:
        """Times that must be included in any dense check (waypoints, step), s."""
        ...

    @property
    def discontinuity_times_s(self) -> NDArray[np.float64]:
        """Times at which the position jumps (empty for smooth trajectories), s."""
        ...

    def canonical(self) -> dict[str, Any]:
        """JSON-able canonical description of the motion (hashed by :attr:`content_hash`)."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """Mapping in the file format (theta in rad) that :func:`parse_trajectory` accepts."""
        ...

    def sample(self, t_s: float) -> PoseSample:
        """Pose ``(3,)``, velocity ``(3,)`` and acceleration ``(3,)`` at time ``t_s``."""
        ...

    def sample_many(self, ts_s: ArrayLike) -> PoseSample:
        """Vectorised :meth:`sample`: poses, velocities, accelerations, each ``(N, 3)``."""
        ...


class TrajectoryInfeasibleError(TrajectoryError):
    """The trajectory is well formed but the arm cannot follow it.

    Attributes:
        time_s: first time at which the problem occurs, s.
        kind: ``"unreachable"``, ``"joint_limit"`` or ``"joint_speed"``.
        joint_name: offending joint (``None`` for ``"unreachable"``).
        value: offending value: joint angle (rad) or joint speed (rad/s); ``nan`` if n/a.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | os.PathLike[str] | None = None,
        key: str | None = None,
        time_s: float = math.nan,
        kind: str = "",
        joint_name: str | None = None,
        value: float = math.nan,
    ) -> None:
        super().__init__(message, file=file, key=key)
        self.time_s = time_s
        self.kind = kind
        self.joint_name = joint_name
        self.value = value

    def __reduce__(self) -> tuple[Any, ...]:
        return (
            _rebuild_infeasible,
            (
                self.message,
                self.file,
                self.key,
                self.time_s,
                self.kind,
                self.joint_name,
                self.value,
            ),
        )


def _rebuild_infeasible(
    message: str,
    file: str | None,
    key: str | None,
    time_s: float,
    kind: str,
    joint_name: str | None,
    value: float,
) -> TrajectoryInfeasibleError:
    return TrajectoryInfeasibleError(
        message, file=file, key=key, time_s=time_s, kind=kind, joint_name=joint_name, value=value
    )


def _check_name(name: object, source: str | None) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise TrajectoryError(
            f"name: must be a non-empty string of letters, digits, '_', '.', '-' "
            f"(starting with a letter or digit), got {name!r}",
            file=source,
            key="name",
        )
    return name


def _check_times(ts: Sequence[float], source: str | None, key: str = "waypoints") -> None:
    if len(ts) > MAX_WAYPOINTS:
        raise TrajectoryError(
            f"{key}: {len(ts)} waypoints, more than the limit of {MAX_WAYPOINTS}",
            file=source,
            key=key,
        )
    for i, t in enumerate(ts):
        if not math.isfinite(t):
            raise TrajectoryError(
                f"{key}[{i}].t: must be a finite number, got {t}", file=source, key=f"{key}[{i}].t"
            )
        if t > MAX_DURATION_S:
            raise TrajectoryError(
                f"{key}[{i}].t: {t:g} s is beyond the longest trajectory allowed "
                f"({MAX_DURATION_S:g} s = 1 h)",
                file=source,
                key=f"{key}[{i}].t",
            )
    if ts and ts[0] < 0.0:
        raise TrajectoryError(
            f"{key}[0].t: the first time must be >= 0 s, got {ts[0]} s",
            file=source,
            key=f"{key}[0].t",
        )
    for i in range(1, len(ts)):
        if not ts[i] > ts[i - 1]:
            raise TrajectoryError(
                f"{key}[{i}].t: times must be strictly increasing, got {ts[i]} s after "
                f"{key}[{i - 1}].t = {ts[i - 1]} s",
                file=source,
                key=f"{key}[{i}].t",
            )


def _check_pose_finite(values: Sequence[float], where: str, source: str | None) -> None:
    for k, v in zip(("x", "y", "theta"), values, strict=True):
        if not math.isfinite(v):
            raise TrajectoryError(
                f"{where}.{k}: must be a finite number, got {v}", file=source, key=f"{where}.{k}"
            )


def _clean(v: float) -> float:
    """Canonical float for hashing: plain Python float, ``-0.0`` -> ``0.0``."""
    return float(v) + 0.0


def _as_time(t_s: float) -> float:
    """One sample time as a float; ValueError (as :func:`_as_times`) if not finite."""
    t = float(t_s)
    if not math.isfinite(t):
        raise ValueError("sample: time must be finite")
    return t


def _as_times(ts_s: ArrayLike) -> NDArray[np.float64]:
    ts = np.asarray(ts_s, dtype=float)
    if ts.ndim != 1:
        raise ValueError(f"sample_many: expected times of shape (N,), got {ts.shape}")
    if not np.all(np.isfinite(ts)):
        raise ValueError("sample_many: times must be finite")
    return ts


# --------------------------------------------------------------------------- minimum jerk
@dataclass(frozen=True)
class MinimumJerkTrajectory:
    """Waypoints joined by minimum-jerk (quintic) segments, zero vel/acc at each waypoint.

    Segment ``k`` from waypoint ``k`` to ``k+1`` with ``tau = (t - t_k) / T_k`` in ``[0, 1]``:
    ``x(t) = x_k + (x_{k+1} - x_k) s(tau)``, ``s = 10 tau^3 - 15 tau^4 + 6 tau^5``.

    Attributes:
        name: trajectory name (``[A-Za-z0-9_.-]``).
        waypoints: at least 2, times strictly increasing, first time >= 0 s.
        description: free text.
        source: file it was loaded from (for error messages), or ``None``.
    """

    name: str
    waypoints: tuple[Waypoint, ...]
    description: str = ""
    source: str | None = field(default=None, compare=False)
    _t: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _p: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _t_list: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_name(self.name, self.source)
        wps = tuple(self.waypoints)
        if len(wps) < 2:
            raise TrajectoryError(
                f"waypoints: need at least 2 waypoints, got {len(wps)}",
                file=self.source,
                key="waypoints",
            )
        for i, w in enumerate(wps):
            if not isinstance(w, Waypoint):
                raise TrajectoryError(
                    f"waypoints[{i}]: expected a Waypoint, got {type(w).__name__}",
                    file=self.source,
                    key=f"waypoints[{i}]",
                )
            _check_pose_finite((w.x_m, w.y_m, w.theta_rad), f"waypoints[{i}]", self.source)
        _check_times([w.t_s for w in wps], self.source)
        t = np.array([w.t_s for w in wps], dtype=float)
        p = np.array([[w.x_m, w.y_m, w.theta_rad] for w in wps], dtype=float)
        t.setflags(write=False)
        p.setflags(write=False)
        object.__setattr__(self, "waypoints", wps)
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_p", p)
        object.__setattr__(self, "_t_list", [float(v) for v in t])

    @property
    def start_time_s(self) -> float:
        """Time of the first waypoint, s."""
        return float(self._t[0])

    @property
    def end_time_s(self) -> float:
        """Time of the last waypoint, s."""
        return float(self._t[-1])

    @property
    def knot_times_s(self) -> NDArray[np.float64]:
        """Waypoint times, s, shape ``(n_waypoints,)``."""
        return self._t.copy()

    @property
    def discontinuity_times_s(self) -> NDArray[np.float64]:
        """Always empty: minimum-jerk trajectories are C2-continuous."""
        return np.zeros(0)

    @property
    def initial_pose(self) -> NDArray[np.float64]:
        """First waypoint pose, shape ``(3,)``."""
        pose: NDArray[np.float64] = self._p[0].copy()
        return pose

    @property
    def final_pose(self) -> NDArray[np.float64]:
        """Last waypoint pose, shape ``(3,)``."""
        pose: NDArray[np.float64] = self._p[-1].copy()
        return pose

    def canonical(self) -> dict[str, Any]:
        return {
            "kind": "excavator-task-trajectory",
            "format_version": FORMAT_VERSION,
            "type": "waypoints",
            "waypoints": [[_clean(v) for v in row] for row in np.column_stack([self._t, self._p])],
        }

    @property
    def content_hash(self) -> str:
        return dict_hash(self.canonical())

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "format_version": FORMAT_VERSION,
            "type": "waypoints",
            "theta_unit": "rad",
            "waypoints": [
                {"t": w.t_s, "x": w.x_m, "y": w.y_m, "theta": w.theta_rad} for w in self.waypoints
            ],
        }

    def sample(self, t_s: float) -> PoseSample:
        # The controller's once-per-cycle call: the same IEEE operations as sample_many, in
        # the same order, on Python floats and (3,) rows (bit-identical results,
        # tests/test_trajectory.py), ~10x cheaper than sample_many on a 1-element array.
        t = _as_time(t_s)
        tk = self._t_list
        tc = min(max(t, tk[0]), tk[-1])
        seg = min(max(bisect.bisect_right(tk, tc) - 1, 0), len(tk) - 2)
        t0 = tk[seg]
        dur = tk[seg + 1] - t0
        tau = min(max((tc - t0) / dur, 0.0), 1.0)
        tau2 = tau * tau
        s = tau2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        ds = tau2 * (30.0 + tau * (-60.0 + 30.0 * tau)) / dur
        dds = tau * (60.0 + tau * (-180.0 + 120.0 * tau)) / (dur * dur)
        p = self._p
        dp = p[seg + 1] - p[seg]
        pose = p[seg + 1].copy() if tau >= 1.0 else p[seg] + dp * s  # exact end points
        return pose, dp * ds, dp * dds

    def sample_many(self, ts_s: ArrayLike) -> PoseSample:
        ts = _as_times(ts_s)
        t_knots, p = self._t, self._p
        tc = np.clip(ts, t_knots[0], t_knots[-1])
        seg = np.clip(np.searchsorted(t_knots, tc, side="right") - 1, 0, len(t_knots) - 2)
        t0 = t_knots[seg]
        dur = t_knots[seg + 1] - t0
        tau = np.clip((tc - t0) / dur, 0.0, 1.0)
        tau2 = tau * tau
        s = tau2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        ds = tau2 * (30.0 + tau * (-60.0 + 30.0 * tau)) / dur
        dds = tau * (60.0 + tau * (-180.0 + 120.0 * tau)) / (dur * dur)
        p0 = p[seg]
        p1 = p[seg + 1]
        dp = p1 - p0
        pose = p0 + dp * s[:, None]
        pose = np.where((tau >= 1.0)[:, None], p1, pose)  # exact end points
        vel = dp * ds[:, None]
        acc = dp * dds[:, None]
        return pose, vel, acc


# --------------------------------------------------------------------------- step
@dataclass(frozen=True)
class StepTrajectory:
    """Hold ``start`` until ``t_step_s``, then ``end``: a position step, zero velocity.

    ``sample(t)`` is ``start`` for ``t < t_step_s`` and ``end`` for ``t >= t_step_s``.

    Attributes:
        name: trajectory name.
        start: pose before the step ``(x_m, y_m, theta_rad)``.
        end: pose from the step on.
        t_step_s: step time, s, ``0 <= t_step_s < duration_s``.
        duration_s: end time, s.
        description: free text.
        source: file it was loaded from, or ``None``.
    """

    name: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    t_step_s: float
    duration_s: float
    description: str = ""
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        _check_name(self.name, self.source)
        start = tuple(float(v) for v in self.start)
        end = tuple(float(v) for v in self.end)
        for key, pose in (("start", start), ("end", end)):
            if len(pose) != 3:
                raise TrajectoryError(
                    f"{key}: expected (x, y, theta), got {len(pose)} values",
                    file=self.source,
                    key=key,
                )
            _check_pose_finite(pose, key, self.source)
        for key, v in (("t_step", self.t_step_s), ("duration", self.duration_s)):
            if not math.isfinite(v):
                raise TrajectoryError(
                    f"{key}: must be a finite number, got {v}", file=self.source, key=key
                )
        if self.duration_s > MAX_DURATION_S:
            raise TrajectoryError(
                f"duration: {self.duration_s:g} s is beyond the longest trajectory allowed "
                f"({MAX_DURATION_S:g} s = 1 h)",
                file=self.source,
                key="duration",
            )
        if not 0.0 <= self.t_step_s < self.duration_s:
            raise TrajectoryError(
                f"t_step: must satisfy 0 <= t_step < duration, got t_step = {self.t_step_s} s, "
                f"duration = {self.duration_s} s",
                file=self.source,
                key="t_step",
            )
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)
        object.__setattr__(self, "t_step_s", float(self.t_step_s))
        object.__setattr__(self, "duration_s", float(self.duration_s))

    @property
    def start_time_s(self) -> float:
        return 0.0

    @property
    def end_time_s(self) -> float:
        return self.duration_s

    @property
    def knot_times_s(self) -> NDArray[np.float64]:
        """``(0, t_step, duration)``, s."""
        return np.array([0.0, self.t_step_s, self.duration_s])

    @property
    def discontinuity_times_s(self) -> NDArray[np.float64]:
        return np.array([self.t_step_s])

    @property
    def initial_pose(self) -> NDArray[np.float64]:
        return np.array(self.start)

    @property
    def final_pose(self) -> NDArray[np.float64]:
        return np.array(self.end)

    def canonical(self) -> dict[str, Any]:
        return {
            "kind": "excavator-task-trajectory",
            "format_version": FORMAT_VERSION,
            "type": "step",
            "start": [_clean(v) for v in self.start],
            "end": [_clean(v) for v in self.end],
            "t_step": _clean(self.t_step_s),
            "duration": _clean(self.duration_s),
        }

    @property
    def content_hash(self) -> str:
        return dict_hash(self.canonical())

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "format_version": FORMAT_VERSION,
            "type": "step",
            "theta_unit": "rad",
            "start": dict(zip(_POSE_KEYS, self.start, strict=True)),
            "end": dict(zip(_POSE_KEYS, self.end, strict=True)),
            "t_step": self.t_step_s,
            "duration": self.duration_s,
        }

    def sample(self, t_s: float) -> PoseSample:
        after = _as_time(t_s) >= self.t_step_s
        return np.array(self.end if after else self.start, dtype=float), np.zeros(3), np.zeros(3)

    def sample_many(self, ts_s: ArrayLike) -> PoseSample:
        ts = _as_times(ts_s)
        after = (ts >= self.t_step_s)[:, None]
        pose = np.where(after, np.array(self.end), np.array(self.start))
        zeros = np.zeros((ts.shape[0], 3))
        return pose, zeros, zeros.copy()
