"""Task-space reference trajectories of the bucket tip, their file format and feasibility checks.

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

File format (YAML, one trajectory per file, conventionally ``config/trajectories/<name>.yaml``)::

    # waypoints trajectory
    name: excavation              # required; [A-Za-z0-9_.-], used in feedforward table names
    description: "free text"      # optional
    format_version: 1             # optional; only 1 exists
    type: waypoints               # required: waypoints | step
    theta_unit: deg               # required: deg | rad (applies to every theta in the file)
    waypoints:                    # required, >= 2 entries, t strictly increasing, t >= 0
      - {t: 0.0, x: 2.20, y: -0.30, theta: -90.0}   # t s, x m, y m, theta in theta_unit
      - {t: 1.0, x: 2.20, y: -0.30, theta: -90.0}

    # step trajectory
    name: step_x
    type: step
    theta_unit: deg
    start: {x: 1.90, y: -0.40, theta: -120.0}      # m, m, theta_unit
    end: {x: 2.00, y: -0.40, theta: -120.0}
    t_step: 1.0                   # s, 0 <= t_step < duration
    duration: 6.0                 # s, end time of the trajectory

Every key is checked: unknown, missing and duplicate keys, non-numbers (including YAML
strings such as ``1e3``, which YAML 1.1 does not read as a number: write ``1.0e3``), booleans,
non-finite values, non-increasing times and times beyond :data:`MAX_DURATION_S` (1 h; also
for inline goals) are refused with a :class:`TrajectoryError` naming the file and the key
(e.g. ``waypoints[3].t``). A trajectory file must be a regular file (no FIFO or device) of at
most ``core.config.MAX_CONFIG_BYTES``.

Content hash: :attr:`content_hash` is the sha256 of a canonical JSON representation of the
*motion* (type, times, poses with theta in rad), not of the file bytes: comments, formatting,
key order, ``theta_unit`` (for equal values in rad), ``name``, ``description`` and the source
file do not change it; any change of a time or pose does. Feedforward tables record it to
prove which trajectory they were computed for.

Feasibility: :func:`validate_trajectory` samples the trajectory densely, solves IK for a
given elbow and checks reachability, joint limits and joint speeds ``qd = J^-1 xd``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import UniqueKeyLoader, parse_yaml
from .errors import KinematicsError, TrajectoryError, UnreachableError
from .kinematics import Elbow, PlanarArmKinematics
from .table import dict_hash

__all__ = [
    "FORMAT_VERSION",
    "MAX_DURATION_S",
    "MinimumJerkTrajectory",
    "StepTrajectory",
    "TaskTrajectory",
    "TrajectoryCheck",
    "TrajectoryError",
    "TrajectoryInfeasibleError",
    "Waypoint",
    "from_waypoints",
    "joint_trajectory",
    "load_trajectory",
    "parse_trajectory",
    "validate_trajectory",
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
    """What every trajectory type provides."""

    name: str
    description: str
    source: str | None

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

    def __reduce__(self):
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


def _rebuild_infeasible(message, file, key, time_s, kind, joint_name, value):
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
        return self._p[0].copy()

    @property
    def final_pose(self) -> NDArray[np.float64]:
        """Last waypoint pose, shape ``(3,)``."""
        return self._p[-1].copy()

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
        pose, vel, acc = self.sample_many(np.array([float(t_s)]))
        return pose[0], vel[0], acc[0]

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
        pose, vel, acc = self.sample_many(np.array([float(t_s)]))
        return pose[0], vel[0], acc[0]

    def sample_many(self, ts_s: ArrayLike) -> PoseSample:
        ts = _as_times(ts_s)
        after = (ts >= self.t_step_s)[:, None]
        pose = np.where(after, np.array(self.end), np.array(self.start))
        zeros = np.zeros((ts.shape[0], 3))
        return pose, zeros, zeros.copy()


# --------------------------------------------------------------------------- parsing
_UniqueKeyLoader = UniqueKeyLoader  # the one duplicate-refusing loader (core.config)


def _number(value: object, key: str, source: str | None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        hint = ""
        if isinstance(value, str):
            hint = " (YAML reads e.g. '1e3' as a string: write 1.0e3)"
        raise TrajectoryError(f"{key}: must be a number, got {value!r}{hint}", file=source, key=key)
    v = float(value)
    if not math.isfinite(v):
        raise TrajectoryError(f"{key}: must be a finite number, got {v}", file=source, key=key)
    return v


def _check_keys(
    mapping: object,
    where: str,
    required: Sequence[str],
    optional: Sequence[str],
    source: str | None,
) -> Mapping[str, Any]:
    label = f"{where}: " if where else ""
    if not isinstance(mapping, Mapping):
        raise TrajectoryError(
            f"{label}expected a mapping, got {type(mapping).__name__}",
            file=source,
            key=where or None,
        )
    allowed = sorted(set(required) | set(optional))
    for k in mapping:
        if k not in allowed:
            raise TrajectoryError(
                f"{label}unknown key {k!r} (expected one of: {', '.join(allowed)})",
                file=source,
                key=f"{where}.{k}" if where else str(k),
            )
    for k in required:
        if k not in mapping:
            raise TrajectoryError(
                f"{label}missing key {k!r}", file=source, key=f"{where}.{k}" if where else k
            )
    return mapping


def _theta_factor(unit: object, source: str | None) -> float:
    if unit == "deg":
        return math.pi / 180.0
    if unit == "rad":
        return 1.0
    raise TrajectoryError(
        f"theta_unit: must be 'deg' or 'rad', got {unit!r}", file=source, key="theta_unit"
    )


def _pose(mapping: object, where: str, factor: float, source: str | None) -> tuple[float, ...]:
    m = _check_keys(mapping, where, _POSE_KEYS, (), source)
    x = _number(m["x"], f"{where}.x", source)
    y = _number(m["y"], f"{where}.y", source)
    th = _number(m["theta"], f"{where}.theta", source) * factor
    return (x, y, th)


def parse_trajectory(
    data: object, source: str | os.PathLike[str] | None = None
) -> MinimumJerkTrajectory | StepTrajectory:
    """Build a trajectory from a parsed mapping in the file format (module docstring).

    Args:
        data: the parsed YAML document.
        source: file name used in error messages (path as given), or ``None``.

    Raises:
        TrajectoryError: naming ``source`` and the offending key.
    """
    src = None if source is None else os.fspath(source)
    if not isinstance(data, Mapping):
        raise TrajectoryError(
            f"expected a mapping at the top level, got {type(data).__name__}", file=src
        )
    if "type" not in data:
        raise TrajectoryError("missing key 'type' (waypoints or step)", file=src, key="type")
    ttype = data["type"]
    if ttype not in _TYPE_KEYS:
        raise TrajectoryError(
            f"type: must be one of {', '.join(sorted(_TYPE_KEYS))}, got {ttype!r}",
            file=src,
            key="type",
        )
    _check_keys(data, "", (*_COMMON_REQUIRED, *_TYPE_KEYS[ttype]), _COMMON_OPTIONAL, src)
    if "format_version" in data and (
        isinstance(data["format_version"], bool) or data["format_version"] != FORMAT_VERSION
    ):
        raise TrajectoryError(
            f"format_version: only {FORMAT_VERSION} is supported, got {data['format_version']!r}",
            file=src,
            key="format_version",
        )
    name = _check_name(data["name"], src)
    description = data.get("description", "")
    if description is None:
        description = ""
    if not isinstance(description, str):
        raise TrajectoryError(
            f"description: must be a string, got {type(description).__name__}",
            file=src,
            key="description",
        )
    factor = _theta_factor(data["theta_unit"], src)

    if ttype == "step":
        start = _pose(data["start"], "start", factor, src)
        end = _pose(data["end"], "end", factor, src)
        return StepTrajectory(
            name=name,
            start=start,  # type: ignore[arg-type]
            end=end,  # type: ignore[arg-type]
            t_step_s=_number(data["t_step"], "t_step", src),
            duration_s=_number(data["duration"], "duration", src),
            description=description,
            source=src,
        )

    raw = data["waypoints"]
    if not isinstance(raw, list):
        raise TrajectoryError(
            f"waypoints: expected a list, got {type(raw).__name__}", file=src, key="waypoints"
        )
    wps = []
    for i, item in enumerate(raw):
        where = f"waypoints[{i}]"
        m = _check_keys(item, where, _WAYPOINT_KEYS, (), src)
        wps.append(
            Waypoint(
                t_s=_number(m["t"], f"{where}.t", src),
                x_m=_number(m["x"], f"{where}.x", src),
                y_m=_number(m["y"], f"{where}.y", src),
                theta_rad=_number(m["theta"], f"{where}.theta", src) * factor,
            )
        )
    return MinimumJerkTrajectory(
        name=name, waypoints=tuple(wps), description=description, source=src
    )


def load_trajectory(path: str | os.PathLike[str]) -> MinimumJerkTrajectory | StepTrajectory:
    """Load and check a trajectory file.

    Args:
        path: YAML file; error messages name it as given.

    Raises:
        TrajectoryError: unreadable file, YAML syntax error (with line), or any format error.
    """
    src = os.fspath(path)
    data = parse_yaml(src, what="trajectory file", error=TrajectoryError)
    return parse_trajectory(data, src)


def _waypoint_from(item: object, i: int) -> Waypoint:
    where = f"waypoints[{i}]"
    if isinstance(item, Waypoint):
        return item
    if isinstance(item, Mapping):
        m = _check_keys(item, where, _WAYPOINT_KEYS, (), None)
        vals = [m[k] for k in _WAYPOINT_KEYS]
    elif all(hasattr(item, a) for a in ("time_from_start_s", "x_m", "y_m", "theta_rad")):
        vals = [item.time_from_start_s, item.x_m, item.y_m, item.theta_rad]  # type: ignore[attr-defined]
    elif isinstance(item, Sequence) and not isinstance(item, (str, bytes)):
        if len(item) != 4:
            raise TrajectoryError(
                f"{where}: expected (t, x, y, theta_rad), got {len(item)} values", key=where
            )
        vals = list(item)
    else:
        raise TrajectoryError(
            f"{where}: expected a Waypoint, a (t, x, y, theta_rad) sequence, a mapping or a "
            f"TaskSpaceWaypoint-like object, got {type(item).__name__}",
            key=where,
        )
    t, x, y, th = (
        _number(v, f"{where}.{k}", None) for v, k in zip(vals, _WAYPOINT_KEYS, strict=True)
    )
    return Waypoint(t_s=t, x_m=x, y_m=y, theta_rad=th)


def from_waypoints(
    waypoints: Iterable[object], name: str = "inline", description: str = ""
) -> MinimumJerkTrajectory:
    """Minimum-jerk trajectory from inline waypoints (e.g. an action goal).

    Args:
        waypoints: each a :class:`Waypoint`, a ``(t_s, x_m, y_m, theta_rad)`` sequence, a
            mapping with keys ``t, x, y, theta`` (theta in rad), or an object with attributes
            ``time_from_start_s, x_m, y_m, theta_rad`` (``excavator_msgs/TaskSpaceWaypoint``).
        name: trajectory name.
        description: free text.

    Raises:
        TrajectoryError: naming the waypoint index and field.
    """
    wps = tuple(_waypoint_from(item, i) for i, item in enumerate(waypoints))
    return MinimumJerkTrajectory(name=name, waypoints=wps, description=description)


# --------------------------------------------------------------------------- feasibility
@dataclass(frozen=True)
class TrajectoryCheck:
    """Result of :func:`validate_trajectory` (all arrays read-only).

    Attributes:
        times_s: sample times, s, shape ``(N,)``, sorted.
        q_rad: IK solution at each sample, rad, ``(N, 3)``.
        qd_rad_s: joint velocities ``J^-1 xd``, rad/s, ``(N, 3)``.
        max_abs_qd_rad_s: peak ``|qd|`` per joint, rad/s, ``(3,)``.
        min_limit_margin_rad: smallest distance to either limit per joint, rad, ``(3,)``.
        max_tip_speed_m_s: peak tip translational speed, m/s.
        max_theta_rate_rad_s: peak ``|theta'|``, rad/s.
    """

    times_s: NDArray[np.float64]
    q_rad: NDArray[np.float64]
    qd_rad_s: NDArray[np.float64]
    max_abs_qd_rad_s: NDArray[np.float64]
    min_limit_margin_rad: NDArray[np.float64]
    max_tip_speed_m_s: float
    max_theta_rate_rad_s: float


def _check_times_for(traj: TaskTrajectory, rate_hz: float) -> NDArray[np.float64]:
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f"validate_trajectory: rate_hz must be finite and > 0, got {rate_hz}")
    end = traj.end_time_s
    n = int(math.floor(end * rate_hz + 1e-9)) + 1
    ts = np.arange(n) / rate_hz
    extra = [traj.knot_times_s, np.array([end])]
    # one sample just before each jump, so both sides of a step are checked
    for td in traj.discontinuity_times_s:
        if td > 0.0:
            extra.append(np.array([np.nextafter(td, -np.inf)]))
    return np.unique(np.concatenate([ts, *extra]))


def joint_trajectory(
    traj: TaskTrajectory,
    kinematics: PlanarArmKinematics,
    ts_s: ArrayLike,
    elbow: Elbow = "down",
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Joint-space reference of a task trajectory by IK.

    Args:
        traj: the trajectory.
        kinematics: arm kinematics.
        ts_s: sample times, s, shape ``(N,)``.
        elbow: IK branch.

    Returns:
        ``q`` (rad), ``qd`` (rad/s), ``qdd`` (rad/s^2), each ``(N, 3)``.

    Raises:
        UnreachableError: a sample is out of reach (the message names its index).
        KinematicsError: a sample is at a singularity.
    """
    pose, vel, acc = traj.sample_many(ts_s)
    q = kinematics.ik_many(pose, elbow)
    qd = kinematics.joint_velocity(q, vel)
    qdd = kinematics.joint_acceleration(q, qd, acc)
    return q, qd, qdd


def validate_trajectory(
    traj: TaskTrajectory,
    kinematics: PlanarArmKinematics,
    joint_speed_limits_rad_s: Sequence[float],
    *,
    elbow: Elbow = "down",
    rate_hz: float = 100.0,
) -> TrajectoryCheck:
    """Check that the arm can follow ``traj``: reach, joint limits, joint speeds.

    Samples at ``rate_hz`` from 0 to the end time plus every knot time (and, for a step, just
    before the jump, so both poses are checked). The joint speed is ``J^-1 xd`` of the sampled
    task velocity, so the position jump of a step (zero velocity) is never counted as a speed.

    Args:
        traj: the trajectory.
        kinematics: arm kinematics with its joint limits.
        joint_speed_limits_rad_s: maximum ``|qd|`` per joint, rad/s, 3 values > 0.
        elbow: IK branch (``"down"`` for the normal excavator configuration).
        rate_hz: sampling rate of the check, Hz.

    Returns:
        A :class:`TrajectoryCheck` with the joint trajectory and its peaks.

    Raises:
        TrajectoryInfeasibleError: naming the trajectory's file (if any), the first failing time,
            the joint and the value.
    """
    limits = np.asarray([float(v) for v in joint_speed_limits_rad_s])
    if limits.shape != (3,) or not np.all(np.isfinite(limits)) or np.any(limits <= 0.0):
        raise ValueError(
            f"validate_trajectory: joint_speed_limits_rad_s must be 3 finite values > 0, "
            f"got {list(joint_speed_limits_rad_s)}"
        )
    src = traj.source
    label = f"trajectory '{traj.name}'"
    ts = _check_times_for(traj, rate_hz)
    pose, vel, _ = traj.sample_many(ts)

    try:
        q = kinematics.ik_many(pose, elbow)
    except UnreachableError:
        l1, l2, l3 = kinematics.lengths_m
        wx = pose[:, 0] - l3 * np.cos(pose[:, 2])
        wy = pose[:, 1] - l3 * np.sin(pose[:, 2])
        r = np.hypot(wx, wy)
        bad = (r > l1 + l2) | (r < abs(l1 - l2))
        i = int(np.argmax(bad)) if np.any(bad) else 0
        p = pose[i]
        raise TrajectoryInfeasibleError(
            f"{label} is unreachable at t = {ts[i]:.3f} s: pose (x={p[0]:.4f} m, "
            f"y={p[1]:.4f} m, theta={math.degrees(p[2]):.2f} deg), bucket pin {r[i]:.4f} m from "
            f"the boom foot (reach {abs(l1 - l2):.4f}..{l1 + l2:.4f} m)",
            file=src,
            time_s=float(ts[i]),
            kind="unreachable",
        ) from None

    v = kinematics.first_limit_violation(q)
    if v is not None:
        raise TrajectoryInfeasibleError(
            f"{label} violates the joint limits at t = {ts[v.index]:.3f} s: joint "
            f"'{v.joint_name}' at {math.degrees(v.value_rad):.2f} deg outside "
            f"[{math.degrees(v.lower_rad):.2f}, {math.degrees(v.upper_rad):.2f}] deg "
            f"(elbow {elbow})",
            file=src,
            time_s=float(ts[v.index]),
            kind="joint_limit",
            joint_name=v.joint_name,
            value=v.value_rad,
        )

    try:
        qd = kinematics.joint_velocity(q, vel)
    except KinematicsError as exc:  # unreachable within limits, kept for other kinematics
        raise TrajectoryInfeasibleError(f"{label}: {exc}", file=src, kind="singular") from exc
    over = np.abs(qd) > limits
    if np.any(over):
        i, j = (int(k) for k in np.argwhere(over)[0])
        name = kinematics.joint_names[j]
        raise TrajectoryInfeasibleError(
            f"{label} is too fast at t = {ts[i]:.3f} s: joint '{name}' speed "
            f"{qd[i, j]:.3f} rad/s ({math.degrees(qd[i, j]):.1f} deg/s) exceeds the limit "
            f"{limits[j]:.3f} rad/s",
            file=src,
            time_s=float(ts[i]),
            kind="joint_speed",
            joint_name=name,
            value=float(qd[i, j]),
        )

    margin = np.minimum(q - kinematics.lower, kinematics.upper - q).min(axis=0)
    out = TrajectoryCheck(
        times_s=ts,
        q_rad=q,
        qd_rad_s=qd,
        max_abs_qd_rad_s=np.abs(qd).max(axis=0),
        min_limit_margin_rad=margin,
        max_tip_speed_m_s=float(np.hypot(vel[:, 0], vel[:, 1]).max()),
        max_theta_rate_rad_s=float(np.abs(vel[:, 2]).max()),
    )
    for a in (out.times_s, out.q_rad, out.qd_rad_s, out.max_abs_qd_rad_s, out.min_limit_margin_rad):
        a.setflags(write=False)
    return out
