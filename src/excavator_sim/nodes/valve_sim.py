"""valve_sim: the simulated valve driver (plant + sensors behind the driver boundary).

``valve_sim --ros-args --params-file config/valve_sim.yaml [-p time_mode:=lockstep]``

It behaves like a real valve driver (docs/driver_contract.md): it subscribes to
``/valve/command`` (``excavator_msgs/ValveCommand``), publishes ``/valve/sensors``
(``excavator_msgs/SensorReading``) at ``sensor_rate_hz`` from start-up, and puts the spool to
neutral by itself when no valid command has arrived for ``command_timeout_s``. It also publishes
the ground truth ``/sim/true_state`` (``excavator_msgs/TrueState``) for debugging and analysis.

Time modes (parameter ``time_mode``):

- ``realtime`` (default): a timer at ``sensor_rate_hz`` on the system clock; each tick integrates
  the plant from the last integrated time up to now in fixed steps of ``1/sensor_rate_hz``
  (several when the tick is late, at most ``max_catchup_steps``; the rest of the lag is dropped
  and counted), then publishes one reading stamped with the integrated time.
- ``lockstep``: the sim owns ``/clock``. Loop: publish ``/clock(t_k)``, then the reading
  ``(t_k)``; wait for a ValveCommand with ``sensor_stamp == t_k``; integrate one step with it;
  ``t_{k+1} = t_k + 1/sensor_rate_hz``. Before the first answer ever it waits indefinitely
  (re-sending the reading every ``lockstep_resend_s`` and logging every few s); later, no answer
  within ``lockstep_timeout_s`` (wall) integrates the step with the spool neutral and counts a
  lockstep timeout. Deterministic: the same commands give the same sensor stream, bit for bit.

The sim itself always runs with ``use_sim_time = false`` (it owns the clock).
"""

from __future__ import annotations

# ruff: noqa: E402  (the stop-signal handlers go in before the heavy imports)
from excavator_control.node_kit.common import early_stop_handlers

early_stop_handlers("valve_sim")  # a Ctrl-C during the imports below still ends cleanly

import sys
import threading
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg

from excavator_control.core.paths import resolve_config_path
from excavator_control.node_kit.common import (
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
    timer_callback,
)
from excavator_control.node_kit.matching import MatchWatch
from excavator_control.node_kit.params import declare_dataclass, reject_unknown_parameters
from excavator_control.node_kit.publish import guarded
from excavator_control.node_kit.qos import COMMAND, SENSOR, STATUS
from excavator_control.node_kit.realtime import RealtimeParams
from excavator_control.node_kit.wire import Decoder, node_encoder, wire_enabled
from excavator_msgs.msg import SensorReading, TrueState, ValveCommand
from excavator_sim.core.plant import Plant, load_plant_params
from excavator_sim.core.sim_driver import CommandInvalid, SimDriver, ValveSimParams

__all__ = ["CommandInvalid", "SimDriver", "ValveSim", "ValveSimParams", "main"]

#: realtime thread: wake this long after a grid point (covers the sleep's wake-up latency)
_WAKE_LEAD_NS = 100_000
#: the fields read from the raw valve commands and written per message (node_kit/wire.py)
COMMAND_FIELDS = ("sensor_stamp.sec", "sensor_stamp.nanosec", "joint_names", "spool")
READING_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "sequence", "encoder_counts",
                  "pressure_a_pa", "pressure_b_pa")
TRUE_STATE_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "position_rad",
                     "velocity_rad_s", "actuator_position_rad", "actuator_velocity_rad_s",
                     "hydraulic_torque_nm", "spring_torque_nm", "spool", "tip_pose")


class ValveSim(Node):
    """The ``valve_sim`` node (see module docstring)."""

    def __init__(self, **node_kwargs: Any) -> None:
        overrides = [Parameter("use_sim_time", Parameter.Type.BOOL, False)]
        super().__init__("valve_sim", parameter_overrides=overrides, **node_kwargs)
        # parameters
        self.params = p = declare_dataclass(self, ValveSimParams)
        self.rt_params = declare_dataclass(self, RealtimeParams)
        reject_unknown_parameters(self)
        plant_path = resolve_config_path(p.plant_file, key="plant_file")
        plant_params, arm_params = load_plant_params(plant_path)
        self.lockstep = self.rt_lockstep = p.time_mode == "lockstep"
        self.dt_ns = int(round(1e9 / p.sensor_rate_hz))
        self.dt = self.dt_ns * 1e-9
        self.true_every = max(1, int(round(p.sensor_rate_hz / p.true_state_rate_hz)))
        # publishers / subscriptions first, before the slow set-up of the plant (its compiled
        # kernels load in ~0.3 s, seconds under load): DDS registers the message types and
        # discovers the peers' endpoints while that runs (a writer created 3 s after its peers'
        # readers once never matched them: README, Known limits); the callbacks run only once
        # the executor spins
        # (a write the middleware refuses is counted and logged, not raised: the integration
        # thread goes on; node_kit/publish.py)
        self.pub_sensors = guarded(self, self.create_publisher(SensorReading, "/valve/sensors",
                                                               SENSOR))
        self.pub_true = guarded(self, self.create_publisher(TrueState, "/sim/true_state",
                                                            SENSOR))
        self.pub_diag = guarded(self, self.create_publisher(DiagnosticArray, "/diagnostics",
                                                            STATUS))
        self.pub_clock = (self.create_publisher(ClockMsg, "/clock", SENSOR)
                          if self.lockstep else None)
        raw = wire_enabled()
        self.sub_cmd = self.create_subscription(
            ValveCommand, "/valve/command", self._on_command_raw if raw else self._on_command,
            COMMAND, raw=raw)
        # core objects
        self.driver = self.make_driver(Plant(plant_params, arm_params), arm_params.joint_names,
                                       p.command_timeout_s)
        if not self.lockstep:
            self.driver.configure_decay(p.command_decay_after_s, p.command_decay_tau_s)
        self.names = list(self.driver.names)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._throttle = ThrottledLog(self.get_logger(), period_s=2.0)
        self._rate = RateMeter(window_s=2.0)
        #: realtime: receive time - sensor_stamp of each ValveCommand (the answer latency of
        #: the controller side: HI + DDS both ways), s, over the last ~2 s
        self._answer_latency = StatsWindow(int(2 * p.sensor_rate_hz))
        self.sequence = -1  # of the last published reading
        self.t_ns: int | None = None  # time of the current state (= its reading's stamp)
        self.counters = {"late_ticks": 0, "skipped_steps": 0, "lockstep_timeouts": 0,
                         "lockstep_mismatched": 0, "lockstep_resends": 0,
                         "publish_failures": 0, "unmatched_endpoints": 0}
        self._diag_prev: dict[str, int] = {}
        # lockstep state
        self._started = False
        self._answered_once = False
        self._sent_wall = 0.0
        self._resent_wall = 0.0
        self._wait_log_wall = 0.0
        self._wall0 = self._wall()
        self._sim0_ns = 0
        self._rtf_prev = (self._wall0, 0)
        # realtime thread: the lock guards the driver (command callback vs. tick)
        self._lock = threading.Lock()
        self._stop_loop = threading.Event()
        self._thread: threading.Thread | None = None
        #: endpoints the ROS graph lists but DDS has not matched, named (node_kit/matching.py)
        self.match = MatchWatch(self, self._throttle)
        self.match.writer(self.pub_sensors, "/valve/sensors")
        self.match.reader(self.sub_cmd, "/valve/command")
        # the hot messages as CDR bytes (node_kit/wire.py: no rclpy message objects per
        # step); the shapes (joint names, lengths) fixed once
        n = len(self.names)
        self._command_wire = Decoder(ValveCommand, COMMAND_FIELDS)
        self._reading_wire = node_encoder(self, SensorReading, SensorReading(
            joint_names=self.names, encoder_counts=[0] * n, pressure_a_pa=[0.0] * n,
            pressure_b_pa=[0.0] * n), READING_FIELDS)
        self._true_wire = node_encoder(self, TrueState, TrueState(
            joint_names=self.names, **{f: [0.0] * n for f in TRUE_STATE_FIELDS[2:-1]}),
            TRUE_STATE_FIELDS)
        self._reading_bytes: Any = None  # the last reading sent (a re-send sends it again)
        self._clock_msg = ClockMsg()
        # timers
        if self.lockstep:
            self.t_ns = int(round(p.lockstep_start_time_s * 1e9))
            self._sim0_ns = self.t_ns
            period = min(0.01, p.lockstep_resend_s / 2, p.lockstep_timeout_s / 4)
            self.create_timer(period, timer_callback(self._on_lockstep_timer), clock=self._steady)
        elif not p.realtime_thread:
            self.create_timer(1.0 / p.sensor_rate_hz, timer_callback(self._on_realtime_tick))
        self.create_timer(1.0 / p.diagnostics_rate_hz, timer_callback(self._on_diagnostics),
                          clock=self._steady)
        if not self.lockstep and p.realtime_thread:
            self._thread = threading.Thread(target=self._realtime_loop, name="valve_sim_tick",
                                            daemon=True)
            self._thread.start()
        self.get_logger().info(
            f"{p.time_mode}: plant {plant_path.name}, sensors at {p.sensor_rate_hz:g} Hz, "
            f"joints {self.names}, command timeout {p.command_timeout_s:g} s"
        )

    # -- construction hook (tests subclass it to build deliberately broken drivers) -----
    def make_driver(self, plant: Plant, joint_names: tuple[str, ...],
                    timeout_s: float) -> SimDriver:
        return SimDriver(plant, joint_names, timeout_s)

    # -- helpers -------------------------------------------------------------------------
    def _wall(self) -> float:
        return time.monotonic()

    @staticmethod
    def _now_s() -> float:
        """Node clock (system time: the sim never uses sim time), s."""
        return time.time_ns() * 1e-9

    def _publish_reading(self, resend: bool = False) -> None:
        assert self.t_ns is not None
        sec, nsec = divmod(self.t_ns, 1_000_000_000)
        if self.pub_clock is not None:
            clock = self._clock_msg.clock
            clock.sec, clock.nanosec = sec, nsec
            self.pub_clock.publish(self._clock_msg)
        if not resend:
            self.sequence += 1
            self._rate.tick(self._wall())
            counts, p_a, p_b = self.driver.reading
            self._reading_bytes = self._reading_wire.encode(
                sec, nsec, self.sequence, counts.tolist(), p_a.tolist(), p_b.tolist())
        self.pub_sensors.publish(self._reading_bytes)
        if not resend and self.sequence % self.true_every == 0:
            self._publish_true_state(sec, nsec)

    def _publish_true_state(self, sec: int, nsec: int) -> None:
        d = self.driver
        s = d.state
        self.pub_true.publish(self._true_wire.encode(
            sec, nsec, s.q.tolist(), s.qd.tolist(), s.theta_a.tolist(), s.omega_a.tolist(),
            s.tau_h.tolist(), d.plant.spring_torque(s).tolist(), s.spool.tolist(),
            [float(x) for x in d.plant.arm.tip_pose(s.q)]))

    # -- commands ------------------------------------------------------------------------
    def _on_command_raw(self, raw: bytes) -> None:
        rx_ns = time.time_ns()
        try:
            sec, nsec, names, spool = self._command_wire.decode(raw)
        except ValueError as exc:
            with self._lock:
                self.driver.counters["rejected"] += 1
                self.driver.last_reject_reason = str(exc)
            self._throttle.log("reject:undecodable", f"ValveCommand rejected: {exc}",
                               self._wall())
            return
        self._command(rx_ns, sec * 1_000_000_000 + nsec, names, spool)

    def _on_command(self, msg: ValveCommand) -> None:
        """A typed ValveCommand (the same path as the raw one's)."""
        self._command(time.time_ns(), time_to_ns(msg.sensor_stamp), msg.joint_names, msg.spool)

    def _command(self, rx_ns: int, sensor_ns: int, names: Any, spool: Any) -> None:
        t_rx = rx_ns * 1e-9
        if not self.lockstep:
            self._answer_latency.add((rx_ns - sensor_ns) * 1e-9)
        try:
            with self._lock:
                u = self.driver.set_command(t_rx, list(names), np.asarray(spool, dtype=float))
        except CommandInvalid as exc:
            reason = str(exc)
            self._throttle.log("reject:" + reason[:12], f"ValveCommand rejected: {reason}",
                               self._wall())
            u = None
        if not self.lockstep:
            return
        if self.t_ns is None or not self._started or sensor_ns != self.t_ns:
            self.counters["lockstep_mismatched"] += 1
            return
        # the answer to the current reading (a rejected answer steps with the spool neutral)
        self._answered_once = True
        self._lockstep_advance(u if u is not None else np.zeros(len(self.names)))

    # -- realtime ------------------------------------------------------------------------
    def _realtime_loop(self) -> None:
        """Tick just after each integration grid point (system clock) until stopped.

        Waking ``_WAKE_LEAD_NS`` after the grid point ``t + dt`` makes each tick integrate one
        step and publish the reading at most ~0.1 ms (+ wake-up jitter) after its stamp; a late
        wake integrates several (bounded) steps.
        """
        try:
            while not self._stop_loop.is_set():
                with self._lock:
                    self._on_realtime_tick()
                    t_next = (self.t_ns or 0) + self.dt_ns + _WAKE_LEAD_NS
                delay = (t_next - time.time_ns()) * 1e-9
                if delay > 0 and self._stop_loop.wait(min(delay, 0.1)):
                    break
        except Exception as exc:  # noqa: BLE001 - e.g. the context went away at shutdown
            if not self._stop_loop.is_set():
                self.get_logger().error(f"realtime loop stopped: {exc!r}")

    def _on_realtime_tick(self) -> None:
        now_ns = time.time_ns()
        if self.t_ns is None:
            # half a step behind now: with the rclpy timer (fixed phase) one step per tick
            # while its jitter is < dt / 2; the thread re-phases to just after the grid
            self.t_ns = now_ns - self.dt_ns // 2
            self._publish_reading()
            return
        n = (now_ns - self.t_ns) // self.dt_ns
        if n <= 0:
            return
        if n > 1:
            self.counters["late_ticks"] += 1
        limit = self.params.max_catchup_steps
        if n > limit:
            skipped = n - limit
            self.counters["skipped_steps"] += skipped
            self.t_ns += skipped * self.dt_ns
            self._throttle.log("skip", f"realtime: {skipped} steps behind: dropped "
                               f"({self.counters['skipped_steps']} so far)", self._wall())
            n = limit
        for _ in range(n):
            # the command in force over the whole step: one that times out before the step
            # ends is not applied to it (the applied spool is neutral by command_timeout_s
            # after the last command, not up to a step later)
            t = self.t_ns * 1e-9
            u = self.driver.commanded_spool(t + self.dt)
            self.driver.step(u, self.dt, t)
            self.t_ns += self.dt_ns
        self._publish_reading()

    # -- lockstep ------------------------------------------------------------------------
    def _lockstep_advance(self, u: np.ndarray) -> None:
        assert self.t_ns is not None
        self.driver.step(u, self.dt, self.t_ns * 1e-9)
        self.t_ns += self.dt_ns
        self._publish_reading()
        self._sent_wall = self._resent_wall = self._wall()

    def _on_lockstep_timer(self) -> None:
        w = self._wall()
        p = self.params
        if not self._started:
            self._started = True
            self._publish_reading()
            self._sent_wall = self._resent_wall = self._wait_log_wall = w
            return
        if not self._answered_once:
            if w - self._resent_wall >= p.lockstep_resend_s:
                self.counters["lockstep_resends"] += 1
                self._publish_reading(resend=True)
                self._resent_wall = w
            if w - self._wait_log_wall >= 5.0:
                self._wait_log_wall = w
                self.get_logger().info(
                    f"lockstep: waiting for the first ValveCommand answering sensor_stamp "
                    f"{(self.t_ns or 0) * 1e-9:.3f} s (nothing advances until the graph is up)"
                )
            return
        if w - self._sent_wall > p.lockstep_timeout_s:
            self.counters["lockstep_timeouts"] += 1
            self._throttle.log(
                "lockstep_timeout",
                f"lockstep: no ValveCommand for sensor_stamp {(self.t_ns or 0) * 1e-9:.3f} s "
                f"within {p.lockstep_timeout_s:g} s: stepping with the spool neutral "
                f"({self.counters['lockstep_timeouts']} timeouts)",
                w,
            )
            self._lockstep_advance(np.zeros(len(self.names)))
        elif w - self._resent_wall >= p.lockstep_resend_s:
            self.counters["lockstep_resends"] += 1
            self._publish_reading(resend=True)
            self._resent_wall = w

    # -- diagnostics ---------------------------------------------------------------------
    def _on_diagnostics(self) -> None:
        # Built under the lock, published outside it: /diagnostics is reliable, and a reliable
        # publish can block (~1 s when a peer has died); the integration thread must not wait
        # for it behind the lock (the command timeout runs on that thread:
        # docs/driver_contract.md section 7).
        self.counters["publish_failures"] = (self.pub_sensors.failures + self.pub_true.failures
                                             + self.pub_diag.failures)
        self.counters["unmatched_endpoints"] = self.match.check(self._wall())
        with self._lock:
            msg = self._diagnostics_message()
        self.pub_diag.publish(msg)

    def _diagnostics_message(self) -> DiagnosticArray:
        w = self._wall()
        d = self.driver
        p = self.params
        now = self._now_s()
        level, msgs = OK, []
        w_prev, t_prev = self._rtf_prev
        t_now = self.t_ns or 0
        rtf = (t_now - t_prev) * 1e-9 / max(w - w_prev, 1e-9) if t_prev else 0.0
        self._rtf_prev = (w, t_now)
        if self.lockstep:
            age = None if not self._answered_once else w - self._sent_wall
            if not self._answered_once:
                msgs.append("waiting for the first command")
        else:
            age = d.command_age(now)
            if d.t_cmd is None:
                msgs.append("no command yet: spool neutral")
            elif not d.command_fresh(now):
                level = WARN
                msgs.append(f"command timeout ({age:.3f} s > {p.command_timeout_s:g} s): "
                            "spool neutral")
        totals = {**self.counters, "rejected": d.counters["rejected"],
                  "saturated": d.counters["saturated"], "overspeed": d.counters["overspeed"]}
        for key in ("late_ticks", "skipped_steps", "lockstep_timeouts", "rejected", "overspeed"):
            if totals[key] > self._diag_prev.get(key, 0):
                level = WARN
                new = totals[key] - self._diag_prev.get(key, 0)
                msgs.append(f"{key.replace('_', ' ')}: +{new}")
        self._diag_prev = totals
        values = {
            "time_mode": p.time_mode,
            "sensor_rate_hz": p.sensor_rate_hz,
            "achieved_rate_hz": self._rate.rate(w),
            "real_time_factor": rtf,
            "sim_time_s": f"{(self.t_ns or 0) * 1e-9:.3f}",
            "sequence": self.sequence,
            "command_age_s": -1.0 if age is None else age,
            "command_timeout_s": p.command_timeout_s,
            "spool_command": d.commanded_spool(now).tolist() if not self.lockstep else d.u.tolist(),
            "spool_position": d.state.spool.tolist(),
            "commands_accepted": d.counters["accepted"],
            "commands_rejected": d.counters["rejected"],
            "last_reject_reason": d.last_reject_reason,
            "commands_saturated": d.counters["saturated"],
            "saturated_per_joint": d.saturated_per_joint,
            "overspeed_steps": d.counters["overspeed"],
            # stale commands decayed (command_decay_tau_s), and decayed below 10 % (counts)
            "commands_decayed": d.counters["decayed"],
            "commands_decayed_below_10pct": d.counters["decayed_below_10pct"],
            # the applied spool on this driver's stamps (docs/faults.md): neutral since (s;
            # -1 while a spool is open), the end of the last open step (s; -1: none yet), and
            # the last change to neutral: its delay after the receipt of the last valid
            # command (s; realtime) and whether the command timeout did it
            "applied_neutral_since_s": ("-1" if d.neutral_since is None
                                        else f"{d.neutral_since:.6f}"),
            "applied_open_until_s": "-1" if d.open_until is None else f"{d.open_until:.6f}",
            "neutral_events": d.neutral_events,
            # (lockstep: receipts are wall time, stamps sim time; no command timeout)
            "last_neutral_after_command_s": (float("nan") if self.lockstep
                                             else d.last_neutral_after_command_s),
            "last_neutral_by_timeout": d.last_neutral_by_timeout and not self.lockstep,
            "overspeed_per_joint": d.overspeed_per_joint,
            **self.counters,
        }
        if not self.lockstep:
            a50, a99, amax = self._answer_latency.stats()
            values.update(answer_latency_p50_s=a50, answer_latency_p99_s=a99,
                          answer_latency_max_s=amax)
        status = diagnostic_status("valve_sim: driver", level, "; ".join(msgs) or "ok", values,
                                   hardware_id="valve_sim")
        if self.lockstep and self.t_ns:
            stamp = ns_to_time(self.t_ns)
        else:
            stamp = self.get_clock().now().to_msg()
        return diagnostic_array(stamp, [status])

    # -- shutdown ------------------------------------------------------------------------
    def safe_stop(self) -> None:
        """A driver going down leaves the valves closed (the sim just stops integrating)."""
        self._stop_loop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.driver.u = np.zeros(len(self.names))
        self.driver.t_cmd = None


def main(args: list[str] | None = None) -> int:
    """Console script ``valve_sim``."""
    return run_node(ValveSim, args, name="valve_sim")


if __name__ == "__main__":
    sys.exit(main())
