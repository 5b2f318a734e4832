"""osc_controller: operational-space control of the bucket tip, with cached compensation.

``osc_controller --ros-args --params-file config/osc_controller.yaml``
(lockstep: ``... -p lockstep:=true -p use_sim_time:=true``)

A thin node around :class:`~excavator_control.core.controller.ControllerCore` (the law),
:mod:`excavator_control.core.goals` (goal validation, joint-state plausibility, the cycle's due
times), :mod:`~excavator_control.core.controller_setup` (the parts, built from the parameters
:class:`~excavator_control.core.controller_config.OscControllerParams`) and
:mod:`~excavator_control.core.controller_monitor` (counters, the goal slot, status figures);
the action side is :mod:`excavator_control.nodes.osc_goal_server`. docs/controller.md has the
whole picture.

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
steps on the newest state from a steady-clock timer. Lockstep (``lockstep_answer: due``)
answers the states it steps on, and any state sent again, with ``header.stamp`` = the next
cycle's due time; the hardware interface answers the readings before that time with the same
command itself. No wall clock decides anything, so runs are deterministic (``every``: answer
every state, the older protocol).

Threads: the control path (joint states, cycles) runs in the main executor of
:func:`~excavator_control.node_kit.common.run_node`; the action server, status and diagnostics
live on a helper node (``<name>_action``) spun by its own MultiThreadedExecutor in a
background thread; a lock protects the core. Goal validation (trajectory and table loading)
runs in the action thread, outside the lock.

On shutdown the node publishes nothing more: zero torque would drop the arm, whereas a
stopped stream makes the hardware_interface watchdog put the spools to neutral.
"""

from __future__ import annotations

# ruff: noqa: E402  (the stop-signal handlers go in before the heavy imports)
from excavator_control.node_kit.common import early_stop_handlers

early_stop_handlers("osc_controller")  # a Ctrl-C during the imports below still ends cleanly

import sys
import threading
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from excavator_control.core.analysis_topics import ACTION_FEEDBACK, ACTION_STATUS
from excavator_control.core.controller import ControlStep
from excavator_control.core.controller_config import (
    LIVE_PARAMETERS,
    OscControllerParams,
    with_live_gains,
)
from excavator_control.core.controller_monitor import (
    ControllerMonitor,
    GoalSlot,
    HwFaultLatch,
    JointOrder,
    State,
)
from excavator_control.core.controller_setup import build_controller, warm_up
from excavator_control.core.goals import GoalRejected
from excavator_control.core.osc import MODES
from excavator_control.node_kit.common import (
    ThrottledLog,
    run_node,
    timer_callback,
)
from excavator_control.node_kit.matching import MatchWatch
from excavator_control.node_kit.params import (
    declare_dataclass,
    reject_unknown_parameters,
    watch_parameters,
)
from excavator_control.node_kit.publish import guarded
from excavator_control.node_kit.qos import COMMAND, SENSOR, STATUS
from excavator_control.node_kit.realtime import RealtimeParams
from excavator_control.node_kit.wire import Decoder, Encoder, node_encoder, wire_enabled
from excavator_control.nodes.osc_goal_server import GoalServer
from excavator_msgs.msg import ControllerStatus, JointTorqueCommand, TaskSpaceTracking

#: the fields read from the raw joint states and written per message (node_kit/wire.py)
STATE_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "name", "position", "velocity")
COMMAND_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "state_stamp.sec",
                  "state_stamp.nanosec", "effort")
TRACKING_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "time_from_start_s",
                   "desired_pose", "desired_velocity", "actual_pose", "actual_velocity", "error",
                   "effort_feedforward", "effort_feedback", "effort_total")

__all__ = ["OscController", "OscControllerParams", "GoalRejected", "main"]


class OscController(Node):
    """The ``osc_controller`` node (see module docstring)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("osc_controller", **node_kwargs)
        # parameters
        self.params = p = declare_dataclass(self, OscControllerParams)
        self.rt_params = declare_dataclass(self, RealtimeParams)
        self.rt_lockstep = p.lockstep  # (no SCHED_FIFO on sim time: node_kit/realtime.py)
        reject_unknown_parameters(self)
        # core objects
        parts = build_controller(p)
        warm_up(parts, p)
        self.model, self.arm, self.kin, self.core = parts.model, parts.arm, parts.kin, parts.core
        self.names = parts.names
        self.model_hash, self.controller_hash = parts.model_hash, parts.controller_hash
        self.library, self.planner = parts.library, parts.planner
        self.gate, self.cycle = parts.gate, parts.cycle
        self.goals = GoalSlot(self.core)
        self.order = JointOrder(self.names)
        self.mon = ControllerMonitor(p.rate_hz, p.stats_window_s, p.lockstep)
        self.counters = self.mon.counters
        self.faults = HwFaultLatch()
        self.period_s = 1.0 / p.rate_hz
        self.sensor_cycle = p.lockstep or p.cycle == "sensor"
        self._answer_every = p.lockstep_answer == "every"
        self._system_clock = not (self.get_parameter("use_sim_time").value or p.lockstep)
        self.lock = threading.Lock()  # guards the core, the active goal and the command
        self._log = ThrottledLog(self.get_logger(), period_s=1.0)
        self.state: State | None = None
        self._stepped_ns: int | None = None  # stamp of the state of the last step
        self._effort: list[float] | None = None  # latest command
        # the hot messages as CDR bytes (node_kit/wire.py: no rclpy message objects per
        # joint state; the shapes, joint names and lengths, fixed once)
        raw = wire_enabled()
        n = len(self.names)
        self._state_wire = Decoder(JointState, STATE_FIELDS)
        self._cmd_wire = node_encoder(self, JointTorqueCommand, JointTorqueCommand(
            joint_names=self.names, effort=[0.0] * n), COMMAND_FIELDS)
        #: /osc/tracking per mode (the mode string is part of the message's shape)
        self._track_wire: dict[str, Encoder] = {}
        for mode in ("hold", *MODES):  # all built (and checked) before the first cycle
            self._tracking_encoder(mode)
        # publishers / subscriptions (all publishers live on this node; publish is thread-safe)
        # (a write the middleware refuses is counted and logged, not raised: node_kit/publish.py)
        self.pub_cmd = guarded(self, self.create_publisher(
            JointTorqueCommand, "/joint_torque_command", COMMAND))
        self.pub_track = guarded(self, self.create_publisher(
            TaskSpaceTracking, "/osc/tracking", STATUS))
        self.pub_status = guarded(self, self.create_publisher(
            ControllerStatus, "/osc/status", STATUS))
        self.pub_diag = guarded(self, self.create_publisher(
            DiagnosticArray, "/diagnostics", STATUS))
        sub_js = self.create_subscription(
            JointState, "/joint_states",
            self._on_joint_state_raw if raw else self._on_joint_state, SENSOR, raw=raw)
        #: endpoints the ROS graph lists but DDS has not matched, named (node_kit/matching.py)
        self.match = MatchWatch(self, self._log)
        self.match.reader(sub_js, "/joint_states")
        self.match.writer(self.pub_cmd, "/joint_torque_command")
        self.match.writer(self.pub_track, "/osc/tracking")
        self.match.writer(self.pub_status, "/osc/status")
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_hw_diagnostics, STATUS)
        self.add_on_set_parameters_callback(self._on_set_parameters)  # applies the live gains
        # runs first: validates every change through OscControllerParams, refuses read-only ones
        watch_parameters(self, OscControllerParams, lambda: self.params, live=LIVE_PARAMETERS)
        # the action server, status and diagnostics: a helper node in its own thread
        self.goal_server = GoalServer(self)
        # (the action server's feedback and status writers are inside rcl_action: the graph
        # lists their readers)
        for topic in (ACTION_FEEDBACK, ACTION_STATUS):
            self.match.graph_writer(topic)
        # timers (steady clock: they run while sim time stands still)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if not p.lockstep:
            if self.sensor_cycle:  # only the staleness watch
                watch = min(0.05, p.joint_state_timeout_s / 4)
                self.create_timer(watch, timer_callback(self._on_watch), clock=steady)
            else:
                self.create_timer(self.period_s, timer_callback(self._on_control_timer),
                                  clock=steady)
        self.get_logger().info(
            f"{'lockstep' if p.lockstep else 'realtime'} at {p.rate_hz:g} Hz "
            f"({'sensor-synchronised' if self.sensor_cycle else 'timer'} cycle); gains "
            f"{list(p.natural_frequency_hz)} Hz / {list(p.damping_ratio)}; model "
            f"{parts.model_path.name} ({self.model_hash[:8]}); tables {self.library.directory} "
            f"for controller {self.controller_hash[:8]}; trajectories {parts.trajectory_dir}")

    def _now_ns(self) -> int:
        return time.time_ns() if self._system_clock else self.get_clock().now().nanoseconds

    # ---------------------------------------------------------------------- joint states
    def _tracking_encoder(self, mode: str) -> Encoder:
        enc = self._track_wire.get(mode)
        if enc is None:
            n = len(self.names)
            enc = self._track_wire[mode] = node_encoder(self, TaskSpaceTracking, TaskSpaceTracking(
                mode=mode, joint_names=self.names, effort_feedforward=[0.0] * n,
                effort_feedback=[0.0] * n, effort_total=[0.0] * n), TRACKING_FIELDS)
        return enc

    def _parse(self, stamp_ns: int, names: Any, position: Any, velocity: Any) -> State:
        """A plausible state (our joint order) or ValueError with the reason."""
        q, qd = self.order.reorder(names, position, velocity)
        now = None if self.params.lockstep else self._now_ns() * 1e-9
        self.gate.check(stamp_ns * 1e-9, q, qd, now)
        return State(stamp_ns, q, qd, time.monotonic())

    def _on_joint_state_raw(self, raw: bytes) -> None:
        w0 = time.perf_counter()
        try:
            sec, nsec, names, pos, vel = self._state_wire.decode(raw)
        except ValueError as exc:
            self._reject_state(exc)
            return
        self._joint_state(w0, sec, nsec, names, pos, vel)

    def _on_joint_state(self, msg: JointState) -> None:
        """A typed JointState (the same path as the raw one's)."""
        st = msg.header.stamp
        self._joint_state(time.perf_counter(), st.sec, st.nanosec, msg.name, msg.position,
                          msg.velocity)

    def _reject_state(self, exc: ValueError) -> None:
        self.counters["states_rejected"] += 1
        self.mon.last_state_reject = str(exc)
        self._log.log("state", f"JointState rejected (not commanding on it): {exc}",
                      time.monotonic())

    def _joint_state(self, w0: float, sec: int, nsec: int, names: Any, position: Any,
                     velocity: Any) -> None:
        try:
            st = self._parse(sec * 1_000_000_000 + nsec, names, position, velocity)
        except ValueError as exc:
            self._reject_state(exc)
            return
        self.counters["states"] += 1
        self.mon.state_rate.tick(st.wall)
        prev = self.state
        if prev is None:
            self.mon.last_event = "holding the pose measured at the first joint state"
            self.get_logger().info(self.mon.last_event)
        self.state = st
        if not self.sensor_cycle:
            return
        if self.mon.stale_reported:
            self.mon.stale_reported = False
            self.get_logger().info("joint states back: commanding again")
        lockstep = self.params.lockstep
        cs = None
        if self.cycle.due(st.stamp_ns * 1e-9):
            self.mon.account_cycle(st.wall, st.stamp_ns)
            cs = self._step(st)
            if cs is None:
                return
        elif not lockstep:
            return  # between cycles the hardware interface keeps the latest command
        elif not (self._answer_every or (prev is not None and prev.stamp_ns == st.stamp_ns)):
            # lockstep: the hardware interface holds the last command until the next due time
            # (its header.stamp) and answers these states itself; a re-sent state (it waits
            # on it after all) is answered
            return
        if not lockstep:
            stamp = self._stamp(None)
        elif self._answer_every:
            stamp = (sec, nsec)
        else:  # the time up to which this command stands: the next cycle's due time
            stamp = self._stamp(round(self.cycle.next_due_s * 1e9))
        self._publish_command(stamp, (sec, nsec))
        if cs is not None:  # the command first: tracking is for the record, not for the loop
            self._publish_tracking(cs, st)
        self.mon.finish_cycle(time.perf_counter() - w0)

    def _stamp(self, ns: int | None) -> tuple[int, int]:
        """``ns`` (default: the node clock now) as a message's sec, nanosec."""
        return divmod(self._now_ns() if ns is None else ns, 1_000_000_000)

    # ---------------------------------------------------------------------- control
    def _on_control_timer(self) -> None:
        """``cycle: timer``: step on the newest joint state."""
        w0 = time.perf_counter()
        st = self.state
        if st is None:
            return
        if time.monotonic() - st.wall > self.params.joint_state_timeout_s:
            self._on_stale(st)
            return
        if self.mon.stale_reported:
            self.mon.stale_reported = False
            self.get_logger().info("joint states back: commanding again")
        cs = None
        if st.stamp_ns == self._stepped_ns:
            self.counters["repeated_states"] += 1  # no new state since the last cycle: re-send
        else:
            self.mon.account_cycle(w0, st.stamp_ns)
            cs = self._step(st)
            if cs is None:
                return
        self._publish_command(self._stamp(None), self._stamp(st.stamp_ns))
        if cs is not None:  # the command first: tracking is for the record, not for the loop
            self._publish_tracking(cs, st)
        self.mon.finish_cycle(time.perf_counter() - w0)

    def _on_watch(self) -> None:
        """``cycle: sensor``: notice a joint-state stream that stopped."""
        st = self.state
        if st is not None and time.monotonic() - st.wall > self.params.joint_state_timeout_s:
            self._on_stale(st)

    def _on_stale(self, st: State) -> None:
        """Realtime: no fresh joint state: command nothing, abort the goal (once)."""
        self.counters["stale_cycles"] += 1
        if self.mon.stale_reported:
            self.mon.commanding = False
            return
        self.mon.stale_reported = True
        reason = (f"joint states stale (none for {time.monotonic() - st.wall:.3f} s > "
                  f"joint_state_timeout_s {self.params.joint_state_timeout_s:g} s): not commanding")
        # the reason first: /osc/status (another thread) must not report the fault with the
        # previous event as its message
        self.mon.last_event = reason
        self.mon.commanding = False
        self.get_logger().error(reason)
        self._abort_active(st.q, f"aborted: {reason}")

    def _abort_active(self, q: np.ndarray | None, message: str) -> None:
        with self.lock:
            self.goals.abort(q, message)

    def _on_hw_diagnostics(self, msg: DiagnosticArray) -> None:
        """Track hardware_interface's latched faults (ERROR level)."""
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            fault = self.faults.update(st.name, level, st.message)
            if fault is None:
                continue
            if not fault:
                self.get_logger().info(f"{st.name}: fault cleared")
                continue
            self.get_logger().error(f"hardware fault: {fault}")
            self._abort_active(self.state.q if self.state else None,
                               f"aborted: hardware fault: {fault}")

    def _step(self, st: State) -> ControlStep | None:
        """One control step on ``st`` (the caller publishes the command, then the step's
        tracking); None (nothing commanded) if the law failed."""
        try:
            with self.lock:
                cs = self.core.step(st.stamp_ns * 1e-9, st.q, st.qd)
                self._effort = cs.out.effort.tolist()
                self.goals.finished(cs.finished)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            # a state the law has no answer for (e.g. a singular configuration): command
            # nothing (the hardware interface's watchdog makes the machine safe), keep running
            self.counters["step_errors"] += 1
            self._effort = None
            self.mon.last_event = f"control law failed on the joint state: {exc!r}"
            self.mon.commanding = False  # (after the reason, as in _on_stale)
            self._log.log("step", f"{self.mon.last_event}; not commanding", time.monotonic())
            return None
        self._stepped_ns = st.stamp_ns
        self.counters["cycles"] += 1
        self.mon.commanding = True
        return cs

    def _publish_command(self, stamp: tuple[int, int], state_stamp: tuple[int, int]) -> None:
        """The latest effort; ``stamp`` and ``state_stamp`` as (sec, nanosec)."""
        if self._effort is None:
            return
        self.pub_cmd.publish(self._cmd_wire.encode(stamp[0], stamp[1], state_stamp[0],
                                                   state_stamp[1], self._effort))
        self.counters["commands"] += 1
        self.mon.cmd_rate.tick(time.monotonic())

    def _publish_tracking(self, cs: ControlStep, st: State) -> None:
        out = cs.out
        sec, nsec = self._stamp(st.stamp_ns)
        self.pub_track.publish(self._tracking_encoder(cs.mode).encode(
            sec, nsec, float(cs.time_from_start_s), cs.x_d.tolist(), cs.xd_d.tolist(),
            out.pose.tolist(), out.velocity.tolist(), out.error.tolist(), out.effort_ff.tolist(),
            out.effort_fb.tolist(), out.effort.tolist()))

    # ---------------------------------------------------------------------- parameters
    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        """Apply live gains (:func:`watch_parameters` has validated them through
        OscControllerParams and refused read-only parameters already)."""
        changes = {p.name: p.value for p in params if p.name in LIVE_PARAMETERS}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            new = with_live_gains(self.params, changes)
            gains = new.gains
        except (TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self.lock:
            law = self.core.law
            law.gains, law.kp, law.kd = gains, gains.kp, gains.kd
            self.params = new
        self.counters["gain_updates"] += 1
        self.get_logger().info(f"live gains: {list(gains.natural_frequency_hz)} Hz, "
                               f"damping {list(gains.damping_ratio)}")
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------------- shutdown
    def safe_stop(self) -> None:
        """Publish nothing more (see module docstring: the watchdog goes neutral); end goals."""
        self._abort_active(None, "controller shutting down")
        self.get_logger().info("stopping: no further torque commands (hardware_interface "
                               "watchdog puts the spools to neutral)")

    def destroy_node(self) -> None:
        """Stop the helper thread and node, then this node."""
        self.goal_server.stop()
        self._abort_active(None, "controller shutting down")
        self.goal_server.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Console script ``osc_controller``."""
    # Short GIL switch interval: while a goal is validated in the action thread (table load,
    # partly pure Python), the control thread must not wait the default 5 ms for the GIL.
    sys.setswitchinterval(5e-4)
    return run_node(OscController, args, name="osc_controller")


if __name__ == "__main__":
    sys.exit(main())
