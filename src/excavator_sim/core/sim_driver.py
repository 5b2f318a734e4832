"""The simulated valve driver's ROS-free part: its parameters, command checks and timeout.

:class:`SimDriver` validates a ValveCommand, holds it with its receive time (decaying after
``command_decay_after_s``, neutral after ``command_timeout_s``), enforces the machine's joint
speed limits (overspeed protection) and steps the plant; ``excavator_sim.nodes.valve_sim`` is
the node around it (topics, time modes, diagnostics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from excavator_control.core.errors import ExcavatorError

from .plant import Plant, PlantState
from .sensors import SensorModel

__all__ = ["TIME_MODES", "CommandInvalid", "SimDriver", "ValveSimParams"]

TIME_MODES = ("realtime", "lockstep")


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


class CommandInvalid(ExcavatorError):
    """A ValveCommand was refused; ``str()`` is the reason (a run-time rejection of one
    message: the node logs it and goes on)."""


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
        self._order_cache: dict[tuple[str, ...], NDArray[np.intp] | str] = {}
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

    def _name_order(self, names: list[str]) -> NDArray[np.intp] | str:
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
