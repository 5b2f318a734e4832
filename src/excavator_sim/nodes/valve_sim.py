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

import math
import sys
import threading
import time
from dataclasses import dataclass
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
)
from excavator_control.node_kit.params import declare_dataclass, reject_unknown_parameters
from excavator_control.node_kit.qos import COMMAND, SENSOR, STATUS
from excavator_control.node_kit.realtime import RealtimeParams
from excavator_msgs.msg import SensorReading, TrueState, ValveCommand
from excavator_sim.core.plant import Plant, PlantState, load_plant_params
from excavator_sim.core.sensors import SensorModel

__all__ = ["CommandInvalid", "SimDriver", "ValveSim", "ValveSimParams", "main"]

TIME_MODES = ("realtime", "lockstep")
#: realtime thread: wake this long after a grid point (covers the sleep's wake-up latency)
_WAKE_LEAD_NS = 100_000


@dataclass(frozen=True)
class ValveSimParams:
    """``valve_sim`` parameters (``config/valve_sim.yaml``).

    Attributes:
        plant_file: plant YAML; relative paths are taken from the package's config directory.
        time_mode: ``realtime`` (system clock) or ``lockstep`` (the sim owns ``/clock``).
        sensor_rate_hz: sensor reading rate = integration step rate, Hz.
        true_state_rate_hz: ``/sim/true_state`` rate, Hz (every n-th reading).
        command_timeout_s: no valid ValveCommand for this long (receive time, node clock) ->
            spool command neutral (the driver contract). Realtime only; in lockstep every
            step is answered or timed out.
        command_decay_after_s: realtime: a command older than this (receive time) decays
            toward neutral (``command_decay_tau_s``) until ``command_timeout_s`` makes it
            neutral; s.
        command_decay_tau_s: time constant of that decay, s; 0 = no decay (the last command
            is held in full until the timeout).
        lockstep_timeout_s: lockstep: wall time to wait for the answer to a reading, s.
        lockstep_resend_s: lockstep: re-send the unanswered reading every this long (wall), s.
        lockstep_start_time_s: lockstep: sim time of the first reading, s (0 would read as
            "no time yet" with use_sim_time).
        max_catchup_steps: realtime: at most this many steps per tick; more lag is dropped
            (the sim falls behind the wall clock, counted as skipped steps). Keep the burst
            (steps / rate) well below the HI's ``sensor_timeout_s``: a starved sim then still
            publishes often instead of in bursts that look like a sensor timeout.
        realtime_thread: realtime: tick from a dedicated thread sleeping to absolute deadlines
            (less CPU and jitter than an rclpy timer, which costs an executor wake-up per
            tick); false = an rclpy timer on the node clock.
        diagnostics_rate_hz: ``/diagnostics`` rate (wall clock), Hz.
    """

    plant_file: str = "plant.yaml"
    time_mode: str = "realtime"
    sensor_rate_hz: float = 500.0
    true_state_rate_hz: float = 100.0
    command_timeout_s: float = 0.05
    command_decay_after_s: float = 0.006
    command_decay_tau_s: float = 0.005
    lockstep_timeout_s: float = 1.0
    lockstep_resend_s: float = 0.1
    lockstep_start_time_s: float = 1.0
    max_catchup_steps: int = 10
    realtime_thread: bool = True
    diagnostics_rate_hz: float = 2.0

    def __post_init__(self) -> None:
        if self.time_mode not in TIME_MODES:
            raise ValueError(
                f"time_mode: must be one of {list(TIME_MODES)}, got {self.time_mode!r}")
        if not 1.0 <= self.sensor_rate_hz <= 5000.0:
            raise ValueError(f"sensor_rate_hz: must be in [1, 5000] Hz, got {self.sensor_rate_hz}")
        if not 0 < self.true_state_rate_hz <= self.sensor_rate_hz:
            raise ValueError(
                f"true_state_rate_hz: must be in (0, sensor_rate_hz = {self.sensor_rate_hz}], "
                f"got {self.true_state_rate_hz}"
            )
        for name in ("command_timeout_s", "lockstep_timeout_s", "lockstep_resend_s",
                     "diagnostics_rate_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if not 0 <= self.command_decay_after_s <= self.command_timeout_s:
            raise ValueError(f"command_decay_after_s: must be in [0, command_timeout_s = "
                             f"{self.command_timeout_s}], got {self.command_decay_after_s}")
        if not 0 <= self.command_decay_tau_s <= 1.0:
            raise ValueError(
                f"command_decay_tau_s: must be in [0, 1] s, got {self.command_decay_tau_s}")
        if self.command_timeout_s > 1.0:  # the driver's own safety stop: not "never"
            raise ValueError(f"command_timeout_s: must be <= 1 s, got {self.command_timeout_s}")
        if self.lockstep_start_time_s < 0:
            raise ValueError(
                f"lockstep_start_time_s: must be >= 0, got {self.lockstep_start_time_s}")
        if self.max_catchup_steps < 1:
            raise ValueError(f"max_catchup_steps: must be >= 1, got {self.max_catchup_steps}")


class CommandInvalid(ValueError):
    """A ValveCommand was refused; ``str()`` is the reason."""


class SimDriver:
    """ROS-free driver logic of the sim: command validation, command timeout, plant stepping.

    Args:
        plant: the compiled plant.
        joint_names: the driver's joints, in the plant's order.
        command_timeout_s: a command older than this (receive time) counts as none: neutral.
    """

    def __init__(self, plant: Plant, joint_names: tuple[str, ...],
                 command_timeout_s: float) -> None:
        self.plant = plant
        self.sensors = SensorModel(plant)
        self.names = tuple(joint_names)
        self._index = {n: i for i, n in enumerate(self.names)}
        self.timeout_s = float(command_timeout_s)
        self.state: PlantState = plant.initial_state()
        # the first step loads the compiled kernels (~1 s): do it now, not on the clock
        plant.step(self.state, np.zeros(len(self.names)), 2e-3)
        self.u = np.zeros(len(self.names))  # last valid command, saturated, plant order
        self.t_cmd: float | None = None  # receive time of the last valid command, s
        self.reading = self.sensors.read(self.state)
        self.counters = {"accepted": 0, "rejected": 0, "saturated": 0, "overspeed": 0,
                         "decayed": 0, "decayed_below_10pct": 0}
        #: command decay (:meth:`configure_decay`): off by default
        self.decay_after_s = self.timeout_s
        self.decay_tau_s = 0.0
        self._decay_counted: tuple[float | None, float | None] = (None, None)
        self.overspeed_per_joint = [0] * len(self.names)
        #: joint speed limits of the simulated machine (machine.yaml), rad/s: a spool command
        #: that would drive a joint further in the direction it already overspeeds is held
        #: neutral on that joint (the driver's own protection, like a real machine's
        #: overspeed / load-holding valves)
        self.speed_limit = np.asarray(plant.arm_params.joint_velocity_limit_rad_s, dtype=float)
        self._speed_limit_l = self.speed_limit.tolist()
        self._order_cache: dict[tuple[str, ...], np.ndarray | str] = {}
        self.saturated_per_joint = [0] * len(self.names)
        self.last_reject_reason = ""
        #: the applied spool on the driver's own stamps (steps given ``t``): the start of the
        #: current neutral stretch (None while a spool is open), the end of the last step
        #: integrated with an open spool, and per change to neutral (``neutral_events``) its
        #: delay from the receipt of the last valid command and whether the command timeout
        #: (rather than a neutral command) did it
        self.neutral_since: float | None = 0.0
        self.open_until: float | None = None
        self.neutral_events = 0
        self.last_neutral_after_command_s = float("nan")
        self.last_neutral_by_timeout = False

    def validate(self, names: list[str], spool: Any) -> np.ndarray:
        """The command as a spool vector in plant order (not yet saturated).

        Raises:
            CommandInvalid: wrong sizes, unknown/duplicate/missing joints, non-finite values.
        """
        u = np.asarray(spool, dtype=float).reshape(-1)
        vals = u.tolist()
        key = tuple(names)
        order = self._order_cache.get(key)
        if order is None:
            order = self._name_order(list(names))
            if len(self._order_cache) < 64:
                self._order_cache[key] = order
        if len(key) != len(u):
            raise CommandInvalid(f"{len(u)} spool values for {len(key)} joint names")
        if isinstance(order, str):
            raise CommandInvalid(order)
        if not all(math.isfinite(x) for x in vals):
            raise CommandInvalid(f"non-finite spool {vals}")
        return u[order]

    def _name_order(self, names: list[str]) -> np.ndarray | str:
        """Index array taking a command's joint order to the plant's, or the reason it is
        refused."""
        unknown = [n for n in names if n not in self._index]
        if unknown:
            return f"unknown joint names {unknown} (known: {list(self.names)})"
        if len(set(names)) != len(names) or len(names) != len(self.names):
            return f"joint names {names} must name each of {list(self.names)} exactly once"
        return np.array([names.index(n) for n in self.names])

    def set_command(self, t: float, names: list[str], spool: Any) -> np.ndarray:
        """Accept a command received at ``t`` (s); returns the saturated spool (plant order).

        Raises CommandInvalid (counted); the previous valid command stays in force (and times
        out as usual).
        """
        try:
            u = self.validate(names, spool)
        except CommandInvalid as exc:
            self.counters["rejected"] += 1
            self.last_reject_reason = str(exc)
            raise
        vals = u.tolist()
        if any(abs(x) > 1.0 for x in vals):
            self.counters["saturated"] += 1
            for i, x in enumerate(vals):
                if abs(x) > 1.0:
                    self.saturated_per_joint[i] += 1
            u = np.clip(u, -1.0, 1.0)
        self.counters["accepted"] += 1
        self.u = u
        self.t_cmd = t
        return self.u.copy()

    def command_age(self, t: float) -> float | None:
        """Age of the last valid command at ``t``, s (None before the first)."""
        return None if self.t_cmd is None else t - self.t_cmd

    def command_fresh(self, t: float) -> bool:
        return self.t_cmd is not None and t - self.t_cmd <= self.timeout_s

    def configure_decay(self, after_s: float, tau_s: float) -> None:
        """A stale command decays: older than ``after_s`` it is scaled by
        ``exp(-(age - after_s) / tau_s)`` until the timeout makes it neutral (``tau_s`` 0:
        held in full until the timeout)."""
        self.decay_after_s = float(after_s)
        self.decay_tau_s = float(tau_s)

    def commanded_spool(self, t: float) -> np.ndarray:
        """The spool command in force at time ``t``: the last valid one (decayed toward
        neutral once older than ``decay_after_s``, if configured), or neutral when it is
        older than ``command_timeout_s`` (or there was none). The driver's own safety. Each
        decayed command is counted once (``decayed``), and once more when below 10 % of
        itself (``decayed_below_10pct``: in effect a neutral stretch)."""
        if self.t_cmd is None or not self.command_fresh(t):
            return np.zeros(len(self.names))
        age = t - self.t_cmd
        if self.decay_tau_s <= 0 or age <= self.decay_after_s:
            return self.u
        f = math.exp(-(age - self.decay_after_s) / self.decay_tau_s)
        first, low = self._decay_counted
        if first != self.t_cmd:
            self.counters["decayed"] += 1
            first = self.t_cmd
        if f < 0.1 and low != self.t_cmd:
            self.counters["decayed_below_10pct"] += 1
            low = self.t_cmd
        self._decay_counted = (first, low)
        return self.u * f

    def protect(self, u: np.ndarray) -> np.ndarray:
        """``u`` with the spool of every joint that moves faster than its speed limit held
        neutral where it would drive that joint further the same way (counted)."""
        over = [abs(v) > lim and x * v > 0 for v, lim, x in
                zip(self.state.qd.tolist(), self._speed_limit_l, u.tolist(), strict=True)]
        if not any(over):
            return u
        self.counters["overspeed"] += 1
        for i, o in enumerate(over):
            if o:
                self.overspeed_per_joint[i] += 1
        return np.where(over, 0.0, u)

    def step(self, u: np.ndarray, dt: float, t: float | None = None) -> None:
        """Integrate ``dt`` s with spool ``u`` (after :meth:`protect`) and sample the
        sensors (once per step). ``t``: the step's start (the driver's stamp, s), for the
        applied-spool record (:attr:`neutral_since`)."""
        applied = self.protect(u)
        self.state = self.plant.step(self.state, applied, dt)
        self.reading = self.sensors.read(self.state)
        if t is None:
            return
        if np.any(applied != 0.0):
            self.neutral_since = None
            self.open_until = t + dt
        elif self.neutral_since is None:
            self.neutral_since = t
            self.neutral_events += 1
            self.last_neutral_by_timeout = not self.command_fresh(t + dt)
            self.last_neutral_after_command_s = (float("nan") if self.t_cmd is None
                                                 else t - self.t_cmd)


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
        self.lockstep = p.time_mode == "lockstep"
        self.dt_ns = int(round(1e9 / p.sensor_rate_hz))
        self.dt = self.dt_ns * 1e-9
        self.true_every = max(1, int(round(p.sensor_rate_hz / p.true_state_rate_hz)))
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
                         "lockstep_mismatched": 0, "lockstep_resends": 0}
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
        # publishers / subscriptions
        self.pub_sensors = self.create_publisher(SensorReading, "/valve/sensors", SENSOR)
        self.pub_true = self.create_publisher(TrueState, "/sim/true_state", SENSOR)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", STATUS)
        self.pub_clock = (self.create_publisher(ClockMsg, "/clock", SENSOR)
                          if self.lockstep else None)
        self.sub_cmd = self.create_subscription(ValveCommand, "/valve/command", self._on_command,
                                                COMMAND)
        # messages prepared once (the hot path only overwrites their fields)
        self._reading_msg = SensorReading(joint_names=self.names)
        self._true_msg = TrueState(joint_names=self.names)
        self._clock_msg = ClockMsg()
        # timers
        if self.lockstep:
            self.t_ns = int(round(p.lockstep_start_time_s * 1e9))
            self._sim0_ns = self.t_ns
            period = min(0.01, p.lockstep_resend_s / 2, p.lockstep_timeout_s / 4)
            self.create_timer(period, self._on_lockstep_timer, clock=self._steady)
        elif not p.realtime_thread:
            self.create_timer(1.0 / p.sensor_rate_hz, self._on_realtime_tick)
        self.create_timer(1.0 / p.diagnostics_rate_hz, self._on_diagnostics, clock=self._steady)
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
        msg = self._reading_msg  # prepared once: joint names set, fields overwritten
        stamp = msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(self.t_ns, 1_000_000_000)
        if self.pub_clock is not None:
            self._clock_msg.clock = stamp
            self.pub_clock.publish(self._clock_msg)
        if not resend:
            self.sequence += 1
            self._rate.tick(self._wall())
            counts, p_a, p_b = self.driver.reading
            msg.sequence = self.sequence
            msg.encoder_counts = counts.tolist()
            msg.pressure_a_pa = p_a.tolist()
            msg.pressure_b_pa = p_b.tolist()
        self.pub_sensors.publish(msg)
        if not resend and self.sequence % self.true_every == 0:
            self._publish_true_state(stamp)

    def _publish_true_state(self, stamp: Any) -> None:
        d = self.driver
        s = d.state
        msg = self._true_msg
        msg.header.stamp = stamp
        msg.position_rad = s.q.tolist()
        msg.velocity_rad_s = s.qd.tolist()
        msg.actuator_position_rad = s.theta_a.tolist()
        msg.actuator_velocity_rad_s = s.omega_a.tolist()
        msg.hydraulic_torque_nm = s.tau_h.tolist()
        msg.spring_torque_nm = d.plant.spring_torque(s).tolist()
        msg.spool = s.spool.tolist()
        msg.tip_pose = [float(x) for x in d.plant.arm.tip_pose(s.q)]
        self.pub_true.publish(msg)

    # -- commands ------------------------------------------------------------------------
    def _on_command(self, msg: ValveCommand) -> None:
        rx_ns = time.time_ns()
        t_rx = rx_ns * 1e-9
        if not self.lockstep:
            self._answer_latency.add((rx_ns - time_to_ns(msg.sensor_stamp)) * 1e-9)
        try:
            with self._lock:
                u = self.driver.set_command(t_rx, list(msg.joint_names),
                                            np.asarray(msg.spool, dtype=float))
        except CommandInvalid as exc:
            reason = str(exc)
            self._throttle.log("reject:" + reason[:12], f"ValveCommand rejected: {reason}",
                               self._wall())
            u = None
        if not self.lockstep:
            return
        if self.t_ns is None or not self._started or time_to_ns(msg.sensor_stamp) != self.t_ns:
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
        with self._lock:
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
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
        self.pub_diag.publish(diagnostic_array(stamp, [status]))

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
