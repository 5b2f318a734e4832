"""Goal and input handling of ``osc_controller``, ROS-free: what a goal or a joint state must be.

- :class:`GoalPlanner`: a goal request (trajectory name or inline waypoints, compensation mode,
  optional table path) -> a validated trajectory, mode and feedforward table, or
  :class:`GoalRejected` with a reason a user can act on; the validated tables are cached
  (keyed by file, size, modification time and trajectory hash). Also the start-distance check.
- :class:`StateGate`: a joint state (our joint order) -> accepted or refused with the reason:
  finite, within the joint range plus a margin (a state at q = 0 is not a pose of this arm),
  stamped within a tolerance of the node's clock (realtime) and never jumping ahead (lockstep).
- :class:`CycleClock`: the controller's cycle synchronised to the sensor stream (as
  ros2_control's read-update-write): a cycle runs on the first joint state at or after each
  due time ``t_k = t_0 + k / rate_hz``; a gap in the stream re-phases instead of bursting.
"""

from __future__ import annotations

import math
import re
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ExcavatorError, TableError, TrajectoryError
from .kinematics import PlanarArmKinematics, as_elbow, wrap_angle
from .osc import MODES
from .shapes import within
from .table import TableLibrary, load_table
from .trajectory import from_waypoints, load_trajectory, validate_trajectory

__all__ = [
    "CycleClock", "GoalPlanner", "GoalRejected", "GoalRequest", "StateGate", "approach_waypoints",
]

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
#: Validated feedforward tables kept in memory (per planner).
TABLE_CACHE_SIZE = 4


class GoalRejected(ExcavatorError):
    """A goal cannot be started; ``str()`` is the reason."""


@dataclass(frozen=True)
class GoalRequest:
    """What a goal asks for: a named trajectory or inline waypoints (objects with
    ``time_from_start_s, x_m, y_m, theta_rad``), a compensation mode, an optional table."""

    trajectory_name: str
    waypoints: Any
    mode: str
    table_path: str = ""

    @property
    def label(self) -> str:
        return self.trajectory_name.strip() or f"inline ({len(self.waypoints)} waypoints)"


class _FileCache:
    """The last ``size`` objects loaded from files, per file version (resolved path, size,
    mtime) and ``extra`` key; thread-safe (goals are validated off the control thread)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, path: Path, extra: tuple[Any, ...], load: Callable[[Path], Any]) -> Any:
        st = path.stat()
        key = (str(path.resolve()), st.st_size, st.st_mtime_ns, *extra)
        with self._lock:
            obj = self._items.get(key)
            if obj is not None:
                self._items.move_to_end(key)
                return obj
        obj = load(path)
        with self._lock:
            self._items[key] = obj
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return obj


class GoalPlanner:
    """Validation of goals against the machine, the trajectory library and the tables.

    Args:
        kin: the arm's kinematics (reach, joint limits, IK branch).
        speed_limits: joint speed limits a trajectory must respect, rad/s, (3,).
        elbow: IK branch, ``down`` or ``up``.
        trajectory_dir: named trajectories (``<name>.yaml``).
        library: the feedforward table library.
        joint_names: the controller's joints, in order.
        model_hash / controller_hash: a table must have been made with these.
        rate_hz: the controller rate; a table's rate must not be below it.
        start_tolerance_m / start_tolerance_deg: a goal's first pose must be this close.
    """

    def __init__(self, kin: PlanarArmKinematics, speed_limits: np.ndarray, elbow: str,
                 trajectory_dir: Path, library: TableLibrary, joint_names: list[str],
                 model_hash: str, controller_hash: str, rate_hz: float,
                 start_tolerance_m: float, start_tolerance_deg: float) -> None:
        self.kin = kin
        self.speed_limits = np.asarray(speed_limits, dtype=float)
        self.elbow = as_elbow(elbow)
        self.traj_dir = Path(trajectory_dir)
        self.library = library
        self.names = list(joint_names)
        self.model_hash = model_hash
        self.controller_hash = controller_hash
        self.rate_hz = float(rate_hz)
        self.start_tolerance_m = float(start_tolerance_m)
        self.start_tolerance_deg = float(start_tolerance_deg)
        self._tables = _FileCache(TABLE_CACHE_SIZE)
        self._trajectories = _FileCache(TABLE_CACHE_SIZE)  # named, parsed and validated

    def validate(self, req: GoalRequest) -> tuple[Any, str, Any]:
        """(trajectory, mode, table or None) for ``req``; GoalRejected with the reason.

        Only what the goal itself decides (mode, trajectory, table); the machine's state
        (joint states, faults, start distance) is the caller's.
        """
        mode = req.mode.strip()
        if mode not in MODES:
            raise GoalRejected(
                f"unknown compensation mode '{req.mode}' (expected one of {', '.join(MODES)})"
            )
        if req.table_path and mode != "cached":
            raise GoalRejected(f"table_path is only used in mode 'cached', not '{mode}'")
        traj = self.load_trajectory(req)
        table = self.load_table(req.table_path, traj) if mode == "cached" else None
        return traj, mode, table

    def load_trajectory(self, req: GoalRequest) -> Any:
        """The goal's trajectory, checked for feasibility; GoalRejected with the reason."""
        name = req.trajectory_name.strip()
        if name and len(req.waypoints):
            raise GoalRejected("give either trajectory_name or waypoints, not both")
        if not name and not len(req.waypoints):
            raise GoalRejected("no trajectory: give trajectory_name or waypoints")
        try:
            if name:
                available = sorted(f.stem for f in self.traj_dir.glob("*.yaml"))
                if not _NAME_RE.match(name) or name not in available:
                    raise GoalRejected(
                        f"unknown trajectory '{name}' (available in {self.traj_dir}: "
                        f"{', '.join(available) or 'none'})"
                    )
                traj = self._trajectories.get(self.traj_dir / f"{name}.yaml", (),
                                              self._load_checked)
            else:
                traj = from_waypoints(req.waypoints, name="inline")
                validate_trajectory(traj, self.kin, self.speed_limits, elbow=self.elbow)
        except (TrajectoryError, OverflowError) as exc:
            raise GoalRejected(str(exc) or repr(exc)) from None
        except OSError as exc:  # (the file went away between the listing and the read)
            raise GoalRejected(f"{exc.filename or name}: {exc.strerror or exc}") from None
        return traj

    def _load_checked(self, path: Path) -> Any:
        traj = load_trajectory(path)
        validate_trajectory(traj, self.kin, self.speed_limits, elbow=self.elbow)
        return traj

    def load_table(self, table_path: str, traj: Any) -> Any:
        """The goal's feedforward table (given, or found in the library), fully validated and
        cached; GoalRejected with the reason."""
        try:
            if table_path:
                path = Path(table_path)
            else:
                self.library.refresh()
                path = self.library.find(traj.content_hash, self.model_hash, self.controller_hash)
            table = self._tables.get(path, (traj.content_hash,), lambda p: load_table(
                p,
                expect_trajectory_hash=traj.content_hash,
                expect_model_hash=self.model_hash,
                expect_controller_hash=self.controller_hash,
                expect_joint_names=self.names,
                expect_min_end_time_s=traj.end_time_s,
            ))
        except TableError as exc:
            raise GoalRejected(str(exc)) from None
        except OSError as exc:
            raise GoalRejected(f"{exc.filename or table_path}: {exc.strerror or exc}") from None
        if table.rate_hz < self.rate_hz - 1e-9:
            raise GoalRejected(
                f"{table.source}: table rate {table.rate_hz:g} Hz is below the controller rate "
                f"{self.rate_hz:g} Hz"
            )
        return table

    def start_distance(self, traj: Any, q: np.ndarray) -> str | None:
        """Why the arm at ``q`` (rad) is too far from the trajectory's first pose, or None."""
        x = self.kin.fk(q)
        x0 = np.asarray(traj.sample(0.0)[0], dtype=float)
        d = float(math.hypot(*(x0[:2] - x[:2])))
        dth = abs(math.degrees(float(wrap_angle(x0[2] - x[2]))))
        if d > self.start_tolerance_m or dth > self.start_tolerance_deg:
            return (
                f"the arm is {d * 100:.1f} cm / {dth:.1f} deg from the trajectory's first pose "
                f"(x={x0[0]:.3f} m, y={x0[1]:.3f} m, theta={math.degrees(x0[2]):.1f} deg; tip "
                f"now at x={x[0]:.3f} m, y={x[1]:.3f} m, theta={math.degrees(x[2]):.1f} deg); "
                f"limit {self.start_tolerance_m * 100:g} cm / {self.start_tolerance_deg:g} deg; "
                "move there first (excavator_goal --approach, or a goal from the current pose)"
            )
        return None


class StateGate:
    """Plausibility of joint states before the controller acts on them.

    Args:
        lower_rad / upper_rad: joint limits, rad, (3,).
        margin_rad: accepted beyond the limits (sensor noise, a soft-limit overshoot), rad.
        stamp_tolerance_s: realtime: a stamp further than this from the node's clock (past or
            future) is refused, s.
        max_jump_s: lockstep: a stamp more than this after the previous accepted one is
            refused (the sim advances 1/sensor_rate per step), s.
    """

    def __init__(self, lower_rad: np.ndarray, upper_rad: np.ndarray, margin_rad: float,
                 stamp_tolerance_s: float, max_jump_s: float) -> None:
        self._lo = np.asarray(lower_rad, dtype=float) - margin_rad
        self._hi = np.asarray(upper_rad, dtype=float) + margin_rad
        #: the bounds as Python floats for :func:`~.shapes.within` (every joint state)
        self._bounds = tuple(zip(self._lo.tolist(), self._hi.tolist(), strict=True))
        self.tol = float(stamp_tolerance_s)
        self.max_jump = float(max_jump_s)
        self._last: float | None = None

    def check(self, t: float, q: np.ndarray, qd: np.ndarray, now: float | None) -> None:
        """Raise ValueError with the reason when the state at stamp ``t`` (s) must not be
        acted on; ``now`` = the node's clock (realtime) or None (lockstep)."""
        if not (within(q.tolist(), self._bounds) and all(map(math.isfinite, qd.tolist()))):
            self._diagnose(q, qd)
        if now is not None:
            d = t - now
            if abs(d) > self.tol:
                side = "ahead of" if d > 0 else "behind"
                raise ValueError(
                    f"stamp {abs(d):.3f} s {side} this node's clock (tolerance {self.tol:g} s)"
                )
        elif self._last is not None and t - self._last > self.max_jump:
            raise ValueError(
                f"stamp jumps {t - self._last:.3f} s ahead of the previous joint state "
                f"(more than {self.max_jump:g} s)"
            )
        self._last = t

    def _diagnose(self, q: np.ndarray, qd: np.ndarray) -> None:
        """The reason a state failed the check (always raises ValueError)."""
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            raise ValueError(f"non-finite position {q.tolist()} / velocity {qd.tolist()}")
        bad = (q < self._lo) | (q > self._hi)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"implausible position: joint {i} at {math.degrees(q[i]):.1f} deg, outside its "
                f"range {math.degrees(self._lo[i]):.1f}..{math.degrees(self._hi[i]):.1f} deg "
                "(limits + margin)"
            )
        raise ValueError(
            f"{q.size} positions for {len(self._bounds)} joints: {q.tolist()} / {qd.tolist()}"
        )


class CycleClock:
    """Due times of a controller cycle synchronised to a stream of stamps (s).

    :meth:`due` answers, for each new stamp, whether a cycle runs on it: at or after the next
    due time; the next due time then advances one period (or re-phases to ``t + period`` after
    a gap longer than a period, so a stall never causes a burst of cycles).
    """

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / float(rate_hz)
        self.next_due_s = -math.inf

    def due(self, t: float) -> bool:
        if t < self.next_due_s - 1e-9:
            return False
        nxt = (t if math.isinf(self.next_due_s) else self.next_due_s) + self.period_s
        if nxt <= t - 1e-9:  # a gap in the stream: re-phase, no burst
            nxt = t + self.period_s
        self.next_due_s = nxt
        return True


def approach_waypoints(x_now: np.ndarray, x_target: np.ndarray, speed_m_s: float = 0.05,
                       rate_deg_s: float = 10.0, min_duration_s: float = 2.0,
                       hold_s: float = 1.0) -> list[tuple[float, float, float, float]]:
    """An inline trajectory from the tip pose ``x_now`` to ``x_target`` (both ``(x m, y m,
    theta rad)``), slow: ``(t s, x m, y m, theta rad)`` waypoints, minimum-jerk between them
    (the controller's inline trajectories), at most ``speed_m_s`` mean tip speed and
    ``rate_deg_s`` mean bucket rate, then held ``hold_s``. The recovery move after a fault:
    back to where a goal can start, with the feedback controller (mode ``none``)."""
    x_now = np.asarray(x_now, dtype=float)
    x_target = np.asarray(x_target, dtype=float)
    if not (np.all(np.isfinite(x_now)) and np.all(np.isfinite(x_target))):
        raise GoalRejected(f"approach: non-finite pose {x_now.tolist()} -> {x_target.tolist()}")
    if not (speed_m_s > 0 and rate_deg_s > 0 and min_duration_s > 0 and hold_s >= 0):
        raise GoalRejected("approach: speed, rate and durations must be > 0")
    d = float(math.hypot(*(x_target[:2] - x_now[:2])))
    dth = abs(math.degrees(float(wrap_angle(x_target[2] - x_now[2]))))
    # a minimum-jerk move peaks at 1.875x its mean speed
    t = max(min_duration_s, d / speed_m_s, dth / rate_deg_s)
    th_end = x_now[2] + float(wrap_angle(x_target[2] - x_now[2]))
    return [(0.0, float(x_now[0]), float(x_now[1]), float(x_now[2])),
            (t, float(x_target[0]), float(x_target[1]), th_end),
            (t + hold_s, float(x_target[0]), float(x_target[1]), th_end)]
