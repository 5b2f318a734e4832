"""hardware_interface: the controller's side of the driver boundary.

``hardware_interface --ros-args --params-file config/hardware_interface.yaml [-p lockstep:=true]``

- ``/valve/sensors`` (``excavator_msgs/SensorReading``) -> :meth:`HardwareCore.update_sensors`
  -> ``/joint_states`` (``sensor_msgs/JointState``, stamp = the reading's stamp; position rad,
  velocity rad/s (filtered), effort N m from the chamber pressures). Malformed readings are
  rejected with a throttled, logged reason.
- ``/joint_torque_command`` (``excavator_msgs/JointTorqueCommand``) ->
  :meth:`HardwareCore.set_command` (rejections logged with the reason, throttled, counted).
- ``/valve/command`` (``excavator_msgs/ValveCommand``), the spool output of the inner torque
  loop :meth:`HardwareCore.compute_spool`:

  - realtime (default): on every SensorReading, ``sensor_stamp`` = that reading's stamp;
  - lockstep (``lockstep: true``, run with ``use_sim_time: true``): after publishing
    ``joint_states(t_k)`` the node waits (without blocking) for the JointTorqueCommand with
    ``state_stamp == t_k`` and answers the reading then, or after ``lockstep_wait_s`` of wall
    time, or at once when no node publishes ``/joint_torque_command`` (at start-up, before any
    node has, the first reading is held up to ``lockstep_controller_wait_s`` of wall time for a
    controller to appear: the simulator waits with it). A command whose
    ``header.stamp`` lies after its ``state_stamp`` stands until that time (osc_controller's
    next cycle, ``lockstep_answer: due``): readings stamped before it are answered at once with
    that command (counted ``lockstep_held``), with no wait; a command stamped at its state
    (``every``) stands for that reading only. Only a command for the
    pending stamp counts (others are counted as unmatched and ignored). When the sim re-sends
    an unanswered reading (same stamp and sequence), the HI re-publishes the same
    ``joint_states`` while it still waits for the controller (so a controller must answer each
    stamp once: de-duplicate by stamp), or its ValveCommand if it has already answered.

- Safety: the watchdog runs on every reading and on a check timer (``check_rate_hz``, wall
  clock; in real time every ``sensor_timeout_s`` while readings arrive): no valid torque
  command for ``watchdog_timeout_s`` -> spool neutral (a hold, counted; a fresh command
  resumes), for ``watchdog_latch_s`` -> a latched fault (neutral until ``~/reset``, a
  ``std_srvs/Trigger``). The timer also detects a sensor timeout (no reading
  for ``sensor_timeout_s``; in lockstep ``lockstep_sensor_timeout_s`` of wall time), during
  which it publishes a neutral ValveCommand every check period. On shutdown (SIGINT/SIGTERM)
  it publishes neutral before the node is destroyed.
- ``/diagnostics`` at ``diagnostics_rate_hz`` (wall clock): watchdog, sensors, commands.
"""

from __future__ import annotations

# ruff: noqa: E402  (the stop-signal handlers go in before the heavy imports)
from excavator_control.node_kit.common import early_stop_handlers

early_stop_handlers("hardware_interface")  # a Ctrl-C during the imports below still ends cleanly

import sys
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from excavator_control.core.hardware import CommandRejected, HardwareCore, HardwareParams
from excavator_control.core.hardware_config import HardwareInterfaceParams
from excavator_control.core.interface_figures import InterfaceFigures
from excavator_control.core.lockstep import LockstepAnswers
from excavator_control.core.safety import LoopMonitor, SafetyParams
from excavator_control.node_kit.common import (
    ThrottledLog,
    diagnostic_array,
    diagnostic_status,
    run_node,
    timer_callback,
)
from excavator_control.node_kit.matching import MatchWatch
from excavator_control.node_kit.params import declare_dataclass, reject_unknown_parameters
from excavator_control.node_kit.publish import guarded
from excavator_control.node_kit.qos import COMMAND, SENSOR, STATUS
from excavator_control.node_kit.realtime import RealtimeParams
from excavator_control.node_kit.wire import Decoder, node_encoder, wire_enabled
from excavator_msgs.msg import JointTorqueCommand, SensorReading, ValveCommand

__all__ = ["HardwareInterface", "HardwareInterfaceParams", "main"]

TORQUE_TOPIC = "/joint_torque_command"
#: the fields read from the raw messages and written per message (node_kit/wire.py)
READING_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "sequence", "joint_names",
                  "encoder_counts", "pressure_a_pa", "pressure_b_pa")
TORQUE_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "state_stamp.sec",
                 "state_stamp.nanosec", "joint_names", "effort")
VALVE_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "sensor_stamp.sec",
                "sensor_stamp.nanosec", "spool")
JOINT_STATE_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "position", "velocity",
                      "effort")


class HardwareInterface(Node):
    """The ``hardware_interface`` node (see module docstring)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("hardware_interface", **node_kwargs)
        # parameters
        self.hw_params = declare_dataclass(self, HardwareParams)
        self.params = p = declare_dataclass(self, HardwareInterfaceParams)
        self.safety_params = declare_dataclass(self, SafetyParams)
        self.rt_params = declare_dataclass(self, RealtimeParams)
        self.rt_lockstep = p.lockstep  # (no SCHED_FIFO on sim time: node_kit/realtime.py)
        reject_unknown_parameters(self)
        # core objects
        self.core = HardwareCore(self.hw_params, self.safety_params)
        self.names = list(self.hw_params.joint_names)
        self._names_t = tuple(self.names)
        hp = self.hw_params
        self.monitor = LoopMonitor(self.safety_params, self.names,
                                   np.radians(hp.joint_lower_deg), np.radians(hp.joint_upper_deg))
        #: the node clock is the system clock (no sim time): read it without rclpy's Clock
        self._system_clock = not (self.get_parameter("use_sim_time").value or p.lockstep)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._log = ThrottledLog(self.get_logger(), period_s=1.0)
        #: receipts, counters and the /diagnostics statuses (core/interface_figures.py)
        self.figures = InterfaceFigures()
        self.counters = self.figures.counters
        self._last_stamp_ns: int | None = None
        self._last_stamp = (0, 0)  # the latest accepted reading's stamp: sec, nanosec
        self._sim_t = 0.0  # lockstep: the latest reading's time (sim time), s
        #: lockstep: which reading to answer when (core/lockstep.py)
        self.lockstep = LockstepAnswers(p.lockstep_wait_s, p.lockstep_controller_wait_s)
        self._last_cmd_msg: Any = None  # the last ValveCommand sent (bytes: node_kit/wire.py)
        self._last_js: Any = None  # the last JointState sent
        self._stale = True
        self._timeout_reported = False
        self._fault_seen = ""
        self._holding_seen = False
        self._last_spool: Any = [0.0, 0.0, 0.0]  # the last ValveCommand's spool
        self._latched_by_monitor = False
        self._torque_pub_count = 0
        self._torque_pub_checked = -1e9
        # the hot messages as CDR bytes (node_kit/wire.py: no rclpy message objects per
        # reading); the shapes (joint names, lengths) fixed once
        n = len(self.names)
        raw = wire_enabled()
        self._reading_wire = Decoder(SensorReading, READING_FIELDS)
        self._torque_wire = Decoder(JointTorqueCommand, TORQUE_FIELDS)
        self._cmd_wire = node_encoder(self, ValveCommand, ValveCommand(
            joint_names=self.names, spool=[0.0] * n), VALVE_FIELDS)
        self._js_wire = node_encoder(self, JointState, JointState(
            name=self.names, position=[0.0] * n, velocity=[0.0] * n, effort=[0.0] * n),
            JOINT_STATE_FIELDS)
        # publishers / subscriptions / service
        # (a write the middleware refuses is counted and logged, not raised: node_kit/publish.py)
        self.pub_js = guarded(self, self.create_publisher(JointState, "/joint_states", SENSOR))
        self.pub_cmd = guarded(self, self.create_publisher(ValveCommand, "/valve/command",
                                                           COMMAND))
        self.pub_diag = guarded(self, self.create_publisher(DiagnosticArray, "/diagnostics",
                                                            STATUS))
        sub_sensors = self.create_subscription(
            SensorReading, "/valve/sensors", self._on_reading_raw if raw else self._on_reading,
            SENSOR, raw=raw)
        sub_torque = self.create_subscription(
            JointTorqueCommand, TORQUE_TOPIC, self._on_torque_raw if raw else self._on_torque,
            COMMAND, raw=raw)
        #: endpoints the ROS graph lists but DDS has not matched, named (node_kit/matching.py)
        self.match = MatchWatch(self, self._log)
        self.match.reader(sub_sensors, "/valve/sensors")
        self.match.reader(sub_torque, TORQUE_TOPIC)
        self.match.writer(self.pub_cmd, "/valve/command")
        self.match.writer(self.pub_js, "/joint_states")
        self.create_service(Trigger, "~/reset", self._on_reset)
        # timers (wall clock: they must run while sim time stands still)
        steady = self._steady
        #: the check timer runs at check_rate_hz while readings are late or missing (the
        #: sensor timeout, the neutral keep-alives) and, in real time while they arrive, every
        #: sensor_timeout_s: the reading path runs the watchdog on every reading then, and a
        #: 100 Hz timer's wake-ups cost this node ~1 point of a core (bench_hi_share). A gap
        #: is still seen within sensor_timeout_s + one check period, as at the fast rate
        #: (_pace_check)
        self._check_ns = round(1e9 / p.check_rate_hz)
        self._idle_check_ns = max(self._check_ns, round(hp.sensor_timeout_s * 1e9))
        self._check_idle = False
        self._check_timer = self.create_timer(1.0 / p.check_rate_hz,
                                              timer_callback(self._on_check), clock=steady)
        self.create_timer(1.0 / p.diagnostics_rate_hz, timer_callback(self._on_diagnostics),
                          clock=steady)
        self.get_logger().info(
            f"{'lockstep' if p.lockstep else 'realtime'}: joints {self.names}, watchdog "
            f"neutral {hp.watchdog_timeout_s:g} s / latch {hp.watchdog_latch_s:g} s, sensor "
            f"timeout {hp.sensor_timeout_s:g} s"
        )

    # -- helpers -------------------------------------------------------------------------
    @staticmethod
    def _wall() -> float:
        return time.monotonic()

    def _now(self) -> float:
        """The core's time base, s: node clock in realtime, the latest sim time in lockstep."""
        if self.params.lockstep:
            return self._sim_t
        if self._system_clock:
            return time.time_ns() * 1e-9
        return self.get_clock().now().nanoseconds * 1e-9

    def _stamp_now(self) -> tuple[int, int]:
        """The node clock now: sec, nanosec."""
        ns = time.time_ns() if self._system_clock else self.get_clock().now().nanoseconds
        return divmod(ns, 1_000_000_000)

    def _publish_spool(self, u: list[float] | np.ndarray, sensor_stamp: tuple[int, int],
                       stamp: tuple[int, int] | None = None) -> None:
        """A ValveCommand: spool ``u``, ``sensor_stamp`` (sec, nanosec) of the reading it
        answers, header.stamp ``stamp`` (default: now)."""
        spool = u if isinstance(u, list) else u.tolist()
        sec, nsec = stamp if stamp is not None else self._stamp_now()
        msg = self._cmd_wire.encode(sec, nsec, sensor_stamp[0], sensor_stamp[1], spool)
        t0 = time.perf_counter()
        self.pub_cmd.publish(msg)
        self.figures.published(time.perf_counter() - t0)
        self._last_spool = spool
        self._last_cmd_msg = msg

    def _latch(self, fault: str) -> None:
        """Latch a fault of the loop monitor (spool neutral until ~/reset), like the
        watchdog's."""
        if not self.core.fault:
            self.core.fault = fault
            self.counters["monitor_trips"] += 1
            self._latched_by_monitor = True

    def _note_fault(self) -> None:
        """Log a newly latched fault once (ERROR), a watchdog hold's start and end (WARN /
        INFO, throttled)."""
        core = self.core
        if core.fault and core.fault != self._fault_seen:
            self.get_logger().error(f"{core.fault}: spool neutral; call ~/reset to clear")
            self._on_diagnostics()  # at once (after the neutral command): goals end now
        self._fault_seen = core.fault
        if core.holding != self._holding_seen:
            self._holding_seen = core.holding
            if core.holding and not core.fault:  # (a latched fault was logged above)
                self._log.log("hold", f"watchdog: no valid torque command for "
                              f"{core.hold_after_command_s:.3f} s: spool neutral until a fresh "
                              f"one (latch after {self.hw_params.watchdog_latch_s:g} s; "
                              f"{core.counters['watchdog_holds']} holds so far)", self._wall())
            elif not core.fault:
                self._log.log("resume", "watchdog: torque commands back: spool resumes",
                              self._wall(), level="info")

    # -- sensors -------------------------------------------------------------------------
    def _reject_reading(self, reason: str) -> None:
        self.figures.reading_rejected(reason)
        self._log.log("reading:" + reason[:12], f"SensorReading rejected: {reason}", self._wall())

    def _on_reading_raw(self, raw: bytes) -> None:
        try:
            fields = self._reading_wire.decode(raw)
        except ValueError as exc:
            self._reject_reading(str(exc))
            return
        self._reading(*fields)

    def _on_reading(self, msg: SensorReading) -> None:
        """A typed SensorReading (the same path as the raw one's)."""
        st = msg.header.stamp
        self._reading(st.sec, st.nanosec, msg.sequence, msg.joint_names, msg.encoder_counts,
                      msg.pressure_a_pa, msg.pressure_b_pa)

    def _reading(self, sec: int, nsec: int, sequence: int, names: Any, counts: Any, p_a: Any,
                 p_b: Any) -> None:
        p = self.params
        stamp_ns = sec * 1_000_000_000 + nsec
        if stamp_ns == self._last_stamp_ns and sequence == self.figures.last_seq:
            # a re-sent reading (lockstep: the sim repeats an unanswered one)
            self.figures.duplicate_reading(self._wall())
            if p.lockstep:
                if self.lockstep.answered_ns == stamp_ns and self._last_cmd_msg is not None:
                    self.pub_cmd.publish(self._last_cmd_msg)
                elif self.lockstep.pending is not None and self._last_js is not None:
                    self.pub_js.publish(self._last_js)
            return
        try:
            # Python floats all the way (three joints: numpy's per-call overhead would be most
            # of this callback's cost); the fields index like lists
            if tuple(names) != self._names_t:  # (a tuple from bytes, a list typed)
                # the core's mapping (the same as for torque commands; CommandRejected is a
                # ValueError: the reading is rejected with its reason)
                idx = self.core.order_of(list(names)).tolist()
            else:
                idx = None
            n = len(self.names)
            if not len(counts) == len(p_a) == len(p_b) == n:
                raise ValueError(
                    f"field sizes {len(counts)}/{len(p_a)}/{len(p_b)} (counts/p_a/p_b) for "
                    f"{n} joints"
                )
            if idx is not None:
                counts, p_a, p_b = ([x[i] for i in idx] for x in (counts, p_a, p_b))
            t = stamp_ns * 1e-9
            # the node clock, read once per reading (stamp check, watchdog, stamp offset)
            now = self._now()
            if not p.lockstep:
                self.monitor.check_stamp("SensorReading", t, now)
            q, tau = self.core.decode_floats(counts, p_a, p_b)  # once: checked, then filtered
            self.monitor.check_reading(q, p_a, p_b)
            est = self.core.update_decoded(t, q, tau)
        except ValueError as exc:
            self._reject_reading(str(exc))
            return
        if not p.lockstep:
            # the inner loop first: the valve command answering this reading goes out before
            # anything else is done with it
            u = self.core.compute_spool_floats(now)
            moving = not self.core.fault and any(u)
            fault = self.monitor.after_cycle(t, est.vel, u if moving else None, now - t)
            if fault:
                self._latch(fault)
                u = self.core.neutral().tolist()
            self._publish_spool(u, (sec, nsec))
            if self.core.fault != self._fault_seen or self.core.holding != self._holding_seen:
                self._note_fault()
        w = time.monotonic()
        self.figures.reading_accepted(w, sequence)
        self._last_stamp_ns = stamp_ns
        self._last_stamp = (sec, nsec)
        if p.lockstep:
            self._sim_t = t
        else:
            self.figures.stamp_offset_s = now - t
        js = self._js_wire.encode(sec, nsec, est.pos, est.vel, est.eff)
        t0 = time.perf_counter()
        self.pub_js.publish(js)
        self.figures.published(time.perf_counter() - t0)
        self._last_js = js
        if p.lockstep:
            held = self.lockstep.waiting_for_controller
            if self.lockstep.reading(stamp_ns, w, self._torque_publishers):
                self._answer_pending()
            elif self.lockstep.waiting_for_controller and not held:
                self.get_logger().info(
                    f"lockstep: no node publishes {TORQUE_TOPIC} yet: holding this reading "
                    f"(the simulator waits with it) until a controller does, at most "
                    f"{p.lockstep_controller_wait_s:g} s (lockstep_controller_wait_s)")

    # -- torque commands -----------------------------------------------------------------
    def _on_torque_raw(self, raw: bytes) -> None:
        try:
            fields = self._torque_wire.decode(raw)
        except ValueError as exc:
            self.counters["torque_commands"] += 1
            self.core.counters["rejected"] += 1
            self.core.last_reject_reason = str(exc)
            self._log.log("torque:undecodable", f"JointTorqueCommand rejected: {exc}",
                          self._wall())
            return
        self._torque(*fields)

    def _on_torque(self, msg: JointTorqueCommand) -> None:
        """A typed JointTorqueCommand (the same path as the raw one's)."""
        hs, ss = msg.header.stamp, msg.state_stamp
        self._torque(hs.sec, hs.nanosec, ss.sec, ss.nanosec, msg.joint_names, msg.effort)

    def _torque(self, h_sec: int, h_nsec: int, s_sec: int, s_nsec: int, names: Any,
                effort: Any) -> None:
        if self.params.lockstep:
            if not self.lockstep.command(s_sec * 1_000_000_000 + s_nsec,
                                         h_sec * 1_000_000_000 + h_nsec):
                return
        self.counters["torque_commands"] += 1
        try:
            now = self._now()
            if not self.params.lockstep:
                try:
                    self.monitor.check_stamp("JointTorqueCommand", h_sec + h_nsec * 1e-9, now)
                    self.monitor.check_stamp("JointTorqueCommand state_stamp",
                                             s_sec + s_nsec * 1e-9, now)
                except ValueError as exc:
                    self.core.counters["rejected"] += 1
                    self.core.last_reject_reason = str(exc)
                    raise CommandRejected(str(exc)) from None
            self.core.set_command(now, names, effort)
            self.figures.command_accepted(self._wall())
        except CommandRejected as exc:
            reason = str(exc)
            self._log.log("torque:" + reason[:12], f"JointTorqueCommand rejected: {reason}",
                          self._wall())
        if self.params.lockstep:
            self._answer_pending()

    def _answer_pending(self) -> None:
        """Lockstep: answer the pending reading with the spool command for its time."""
        stamp_ns = self.lockstep.take()
        if stamp_ns is None:
            return
        t = stamp_ns * 1e-9
        u = self.core.compute_spool_floats(t)
        est = self.core.estimate
        if est is not None:
            moving = not self.core.fault and any(u)
            fault = self.monitor.after_cycle(t, est.vel, u if moving else None, None)
            if fault:
                self._latch(fault)
                u = self.core.neutral().tolist()
        self._note_fault()
        st = divmod(stamp_ns, 1_000_000_000)
        self._publish_spool(u, st, stamp=st)
        self.lockstep.answered(stamp_ns)

    def _torque_publishers(self) -> int:
        """Publishers of the torque topic (lockstep: answer at once when there are none);
        graph queries cost ~0.1 ms, so the count is refreshed every 0.5 s of wall time."""
        w = self._wall()
        if w - self._torque_pub_checked > 0.5 or self._torque_pub_count == 0:
            self._torque_pub_count = self.count_publishers(TORQUE_TOPIC)
            self._torque_pub_checked = w
        return self._torque_pub_count

    # -- periodic checks -----------------------------------------------------------------
    def _on_check(self) -> None:
        w = self._wall()
        p = self.params
        if p.lockstep:
            pending = self.lockstep.pending
            held = self.lockstep.waiting_for_controller
            if pending is not None and self.lockstep.expired(w, self._torque_publishers):
                if held:
                    self.get_logger().warning(
                        f"lockstep: no node published {TORQUE_TOPIC} within "
                        f"{p.lockstep_controller_wait_s:g} s (lockstep_controller_wait_s): "
                        "answering readings at once (spool neutral) while no controller runs")
                else:
                    self._log.log("lockstep_wait", "lockstep: no JointTorqueCommand for "
                                  f"state_stamp {pending[0] * 1e-9:.3f} s within "
                                  f"{p.lockstep_wait_s:g} s: answering with the last command", w)
                self._answer_pending()
            elif held and not self.lockstep.waiting_for_controller:
                self.get_logger().info(f"lockstep: a controller publishes {TORQUE_TOPIC}: "
                                       "waiting for its answers")
                # the held reading's joint state again, for the controller that just appeared
                # (a simulator re-sends the reading too, contract section 8; one that does not
                # would otherwise wait for lockstep_wait_s)
                if self._last_js is not None:
                    self.pub_js.publish(self._last_js)
            last = self.figures.last_reading_wall
            stale = last is None or w - last > p.lockstep_sensor_timeout_s
        else:
            now = self._now()
            hold = self.core.check_timeouts(now)
            if hold or (self.core.fault and self.core.fault != self._fault_seen):
                # a hold or a fault began here, not in the reading path: neutral at once
                self._note_fault()
                self._publish_spool(self.core.neutral(), self._last_stamp)
            stale = self.core.sensors_stale(now)
            self._pace_check(w, stale)
        if stale:
            self.monitor.restart()
            if not self._timeout_reported and self.figures.had_readings:
                self._timeout_reported = True
                self.core.counters["sensor_timeouts"] += 1
                self.get_logger().error("sensor timeout: no SensorReading on /valve/sensors; "
                                        "sending neutral")
            self.counters["neutral_keepalives"] += 1
            self._publish_spool(self.core.neutral(), self._last_stamp)
        elif self._timeout_reported:
            self._timeout_reported = False
            self.get_logger().info("sensor readings back")
        self._stale = stale

    def _pace_check(self, wall: float, stale: bool) -> None:
        """Real time: the check every sensor_timeout_s while readings arrive (the last one
        less than a check period ago), every check period otherwise. Readings stopping at T
        are seen stale by T + sensor_timeout_s + one check period either way: an idle tick
        that finds a gap of a check period or more goes fast at once (reset: the timer
        restarts now), and one that finds none is followed by the next idle tick at most
        sensor_timeout_s + one check period after T."""
        last = self.figures.last_reading_wall
        idle = (not stale and last is not None
                and (wall - last) * 1e9 < self._check_ns and self._idle_check_ns > self._check_ns)
        if idle == self._check_idle:
            return
        self._check_idle = idle
        timer = self._check_timer
        timer.timer_period_ns = self._idle_check_ns if idle else self._check_ns
        if not idle:
            timer.reset()  # (a new period applies after the current one: restart now)

    # -- reset service -------------------------------------------------------------------
    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        old = self.core.reset()
        self.monitor.restart()
        self._latched_by_monitor = False
        self._fault_seen = ""
        self._holding_seen = False  # (no "commands back" line for a reset)
        if old:
            response.message = (f"cleared: {old}; spool stays neutral until a fresh "
                                "JointTorqueCommand arrives")
        else:
            response.message = "nothing to clear (no fault latched); waiting for a fresh command"
        if self._stale:
            response.message += "; note: sensor timeout still active (no SensorReading)"
        response.success = True
        self.get_logger().info(f"reset: {response.message}")
        # the new state on /diagnostics now, not at the next period: a controller that reads
        # it refuses goals while it still sees the fault (a goal sent right after the reset)
        self._on_diagnostics()
        return response

    # -- diagnostics ---------------------------------------------------------------------
    def _on_diagnostics(self) -> None:
        self.counters["publish_failures"] = (self.pub_cmd.failures + self.pub_js.failures
                                             + self.pub_diag.failures)
        self.counters["unmatched_endpoints"] = self.match.check(self._wall())
        statuses = self.figures.statuses(
            self._wall(), self._now(), self.core, self.monitor, stale=self._stale,
            last_spool=self._last_spool,
            lockstep_counters=self.lockstep.counters if self.params.lockstep else None)
        self.pub_diag.publish(diagnostic_array(
            self.get_clock().now().to_msg(),
            [diagnostic_status(name, level, message, values)
             for name, level, message, values in statuses]))

    # -- shutdown ------------------------------------------------------------------------
    def safe_stop(self) -> None:
        """Publish a neutral ValveCommand and wait (briefly) until it is acknowledged."""
        self.core.neutral()
        self._publish_spool(np.zeros(len(self.names)), self._last_stamp)
        try:
            self.pub_cmd.wait_for_all_acked(Duration(seconds=0.3))
        except Exception:  # noqa: BLE001 - older rclpy / no subscribers
            pass
        self.get_logger().info("published neutral ValveCommand on shutdown")


def main(args: list[str] | None = None) -> int:
    """Console script ``hardware_interface``."""
    return run_node(HardwareInterface, args, name="hardware_interface")


if __name__ == "__main__":
    sys.exit(main())
