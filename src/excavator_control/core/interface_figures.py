"""The hardware_interface node's book-keeping, ROS-free: receipts of readings and torque
commands (counts, gaps, rates) and the three statuses it publishes on /diagnostics.

The node (``nodes/hardware_interface.py``) calls these from its callbacks; the statuses are
plain ``(name, level, message, values)`` tuples (levels ``OK``/``WARN``/``ERROR`` as ints, as
``diagnostic_msgs/DiagnosticStatus`` numbers them), so they can be tested without ROS.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .stats import RateMeter, StatsWindow

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from .hardware import HardwareCore, HardwareParams
    from .safety import LoopMonitor

__all__ = ["ERROR", "OK", "WARN", "InterfaceFigures", "Status"]

OK, WARN, ERROR = 0, 1, 2

#: one /diagnostics status: (name, level, message, values)
Status = tuple[str, int, str, dict[str, Any]]

#: command gaps counted above these, ms (what a shorter watchdog would have tripped on)
GAP_THRESHOLDS_MS = (10, 20, 50)


class InterfaceFigures:
    """Counters and timing windows of one hardware_interface node (wall-clock receipts)."""

    def __init__(self) -> None:
        self.counters = {
            "readings": 0,
            "readings_rejected": 0,
            "reading_gaps": 0,
            "duplicate_readings": 0,
            "torque_commands": 0,
            "neutral_keepalives": 0,
            "monitor_trips": 0,
            "publish_failures": 0,  # writes the middleware refused (node_kit/publish.py)
            "unmatched_endpoints": 0,  # listed in the graph, not matched (node_kit/matching.py)
        }
        self.last_reading_reject = ""
        #: sequence of the last accepted reading (None: none yet)
        self.last_seq: int | None = None
        #: wall time of the last reading received (accepted or a duplicate), s
        self.last_reading_wall: float | None = None
        #: whether any reading was accepted since start (a timeout is an error only then)
        self.had_readings = False
        #: node clock - the last reading's stamp, s (realtime only)
        self.stamp_offset_s = float("nan")
        self._rate = RateMeter(window_s=2.0)
        #: gaps between receipts of valid torque commands (what the watchdog sees), s: the
        #: last 4000 (~20 s at 200 Hz) and the counts above GAP_THRESHOLDS_MS since start
        self._cmd_gaps = StatsWindow(4000)
        self._cmd_rx_wall: float | None = None
        self.gaps_over = dict.fromkeys(GAP_THRESHOLDS_MS, 0)
        #: the longest hot-path publish (valve command, joint state) since start, s, and how
        #: many took over 5 ms: a DDS write that blocks (a reliable reader that does not
        #: acknowledge, a peer that died) holds the whole loop
        self.publish_max_s = 0.0
        self.publishes_over_5ms = 0

    # -- receipts ------------------------------------------------------------------------
    def reading_rejected(self, reason: str) -> None:
        self.counters["readings_rejected"] += 1
        self.last_reading_reject = reason

    def duplicate_reading(self, wall_s: float) -> None:
        self.counters["duplicate_readings"] += 1
        self.last_reading_wall = wall_s

    def reading_accepted(self, wall_s: float, sequence: int) -> None:
        self.counters["readings"] += 1
        self._rate.tick(wall_s)
        if self.last_seq is not None and sequence > self.last_seq + 1:
            self.counters["reading_gaps"] += sequence - self.last_seq - 1
        self.last_seq = sequence
        self.last_reading_wall = wall_s
        self.had_readings = True

    def published(self, seconds: float) -> None:
        """One hot-path publish took ``seconds`` (thread wall time around the call)."""
        if seconds > self.publish_max_s:
            self.publish_max_s = seconds
        if seconds > 0.005:
            self.publishes_over_5ms += 1

    def command_accepted(self, wall_s: float) -> None:
        """A valid torque command arrived: its gap to the previous one is counted."""
        if self._cmd_rx_wall is not None:
            gap = wall_s - self._cmd_rx_wall
            self._cmd_gaps.add(gap)
            for ms in self.gaps_over:
                if gap > ms * 1e-3:
                    self.gaps_over[ms] += 1
        self._cmd_rx_wall = wall_s

    # -- /diagnostics --------------------------------------------------------------------
    def statuses(
        self,
        wall_s: float,
        now_s: float,
        core: HardwareCore,
        monitor: LoopMonitor,
        *,
        stale: bool,
        last_spool: Sequence[float],
        lockstep_counters: Mapping[str, int] | None,
    ) -> list[Status]:
        """The watchdog, sensors and commands statuses at ``now_s`` (the core's time base);
        ``lockstep_counters`` is None in real time."""
        hp: HardwareParams = core.p
        age = core.command_age(now_s)
        hold = core.hold_after_command_s
        wvals = {
            "command_age_s": -1.0 if age is None else age,
            "watchdog_timeout_s": hp.watchdog_timeout_s,
            "watchdog_latch_s": hp.watchdog_latch_s,
            "holding": core.holding,
            "neutral_after_command_s": -1.0 if hold is None else hold,
            "watchdog_holds": core.counters["watchdog_holds"],
            "watchdog_trips": core.counters["watchdog_trips"],
            "monitor_trips": self.counters["monitor_trips"],
        }
        if core.fault:
            wd: Status = ("hardware_interface: watchdog", ERROR, core.fault, wvals)
        elif core.holding:
            wd = ("hardware_interface: watchdog", WARN,
                  f"holding neutral: no valid torque command for "
                  f"{-1.0 if age is None else age:.3f} s (latch after "
                  f"{hp.watchdog_latch_s:.3f} s)", wvals)
        else:
            msg = "no torque command yet: neutral" if age is None else "commands fresh"
            wd = ("hardware_interface: watchdog", OK, msg, wvals)
        if stale:
            level = ERROR if self.had_readings else WARN
            smsg = "sensor timeout: spool neutral" if self.had_readings else "no SensorReading yet"
        else:
            level, smsg = OK, "ok"
        svals = {
            "reading_rate_hz": self._rate.rate(wall_s),
            "readings": self.counters["readings"],
            "last_sequence": -1 if self.last_seq is None else self.last_seq,
            "reading_gaps": self.counters["reading_gaps"],
            "readings_rejected": self.counters["readings_rejected"],
            "last_reading_reject": self.last_reading_reject,
            "duplicate_readings": self.counters["duplicate_readings"],
            "stamp_offset_s": self.stamp_offset_s,
            "last_reading_wall_age_s": (
                -1.0 if self.last_reading_wall is None else wall_s - self.last_reading_wall
            ),
            "sensor_timeouts": core.counters["sensor_timeouts"],
            "sensor_timeout_s": hp.sensor_timeout_s,
            "implausible_readings": monitor.counters["implausible"],
            "stale_stamps": monitor.counters["stale_stamps"],
        }
        sens: Status = ("hardware_interface: sensors", level, smsg, svals)
        cvals: dict[str, Any] = {
            "mode": "realtime" if lockstep_counters is None else "lockstep",
            "spool": [float(v) for v in last_spool],
            "torque_commands": self.counters["torque_commands"],
            "torque_rejected": core.counters["rejected"],
            "last_reject_reason": core.last_reject_reason,
            "torque_saturated": core.counters["saturated"],
            "soft_limited": core.counters["soft_limited"],
            "speed_governed": core.counters["speed_governed"],
            "neutral_keepalives": self.counters["neutral_keepalives"],
            "publish_failures": self.counters["publish_failures"],
            "unmatched_endpoints": self.counters["unmatched_endpoints"],
        }
        g50, g99, gmax = self._cmd_gaps.stats()
        cvals.update(
            command_gap_p50_s=g50,
            command_gap_p99_s=g99,
            command_gap_max_s=gmax,
            **{f"command_gaps_over_{ms}ms": n for ms, n in self.gaps_over.items()},
            publish_max_s=self.publish_max_s,
            publishes_over_5ms=self.publishes_over_5ms,
        )
        if lockstep_counters is not None:
            cvals.update(lockstep_counters)
        clevel = WARN if core.last_reject_reason and core.counters["rejected"] else OK
        cmsg = f"last rejected: {core.last_reject_reason}" if clevel == WARN else "ok"
        cmds: Status = ("hardware_interface: commands", clevel, cmsg, cvals)
        return [wd, sens, cmds]
