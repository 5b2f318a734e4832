"""Trajectory files (YAML) and inline waypoints: parsing, key checks, the content hash.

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
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from .config import UniqueKeyLoader, parse_yaml
from .errors import TrajectoryError
from .trajectory_motion import (
    _COMMON_OPTIONAL,
    _COMMON_REQUIRED,
    _POSE_KEYS,
    _TYPE_KEYS,
    _WAYPOINT_KEYS,
    FORMAT_VERSION,
    MinimumJerkTrajectory,
    StepTrajectory,
    Waypoint,
    _check_name,
)

__all__ = ["from_waypoints", "load_trajectory", "parse_trajectory"]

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
