"""excavator_conformance: check a RUNNING valve driver against docs/driver_contract.md.

    excavator_conformance [--duration 3] [--joint-names boom arm bucket] [--rate-hz 500] ...

Run it against the driver alone: no hardware_interface (it refuses to start when another node
publishes ``/valve/command``). It subscribes to ``/valve/sensors``, publishes
``/valve/command`` itself, and checks, in this order:

1. ``discovery``: the driver publishes ``/valve/sensors`` and subscribes ``/valve/command``.
2. With no commands (the driver must publish from start-up), for ``--duration`` s:
   ``sensor_rate`` (stamp rate and receive rate within ``--rate-tolerance`` of ``--rate-hz``),
   ``stamps`` (strictly increasing, within ``--max-stamp-offset-s`` of this tool's clock),
   ``sequence`` (strictly increasing, lost fraction <= ``--max-loss``), ``fields`` (joint names
   = ``--joint-names``, one value per joint in every array), ``pressures`` (finite, in
   [0, supply + margin]). These are checked on every reading of the whole run.
3. ``motion``: neutral commands, then a gentle pulse (``--pulse-spool`` for ``--pulse-s`` on
   ``--pulse-joint``), then neutral: the joint's encoder counts must move.
4. ``neutral_on_stale_commands``: the opposite pulse, then NO further commands: the joint must
   stop moving (counts settle within ``--settle-band-counts``) within ``--settle-bound-s`` of
   the last command.
5. ``bad_command[...]``: NaN and inf spool, wrong sizes, unknown / duplicate / missing joint
   names: the driver keeps publishing sensors, and nothing moves.

Prints ``PASS``/``FAIL``/``INCONCLUSIVE`` per check with the figures or the reason; exits 0
only if every check passed, 1 if any check failed, 3 if none failed but some were inconclusive,
2 on a usage error. Ctrl-C sends a neutral command before exiting.

**Load.** The timing checks (``sensor_rate``, ``stamps``, ``sequence``, the stream of
``bad_command[...]``, the settle time of ``neutral_on_stale_commands``) cannot tell a slow
machine from a slow driver by themselves. While the check runs, a probe
(:mod:`excavator_control.tools.conformance_load`) measures this machine's scheduling (its own
2 ms timer's lateness and a busy-loop's share of a core), and the check reads what the driver
reports on ``/diagnostics`` (``late_ticks``, ``skipped_steps``, ``lockstep_timeouts``, ...)
and notes its own receive stalls. A timing check that fails while that evidence says the machine
could not keep real time is reported as ``INCONCLUSIVE: the machine could not run the check in
real time (evidence)``, not FAIL. Failures that load cannot cause (a joint still moving 1.5 s
after the last command, a joint moving on a bad command, a crashed publisher, wrong fields,
non-monotonic stamps or sequence numbers) stay FAIL.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from excavator_control.tools.conformance_checks import (
    FAIL,
    INCONCLUSIVE,
    PASS,
    CheckResult,
    Reading,
    fields_verdict,
    joint_counts,
    pressures_verdict,
    rate_verdict,
    sequence_verdict,
    stamps_verdict,
    verdict,
)

__all__ = ["FAIL", "INCONCLUSIVE", "PASS", "CheckResult", "ConformanceRun", "main", "parse_args"]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="excavator_conformance",
        description="Check a running valve driver against the driver contract "
        "(docs/driver_contract.md). Run it with the driver alone (no hardware_interface).",
    )
    ap.add_argument("--duration", type=float, default=3.0,
                    help="observation of the sensor stream without commands, s (default 3)")
    ap.add_argument("--joint-names", nargs="+", default=["boom", "arm", "bucket"],
                    help="the driver's joints (default: boom arm bucket)")
    ap.add_argument("--rate-hz", type=float, default=500.0, help="expected sensor rate, Hz")
    ap.add_argument("--rate-tolerance", type=float, default=0.10,
                    help="allowed relative deviation of the sensor rate (default 0.10)")
    ap.add_argument("--max-loss", type=float, default=0.10,
                    help="allowed fraction of readings lost (sequence gaps; default 0.10)")
    ap.add_argument("--max-stamp-offset-s", type=float, default=0.05,
                    help="bound on (receive time - stamp) at p95, s; also the bound on stamps "
                    "ahead of this tool's clock is 5 ms (default 0.05)")
    ap.add_argument("--supply-pressure-pa", type=float, default=18.0e6,
                    help="supply pressure, Pa (default 18e6 = 180 bar)")
    ap.add_argument("--pressure-margin-pa", type=float, default=2.0e6,
                    help="pressures may exceed supply by this (relief valve, noise), Pa")
    ap.add_argument("--pulse-joint", default=None,
                    help="joint for the motion pulses (default: the first)")
    ap.add_argument("--pulse-spool", type=float, default=0.1,
                    help="spool of the pulses, normalised (default 0.1)")
    ap.add_argument("--pulse-s", type=float, default=0.3, help="pulse length, s (default 0.3)")
    ap.add_argument("--min-motion-counts", type=int, default=3,
                    help="a pulse must move the joint by at least this many counts (default 3)")
    ap.add_argument("--settle-bound-s", type=float, default=0.5,
                    help="after commands stop the joint must settle within this, s (default 0.5)")
    ap.add_argument("--settle-band-counts", type=int, default=2,
                    help="settled = stays within this many counts of its final value (default 2)")
    ap.add_argument("--observe-s", type=float, default=1.5,
                    help="observation after the last command of the stale-command test, s")
    ap.add_argument("--discovery-timeout-s", type=float, default=10.0,
                    help="wait this long for the driver to appear, s (default 10)")
    ap.add_argument("--sensors-topic", default="/valve/sensors")
    ap.add_argument("--command-topic", default="/valve/command")
    # ROS arguments (--ros-args ...) are passed to rclpy and not parsed here.
    if argv is None:
        argv = sys.argv[1:]
    if "--ros-args" in argv:
        argv = argv[: argv.index("--ros-args")]
    a = ap.parse_args(argv)
    if a.pulse_joint is None:
        a.pulse_joint = a.joint_names[0]
    if a.pulse_joint not in a.joint_names:
        ap.error(f"--pulse-joint {a.pulse_joint!r} is not one of --joint-names {a.joint_names}")
    if len(set(a.joint_names)) != len(a.joint_names):
        ap.error(f"--joint-names must be distinct, got {a.joint_names}")
    for name in ("duration", "rate_hz", "pulse_s", "settle_bound_s", "observe_s"):
        if not getattr(a, name) > 0:
            ap.error(f"--{name.replace('_', '-')} must be > 0")
    if not 0 < abs(a.pulse_spool) <= 1:
        ap.error("--pulse-spool must be in (0, 1] in magnitude")
    return a


#: A pulse sends at least this many commands (lengthened on a slow stream) ...
MIN_PULSE_COMMANDS = 5
#: ... for at most this long, s.
PULSE_MAX_S = 3.0
#: neutral_on_stale_commands: observe at least this many readings after the last command...
MIN_STALE_READINGS = 30
#: ... but for at most this long (s), however slow the stream.
STALE_OBSERVE_MAX_S = 10.0


@dataclass
class _Mode:
    """What to publish on each reading: None = nothing; else a function -> (names, spool)."""

    make: Callable[[], tuple[list[str], list[float]]] | None = None
    sent: int = 0
    last_sent_ns: int = 0


class ConformanceRun:
    """The checks against one driver (see module docstring). ``run()`` -> list of results."""

    def __init__(self, a: argparse.Namespace, ros_args: list[str]) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        from excavator_control.node_kit.qos import COMMAND, SENSOR, STATUS
        from excavator_control.tools.conformance_load import LoadProbe
        from excavator_msgs.msg import SensorReading, ValveCommand

        self.a = a
        self._ValveCommand = ValveCommand
        self.context = rclpy.Context()
        kwargs: dict[str, Any] = {}
        try:
            from rclpy.signals import SignalHandlerOptions

            kwargs["signal_handler_options"] = SignalHandlerOptions.NO
        except ImportError:  # pragma: no cover
            pass
        rclpy.init(args=["excavator_conformance", *ros_args], context=self.context, **kwargs)
        self.node = rclpy.create_node("excavator_conformance", context=self.context,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.names = list(a.joint_names)
        self.j = self.names.index(a.pulse_joint)
        self.readings: list[Reading] = []
        self.mode = _Mode()
        self._last_sent_ns = 0  # when the last command was sent before the current mode
        self._pub: Any = None
        self._qos_cmd = COMMAND
        self.node.create_subscription(SensorReading, a.sensors_topic, self._on_reading, SENSOR)
        self.diag: list[tuple[float, dict[str, str]]] = []  # the driver's (rx, values)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, STATUS)
        self.results: list[CheckResult] = []
        self.probe = LoadProbe().start()
        self.t_start = time.monotonic()

    # -- plumbing ------------------------------------------------------------------------
    def now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def _on_reading(self, msg: Any) -> None:
        st = msg.header.stamp
        self.readings.append(Reading(
            rx_ns=self.now_ns(), stamp_ns=int(st.sec) * 1_000_000_000 + int(st.nanosec),
            sequence=int(msg.sequence), names=list(msg.joint_names),
            counts=list(msg.encoder_counts), p_a=list(msg.pressure_a_pa),
            p_b=list(msg.pressure_b_pa), rx_mono=time.monotonic(),
        ))
        if self.mode.make is not None and self._pub is not None:
            names, spool = self.mode.make()
            self._publish(names, spool, st)

    def _on_diag(self, msg: Any) -> None:
        for s in msg.status:
            if s.name.endswith("driver"):  # "<driver>: driver" (docs/driver_contract.md)
                self.diag.append((time.monotonic(), {kv.key: kv.value for kv in s.values}))
                del self.diag[:-200]

    def _publish(self, names: list[str], spool: list[float], sensor_stamp: Any = None) -> None:
        m = self._ValveCommand()
        m.header.stamp = self.node.get_clock().now().to_msg()
        if sensor_stamp is not None:
            m.sensor_stamp = sensor_stamp
        m.joint_names = names
        m.spool = [float(x) for x in spool]
        self._pub.publish(m)
        self.mode.sent += 1
        self.mode.last_sent_ns = self.now_ns()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(0.01, left))

    def spin_until(self, cond: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() >= end:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def command(self, spool: dict[str, float] | None) -> None:
        """From now on, answer each reading with this spool (joint -> value, others 0);
        ``None`` = publish nothing."""
        self._last_sent_ns = self.mode.last_sent_ns or self._last_sent_ns
        if spool is None:
            self.mode = _Mode()
            return
        u = [float(spool.get(n, 0.0)) for n in self.names]
        self.mode = _Mode(make=lambda: (self.names, u))

    def raw_command(self, make: Callable[[], tuple[list[str], list[float]]] | None) -> None:
        self._last_sent_ns = self.mode.last_sent_ns or self._last_sent_ns
        self.mode = _Mode(make=make)

    def add(self, name: str, passed: bool, detail: str,
            window: tuple[float, float] | None = None,
            inconclusive: bool = False) -> CheckResult:
        """Record a check. ``window`` (monotonic s) marks a failure that load could cause:
        it becomes INCONCLUSIVE if the evidence of that window says the machine was
        overloaded."""
        status = PASS if passed else (INCONCLUSIVE if inconclusive else FAIL)
        if status == FAIL and window is not None:
            reasons, summary = self.load_evidence(*window)
            if reasons:
                status = INCONCLUSIVE
                detail = ("inconclusive: the machine could not run the check in real time ("
                          + "; ".join(reasons) + f"; {summary}): " + detail)
            else:
                detail += f" [machine kept up: {summary}]"
        r = CheckResult(name, status == PASS, detail, status)
        self.results.append(r)
        print(r.line(), flush=True)
        return r

    def load_evidence(self, t0: float, t1: float) -> tuple[list[str], str]:
        """(reasons the machine was overloaded in ``t0..t1``, summary of the figures)."""
        from excavator_control.tools.conformance_load import driver_counter_increase, judge

        if self.diag:  # the driver's report covering t1 (diagnostics come at 1-2 Hz)
            self.spin_until(lambda: self.diag[-1][0] > t1, 1.2)
        e = self.probe.evidence(t0, t1)
        e.driver_counters = driver_counter_increase(self.diag, t0, t1)
        rs = [r for r in self.readings if t0 <= r.rx_mono <= t1]
        for r0, r1 in zip(rs, rs[1:], strict=False):
            rx_gap = r1.rx_mono - r0.rx_mono
            if rx_gap > 2 * (r1.stamp_ns - r0.stamp_ns) * 1e-9:
                e.rx_stall_s = max(e.rx_stall_s, rx_gap)
        return judge(e), e.summary()

    def since(self, i0: int) -> list[Reading]:
        return self.readings[i0:]

    def safe_stop(self) -> None:
        """Neutral command (if we ever published), acknowledged, then tear down."""
        from rclpy.duration import Duration

        self.probe.stop()
        self.mode = _Mode()
        if self._pub is not None:
            try:
                self._publish(self.names, [0.0] * len(self.names))
                self._pub.wait_for_all_acked(Duration(seconds=0.3))
            except Exception:  # noqa: BLE001
                pass
        try:
            self.executor.shutdown(timeout_sec=0.5)
            self.node.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        import rclpy

        rclpy.try_shutdown(context=self.context)

    # -- the checks ----------------------------------------------------------------------
    def run(self) -> list[CheckResult]:
        a = self.a
        if not self.check_discovery():
            return self.results
        self._pub = self.node.create_publisher(self._ValveCommand, a.command_topic, self._qos_cmd)
        # let the driver's subscription match ours before anything depends on it
        self.spin_until(lambda: self._pub.get_subscription_count() >= 1, a.discovery_timeout_s)
        self.check_stream_without_commands()
        moved = self.check_motion()
        self.check_stale(moved)
        self.check_bad_commands()
        # the whole run: fields, pressures, stamps, sequence of every reading
        self.check_all_readings()
        if self.check_alone("alone"):
            self.add("alone", True, f"no other publisher of {a.command_topic} during the run")
        return self.results

    def check_discovery(self) -> bool:
        a = self.a
        ok = self.spin_until(lambda: self.node.count_publishers(a.sensors_topic) >= 1,
                             a.discovery_timeout_s)
        if not ok:
            self.add("discovery", False, f"no publisher of {a.sensors_topic} within "
                     f"{a.discovery_timeout_s:g} s (is the driver running, same ROS_DOMAIN_ID?)")
            return False
        ok = self.spin_until(lambda: self.node.count_subscribers(a.command_topic) >= 1,
                             a.discovery_timeout_s)
        if not ok:
            self.add("discovery", False, f"nobody subscribes to {a.command_topic}: the driver "
                     "must subscribe to the valve commands")
            return False
        ok = self.spin_until(lambda: len(self.readings) >= 2, a.discovery_timeout_s)
        if not ok:
            self.add("discovery", False, f"{a.sensors_topic} has a publisher but no reading "
                     f"arrived within {a.discovery_timeout_s:g} s (QoS mismatch? the contract "
                     "is best effort or reliable, volatile)")
            return False
        self.spin_for(1.0)  # let discovery of the rest of the graph settle
        if not self.check_alone("discovery"):
            return False
        info = self.node.get_publishers_info_by_topic(a.sensors_topic)
        qos = info[0].qos_profile if info else None
        qtxt = (f", QoS {qos.reliability.name.lower()}/{qos.durability.name.lower()}"
                f"/depth {qos.depth}" if qos is not None else "")
        who = info[0].node_name if info else ""
        who = f"node '{who}'" if who and not who.startswith("_NODE_NAME_UNKNOWN") else "a node"
        self.add("discovery", True, f"{who} publishes {a.sensors_topic}{qtxt} and subscribes "
                 f"{a.command_topic}")
        return True

    def check_alone(self, name: str) -> bool:
        """FAIL ``name`` if another node publishes the command topic (it would fight us)."""
        topic = self.a.command_topic
        others = self.node.count_publishers(topic) - (1 if self._pub is not None else 0)
        if others > 0:
            nodes = [i.node_name for i in self.node.get_publishers_info_by_topic(topic)
                     if self._pub is None or i.node_name != self.node.get_name()]
            self.add(name, False, f"{others} other node(s) publish {topic} ({nodes}; a "
                     "hardware_interface?): run the check against the driver alone")
            return False
        return True

    def check_stream_without_commands(self) -> None:
        a = self.a
        self.command(None)
        i0 = len(self.readings)
        t0 = time.monotonic()
        self.spin_for(a.duration)
        el = time.monotonic() - t0
        rs = self.since(i0)
        if len(rs) < 3:
            self.add("sensor_rate", False, f"only {len(rs)} readings in {el:.2f} s without "
                     "commands: the driver must publish sensors from start-up, commanded or not")
            return
        ok, detail = rate_verdict(rs, el, a.rate_hz, a.rate_tolerance)
        self.add("sensor_rate", ok, detail, window=(t0, t0 + el))

    def _joint_counts(self, rs: list[Reading], j: int | None = None) -> np.ndarray:
        return joint_counts(rs, self.names[self.j if j is None else j])

    def check_motion(self) -> bool:
        a = self.a
        jn = a.pulse_joint
        w0 = time.monotonic()
        self.command({})  # neutral
        self.spin_for(0.3)
        i0 = len(self.readings)
        self.spin_for(0.1)
        self.wait_readings(i0, 3)
        base = self._joint_counts(self.since(i0))
        if base.size == 0:
            self.add("motion", False, "no readings while commanding neutral",
                     window=(w0, time.monotonic()))
            return False
        b = float(np.median(base))
        self.command({jn: a.pulse_spool})
        i1 = len(self.readings)
        self.pulse()
        self.command({})
        i2 = len(self.readings)
        self.spin_for(1.0)
        self.wait_readings(i2, 5)
        c = self._joint_counts(self.since(i1))
        if c.size == 0:
            self.add("motion", False, "no readings during the pulse",
                     window=(w0, time.monotonic()))
            return False
        dev = c - b
        k = int(np.argmax(np.abs(dev)))
        moved = abs(dev[k]) >= a.min_motion_counts
        sign = "+" if dev[k] > 0 else "-"
        detail = (f"spool {a.pulse_spool:+g} on '{jn}' for {a.pulse_s:g} s moved it by "
                  f"{sign}{abs(dev[k]):.0f} counts (need >= {a.min_motion_counts})")
        if not moved:
            detail = ("the joint did not move: the driver ignores commands (names, topic, "
                      "QoS?) or the pulse is too gentle (--pulse-spool): " + detail)
        # a starved driver may integrate too little of the pulse: load can cause this one
        self.add("motion", moved, detail, window=(w0, time.monotonic()))
        return moved

    def check_stale(self, moved: bool) -> None:
        a = self.a
        jn = a.pulse_joint
        self.command({})
        self.spin_for(0.3)
        self.command({jn: -a.pulse_spool})
        i0 = len(self.readings)
        w0 = time.monotonic()
        self.pulse()
        self.command(None)  # stop publishing: the commands go stale
        t_stop = self._last_sent_ns
        i1 = len(self.readings)
        self.spin_for(a.observe_s)
        # a slow stream (a loaded machine) gets a longer look: at least MIN_STALE_READINGS
        # readings after the stop, for at most STALE_OBSERVE_MAX_S
        self.spin_until(lambda: len(self.readings) - i1 >= MIN_STALE_READINGS,
                        max(0.0, STALE_OBSERVE_MAX_S - a.observe_s))
        rs = self.since(i1)
        during = self._joint_counts(self.since(i0)[: i1 - i0])
        c = self._joint_counts(rs)
        stamps = np.asarray([r.stamp_ns for r in rs if jn in r.names], dtype=float)
        name = "neutral_on_stale_commands"
        if c.size < 5 or stamps.size != c.size:
            self.add(name, False, f"only {c.size} readings after the commands stopped")
            return
        tail = c[min(int(np.sum(stamps < stamps[-1] - 0.3e9)), max(0, c.size - 10)):]
        final = float(np.median(tail))
        band = a.settle_band_counts
        out = np.flatnonzero(np.abs(c - final) > band)
        settle_s = 0.0 if out.size == 0 else (stamps[out[-1]] - t_stop) * 1e-9
        settle_s = max(settle_s, 0.0)
        still = float(tail.max() - tail.min())
        rs_s = (stamps[-1] - stamps[0]) * 1e-9
        total = float(c[-1] - (during[-1] if during.size else c[0]))
        figures = (f"'{jn}' settled {settle_s:.3f} s after the last command (bound "
                   f"{a.settle_bound_s:g} s; band +/-{band} counts); moved {total:+.0f} counts "
                   f"after it; {still:.0f} counts over its last {tail.size} readings of "
                   f"{rs_s:.1f} s")
        if still > 2 * band:
            self.add(name, False, f"'{jn}' still moving {rs_s:.1f} s after the last "
                     f"command ({still:.0f} counts over its last {tail.size} readings): the "
                     "driver does not go "
                     f"neutral when commands stop: {figures}")
            return
        if settle_s > a.settle_bound_s:
            self.add(name, False, f"'{jn}' kept moving {settle_s:.3f} s > {a.settle_bound_s:g} s "
                     f"after the last command: {figures}", window=(w0, time.monotonic()))
            return
        if not moved:
            self.add(name, False, "inconclusive: the motion check failed, so a driver that "
                     f"holds its last command cannot be told from one that goes neutral: {figures}",
                     inconclusive=True)
            return
        self.add(name, True, figures)

    def pulse(self) -> None:
        """Keep the current pulse for ``--pulse-s``; on a slow stream (a loaded machine: one
        command per reading) until MIN_PULSE_COMMANDS have been sent, at most
        PULSE_MAX_S: the driver gets about as many commands as a short pulse at full rate."""
        self.spin_for(self.a.pulse_s)
        self.spin_until(lambda: self.mode.sent >= MIN_PULSE_COMMANDS,
                        max(0.0, PULSE_MAX_S - self.a.pulse_s))

    def wait_readings(self, i0: int, n: int, max_s: float = 3.0) -> None:
        """Spin until ``n`` readings arrived since index ``i0`` (at most ``max_s``)."""
        self.spin_until(lambda: len(self.readings) - i0 >= n, max_s)

    def settle_neutral(self, max_s: float = 2.0, window_s: float = 0.2) -> bool:
        """Command neutral until every joint stays within the settle band for ``window_s``
        (at most ``max_s``); True if it settled."""
        self.command({})
        end = time.monotonic() + max_s
        band = self.a.settle_band_counts
        while True:
            i0 = len(self.readings)
            self.spin_for(window_s)
            rs = self.since(i0)
            still = all(
                (c := self._joint_counts(rs, j)).size >= 5 and c.max() - c.min() <= band
                for j in range(len(self.names))
            )
            if still or time.monotonic() >= end:
                return still

    def check_bad_commands(self) -> None:
        n = list(self.names)
        k = len(n)
        unknown = n[:-1] + ["no_such_joint"]
        cases: list[tuple[str, list[str], list[float]]] = [
            ("nan", n, [float("nan")] * k),
            ("inf", n, [0.0] * (k - 1) + [float("inf")]),
            ("too_few_values", n, [0.0] * (k - 1)),
            ("too_many_values", n, [0.0] * (k + 1)),
            ("unknown_joint", unknown, [0.0] * k),
            ("duplicate_joint", [n[0]] * k, [0.0] * k),
            ("empty", [], []),
            ("missing_joint", n[:-1], [0.0] * (k - 1)),
        ]
        min_rate = 0.5 * self.a.rate_hz * (1 - self.a.rate_tolerance)
        band = self.a.settle_band_counts
        for label, names, spool in cases:
            at_rest = self.settle_neutral()
            i0 = len(self.readings)
            base = [self._joint_counts(self.since(i0 - 20), j) for j in range(k)]
            def make(
                names: list[str] = names, spool: list[float] = spool
            ) -> tuple[list[str], list[float]]:
                return names, spool

            self.raw_command(make)
            t0 = time.monotonic()
            self.spin_for(0.25)
            self.command({})
            self.spin_for(0.1)
            el = time.monotonic() - t0
            sent = self.mode.sent
            rs = self.since(i0)
            alive = self.node.count_publishers(self.a.sensors_topic) >= 1
            # the driver's progress by its sequence numbers (this tool may lag, not the driver)
            rate = (rs[-1].sequence - self.readings[i0 - 1].sequence) / el if rs else 0.0
            moves = []
            for j in range(k):
                c = self._joint_counts(rs, j)
                b = base[j]
                if c.size and b.size:
                    moves.append(float(np.max(np.abs(c - np.median(b)))))
            worst = max(moves) if moves else float("nan")
            moved = at_rest and bool(moves) and worst > band + 1
            ok = alive and rate >= min_rate and not moved
            detail = (f"{sent} commands ({label}: names {names}, spool {spool}); sensors "
                      f"continued at {rate:.0f}/s, max joint motion {worst:.0f} counts")
            if not at_rest:
                detail += " (not judged: the arm was still moving before the bad commands)"
            if not alive:
                detail = "the driver's sensor publisher disappeared (crashed?): " + detail
            elif moved:
                detail = "a joint moved on a bad command: " + detail
            elif rate < min_rate:
                detail = "the sensor stream stalled: " + detail
            # only a stalled stream can be the machine's fault; a crash or a motion cannot
            sensitive = alive and not moved
            self.add(f"bad_command[{label}]", ok, detail,
                     window=(t0, t0 + el) if sensitive else None)

    def check_all_readings(self) -> None:
        a, rs = self.a, self.readings
        whole_run = (self.t_start, time.monotonic())
        self.add("fields", *fields_verdict(rs, self.names))
        self.add("pressures", *pressures_verdict(rs, a.supply_pressure_pa, a.pressure_margin_pa))
        ok, detail, load_may_cause = stamps_verdict(rs, a.max_stamp_offset_s)
        self.add("stamps", ok, detail, window=whole_run if load_may_cause else None)
        ok, detail, load_may_cause = sequence_verdict(rs, a.max_loss)
        self.add("sequence", ok, detail, window=whole_run if load_may_cause else None)


def main(argv: list[str] | None = None) -> int:
    """Console script ``excavator_conformance``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    a = parse_args(argv)
    print(f"excavator_conformance: driver on {a.sensors_topic} / {a.command_topic}, joints "
          f"{a.joint_names}, expected {a.rate_hz:g} Hz", flush=True)
    run: ConformanceRun | None = None
    try:
        run = ConformanceRun(a, ros_args)
        results = run.run()
    except KeyboardInterrupt:
        print("excavator_conformance: interrupted", file=sys.stderr)
        return 1
    finally:
        if run is not None:
            run.safe_stop()
    if run is not None and results:
        e = run.probe.evidence(run.t_start, time.monotonic())
        print(f"machine during the run: {e.summary()}", flush=True)
    code, line = verdict(results)
    print(line, flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
