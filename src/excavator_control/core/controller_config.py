"""Parameters of ``osc_controller`` (``config/osc_controller.yaml``), ROS-free.

The node declares one ROS parameter per field
(:func:`excavator_control.node_kit.params.declare_dataclass`); the offline tools build the same
dataclass from the same YAML file.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

from .cacher import DEFAULT_CACHE_SPEC, CacheSpec
from .osc import TaskGains
from .shapes import triple

__all__ = [
    "CYCLES", "LIVE_PARAMETERS", "LOCKSTEP_ANSWERS", "OscControllerParams", "with_live_gains",
]

#: Gains that may be changed while the node runs (applied at the next control cycle).
LIVE_PARAMETERS = ("natural_frequency_hz", "damping_ratio")
#: Realtime cycle triggers.
CYCLES = ("sensor", "timer")
#: osc_controller lockstep_answer values
LOCKSTEP_ANSWERS = ("due", "every")
_CACHE = DEFAULT_CACHE_SPEC.settings()  # the one definition of the cache's defaults


@dataclass(frozen=True)
class OscControllerParams:
    """``osc_controller`` parameters (``config/osc_controller.yaml``; units in the names).

    Attributes:
        rate_hz: control rate, Hz (cycles per second of the joint states' stamps).
        cycle: realtime: ``sensor`` = a cycle on the first joint state at or after each due
            time (synchronised to the sensor stream, as ros2_control's read-update-write: no
            timer wait between a reading and its command); ``timer`` = a steady-clock timer
            at ``rate_hz`` stepping on the newest joint state. Lockstep is always ``sensor``.
        natural_frequency_hz: live task-space PD natural frequency per axis (x, y, theta), Hz.
        damping_ratio: live task-space PD damping ratio per axis.
        model_file: the controller's model YAML (relative: the package's config directory).
        trajectory_dir: directory of named trajectories (``<name>.yaml``); "" = the package's
            ``config/trajectories``; relative paths are taken from the working directory.
        table_dir: feedforward table library (relative: the working directory).
        cache_natural_frequency_hz: simulated controller of the tables looked up, Hz.
        cache_damping_ratio: ditto, damping ratio.
        cache_rate_hz: ditto, rate (= table rate), Hz.
        cache_settle_s: ditto, settle time after the trajectory, s.
        cache_step_s: ditto, model integration step, s.
        cache_compliant: ditto, model simulated with its springs.
        gravity_compensation: add ĝ(q) in mode ``none`` (hold always has it).
        settle_s: time after the trajectory's end before a goal finishes, s.
        elbow: IK branch, ``down`` or ``up``.
        lockstep: lockstep with the simulator: the cycle on the joint states' stamps, and
            the hardware interface waits for this node's answer (see module docstring).
        lockstep_answer: lockstep only: ``due`` = answer the joint states the core steps on
            (and re-sent ones), the command's ``header.stamp`` = the next cycle's due time: the
            hardware interface answers the readings before it with this command without waiting
            (2 of every 5 states at 200 Hz control, 500 Hz sensors); ``every`` = answer every
            joint state (``header.stamp`` = its stamp), the protocol before ``due``: the
            hardware interface then waits on every reading. Same results, ``due`` is faster.
        status_rate_hz: ``/osc/status`` rate (wall clock), Hz.
        feedback_rate_hz: action feedback rate (wall clock), Hz.
        joint_speed_margin: trajectories are checked against the machine's
            ``joint_velocity_limit_rad_s`` times this, (0, 1].
        start_tolerance_m: a goal's first pose must be within this tip distance, m.
        start_tolerance_deg: ... and within this bucket angle, deg.
        joint_state_timeout_s: realtime: no new joint state for this long (wall) = stale: stop
            commanding and abort the goal, s.
        diagnostics_rate_hz: ``/diagnostics`` rate (wall clock), Hz.
        stats_window_s: window of the period/compute-time statistics, s of control cycles.
        state_range_margin_deg: joint states beyond the joint limits by more than this are
            implausible and refused (never acted on), deg.
        stamp_tolerance_s: realtime: joint states stamped further than this from the node's
            clock (past or future) are refused, s.
        max_state_jump_s: lockstep: a joint state stamped more than this after the previous
            one is refused, s.
    """

    rate_hz: float = 200.0
    cycle: str = "sensor"
    natural_frequency_hz: tuple[float, float, float] = (3.0, 3.0, 3.0)
    damping_ratio: tuple[float, float, float] = (0.7, 0.7, 0.7)
    model_file: str = "model.yaml"
    trajectory_dir: str = ""
    table_dir: str = "tables"
    cache_natural_frequency_hz: float = _CACHE["natural_frequency_hz"]  # defaults: CacheSpec
    cache_damping_ratio: float = _CACHE["damping_ratio"]
    cache_rate_hz: float = _CACHE["rate_hz"]
    cache_settle_s: float = _CACHE["settle_s"]
    cache_step_s: float = _CACHE["step_s"]
    cache_compliant: bool = _CACHE["compliant"]
    gravity_compensation: bool = False
    settle_s: float = 1.0
    elbow: str = "down"
    lockstep: bool = False
    lockstep_answer: str = "due"
    status_rate_hz: float = 10.0
    feedback_rate_hz: float = 10.0
    joint_speed_margin: float = 1.0
    start_tolerance_m: float = 0.05
    start_tolerance_deg: float = 5.0
    joint_state_timeout_s: float = 0.25
    diagnostics_rate_hz: float = 2.0
    stats_window_s: float = 5.0
    state_range_margin_deg: float = 5.0
    stamp_tolerance_s: float = 0.1
    max_state_jump_s: float = 1.0

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 2000.0:
            raise ValueError(f"rate_hz: must be in [1, 2000] Hz, got {self.rate_hz}")
        try:
            self.gains  # noqa: B018 - validates natural_frequency_hz / damping_ratio
        except ValueError as exc:
            key = "damping_ratio" if "damping" in str(exc) else "natural_frequency_hz"
            raise ValueError(f"{key}: {exc}") from None
        if not all(0 < z <= 10.0 for z in self.damping_ratio):  # 0 = undamped: nonsense live
            raise ValueError(f"damping_ratio: must be in (0, 10], got {list(self.damping_ratio)}")
        if not max(self.natural_frequency_hz) < self.rate_hz / 2.0:  # below Nyquist
            raise ValueError(f"natural_frequency_hz: must be < rate_hz / 2, got "
                             f"{list(self.natural_frequency_hz)}")
        if self.lockstep_answer not in LOCKSTEP_ANSWERS:
            raise ValueError(f"lockstep_answer: must be one of {list(LOCKSTEP_ANSWERS)}, got "
                             f"{self.lockstep_answer!r}")
        if self.cycle not in CYCLES:
            raise ValueError(f"cycle: must be one of {list(CYCLES)}, got {self.cycle!r}")
        for name, lo, hi in (("state_range_margin_deg", 0.0, 90.0),
                             ("stamp_tolerance_s", 1e-3, 10.0), ("max_state_jump_s", 1e-3, 60.0)):
            if not lo <= getattr(self, name) <= hi:
                raise ValueError(f"{name}: must be in [{lo:g}, {hi:g}], got {getattr(self, name)}")
        if not self.model_file:
            raise ValueError("model_file: must not be empty")
        if not self.table_dir:
            raise ValueError("table_dir: must not be empty")
        if self.elbow not in ("down", "up"):
            raise ValueError(f"elbow: must be 'down' or 'up', got {self.elbow!r}")
        for name in (
            "status_rate_hz",
            "feedback_rate_hz",
            "diagnostics_rate_hz",
            "stats_window_s",
            "start_tolerance_m",
            "start_tolerance_deg",
            "joint_state_timeout_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if self.settle_s < 0:
            raise ValueError(f"settle_s: must be >= 0, got {self.settle_s}")
        if not 0 < self.joint_speed_margin <= 1.0:
            raise ValueError(
                f"joint_speed_margin: must be in (0, 1], got {self.joint_speed_margin}"
            )
        try:
            self.cache_spec  # noqa: B018
        except ValueError as exc:
            raise ValueError(f"cache_{str(exc)}") from None

    @property
    def gains(self) -> TaskGains:
        return TaskGains(self.natural_frequency_hz, self.damping_ratio)

    @property
    def cache_spec(self) -> CacheSpec:
        """The simulated controller whose tables this controller looks up."""
        return CacheSpec.from_settings(vars(self), prefix="cache_", elbow=self.elbow)


def with_live_gains(
    params: OscControllerParams, changes: Mapping[str, Sequence[float]]
) -> OscControllerParams:
    """``params`` with the :data:`LIVE_PARAMETERS` among ``changes`` (name -> new value)
    applied, other names ignored; ValueError / TypeError (the reason) if the gains are not
    valid."""
    fn = changes.get("natural_frequency_hz", params.natural_frequency_hz)
    zeta = changes.get("damping_ratio", params.damping_ratio)
    new = replace(
        params,
        natural_frequency_hz=triple(float(x) for x in fn),
        damping_ratio=triple(float(x) for x in zeta),
    )
    new.gains  # noqa: B018 - validates them
    return new
