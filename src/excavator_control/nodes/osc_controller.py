"""osc_controller: operational-space control of the bucket tip, with cached compensation.

``osc_controller --ros-args --params-file config/osc_controller.yaml``
(lockstep: ``... -p lockstep:=true -p use_sim_time:=true``)

A thin node around :class:`~excavator_control.core.controller.ControllerCore` (docs/controller.md):

- ``/joint_states`` (``sensor_msgs/JointState``, SENSOR QoS) in: joints mapped by name (any
  order); NaN/inf, wrong sizes or unknown names are rejected with a throttled, logged reason
  and never commanded on (the hardware_interface watchdog then makes the machine safe).
- ``/joint_torque_command`` (``excavator_msgs/JointTorqueCommand``, COMMAND QoS) out, with
  ``state_stamp`` = the stamp of the joint state the command was computed from.
- ``/osc/tracking`` (``excavator_msgs/TaskSpaceTracking``, STATUS QoS: reliable, keep-last 10)
  every control cycle; ``/osc/status`` (``ControllerStatus``) at ``status_rate_hz``;
  ``/diagnostics`` at ``diagnostics_rate_hz``.
- Action ``/osc/follow_trajectory`` (``excavator_msgs/action/FollowTrajectory``).

Timing:

- realtime (default): a timer at ``rate_hz`` (steady clock) steps the core on the newest joint
  state; period deviation and compute time are measured every cycle (sliding window, on
  ``/diagnostics`` and in ``ControllerStatus``); compute time > period counts an overrun.
- lockstep (``lockstep: true`` with ``use_sim_time: true``, valve_sim ``time_mode: lockstep``,
  hardware_interface ``lockstep: true``): every ``/joint_states`` message is answered. When
  its stamp ``t_k >= next_due - 1e-9`` the core steps on it and ``next_due += 1/rate_hz``; in
  all cases a JointTorqueCommand with ``state_stamp = t_k`` and the latest effort goes out.
  Runs are then deterministic.

Goals are validated in the action's execute callback (trajectory file or inline waypoints,
feasibility, mode, feedforward table, start distance); an invalid goal is ACCEPTED and at
once ABORTED with ``result.message = "rejected: <reason>"``, because rclpy's goal rejection
carries no text. An invalid goal never touches the arm or the goal in progress. A valid goal
preempts the one in progress (which ends ABORTED, "preempted"). Cancel holds the measured
pose and ends CANCELED with the metrics so far.

Threads: the control path (joint-state subscription, control timer) is this node, spun by
:func:`~excavator_control.nodes.common.run_node`'s SingleThreadedExecutor in the main thread.
The action server, status, diagnostics and feedback live on a helper node
(``<name>_action``, no global arguments) spun by its own MultiThreadedExecutor in a background
thread (action: Reentrant group, so a blocking execute callback never stops a preempting goal
or a cancel; monitoring: a MutuallyExclusive group). A lock protects the core. Goal validation
(trajectory and table loading, tens of ms) runs in the action thread, outside the lock, and
never delays a control cycle. Why not one MultiThreadedExecutor for everything: in rclpy it
roughly doubles the executor wake-ups per message (~50 % more CPU per joint state, lower
lockstep throughput); and an ``async`` execute callback awaiting a future makes rclpy's
executor busy-loop while the goal runs.

On shutdown the node publishes nothing more: a zero-torque command would drop the arm (zero
torque is not "hold"; the oil column would be commanded to carry no load), whereas stopping
the stream makes the hardware_interface watchdog put the spools to neutral, which locks the
cylinders where they are.
"""

from __future__ import annotations

# ruff: noqa: E402  (the stop-signal handlers go in before the heavy imports)
from excavator_control.nodes.common import early_stop_handlers

early_stop_handlers("osc_controller")  # a Ctrl-C during the imports below still ends cleanly

import math
import re
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from excavator_control.core.cacher import DEFAULT_CACHE_SPEC, CacheSpec, controller_description
from excavator_control.core.controller import ControllerCore, ControlStep, GoalResult
from excavator_control.core.errors import TableError, TrajectoryError
from excavator_control.core.kinematics import PlanarArmKinematics, wrap_angle
from excavator_control.core.model import load_model_params
from excavator_control.core.osc import MODES, TaskGains
from excavator_control.core.paths import resolve_config_path
from excavator_control.core.paths import trajectory_dir as default_trajectory_dir
from excavator_control.core.table import TableLibrary, dict_hash, load_table
from excavator_control.core.trajectory import from_waypoints, load_trajectory, validate_trajectory
from excavator_control.nodes.common import (
    ERROR,
    OK,
    WARN,
    RateMeter,
    ThrottledLog,
    diagnostic_array,
    diagnostic_status,
    run_node,
    time_to_ns,
)
from excavator_control.nodes.params import (
    declare_dataclass,
    reject_unknown_parameters,
    watch_parameters,
)
from excavator_control.nodes.qos import COMMAND, SENSOR, STATUS
from excavator_msgs.action import FollowTrajectory
from excavator_msgs.msg import ControllerStatus, JointTorqueCommand, TaskSpaceTracking

__all__ = ["OscController", "OscControllerParams", "GoalRejected", "main"]

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
#: Gains that may be changed while the node runs (applied at the next control cycle).
LIVE_PARAMETERS = ("natural_frequency_hz", "damping_ratio")
_CACHE = DEFAULT_CACHE_SPEC.settings()  # the one definition of the cache's defaults
#: Validated feedforward tables kept in memory (per node).
TABLE_CACHE_SIZE = 4


@dataclass(frozen=True)
class OscControllerParams:
    """``osc_controller`` parameters (``config/osc_controller.yaml``; units in the names).

    Attributes:
        rate_hz: control rate, Hz (realtime: timer; lockstep: steps per second of sim time).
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
        lockstep: answer every joint state (see module docstring).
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
    """

    rate_hz: float = 200.0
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
    status_rate_hz: float = 10.0
    feedback_rate_hz: float = 10.0
    joint_speed_margin: float = 1.0
    start_tolerance_m: float = 0.05
    start_tolerance_deg: float = 5.0
    joint_state_timeout_s: float = 0.25
    diagnostics_rate_hz: float = 2.0
    stats_window_s: float = 5.0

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
        return TaskGains(tuple(self.natural_frequency_hz), tuple(self.damping_ratio))

    @property
    def cache_spec(self) -> CacheSpec:
        """The simulated controller whose tables this controller looks up."""
        return CacheSpec.from_settings(vars(self), prefix="cache_", elbow=self.elbow)


#: hardware_interface's /diagnostics statuses whose ERROR level is a LATCHED fault (spools held
#: neutral until /hardware_interface/reset). A sensor timeout is not latched: it shows up here
#: as stale joint states, which abort a goal on their own.
HW_FAULT_STATUSES = ("hardware_interface: watchdog",)


class GoalRejected(ValueError):
    """A goal cannot be started; ``str()`` is the reason."""


class _Window:
    """Ring buffer of the last ``n`` float samples (writer: one thread; readers copy)."""

    def __init__(self, n: int) -> None:
        self.buf = np.zeros(max(1, n))
        self.count = 0

    def add(self, v: float) -> None:
        self.buf[self.count % len(self.buf)] = v
        self.count += 1

    def stats(self) -> tuple[float, float, float]:
        """(p50, p99, max) over the window, or NaNs when empty."""
        n = min(self.count, len(self.buf))
        if n == 0:
            return (math.nan, math.nan, math.nan)
        a = self.buf[:n].copy()
        p50, p99 = np.percentile(a, (50, 99))
        return float(p50), float(p99), float(a.max())


@dataclass
class _Goal:
    """Book-keeping of one accepted, valid goal."""

    handle: Any
    label: str
    mode: str
    done: threading.Event = field(default_factory=threading.Event)
    result: GoalResult | None = None
    outcome: str = ""  # "succeeded", "canceled", "aborted"


@dataclass
class _State:
    """The newest valid joint state: stamp (ns), q (rad), qd (rad/s), wall receive time (s)."""

    stamp_ns: int
    q: np.ndarray
    qd: np.ndarray
    wall: float


class OscController(Node):
    """The ``osc_controller`` node (see module docstring)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("osc_controller", **node_kwargs)
        # parameters
        self.params = p = declare_dataclass(self, OscControllerParams)
        reject_unknown_parameters(self)
        # core objects
        model_path = resolve_config_path(p.model_file, key="model_file")
        self.model, self.arm = load_model_params(model_path)
        self.names = list(self.arm.joint_names)
        self.kin = PlanarArmKinematics(
            tuple(self.arm.link_length_m),
            tuple(self.arm.lower_rad),
            tuple(self.arm.upper_rad),
            joint_names=tuple(self.names),
        )
        self.core = ControllerCore(
            self.arm,
            self.model,
            p.gains,
            np.asarray(self.arm.joint_effort_limit_nm, dtype=float),
            gravity_compensation=p.gravity_compensation,
            settle_s=p.settle_s,
        )
        self._warm_up()
        self.model_hash = dict_hash(self.model.identity(self.arm))
        self.controller_hash = dict_hash(controller_description(p.cache_spec, self.model))
        self.speed_limits = np.asarray(self.arm.joint_velocity_limit_rad_s) * p.joint_speed_margin
        self.traj_dir = (
            Path(p.trajectory_dir).expanduser() if p.trajectory_dir else default_trajectory_dir()
        )
        self.library = TableLibrary(Path(p.table_dir).expanduser())
        self._tables: OrderedDict[tuple, Any] = OrderedDict()  # validated tables (action thread)
        self._tables_lock = threading.Lock()
        self.period_s = 1.0 / p.rate_hz
        self._lock = threading.Lock()  # guards the core, the active goal and the command
        self._log = ThrottledLog(self.get_logger(), period_s=1.0)
        self._state: _State | None = None
        self._stepped_ns: int | None = None  # stamp of the state of the last step
        self._next_due_s = -math.inf  # lockstep
        self._effort: list[float] | None = None  # latest command
        self._active: _Goal | None = None
        self._order_cache: dict[tuple[str, ...], np.ndarray | str] = {}
        n_win = max(10, int(round(p.stats_window_s * p.rate_hz)))
        self._period_dev = _Window(n_win)
        self._compute = _Window(n_win)
        self._validation = _Window(100)  # goal validation times (action thread), s
        self._last_tick: float | None = None
        self._rate = RateMeter(window_s=2.0)
        self._cmd_rate = RateMeter(window_s=2.0)
        self.counters = {
            "cycles": 0,
            "overruns": 0,
            "commands": 0,
            "states": 0,
            "states_rejected": 0,
            "repeated_states": 0,
            "stale_cycles": 0,
            "goals_accepted": 0,
            "goals_rejected": 0,
            "goals_succeeded": 0,
            "goals_canceled": 0,
            "goals_aborted": 0,
            "gain_updates": 0,
        }
        self._diag_prev: dict[str, int] = {}
        self.last_state_reject = ""
        self.last_event = "waiting for the first joint state"
        self._commanding = False
        self._stale_reported = False
        # publishers / subscriptions (all publishers live on this node; publish is thread-safe)
        self.pub_cmd = self.create_publisher(JointTorqueCommand, "/joint_torque_command", COMMAND)
        self.pub_track = self.create_publisher(TaskSpaceTracking, "/osc/tracking", STATUS)
        self.pub_status = self.create_publisher(ControllerStatus, "/osc/status", STATUS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", STATUS)
        self.create_subscription(JointState, "/joint_states", self._on_joint_state, SENSOR)
        # the hardware interface's latched faults (watchdog, sensors): no goal can succeed while
        # the spools are held neutral, so goals are refused / aborted with that reason
        self.hw_fault = ""
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_hw_diagnostics, STATUS)
        self.add_on_set_parameters_callback(self._on_set_parameters)  # applies the live gains
        # runs first: validates every change through OscControllerParams, refuses read-only ones
        watch_parameters(self, OscControllerParams, lambda: self.params, live=LIVE_PARAMETERS)
        # action server (and monitoring) on a helper node with its own executor thread, so that
        # goal validation and blocking execute callbacks never share a thread with the loop.
        # No global arguments (remaps, params files) and no sim time: it only runs steady-clock
        # timers, and a /clock subscription there would wake it at the sim rate.
        self._aux = rclpy.create_node(
            f"{self.get_name()}_action",
            namespace=self.get_namespace(),
            context=self.context,
            use_global_arguments=False,
            start_parameter_services=False,
        )
        action = ReentrantCallbackGroup()
        monitor = MutuallyExclusiveCallbackGroup()
        self.action_server = ActionServer(
            self._aux,
            FollowTrajectory,
            "/osc/follow_trajectory",
            self._execute,
            goal_callback=lambda _goal: GoalResponse.ACCEPT,
            cancel_callback=lambda _handle: CancelResponse.ACCEPT,
            callback_group=action,
        )
        # timers (steady clock: they run while sim time stands still)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if not p.lockstep:
            self.create_timer(self.period_s, self._on_control_timer, clock=steady)
        self._aux.create_timer(
            1.0 / p.status_rate_hz, self._on_status, callback_group=monitor, clock=steady
        )
        self._aux.create_timer(
            1.0 / p.diagnostics_rate_hz, self._on_diagnostics, callback_group=monitor, clock=steady
        )
        self._aux_executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self._aux_executor.add_node(self._aux)
        self._aux_stop = threading.Event()
        self._aux_thread = threading.Thread(target=self._spin_aux, name="osc_action", daemon=True)
        self._aux_thread.start()
        self.get_logger().info(
            f"{'lockstep' if p.lockstep else 'realtime'} at {p.rate_hz:g} Hz; gains "
            f"{list(p.natural_frequency_hz)} Hz / {list(p.damping_ratio)}; model {model_path.name} "
            f"({self.model_hash[:8]}); tables {self.library.directory} for controller "
            f"{self.controller_hash[:8]}; trajectories {self.traj_dir}"
        )

    def _warm_up(self) -> None:
        """Run the control law and build the messages once, so that the first real cycles
        (right when hardware_interface starts its watchdog) carry no first-call costs."""
        q = 0.5 * (np.asarray(self.arm.lower_rad) + np.asarray(self.arm.upper_rad))
        z = np.zeros(3)
        for _ in range(3):
            out = self.core.law.compute("hold", q, z, self.kin.fk(q), z, z)
        self.core.law.saturations = 0
        m = TaskSpaceTracking(desired_pose=out.pose, actual_pose=out.pose, error=out.error)
        m.effort_total = out.effort.tolist()
        JointTorqueCommand(joint_names=self.names, effort=out.effort.tolist())

    def _spin_aux(self) -> None:
        """The helper node's executor loop (action server, status, diagnostics)."""
        try:
            while not self._aux_stop.is_set() and self.context.ok():
                self._aux_executor.spin_once(timeout_sec=0.05)
        except Exception as exc:  # noqa: BLE001 - the context going away at shutdown
            if not self._aux_stop.is_set():
                self.get_logger().error(f"action/monitor thread stopped: {exc!r}")

    # ---------------------------------------------------------------------- joint states
    def _order(self, names: list[str]) -> np.ndarray:
        """Index array mapping a message's joint order onto ours; ValueError if they differ."""
        key = tuple(names)
        r = self._order_cache.get(key)
        if r is None:
            if len(names) != len(self.names) or sorted(names) != sorted(self.names):
                r = f"joint names {list(names)} do not match {self.names}"
            else:
                r = np.array([names.index(n) for n in self.names])
            if len(self._order_cache) < 64:
                self._order_cache[key] = r
        if isinstance(r, str):
            raise ValueError(r)
        return r

    def _parse(self, msg: JointState) -> _State:
        """A valid state from ``msg`` (our joint order) or ValueError with the reason."""
        idx = self._order(list(msg.name))
        n = len(self.names)
        if len(msg.position) != n or len(msg.velocity) != n:
            raise ValueError(
                f"{len(msg.position)} positions / {len(msg.velocity)} velocities for {n} joints"
            )
        q = np.asarray(msg.position, dtype=float)[idx]
        qd = np.asarray(msg.velocity, dtype=float)[idx]
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            raise ValueError(f"non-finite position {q.tolist()} / velocity {qd.tolist()}")
        return _State(time_to_ns(msg.header.stamp), q, qd, time.monotonic())

    def _on_joint_state(self, msg: JointState) -> None:
        try:
            st = self._parse(msg)
        except ValueError as exc:
            self.counters["states_rejected"] += 1
            self.last_state_reject = str(exc)
            self._log.log(
                "state", f"JointState rejected (not commanding on it): {exc}", time.monotonic()
            )
            return
        self.counters["states"] += 1
        self._rate.tick(st.wall)
        if self._state is None:
            self.last_event = "holding the pose measured at the first joint state"
            self.get_logger().info(self.last_event)
        self._state = st
        if self.params.lockstep:
            self._lockstep_answer(st, msg.header.stamp)

    # ---------------------------------------------------------------------- control
    def _lockstep_answer(self, st: _State, stamp: Any) -> None:
        t = st.stamp_ns * 1e-9
        w0 = time.perf_counter()
        if t >= self._next_due_s - 1e-9:
            self._next_due_s = (
                t if math.isinf(self._next_due_s) else self._next_due_s
            ) + self.period_s
            if self._next_due_s <= t - 1e-9:  # a gap in the stream: re-phase, no burst
                self._next_due_s = t + self.period_s
            self._step(st)
        self._publish_command(stamp, stamp)
        self._compute.add(time.perf_counter() - w0)

    def _on_control_timer(self) -> None:
        w0 = time.perf_counter()
        if self._last_tick is not None:
            self._period_dev.add(abs(w0 - self._last_tick - self.period_s))
        self._last_tick = w0
        st = self._state
        if st is None:
            return
        if time.monotonic() - st.wall > self.params.joint_state_timeout_s:
            self._on_stale(st)
            return
        if self._stale_reported:
            self._stale_reported = False
            self.get_logger().info("joint states back: commanding again")
        if st.stamp_ns == self._stepped_ns:
            self.counters["repeated_states"] += 1  # no new state since the last cycle: re-send
        else:
            self._step(st)
        stamp = self.get_clock().now().to_msg()
        self._publish_command(stamp, _ns_to_msg(st.stamp_ns))
        dt = time.perf_counter() - w0
        self._compute.add(dt)
        if dt > self.period_s:
            self.counters["overruns"] += 1

    def _on_stale(self, st: _State) -> None:
        """Realtime: no fresh joint state: command nothing, abort the goal (once)."""
        self.counters["stale_cycles"] += 1
        self._commanding = False
        if self._stale_reported:
            return
        self._stale_reported = True
        age = time.monotonic() - st.wall
        reason = (
            f"joint states stale (none for {age:.3f} s > joint_state_timeout_s "
            f"{self.params.joint_state_timeout_s:g} s): not commanding"
        )
        self.get_logger().error(reason)
        self.last_event = reason
        with self._lock:
            goal = self._active
            if goal is not None:
                res = self.core.cancel(st.q)
                self._end_goal(goal, res, "aborted", f"aborted: {reason}")

    def _on_hw_diagnostics(self, msg: DiagnosticArray) -> None:
        """Track hardware_interface's watchdog / sensor faults (ERROR level)."""
        for st in msg.status:
            if st.name not in HW_FAULT_STATUSES:
                continue
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            fault = f"{st.name}: {st.message}" if level >= 2 else ""
            if fault == self.hw_fault or (not fault and not self.hw_fault.startswith(st.name)):
                continue
            self.hw_fault = fault
            if not fault:
                self.get_logger().info(f"{st.name}: fault cleared")
                continue
            self.get_logger().error(f"hardware fault: {fault}")
            with self._lock:
                goal = self._active
                if goal is not None and self._state is not None:
                    res = self.core.cancel(self._state.q)
                    self._end_goal(goal, res, "aborted", f"aborted: hardware fault: {fault}")

    def _step(self, st: _State) -> None:
        with self._lock:
            cs = self.core.step(st.stamp_ns * 1e-9, st.q, st.qd)
            self._effort = cs.out.effort.tolist()
            goal = self._active
            if cs.finished is not None and goal is not None:
                self._end_goal(goal, cs.finished, "succeeded", "completed")
        self._stepped_ns = st.stamp_ns
        self.counters["cycles"] += 1
        self._commanding = True
        self._publish_tracking(cs, st)

    def _end_goal(self, goal: _Goal, res: GoalResult | None, outcome: str, message: str) -> None:
        """Hand a goal's result to its execute callback (call with the lock held)."""
        if res is None:  # the core had already finished it
            res = self.core.result or GoalResult(
                False, message, 0.0, 0.0, np.zeros(3), np.zeros(3), np.zeros(3), 0.0
            )
        res.message = message
        goal.result = res
        goal.outcome = outcome
        if self._active is goal:
            self._active = None
        goal.done.set()

    def _publish_command(self, stamp: Any, state_stamp: Any) -> None:
        if self._effort is None:
            return
        msg = JointTorqueCommand()
        msg.header.stamp = stamp
        msg.state_stamp = state_stamp
        msg.joint_names = self.names
        msg.effort = self._effort
        self.pub_cmd.publish(msg)
        self.counters["commands"] += 1
        self._cmd_rate.tick(time.monotonic())

    def _publish_tracking(self, cs: ControlStep, st: _State) -> None:
        out = cs.out
        m = TaskSpaceTracking()
        m.header.stamp = _ns_to_msg(st.stamp_ns)
        m.mode = cs.mode
        m.time_from_start_s = float(cs.time_from_start_s)
        m.desired_pose = cs.x_d
        m.desired_velocity = cs.xd_d
        m.actual_pose = out.pose
        m.actual_velocity = out.velocity
        m.error = out.error
        m.joint_names = self.names
        m.effort_feedforward = out.effort_ff.tolist()
        m.effort_feedback = out.effort_fb.tolist()
        m.effort_total = out.effort.tolist()
        self.pub_track.publish(m)

    # ---------------------------------------------------------------------- goals
    def _load_goal_trajectory(self, goal: Any):
        """The goal's trajectory, checked for feasibility; GoalRejected with the reason."""
        name = goal.trajectory_name.strip()
        if name and len(goal.waypoints):
            raise GoalRejected("give either trajectory_name or waypoints, not both")
        if not name and not len(goal.waypoints):
            raise GoalRejected("no trajectory: give trajectory_name or waypoints")
        try:
            if name:
                available = sorted(f.stem for f in self.traj_dir.glob("*.yaml"))
                if not _NAME_RE.match(name) or name not in available:
                    raise GoalRejected(
                        f"unknown trajectory '{name}' (available in {self.traj_dir}: "
                        f"{', '.join(available) or 'none'})"
                    )
                traj = load_trajectory(self.traj_dir / f"{name}.yaml")
            else:
                traj = from_waypoints(goal.waypoints, name="inline")
            validate_trajectory(traj, self.kin, self.speed_limits, elbow=self.params.elbow)
        except TrajectoryError as exc:
            raise GoalRejected(str(exc)) from None
        return traj

    def _load_goal_table(self, goal: Any, traj):
        """The goal's feedforward table, fully validated; GoalRejected with the reason.

        Validated tables are kept (the last :data:`TABLE_CACHE_SIZE`), keyed by file, size,
        modification time and the trajectory hash: a repeated goal does not reload its table,
        an edited or replaced file is loaded (and validated) again.
        """
        try:
            if goal.table_path:
                path = Path(goal.table_path)
            else:
                self.library.refresh()
                path = self.library.find(traj.content_hash, self.model_hash, self.controller_hash)
            st = path.stat()
            key = (str(path.resolve()), st.st_size, st.st_mtime_ns, traj.content_hash)
            with self._tables_lock:
                table = self._tables.get(key)
                if table is not None:
                    self._tables.move_to_end(key)
            if table is None:
                table = load_table(
                    path,
                    expect_trajectory_hash=traj.content_hash,
                    expect_model_hash=self.model_hash,
                    expect_controller_hash=self.controller_hash,
                    expect_joint_names=self.names,
                    expect_min_end_time_s=traj.end_time_s,
                )
                with self._tables_lock:
                    self._tables[key] = table
                    while len(self._tables) > TABLE_CACHE_SIZE:
                        self._tables.popitem(last=False)
        except TableError as exc:
            raise GoalRejected(str(exc)) from None
        except OSError as exc:
            raise GoalRejected(
                f"{exc.filename or goal.table_path}: {exc.strerror or exc}"
            ) from None
        if table.rate_hz < self.params.rate_hz - 1e-9:
            raise GoalRejected(
                f"{table.source}: table rate {table.rate_hz:g} Hz is below the "
                f"controller rate {self.params.rate_hz:g} Hz"
            )
        return table

    def _validate(self, goal: Any):
        """(trajectory, mode, table) for a goal, or GoalRejected (nothing changes)."""
        mode = goal.compensation_mode.strip()
        if mode not in MODES:
            raise GoalRejected(
                f"unknown compensation mode '{goal.compensation_mode}' (expected one "
                f"of {', '.join(MODES)})"
            )
        if goal.table_path and mode != "cached":
            raise GoalRejected(f"table_path is only used in mode 'cached', not '{mode}'")
        # the goal itself first (its errors do not depend on the machine's state), then the
        # machine: joint states, hardware faults (the start distance is checked at the start)
        traj = self._load_goal_trajectory(goal)
        table = self._load_goal_table(goal, traj) if mode == "cached" else None
        if self._state is None:
            raise GoalRejected("no joint state received yet")
        if self.hw_fault:
            raise GoalRejected(
                f"hardware fault latched ({self.hw_fault}); clear it with "
                "/hardware_interface/reset (std_srvs/Trigger) first"
            )
        return traj, mode, table

    def _start_distance(self, traj, q: np.ndarray) -> str | None:
        """Why the arm at ``q`` is too far from the trajectory's first pose, or None."""
        x = self.kin.fk(q)
        x0 = np.asarray(traj.sample(0.0)[0], dtype=float)
        d = float(math.hypot(*(x0[:2] - x[:2])))
        dth = abs(math.degrees(float(wrap_angle(x0[2] - x[2]))))
        p = self.params
        if d > p.start_tolerance_m or dth > p.start_tolerance_deg:
            return (
                f"the arm is {d * 100:.1f} cm / {dth:.1f} deg from the trajectory's first pose "
                f"(x={x0[0]:.3f} m, y={x0[1]:.3f} m, theta={math.degrees(x0[2]):.1f} deg; tip "
                f"now at x={x[0]:.3f} m, y={x[1]:.3f} m, theta={math.degrees(x[2]):.1f} deg); "
                f"limit {p.start_tolerance_m * 100:g} cm / {p.start_tolerance_deg:g} deg; move "
                "there first (no implicit approach move)"
            )
        return None

    def _reject(self, handle: Any, reason: str) -> Any:
        self.counters["goals_rejected"] += 1
        self.last_event = f"goal rejected: {reason}"
        self.get_logger().warning(f"goal rejected: {reason}")
        handle.abort()
        return FollowTrajectory.Result(success=False, message=f"rejected: {reason}")

    def _execute(self, handle: Any) -> Any:
        """Action execute callback: validate, start (preempting), follow, report."""
        g = handle.request
        w0 = time.perf_counter()
        try:
            traj, mode, table = self._validate(g)
        except GoalRejected as exc:
            return self._reject(handle, str(exc))
        finally:
            self._validation.add(time.perf_counter() - w0)
        label = g.trajectory_name.strip() or f"inline ({len(g.waypoints)} waypoints)"
        with self._lock:
            st = self._state
            why = self._start_distance(traj, st.q) if st is not None else "no joint state"
            if why is not None or not self._commanding:
                why = why or (
                    "not commanding: joint states stale"
                    if self._stale_reported
                    else f"not commanding ({self.last_state_reject or 'no valid joint state'})"
                )
                goal = None
            else:
                old = self._active
                if old is not None:
                    res = self.core.cancel(None)
                    self._end_goal(old, res, "aborted", f"preempted by a new goal ({label})")
                self.core.start_goal(traj, mode, st.stamp_ns * 1e-9, table)
                goal = self._active = _Goal(handle, label, mode)
        if goal is None:
            return self._reject(handle, why)
        self.counters["goals_accepted"] += 1
        self.last_event = f"following {label} ({mode})"
        self.get_logger().info(
            f"goal: {label}, mode {mode}, {traj.end_time_s:g} s"
            + (f", table {Path(table.source).name}" if table is not None else "")
        )
        period = 1.0 / self.params.feedback_rate_hz
        while not goal.done.wait(period):
            if handle.is_cancel_requested:
                with self._lock:
                    if not goal.done.is_set():
                        st = self._state
                        res = self.core.cancel(st.q if st is not None else None)
                        self._end_goal(goal, res, "canceled", "canceled")
                break
            if not rclpy.ok(context=self.context):
                break
            self._publish_feedback(handle)
        return self._finish(handle, goal)

    def _publish_feedback(self, handle: Any) -> None:
        with self._lock:
            cs = self.core.last
        if cs is None or not handle.is_active:
            return
        e = cs.out.error
        fb = FollowTrajectory.Feedback(
            progress=float(cs.progress),
            time_from_start_s=float(cs.time_from_start_s),
            error=[float(v) for v in e],
            tip_error_m=float(math.hypot(e[0], e[1])),
        )
        handle.publish_feedback(fb)

    def _finish(self, handle: Any, goal: _Goal) -> Any:
        res = goal.result
        if res is None:  # shutting down
            handle.abort()
            return FollowTrajectory.Result(success=False, message="controller shutting down")
        out = FollowTrajectory.Result(
            success=goal.outcome == "succeeded",
            message=res.message,
            rms_tip_error_m=float(res.rms_tip_error_m),
            max_tip_error_m=float(res.max_tip_error_m),
            rms_error=[float(v) for v in res.rms_error],
            max_abs_error=[float(v) for v in res.max_abs_error],
            final_error=[float(v) for v in res.final_error],
            duration_s=float(res.duration_s),
        )
        self.counters[f"goals_{goal.outcome}"] += 1
        summary = (
            f"{goal.label} ({goal.mode}) {goal.outcome}: {res.message}; RMS tip error "
            f"{res.rms_tip_error_m * 1000:.1f} mm, max {res.max_tip_error_m * 1000:.1f} mm, "
            f"final {math.hypot(*res.final_error[:2]) * 1000:.1f} mm, {res.duration_s:.2f} s"
        )
        self.last_event = summary
        self.get_logger().info(summary)
        if goal.outcome == "succeeded":
            handle.succeed()
        elif goal.outcome == "canceled" and handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        return out

    # ---------------------------------------------------------------------- parameters
    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        own = {f for f in OscControllerParams.__dataclass_fields__}
        changes = {}
        for prm in params:
            if prm.name not in own:
                continue
            if prm.name not in LIVE_PARAMETERS:
                return SetParametersResult(
                    successful=False,
                    reason=(
                        f"'{prm.name}' is read-only while running (live: "
                        f"{', '.join(LIVE_PARAMETERS)}); restart the node to change it"
                    ),
                )
            changes[prm.name] = tuple(prm.value) if prm.value is not None else None
        if not changes:
            return SetParametersResult(successful=True)
        try:
            new = replace(self.params, **changes)
        except (TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        gains = new.gains
        with self._lock:
            law = self.core.law
            law.gains, law.kp, law.kd = gains, gains.kp, gains.kd
            self.params = new
        self.counters["gain_updates"] += 1
        self.get_logger().info(
            f"live gains: {list(gains.natural_frequency_hz)} Hz, "
            f"damping {list(gains.damping_ratio)}"
        )
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------------- monitoring
    def _status_state(self) -> int:
        if not self._commanding:
            return ControllerStatus.STATE_FAULT
        return (
            ControllerStatus.STATE_FOLLOWING
            if self._active is not None
            else ControllerStatus.STATE_HOLD
        )

    def _on_status(self) -> None:
        with self._lock:
            cs = self.core.last
            goal = self._active
        m = ControllerStatus()
        m.header.stamp = self.get_clock().now().to_msg()
        m.state = self._status_state()
        m.mode = goal.mode if goal is not None else "hold"
        m.trajectory = goal.label if goal is not None else ""
        m.progress = float(cs.progress) if (cs is not None and goal is not None) else 0.0
        m.rate_hz = float(self.params.rate_hz)
        m.cycles = self.counters["cycles"]
        m.overruns = self.counters["overruns"]
        p50, p99, mx = self._period_dev.stats() if not self.params.lockstep else (0.0, 0.0, 0.0)
        m.period_dev_p50_s, m.period_dev_p99_s, m.period_dev_max_s = (
            _finite(p50),
            _finite(p99),
            _finite(mx),
        )
        if self._state is None:
            m.message = "waiting for the first joint state: not commanding"
        elif not self._commanding:
            m.message = f"not commanding: {self.last_event}"
        else:
            m.message = self.last_event
        self.pub_status.publish(m)

    def _on_diagnostics(self) -> None:
        w = time.monotonic()
        p = self.params
        c = dict(self.counters)
        # loop
        dev = self._period_dev.stats()
        comp = self._compute.stats()
        level, msgs = OK, []
        new_overruns = c["overruns"] - self._diag_prev.get("overruns", 0)
        if new_overruns > 0:
            level = WARN
            msgs.append(f"{new_overruns} overruns (compute > {self.period_s * 1e3:.2f} ms)")
        if not p.lockstep and math.isfinite(dev[1]) and dev[1] > 0.5 * self.period_s:
            level = WARN
            msgs.append(f"period deviation p99 {dev[1] * 1e3:.2f} ms > half a period")
        loop_vals = {
            "mode": "lockstep" if p.lockstep else "realtime",
            "rate_hz": p.rate_hz,
            "achieved_command_rate_hz": self._cmd_rate.rate(w),
            "cycles": c["cycles"],
            "commands": c["commands"],
            "overruns": c["overruns"],
            "period_dev_p50_s": dev[0],
            "period_dev_p99_s": dev[1],
            "period_dev_max_s": dev[2],
            "compute_p50_s": comp[0],
            "compute_p99_s": comp[1],
            "compute_max_s": comp[2],
            "repeated_states": c["repeated_states"],
            "stale_cycles": c["stale_cycles"],
            "switch_interval_s": sys.getswitchinterval(),
        }
        loop = diagnostic_status("osc_controller: loop", level, "; ".join(msgs) or "ok", loop_vals)
        # input
        st = self._state
        age = -1.0 if st is None else w - st.wall
        if st is None:
            ilevel, imsg = WARN, "no joint state yet: not commanding"
        elif not self._commanding:
            ilevel, imsg = ERROR, f"not commanding: {self.last_event}"
        elif c["states_rejected"] > self._diag_prev.get("states_rejected", 0):
            ilevel, imsg = WARN, f"joint states rejected: {self.last_state_reject}"
        else:
            ilevel, imsg = OK, "ok"
        inp = diagnostic_status(
            "osc_controller: joint states",
            ilevel,
            imsg,
            {
                "state_rate_hz": self._rate.rate(w),
                "states": c["states"],
                "states_rejected": c["states_rejected"],
                "last_reject_reason": self.last_state_reject,
                "state_wall_age_s": age,
            },
        )
        # goals
        goal = self._active
        gvals = {
            k: c[k]
            for k in (
                "goals_accepted",
                "goals_rejected",
                "goals_succeeded",
                "goals_canceled",
                "goals_aborted",
                "gain_updates",
            )
        }
        gvals.update(
            active=goal.label if goal else "",
            mode=goal.mode if goal else "hold",
            model_hash=self.model_hash[:12],
            controller_hash=self.controller_hash[:12],
            table_dir=str(self.library.directory),
            effort_saturations=self.core.law.saturations,
        )
        v50, _, vmax = self._validation.stats()
        gvals.update(validation_p50_s=v50, validation_max_s=vmax)
        gl = diagnostic_status("osc_controller: goals", OK, self.last_event, gvals)
        self._diag_prev = c
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), [loop, inp, gl]))

    # ---------------------------------------------------------------------- shutdown
    def safe_stop(self) -> None:
        """Publish nothing more (see module docstring: the watchdog goes neutral); end goals."""
        with self._lock:
            goal = self._active
            if goal is not None:
                res = self.core.cancel(None)
                self._end_goal(goal, res, "aborted", "controller shutting down")
        self.get_logger().info(
            "stopping: no further torque commands (hardware_interface "
            "watchdog puts the spools to neutral)"
        )

    def destroy_node(self) -> None:
        """Stop the helper thread and node, then this node."""
        self._aux_stop.set()
        with self._lock:
            for goal in [self._active] if self._active is not None else []:
                self._end_goal(goal, self.core.cancel(None), "aborted", "controller shutting down")
        self._aux_thread.join(timeout=2.0)
        try:
            self._aux_executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001
            pass
        try:
            self.action_server.destroy()
            self._aux.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        super().destroy_node()


def _ns_to_msg(ns: int) -> TimeMsg:
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _finite(v: float) -> float:
    return v if math.isfinite(v) else 0.0


# -------------------------------------------------------------------------- main
def main(args: list[str] | None = None) -> int:
    """Console script ``osc_controller``."""
    # Short GIL switch interval: while a goal is being validated in the action thread (table
    # load, partly pure Python), the control thread must not wait the default 5 ms for the GIL.
    # Costs nothing when the action thread is idle (no contention).
    sys.setswitchinterval(5e-4)
    return run_node(OscController, args, name="osc_controller")


if __name__ == "__main__":
    sys.exit(main())
