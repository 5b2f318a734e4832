"""The osc_controller's goal side: a helper node (``<name>_action``) with the action server
``/osc/follow_trajectory`` and the status / diagnostics timers, spun in its own thread.

Goal validation (trajectory and table loading) runs here, outside the control path and outside
the controller's lock; starting, canceling and ending goals go through the controller's
:class:`~excavator_control.core.controller_monitor.GoalSlot` under that lock. The messages are
published on the controller's own publishers (publish is thread-safe).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import MultiThreadedExecutor

from excavator_control.core.controller_monitor import OK, ActiveGoal
from excavator_control.core.goals import GoalRejected, GoalRequest
from excavator_control.node_kit.common import (
    diagnostic_array,
    diagnostic_status,
    timer_callback,
)
from excavator_control.node_kit.matching import READERS_STATUS
from excavator_msgs.action import FollowTrajectory
from excavator_msgs.msg import ControllerStatus

if TYPE_CHECKING:
    from excavator_control.nodes.osc_controller import OscController

__all__ = ["GoalServer"]

_STATUS_STATES = {"fault": ControllerStatus.STATE_FAULT,
                  "following": ControllerStatus.STATE_FOLLOWING,
                  "hold": ControllerStatus.STATE_HOLD}


class GoalServer:
    """The helper node of :class:`OscController` ``ctl`` (see module docstring)."""

    def __init__(self, ctl: OscController) -> None:
        self.ctl = ctl
        p = ctl.params
        # No global arguments and no sim time: it only runs steady-clock timers.
        self.node = rclpy.create_node(f"{ctl.get_name()}_action", namespace=ctl.get_namespace(),
                                      context=ctl.context, use_global_arguments=False,
                                      start_parameter_services=False)
        self.action_server = ActionServer(
            self.node, FollowTrajectory, "/osc/follow_trajectory", self._execute,
            goal_callback=lambda _goal: GoalResponse.ACCEPT,
            cancel_callback=lambda _handle: CancelResponse.ACCEPT,
            callback_group=ReentrantCallbackGroup())
        monitor = MutuallyExclusiveCallbackGroup()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.node.create_timer(1.0 / p.status_rate_hz, timer_callback(self._on_status),
                               callback_group=monitor, clock=steady)
        self.node.create_timer(1.0 / p.diagnostics_rate_hz, timer_callback(self._on_diagnostics),
                               callback_group=monitor, clock=steady)
        self._executor = MultiThreadedExecutor(num_threads=4, context=ctl.context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="osc_action", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        """The helper node's executor loop (action server, status, diagnostics).

        An exception from one callback (re-raised here by the executor) is logged and the
        loop goes on: a failed publish (rclpy's action server publishes the goal status
        array from its callbacks; Fast DDS refused one during a 0.3 s machine stall) must
        not leave the controller running without its action server. It ends only on stop or
        when the context is gone."""
        last_log = -math.inf
        errors = 0
        while not self._stop.is_set() and self.ctl.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception as exc:  # noqa: BLE001 - see the docstring
                if self._stop.is_set() or not self.ctl.context.ok():
                    break
                errors += 1
                self.ctl.counters["action_thread_errors"] += 1
                now = time.monotonic()
                if now - last_log >= 1.0:  # (throttled: a persistent error must not flood)
                    last_log = now
                    self.ctl.get_logger().error(
                        f"action/monitor thread: a callback failed ({errors} so far), going "
                        f"on: {exc!r}")

    def stop(self) -> None:
        """Ask the thread to stop (goals still waiting are ended by the controller)."""
        self._stop.set()

    def destroy(self) -> None:
        """Join the thread, then destroy the executor, the action server and the node."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        try:
            self._executor.shutdown(timeout_sec=1.0)
            self.action_server.destroy()
            self.node.destroy_node()
        except Exception:  # noqa: BLE001
            pass

    # ---------------------------------------------------------------------- goals
    def _reject(self, handle: Any, reason: str) -> Any:
        c = self.ctl
        c.counters["goals_rejected"] += 1
        c.mon.last_event = f"goal rejected: {reason}"
        c.get_logger().warning(f"goal rejected: {reason}")
        handle.abort()
        return FollowTrajectory.Result(success=False, message=f"rejected: {reason}")

    def _execute(self, handle: Any) -> Any:
        """Action execute callback: validate, start (preempting), follow, report."""
        c = self.ctl
        g = handle.request
        req = GoalRequest(g.trajectory_name, g.waypoints, g.compensation_mode, g.table_path)
        w0 = time.perf_counter()
        try:
            traj, mode, table = c.planner.validate(req)
            # a latched hardware fault first: it is the reason that does not pass by itself
            # (a controller just started may know the fault before its first joint state)
            if c.faults.fault:
                raise GoalRejected(f"hardware fault latched ({c.faults.fault}); clear it with "
                                   "/hardware_interface/reset (std_srvs/Trigger) first")
            if c.state is None:
                raise GoalRejected("no joint state received yet")
        except GoalRejected as exc:
            return self._reject(handle, str(exc))
        finally:
            c.mon.validation.add(time.perf_counter() - w0)
        with c.lock:
            st = c.state
            why = ("no joint state" if st is None else
                   c.planner.start_distance(traj, st.q) or c.mon.start_refusal())
            goal = (c.goals.start(handle, req.label, traj, mode, st.stamp_ns * 1e-9, table)
                    if why is None and st is not None else None)
        if goal is None:
            return self._reject(handle, why or "no joint state")
        c.counters["goals_accepted"] += 1
        c.mon.last_event = f"following {req.label} ({mode})"
        c.get_logger().info(f"goal: {req.label}, mode {mode}, {traj.end_time_s:g} s" + (
            f", table {Path(table.source).name}" if table is not None else ""))
        period = 1.0 / c.params.feedback_rate_hz
        while not goal.done.wait(period):
            if handle.is_cancel_requested:
                with c.lock:
                    st = c.state
                    c.goals.cancel(goal, st.q if st is not None else None)
                break
            if not rclpy.ok(context=c.context):
                break
            self._publish_feedback(handle)
        return self._finish(handle, goal)

    def _publish_feedback(self, handle: Any) -> None:
        c = self.ctl
        with c.lock:
            cs = c.core.last
        if cs is None or not handle.is_active:
            return
        e = cs.out.error
        handle.publish_feedback(FollowTrajectory.Feedback(
            progress=float(cs.progress), time_from_start_s=float(cs.time_from_start_s),
            error=[float(v) for v in e], tip_error_m=float(math.hypot(e[0], e[1]))))

    def _finish(self, handle: Any, goal: ActiveGoal) -> Any:
        c = self.ctl
        out = FollowTrajectory.Result(**goal.result_fields())
        if goal.result is None:  # shutting down
            handle.abort()
            return out
        c.counters[f"goals_{goal.outcome}"] += 1
        c.mon.last_event = goal.summary()
        c.get_logger().info(c.mon.last_event)
        if goal.outcome == "succeeded":
            handle.succeed()
        elif goal.outcome == "canceled" and handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        return out

    # ---------------------------------------------------------------------- monitoring
    def _on_status(self) -> None:
        c = self.ctl
        with c.lock:
            cs = c.core.last
            goal = c.goals.active
        f = c.mon.status(goal, cs.progress if cs is not None else None, c.state is not None)
        m = ControllerStatus(state=_STATUS_STATES[f.state], mode=f.mode, trajectory=f.trajectory,
                             progress=f.progress, rate_hz=float(c.params.rate_hz),
                             cycles=f.cycles, overruns=f.overruns, message=f.message)
        m.header.stamp = c.get_clock().now().to_msg()
        m.period_dev_p50_s, m.period_dev_p99_s, m.period_dev_max_s = f.period_dev_s
        c.pub_status.publish(m)

    def _on_diagnostics(self) -> None:
        c = self.ctl
        c.counters["publish_failures"] = sum(
            p.failures for p in (c.pub_cmd, c.pub_track, c.pub_status, c.pub_diag))
        c.counters["unmatched_endpoints"] = c.match.check(time.monotonic())
        statuses = c.mon.diagnostics(
            time.monotonic(), c.state, c.goals.active,
            "sensor" if c.sensor_cycle else "timer",
            {"model_hash": c.model_hash[:12], "controller_hash": c.controller_hash[:12],
             "table_dir": str(c.library.directory),
             "effort_saturations": c.core.law.saturations})
        # who each writer delivers to (excavator_goal --wait-recorder waits for the recorder)
        statuses.append((READERS_STATUS, OK, "readers of this node's writers", c.match.readers()))
        c.pub_diag.publish(diagnostic_array(
            c.get_clock().now().to_msg(), [diagnostic_status(*st) for st in statuses]))
