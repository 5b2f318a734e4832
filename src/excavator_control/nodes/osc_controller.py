"""osc_controller: operational-space control of the bucket tip, with cached compensation.

``osc_controller --ros-args --params-file config/osc_controller.yaml``
(lockstep: ``... -p lockstep:=true -p use_sim_time:=true``)

A thin node around :class:`~excavator_control.core.controller.ControllerCore` (the law) and
:mod:`excavator_control.core.goals` (goal validation, joint-state plausibility, the cycle's due
times); parameters :class:`~excavator_control.core.controller_config.OscControllerParams`.
docs/controller.md has the whole picture.

- ``/joint_states`` in (SENSOR QoS; joints by name, any order). Refused, with a throttled
  logged reason and never commanded on: NaN/inf, wrong sizes, unknown names, positions
  outside the joint range (+ margin), stamps far from the node's clock (realtime) or jumping
  ahead (lockstep).
- ``/joint_torque_command`` out, ``state_stamp`` = the stamp of the joint state it answers.
- ``/osc/tracking`` every cycle, ``/osc/status`` at ``status_rate_hz``, ``/diagnostics``.
- Action ``/osc/follow_trajectory``: an invalid goal is ACCEPTED and at once ABORTED with
  ``result.message = "rejected: <reason>"`` (rclpy's goal rejection carries no text); a valid
  goal preempts the one in progress; cancel holds the measured pose.

Cycle: ``cycle: sensor`` (default) runs a control cycle on the first joint state at or after
each due time (``rate_hz`` in the states' own time): read-update-write, the command leaves
right after the state it answers arrives, with no timer wait in between. ``cycle: timer``
steps on the newest state from a steady-clock timer. Lockstep answers every joint state
(re-sending the latest command between cycles), so runs are deterministic.

Threads: the control path (joint states, cycles) runs in the main executor of
:func:`~excavator_control.nodes.common.run_node`; the action server, status and diagnostics
live on a helper node (``<name>_action``) spun by its own MultiThreadedExecutor in a
background thread; a lock protects the core. Goal validation (trajectory and table loading)
runs in the action thread, outside the lock.

On shutdown the node publishes nothing more: zero torque would drop the arm, whereas a
stopped stream makes the hardware_interface watchdog put the spools to neutral.
"""

from __future__ import annotations

# ruff: noqa: E402  (the stop-signal handlers go in before the heavy imports)
from excavator_control.nodes.common import early_stop_handlers

early_stop_handlers("osc_controller")  # a Ctrl-C during the imports below still ends cleanly

import math
import sys
import threading
import time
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

from excavator_control.core.cacher import controller_description
from excavator_control.core.controller import ControllerCore, ControlStep, GoalResult
from excavator_control.core.controller_config import LIVE_PARAMETERS, OscControllerParams
from excavator_control.core.goals import (
    CycleClock,
    GoalPlanner,
    GoalRejected,
    GoalRequest,
    StateGate,
)
from excavator_control.core.model import load_model_params
from excavator_control.core.paths import resolve_config_path
from excavator_control.core.paths import trajectory_dir as default_trajectory_dir
from excavator_control.core.table import TableLibrary, dict_hash
from excavator_control.nodes.common import (
    ERROR,
    OK,
    WARN,
    RateMeter,
    StatsWindow,
    ThrottledLog,
    diagnostic_array,
    diagnostic_status,
    ns_to_time,
    run_node,
    time_to_ns,
)
from excavator_control.nodes.params import (
    declare_dataclass,
    reject_unknown_parameters,
    watch_parameters,
)
from excavator_control.nodes.qos import COMMAND, SENSOR, STATUS
from excavator_control.nodes.realtime import RealtimeParams
from excavator_msgs.action import FollowTrajectory
from excavator_msgs.msg import ControllerStatus, JointTorqueCommand, TaskSpaceTracking

__all__ = ["OscController", "OscControllerParams", "GoalRejected", "main"]

#: hardware_interface's /diagnostics statuses whose ERROR level is a LATCHED fault (spools held
#: neutral until /hardware_interface/reset): goals are refused / aborted with that reason.
HW_FAULT_STATUSES = ("hardware_interface: watchdog",)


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
        self.rt_params = declare_dataclass(self, RealtimeParams)
        reject_unknown_parameters(self)
        # core objects
        model_path = resolve_config_path(p.model_file, key="model_file")
        self.model, self.arm = load_model_params(model_path)
        self.names = list(self.arm.joint_names)
        self.kin = self.arm.kinematics()
        self.core = ControllerCore(self.arm, self.model, p.gains,
                                   np.asarray(self.arm.joint_effort_limit_nm, dtype=float),
                                   gravity_compensation=p.gravity_compensation,
                                   settle_s=p.settle_s)
        self._warm_up()
        self.model_hash = dict_hash(self.model.identity(self.arm))
        self.controller_hash = dict_hash(controller_description(p.cache_spec, self.model))
        traj_dir = (Path(p.trajectory_dir).expanduser() if p.trajectory_dir
                    else default_trajectory_dir())
        self.library = TableLibrary(Path(p.table_dir).expanduser())
        self.planner = GoalPlanner(
            self.kin, np.asarray(self.arm.joint_velocity_limit_rad_s) * p.joint_speed_margin,
            p.elbow, traj_dir, self.library, self.names, self.model_hash, self.controller_hash,
            p.rate_hz, p.start_tolerance_m, p.start_tolerance_deg)
        self.gate = StateGate(self.arm.lower_rad, self.arm.upper_rad,
                              math.radians(p.state_range_margin_deg), p.stamp_tolerance_s,
                              p.max_state_jump_s)
        self.cycle = CycleClock(p.rate_hz)
        self.period_s = 1.0 / p.rate_hz
        self._sensor_cycle = p.lockstep or p.cycle == "sensor"
        self._system_clock = not (self.get_parameter("use_sim_time").value or p.lockstep)
        self._lock = threading.Lock()  # guards the core, the active goal and the command
        self._log = ThrottledLog(self.get_logger(), period_s=1.0)
        self._state: _State | None = None
        self._stepped_ns: int | None = None  # stamp of the state of the last step
        self._last_cycle: tuple[float, int] | None = None  # (wall, stamp ns) of the last cycle
        self._effort: list[float] | None = None  # latest command
        self._active: _Goal | None = None
        self._order_cache: dict[tuple[str, ...], np.ndarray | str] = {}
        n_win = max(10, int(round(p.stats_window_s * p.rate_hz)))
        self._period_dev = StatsWindow(n_win)
        self._compute = StatsWindow(n_win)
        self._validation = StatsWindow(100)  # goal validation times (action thread), s
        self._rate = RateMeter(window_s=2.0)
        self._cmd_rate = RateMeter(window_s=2.0)
        self.counters = dict.fromkeys(
            ("cycles", "overruns", "commands", "states", "states_rejected", "repeated_states",
             "stale_cycles", "step_errors", "goals_accepted", "goals_rejected",
             "goals_succeeded", "goals_canceled", "goals_aborted", "gain_updates"), 0)
        self._diag_prev: dict[str, int] = {}
        self.last_state_reject = ""
        self.last_event = "waiting for the first joint state"
        self._commanding = False
        self._stale_reported = False
        self.hw_fault = ""
        # messages prepared once (the hot path only overwrites their fields)
        self._cmd_msg = JointTorqueCommand(joint_names=self.names)
        self._track_msg = TaskSpaceTracking(joint_names=self.names)
        # publishers / subscriptions (all publishers live on this node; publish is thread-safe)
        self.pub_cmd = self.create_publisher(JointTorqueCommand, "/joint_torque_command", COMMAND)
        self.pub_track = self.create_publisher(TaskSpaceTracking, "/osc/tracking", STATUS)
        self.pub_status = self.create_publisher(ControllerStatus, "/osc/status", STATUS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", STATUS)
        self.create_subscription(JointState, "/joint_states", self._on_joint_state, SENSOR)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_hw_diagnostics, STATUS)
        self.add_on_set_parameters_callback(self._on_set_parameters)  # applies the live gains
        # runs first: validates every change through OscControllerParams, refuses read-only ones
        watch_parameters(self, OscControllerParams, lambda: self.params, live=LIVE_PARAMETERS)
        # the action server (and monitoring) on a helper node with its own executor thread, so
        # that goal validation never shares a thread with the loop. No global arguments and no
        # sim time: it only runs steady-clock timers.
        self._aux = rclpy.create_node(f"{self.get_name()}_action", namespace=self.get_namespace(),
                                      context=self.context, use_global_arguments=False,
                                      start_parameter_services=False)
        monitor = MutuallyExclusiveCallbackGroup()
        self.action_server = ActionServer(
            self._aux, FollowTrajectory, "/osc/follow_trajectory", self._execute,
            goal_callback=lambda _goal: GoalResponse.ACCEPT,
            cancel_callback=lambda _handle: CancelResponse.ACCEPT,
            callback_group=ReentrantCallbackGroup())
        # timers (steady clock: they run while sim time stands still)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if not p.lockstep:
            if self._sensor_cycle:  # only the staleness watch
                watch = min(0.05, p.joint_state_timeout_s / 4)
                self.create_timer(watch, self._on_watch, clock=steady)
            else:
                self.create_timer(self.period_s, self._on_control_timer, clock=steady)
        self._aux.create_timer(1.0 / p.status_rate_hz, self._on_status, callback_group=monitor,
                               clock=steady)
        self._aux.create_timer(1.0 / p.diagnostics_rate_hz, self._on_diagnostics,
                               callback_group=monitor, clock=steady)
        self._aux_executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self._aux_executor.add_node(self._aux)
        self._aux_stop = threading.Event()
        self._aux_thread = threading.Thread(target=self._spin_aux, name="osc_action", daemon=True)
        self._aux_thread.start()
        self.get_logger().info(
            f"{'lockstep' if p.lockstep else 'realtime'} at {p.rate_hz:g} Hz "
            f"({'sensor-synchronised' if self._sensor_cycle else 'timer'} cycle); gains "
            f"{list(p.natural_frequency_hz)} Hz / {list(p.damping_ratio)}; model {model_path.name} "
            f"({self.model_hash[:8]}); tables {self.library.directory} for controller "
            f"{self.controller_hash[:8]}; trajectories {traj_dir}")

    def _warm_up(self) -> None:
        """Run the control law and build the messages once, so the first real cycles (right
        when hardware_interface starts its watchdog) carry no first-call costs."""
        q = 0.5 * (np.asarray(self.arm.lower_rad) + np.asarray(self.arm.upper_rad))
        z = np.zeros(3)
        for _ in range(3):
            out = self.core.law.compute("hold", q, z, self.kin.fk(q), z, z)
        self.core.law.saturations = 0
        # a throwaway core through whole steps: loads every compiled kernel the cycle uses
        p = self.params
        spare = ControllerCore(self.arm, self.model, p.gains,
                               np.asarray(self.arm.joint_effort_limit_nm, dtype=float),
                               gravity_compensation=p.gravity_compensation, settle_s=p.settle_s)
        for k in range(3):
            spare.step(k / p.rate_hz, q, z)
        m = TaskSpaceTracking(desired_pose=out.pose, actual_pose=out.pose, error=out.error)
        m.effort_total = out.effort.tolist()

    def _spin_aux(self) -> None:
        """The helper node's executor loop (action server, status, diagnostics)."""
        try:
            while not self._aux_stop.is_set() and self.context.ok():
                self._aux_executor.spin_once(timeout_sec=0.05)
        except Exception as exc:  # noqa: BLE001 - the context going away at shutdown
            if not self._aux_stop.is_set():
                self.get_logger().error(f"action/monitor thread stopped: {exc!r}")

    def _now_ns(self) -> int:
        return time.time_ns() if self._system_clock else self.get_clock().now().nanoseconds

    # ---------------------------------------------------------------------- joint states
    def _parse(self, msg: JointState) -> _State:
        """A plausible state from ``msg`` (our joint order) or ValueError with the reason."""
        key = tuple(msg.name)
        idx = self._order_cache.get(key)
        if idx is None:
            n = list(key)
            idx = (np.array([n.index(j) for j in self.names]) if sorted(n) == sorted(self.names)
                   else f"joint names {n} do not match {self.names}")
            if len(self._order_cache) < 64:
                self._order_cache[key] = idx
        if isinstance(idx, str):
            raise ValueError(idx)
        if len(msg.position) != len(idx) or len(msg.velocity) != len(idx):
            raise ValueError(f"{len(msg.position)} positions / {len(msg.velocity)} velocities "
                             f"for {len(idx)} joints")
        q = np.asarray(msg.position, dtype=float)[idx]
        qd = np.asarray(msg.velocity, dtype=float)[idx]
        stamp_ns = time_to_ns(msg.header.stamp)
        now = None if self.params.lockstep else self._now_ns() * 1e-9
        self.gate.check(stamp_ns * 1e-9, q, qd, now)
        return _State(stamp_ns, q, qd, time.monotonic())

    def _on_joint_state(self, msg: JointState) -> None:
        w0 = time.perf_counter()
        try:
            st = self._parse(msg)
        except ValueError as exc:
            self.counters["states_rejected"] += 1
            self.last_state_reject = str(exc)
            self._log.log("state", f"JointState rejected (not commanding on it): {exc}",
                          time.monotonic())
            return
        self.counters["states"] += 1
        self._rate.tick(st.wall)
        if self._state is None:
            self.last_event = "holding the pose measured at the first joint state"
            self.get_logger().info(self.last_event)
        self._state = st
        if not self._sensor_cycle:
            return
        if self._stale_reported:
            self._stale_reported = False
            self.get_logger().info("joint states back: commanding again")
        if self.cycle.due(st.stamp_ns * 1e-9):
            self._account_cycle(st)
            if not self._step(st):
                return
        elif not self.params.lockstep:
            return  # between cycles the hardware interface keeps the latest command
        self._publish_command(self._stamp_msg(st.stamp_ns if self.params.lockstep else None),
                              msg.header.stamp)
        self._finish_cycle(w0)

    def _account_cycle(self, st: _State) -> None:
        """Period statistics of a sensor-synchronised cycle: the deviation of the wall time
        between cycles from the stamp time between them (the jitter of the answer delay)."""
        if not self.params.lockstep and self._last_cycle is not None:
            dw = st.wall - self._last_cycle[0]
            ds = (st.stamp_ns - self._last_cycle[1]) * 1e-9
            self._period_dev.add(abs(dw - ds))
        self._last_cycle = (st.wall, st.stamp_ns)

    def _finish_cycle(self, w0: float) -> None:
        dt = time.perf_counter() - w0
        self._compute.add(dt)
        if dt > self.period_s and not self.params.lockstep:  # lockstep: the sim waits
            self.counters["overruns"] += 1

    def _stamp_msg(self, ns: int | None) -> TimeMsg:
        return ns_to_time(self._now_ns() if ns is None else ns)

    # ---------------------------------------------------------------------- control
    def _on_control_timer(self) -> None:
        """``cycle: timer``: step on the newest joint state."""
        w0 = time.perf_counter()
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
            self._account_cycle(_State(st.stamp_ns, st.q, st.qd, w0))
            if not self._step(st):
                return
        self._publish_command(self._stamp_msg(None), self._stamp_msg(st.stamp_ns))
        self._finish_cycle(w0)

    def _on_watch(self) -> None:
        """``cycle: sensor``: notice a joint-state stream that stopped."""
        st = self._state
        if st is not None and time.monotonic() - st.wall > self.params.joint_state_timeout_s:
            self._on_stale(st)

    def _on_stale(self, st: _State) -> None:
        """Realtime: no fresh joint state: command nothing, abort the goal (once)."""
        self.counters["stale_cycles"] += 1
        self._commanding = False
        if self._stale_reported:
            return
        self._stale_reported = True
        reason = (f"joint states stale (none for {time.monotonic() - st.wall:.3f} s > "
                  f"joint_state_timeout_s {self.params.joint_state_timeout_s:g} s): not commanding")
        self.get_logger().error(reason)
        self.last_event = reason
        self._abort_active(st.q, f"aborted: {reason}")

    def _abort_active(self, q: np.ndarray | None, message: str) -> None:
        with self._lock:
            goal = self._active
            if goal is not None:
                self._end_goal(goal, self.core.cancel(q), "aborted", message)

    def _on_hw_diagnostics(self, msg: DiagnosticArray) -> None:
        """Track hardware_interface's latched faults (ERROR level)."""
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
            self._abort_active(self._state.q if self._state else None,
                               f"aborted: hardware fault: {fault}")

    def _step(self, st: _State) -> bool:
        """One control step on ``st``; False (nothing commanded) if the law failed."""
        try:
            with self._lock:
                cs = self.core.step(st.stamp_ns * 1e-9, st.q, st.qd)
                self._effort = cs.out.effort.tolist()
                goal = self._active
                if cs.finished is not None and goal is not None:
                    self._end_goal(goal, cs.finished, "succeeded", "completed")
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            # a state the law has no answer for (e.g. a singular configuration): command
            # nothing (the hardware interface's watchdog makes the machine safe), keep running
            self.counters["step_errors"] += 1
            self._effort = None
            self._commanding = False
            self.last_event = f"control law failed on the joint state: {exc!r}"
            self._log.log("step", f"{self.last_event}; not commanding", time.monotonic())
            return False
        self._stepped_ns = st.stamp_ns
        self.counters["cycles"] += 1
        self._commanding = True
        self._publish_tracking(cs, st)
        return True

    def _end_goal(self, goal: _Goal, res: GoalResult | None, outcome: str, message: str) -> None:
        """Hand a goal's result to its execute callback (call with the lock held)."""
        if res is None:  # the core had already finished it
            res = self.core.result or GoalResult(False, message, 0.0, 0.0, np.zeros(3),
                                                 np.zeros(3), np.zeros(3), 0.0)
        res.message = message
        goal.result, goal.outcome = res, outcome
        if self._active is goal:
            self._active = None
        goal.done.set()

    def _publish_command(self, stamp: TimeMsg, state_stamp: TimeMsg) -> None:
        if self._effort is None:
            return
        msg = self._cmd_msg
        msg.header.stamp = stamp
        msg.state_stamp = state_stamp
        msg.effort = self._effort
        self.pub_cmd.publish(msg)
        self.counters["commands"] += 1
        self._cmd_rate.tick(time.monotonic())

    def _publish_tracking(self, cs: ControlStep, st: _State) -> None:
        out = cs.out
        m = self._track_msg  # prepared: joint names set once, fields overwritten
        m.mode = cs.mode
        m.time_from_start_s = float(cs.time_from_start_s)
        m.desired_pose = cs.x_d
        m.desired_velocity = cs.xd_d
        m.actual_pose = out.pose
        m.actual_velocity = out.velocity
        m.error = out.error
        m.header.stamp = self._stamp_msg(st.stamp_ns)
        m.effort_feedforward = out.effort_ff.tolist()
        m.effort_feedback = out.effort_fb.tolist()
        m.effort_total = out.effort.tolist()
        self.pub_track.publish(m)

    # ---------------------------------------------------------------------- goals
    def _reject(self, handle: Any, reason: str) -> Any:
        self.counters["goals_rejected"] += 1
        self.last_event = f"goal rejected: {reason}"
        self.get_logger().warning(f"goal rejected: {reason}")
        handle.abort()
        return FollowTrajectory.Result(success=False, message=f"rejected: {reason}")

    def _execute(self, handle: Any) -> Any:
        """Action execute callback: validate, start (preempting), follow, report."""
        g = handle.request
        req = GoalRequest(g.trajectory_name, g.waypoints, g.compensation_mode, g.table_path)
        w0 = time.perf_counter()
        try:
            traj, mode, table = self.planner.validate(req)
            if self._state is None:
                raise GoalRejected("no joint state received yet")
            if self.hw_fault:
                raise GoalRejected(f"hardware fault latched ({self.hw_fault}); clear it with "
                                   "/hardware_interface/reset (std_srvs/Trigger) first")
        except GoalRejected as exc:
            return self._reject(handle, str(exc))
        finally:
            self._validation.add(time.perf_counter() - w0)
        with self._lock:
            st = self._state
            why = self.planner.start_distance(traj, st.q) if st is not None else "no joint state"
            if why is None and not self._commanding:
                why = ("not commanding: joint states stale" if self._stale_reported else
                       f"not commanding ({self.last_state_reject or 'no valid joint state'})")
            goal = None
            if why is None:
                old = self._active
                if old is not None:
                    self._end_goal(old, self.core.cancel(None), "aborted",
                                   f"preempted by a new goal ({req.label})")
                self.core.start_goal(traj, mode, st.stamp_ns * 1e-9, table)
                goal = self._active = _Goal(handle, req.label, mode)
        if goal is None:
            assert why is not None
            return self._reject(handle, why)
        self.counters["goals_accepted"] += 1
        self.last_event = f"following {req.label} ({mode})"
        self.get_logger().info(f"goal: {req.label}, mode {mode}, {traj.end_time_s:g} s" + (
            f", table {Path(table.source).name}" if table is not None else ""))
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
        handle.publish_feedback(FollowTrajectory.Feedback(
            progress=float(cs.progress), time_from_start_s=float(cs.time_from_start_s),
            error=[float(v) for v in e], tip_error_m=float(math.hypot(e[0], e[1]))))

    def _finish(self, handle: Any, goal: _Goal) -> Any:
        res = goal.result
        if res is None:  # shutting down
            handle.abort()
            return FollowTrajectory.Result(success=False, message="controller shutting down")
        out = FollowTrajectory.Result(
            success=goal.outcome == "succeeded", message=res.message,
            rms_tip_error_m=float(res.rms_tip_error_m), max_tip_error_m=float(res.max_tip_error_m),
            rms_error=[float(v) for v in res.rms_error],
            max_abs_error=[float(v) for v in res.max_abs_error],
            final_error=[float(v) for v in res.final_error], duration_s=float(res.duration_s))
        self.counters[f"goals_{goal.outcome}"] += 1
        self.last_event = (
            f"{goal.label} ({goal.mode}) {goal.outcome}: {res.message}; RMS tip error "
            f"{res.rms_tip_error_m * 1000:.1f} mm, max {res.max_tip_error_m * 1000:.1f} mm, "
            f"final {math.hypot(*res.final_error[:2]) * 1000:.1f} mm, {res.duration_s:.2f} s")
        self.get_logger().info(self.last_event)
        if goal.outcome == "succeeded":
            handle.succeed()
        elif goal.outcome == "canceled" and handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        return out

    # ---------------------------------------------------------------------- parameters
    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        """Apply live gains (:func:`watch_parameters` has validated them through
        OscControllerParams and refused read-only parameters already)."""
        changes: dict[str, Any] = {
            p.name: tuple(p.value) for p in params if p.name in LIVE_PARAMETERS}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            new = replace(self.params, **changes)
            gains = new.gains
        except (TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            law = self.core.law
            law.gains, law.kp, law.kd = gains, gains.kp, gains.kd
            self.params = new
        self.counters["gain_updates"] += 1
        self.get_logger().info(f"live gains: {list(gains.natural_frequency_hz)} Hz, "
                               f"damping {list(gains.damping_ratio)}")
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------------- monitoring
    def _on_status(self) -> None:
        with self._lock:
            cs = self.core.last
            goal = self._active
        m = ControllerStatus()
        m.header.stamp = self.get_clock().now().to_msg()
        m.state = (ControllerStatus.STATE_FAULT if not self._commanding else
                   ControllerStatus.STATE_FOLLOWING if goal is not None else
                   ControllerStatus.STATE_HOLD)
        m.mode = goal.mode if goal is not None else "hold"
        m.trajectory = goal.label if goal is not None else ""
        m.progress = float(cs.progress) if (cs is not None and goal is not None) else 0.0
        m.rate_hz = float(self.params.rate_hz)
        m.cycles, m.overruns = self.counters["cycles"], self.counters["overruns"]
        dev = self._period_dev.stats() if not self.params.lockstep else (0.0, 0.0, 0.0)
        m.period_dev_p50_s, m.period_dev_p99_s, m.period_dev_max_s = (_finite(v) for v in dev)
        if self._state is None:
            m.message = "waiting for the first joint state: not commanding"
        else:
            m.message = (self.last_event if self._commanding
                         else f"not commanding: {self.last_event}")
        self.pub_status.publish(m)

    def _on_diagnostics(self) -> None:
        w = time.monotonic()
        p = self.params
        c = dict(self.counters)
        prev = self._diag_prev
        dev, comp = self._period_dev.stats(), self._compute.stats()
        level, msgs = OK, []
        if c["overruns"] > prev.get("overruns", 0):
            level = WARN
            msgs.append(f"{c['overruns'] - prev.get('overruns', 0)} overruns "
                        f"(compute > {self.period_s * 1e3:.2f} ms)")
        if not p.lockstep and math.isfinite(dev[1]) and dev[1] > 0.5 * self.period_s:
            level = WARN
            msgs.append(f"period deviation p99 {dev[1] * 1e3:.2f} ms > half a period")
        loop_vals = {
            "mode": "lockstep" if p.lockstep else "realtime",
            "cycle": "sensor" if self._sensor_cycle else "timer",
            "rate_hz": p.rate_hz, "achieved_command_rate_hz": self._cmd_rate.rate(w),
            **{k: c[k] for k in ("cycles", "commands", "overruns", "repeated_states",
                                 "stale_cycles", "step_errors")},
            "period_dev_p50_s": dev[0], "period_dev_p99_s": dev[1], "period_dev_max_s": dev[2],
            "compute_p50_s": comp[0], "compute_p99_s": comp[1], "compute_max_s": comp[2],
            "switch_interval_s": sys.getswitchinterval(),
        }
        loop = diagnostic_status("osc_controller: loop", level, "; ".join(msgs) or "ok", loop_vals)
        st = self._state
        if st is None:
            ilevel, imsg = WARN, "no joint state yet: not commanding"
        elif not self._commanding:
            ilevel, imsg = ERROR, f"not commanding: {self.last_event}"
        elif c["states_rejected"] > prev.get("states_rejected", 0):
            ilevel, imsg = WARN, f"joint states rejected: {self.last_state_reject}"
        else:
            ilevel, imsg = OK, "ok"
        inp = diagnostic_status("osc_controller: joint states", ilevel, imsg, {
            "state_rate_hz": self._rate.rate(w), "states": c["states"],
            "states_rejected": c["states_rejected"], "last_reject_reason": self.last_state_reject,
            "state_wall_age_s": -1.0 if st is None else w - st.wall})
        goal = self._active
        v50, _, vmax = self._validation.stats()
        gvals: dict[str, Any] = {k: c[k] for k in (
            "goals_accepted", "goals_rejected", "goals_succeeded", "goals_canceled",
            "goals_aborted", "gain_updates")}
        gvals.update(active=goal.label if goal else "", mode=goal.mode if goal else "hold",
                     model_hash=self.model_hash[:12], controller_hash=self.controller_hash[:12],
                     table_dir=str(self.library.directory),
                     effort_saturations=self.core.law.saturations,
                     validation_p50_s=v50, validation_max_s=vmax)
        gl = diagnostic_status("osc_controller: goals", OK, self.last_event, gvals)
        self._diag_prev = c
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), [loop, inp, gl]))

    # ---------------------------------------------------------------------- shutdown
    def safe_stop(self) -> None:
        """Publish nothing more (see module docstring: the watchdog goes neutral); end goals."""
        self._abort_active(None, "controller shutting down")
        self.get_logger().info("stopping: no further torque commands (hardware_interface "
                               "watchdog puts the spools to neutral)")

    def destroy_node(self) -> None:
        """Stop the helper thread and node, then this node."""
        self._aux_stop.set()
        self._abort_active(None, "controller shutting down")
        self._aux_thread.join(timeout=2.0)
        try:
            self._aux_executor.shutdown(timeout_sec=1.0)
            self.action_server.destroy()
            self._aux.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        super().destroy_node()


def _finite(v: float) -> float:
    return v if math.isfinite(v) else 0.0


def main(args: list[str] | None = None) -> int:
    """Console script ``osc_controller``."""
    # Short GIL switch interval: while a goal is validated in the action thread (table load,
    # partly pure Python), the control thread must not wait the default 5 ms for the GIL.
    sys.setswitchinterval(5e-4)
    return run_node(OscController, args, name="osc_controller")


if __name__ == "__main__":
    sys.exit(main())
