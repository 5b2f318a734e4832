"""replay: publishes a recorded bag's topics with their recorded timing.

``replay --ros-args --params-file config/replay.yaml -p bag:=bags/<session> [-p rate:=0.5]``

- Messages are published as the serialized bytes of the bag (``Publisher.publish(bytes)``),
  never decoded; each topic with the QoS its publishers offered when recorded
  (``offered_qos_profiles`` of ``metadata.yaml``).
- Timing: message ``i`` is published at ``start + (t_i - t_first) / rate``; the loop sleeps until
  shortly before (``spin_wait_s``) and busy-waits the rest. The scheduling error (actual
  publish time - due time) is measured and logged at the end (p50/p99/max).
- ``publish_clock``: publishes ``/clock`` (rosgraph_msgs/Clock) from bag time, before every
  message whose bag time is at least ``1/clock_rate_hz`` after the last ``/clock``, so nodes
  with ``use_sim_time`` follow the bag's time.
- ``topics`` filters, ``remap`` (``"from:=to"``) renames, ``start_offset_s`` skips the
  beginning, ``loop`` repeats. Exits when done unless ``loop``.
"""

from __future__ import annotations

import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile

from excavator_control.core.bagfile import BagError, BagMessage, BagReader
from excavator_control.node_kit.common import exit_at_start_up
from excavator_control.node_kit.qos import LATCHED, qos_from_bag_dict
from excavator_control.nodes.recorder import declare_dataclass_params, import_message_type

__all__ = ["Replay", "ReplayParams", "main"]


@dataclass(frozen=True)
class ReplayParams:
    """Replay parameters (ROS parameters of the same names).

    Attributes:
        bag: bag directory (``bags/<session>``) or a single ``.mcap`` file.
        rate: playback speed factor (> 0; 2.0 = twice as fast).
        loop: start again at the end (forever).
        topics: replay only these (empty = all).
        remap: ``"from:=to"`` topic renames.
        start_offset_s: skip the first this many seconds of the bag, s.
        publish_clock: publish ``/clock`` from bag time.
        clock_rate_hz: ``/clock`` is published at most this often in bag time, Hz.
        wait_for_subscribers_s: before starting, wait up to this long until every topic has a
            matched subscriber, s (0 = don't wait).
        start_delay_s: then wait this long (discovery of late joiners), s.
        spin_wait_s: busy-wait this long before each due time instead of sleeping, s.
        prefetch_messages: messages read ahead by the reader thread.
        realtime_priority: run the playback thread SCHED_FIFO at this priority (1-99; needs
            root or CAP_SYS_NICE; 0 = normal scheduling). Keeps the timing on a loaded machine.
    """

    bag: str = ""
    rate: float = 1.0
    loop: bool = False
    topics: tuple[str, ...] = ()
    remap: tuple[str, ...] = ()
    start_offset_s: float = 0.0
    publish_clock: bool = False
    clock_rate_hz: float = 200.0
    wait_for_subscribers_s: float = 0.0
    start_delay_s: float = 0.2
    spin_wait_s: float = 0.0005
    prefetch_messages: int = 5000
    realtime_priority: int = 0

    def __post_init__(self) -> None:
        if not self.bag:
            raise ValueError("bag must be set (path of a bag directory)")
        if not self.rate > 0:
            raise ValueError(f"rate must be > 0, got {self.rate}")
        if self.start_offset_s < 0:
            raise ValueError(f"start_offset_s must be >= 0, got {self.start_offset_s}")
        if not self.clock_rate_hz > 0:
            raise ValueError(f"clock_rate_hz must be > 0, got {self.clock_rate_hz}")
        for name in ("wait_for_subscribers_s", "start_delay_s", "spin_wait_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.realtime_priority <= 99:
            raise ValueError(f"realtime_priority must be in 0..99, got {self.realtime_priority}")
        if self.prefetch_messages < 1:
            raise ValueError(f"prefetch_messages must be >= 1, got {self.prefetch_messages}")
        for r in self.remap:
            src, sep, dst = r.partition(":=")
            if not sep or not src.startswith("/") or not dst.startswith("/"):
                raise ValueError(f"remap entries must be '/from:=/to', got {r!r}")

    def remap_table(self) -> dict[str, str]:
        return dict(r.split(":=", 1) for r in self.remap)


def _pick_qos(offers: list[dict[str, Any]]) -> QoSProfile:
    """The publisher QoS to replay with: the recorded one (the first if several)."""
    if not offers:
        return QoSProfile(depth=10)
    return qos_from_bag_dict(offers[0])


def _percentiles(values: list[float]) -> tuple[float, float, float]:
    if not values:
        return (0.0, 0.0, 0.0)
    v = sorted(values)
    p50 = v[len(v) // 2]
    p99 = v[min(len(v) - 1, int(0.99 * len(v)))]
    return p50, p99, v[-1]


class Replay(Node):
    """Publishes a bag's messages with recorded timing; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("replay", **kwargs)
        # parameters
        self.params = declare_dataclass_params(self, ReplayParams)
        p = self.params
        # core objects
        self.reader = BagReader(p.bag)
        remap = p.remap_table()
        wanted = set(p.topics) if p.topics else None
        self.errors_s: list[float] = []
        self.published = 0
        self.done = False
        # publishers
        self._pubs: dict[str, Any] = {}
        for name, info in self.reader.topics.items():
            if wanted is not None and name not in wanted:
                continue
            if p.publish_clock and name == "/clock":
                continue  # our own /clock replaces the recorded one
            try:
                msg_cls = import_message_type(info.type)
            except (ImportError, AttributeError, ValueError) as exc:
                self.get_logger().error(f"{name}: cannot import {info.type} ({exc}); skipped")
                continue
            out = remap.get(name, name)
            self._pubs[name] = self.create_publisher(
                msg_cls, out, _pick_qos(info.offered_qos_profiles)
            )
        if wanted is not None:
            for missing in sorted(wanted - set(self.reader.topics)):
                self.get_logger().warning(f"{missing}: not in the bag")
        self._clock_pub = None
        if p.publish_clock:
            from rosgraph_msgs.msg import Clock

            self._clock_msg = Clock()
            self._clock_pub = self.create_publisher(Clock, "/clock", LATCHED)
        self.get_logger().info(
            f"replaying {p.bag}: {len(self._pubs)} topics, {self.reader.message_count} "
            f"messages, {self.reader.duration_ns / 1e9:.1f} s, rate {p.rate}"
        )

    # -- reading (background thread, batches)
    def _batches(self, stop: threading.Event) -> Iterator[list[BagMessage]]:
        """Messages in batches, read ahead by a thread so parsing never delays a publish."""
        p = self.params
        start_ns = None
        if p.start_offset_s > 0:
            start_ns = self.reader.start_ns + int(p.start_offset_s * 1e9)
        q: queue.Queue[list[BagMessage] | None | BaseException] = queue.Queue(
            maxsize=max(2, p.prefetch_messages // 250)
        )

        def produce() -> None:
            try:
                batch: list[BagMessage] = []
                for m in self.reader.messages(topics=list(self._pubs), start_ns=start_ns):
                    batch.append(m)
                    if len(batch) >= 250:
                        while not stop.is_set():
                            try:
                                q.put(batch, timeout=0.1)
                                break
                            except queue.Full:
                                continue
                        if stop.is_set():
                            return
                        batch = []
                q.put(batch)
                q.put(None)
            except BaseException as exc:  # noqa: BLE001 - handed to the consumer
                q.put(exc)

        th = threading.Thread(target=produce, name="replay-reader", daemon=True)
        th.start()
        while True:
            item = q.get()
            if item is None:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    # -- playback
    def _wait_for_subscribers(self) -> None:
        p = self.params
        if p.wait_for_subscribers_s <= 0:
            return
        deadline = time.monotonic() + p.wait_for_subscribers_s
        pubs = list(self._pubs.values())
        if self._clock_pub is not None:
            pubs.append(self._clock_pub)
        while time.monotonic() < deadline and self.context.ok():
            if all(pub.get_subscription_count() > 0 for pub in pubs):
                return
            time.sleep(0.01)
        waiting = [pub.topic_name for pub in pubs if pub.get_subscription_count() == 0]
        if waiting:
            self.get_logger().warning(f"no subscribers yet on {waiting}; starting anyway")

    def _set_realtime(self, priority: int) -> bool:
        if priority <= 0:
            return False
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (PermissionError, OSError, AttributeError) as exc:
            self.get_logger().warning(f"realtime_priority {priority} not granted ({exc})")
            return False
        return True

    def play(self) -> None:
        """Publish the whole bag (repeatedly if ``loop``); returns when done or shut down."""
        p = self.params
        self._wait_for_subscribers()
        end = time.monotonic() + p.start_delay_s
        while time.monotonic() < end and self.context.ok():
            time.sleep(0.01)
        sys.setswitchinterval(0.0005)  # the reader thread must not hold the GIL for long
        realtime = self._set_realtime(p.realtime_priority)
        try:
            while self.context.ok():
                self._play_once()
                if not p.loop:
                    break
        finally:
            if realtime:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        self.done = True
        p50, p99, mx = _percentiles([abs(e) for e in self.errors_s])
        if self.context.ok():
            self.get_logger().info(
                f"published {self.published} messages; scheduling error p50 {p50 * 1e6:.0f} us, "
                f"p99 {p99 * 1e6:.0f} us, max {mx * 1e6:.0f} us"
            )

    def _play_once(self) -> None:
        p = self.params
        rate = p.rate
        spin = p.spin_wait_s
        clock_period_ns = int(1e9 / p.clock_rate_hz)
        pubs = self._pubs
        clock_pub = self._clock_pub
        ok = self.context.ok
        perf = time.perf_counter
        stop = threading.Event()
        t_first: int | None = None
        wall0 = 0.0
        last_clock = -(1 << 62)
        errors = self.errors_s
        try:
            for batch in self._batches(stop):
                for m in batch:
                    if t_first is None:
                        t_first = m.timestamp_ns
                        wall0 = perf()
                    due = wall0 + (m.timestamp_ns - t_first) / 1e9 / rate
                    while True:
                        remaining = due - perf()
                        if remaining <= spin:
                            break
                        if not ok():
                            return
                        time.sleep(min(remaining - spin, 0.05))
                    while perf() < due:
                        pass
                    if clock_pub is not None and m.timestamp_ns - last_clock >= clock_period_ns:
                        last_clock = m.timestamp_ns
                        c = self._clock_msg.clock
                        c.sec, c.nanosec = divmod(m.timestamp_ns, 1_000_000_000)
                        clock_pub.publish(self._clock_msg)
                    errors.append(perf() - due)
                    pubs[m.topic].publish(m.data)
                    self.published += 1
        finally:
            stop.set()


def main(args: list[str] | None = None) -> int:
    """Console script ``replay``: publish the bag, then exit (unless ``loop``)."""
    try:
        from excavator_control.node_kit.params import check_params_files

        check_params_files(args if args is not None else sys.argv)  # no FIFO for rcl to block on
        rclpy.init(args=args if args is not None else sys.argv)
    except Exception as exc:  # noqa: BLE001 - e.g. a params file rcl cannot parse
        print(f"replay: cannot initialise ROS: {exc}", file=sys.stderr)
        return 1
    node: Replay | None = None
    rc = 0
    try:
        node = Replay()
        node.play()
        # let reliable messages in flight reach their subscribers before the publishers go
        end = time.monotonic() + 0.5
        while time.monotonic() < end and node.context.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, BagError, OSError) as exc:  # BagError names the file
        print(str(exc) if str(exc).startswith("replay:") else f"replay: {exc}", file=sys.stderr)
        if node is None:  # the constructor failed: no teardown (node_kit/common.py)
            exit_at_start_up(1)
        rc = 1
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
