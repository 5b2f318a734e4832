"""recorder: records topics of the graph into a rosbag2 MCAP bag directory.

``recorder --ros-args --params-file config/recorder.yaml [-p session:=run1]`` writes
``<bag_dir>/<session>/metadata.yaml`` and ``<session>_0.mcap`` (``_1``, ... when split).

- Subscriptions are raw (serialized bytes are written untouched: no deserialisation cost) with
  QoS matched to what the publishers offer (reliable only if every publisher is reliable,
  transient local only if every publisher is); the offered QoS goes into the metadata.
- Recording starts with the session: every configured topic that names its type
  (``"/osc/tracking excavator_msgs/msg/TaskSpaceTracking reliable"``, see :class:`TopicSpec`)
  is subscribed at start-up, before any publisher exists, with the configured reliability
  (volatile), so the first message a publisher sends after matching is recorded. Graph
  discovery (``discovery_period_s``) only adds what is new: configured topics given without a
  type, or every topic when ``topics`` is empty; it re-subscribes a configured topic only if
  its publishers cannot match the configured QoS (a reliable subscription and a best-effort
  publisher). A topic enters the bag (channel, offered QoS from the publishers) with its first
  message or when discovery sees its publishers.
- ``/recorder/status`` (``diagnostic_msgs/DiagnosticArray``, reliable, transient local, depth
  1): one status per configured/subscribed topic, ``name`` = the topic, ``message`` =
  ``"recording"`` (level OK) once the subscription has matched at least one publisher, else
  ``"waiting for a publisher"`` (WARN); values ``type`` and ``messages``. Published when a
  state changes (checked every 0.1 s of wall time) and every ``status_period_s``, and written
  into the bag too (the analysis compares when a topic's recording began with when a goal was
  accepted). Tools that
  start a goal (``excavator_goal --wait-recorder``, ``excavator_main_job``) wait for
  ``"recording"`` on the goal's topics before sending it, and for the controller's
  ``osc_controller: readers`` diagnostics to list this node: "recording" is this reader's
  match only, DDS matches the publisher's side separately (node_kit/matching.py).
- Message definitions (from ``share/<pkg>/msg`` via the ament index) and type hashes are
  embedded, so the bag decodes without our packages.
- Stamps are receive times on the node clock (sim time with ``use_sim_time``).
- File I/O runs in a writer thread (:class:`BagThread`): the subscription callbacks only
  stamp and queue the bytes, so a slow disk (a file split or a ``metadata.yaml`` rewrite
  fsyncs; on a loaded machine one has taken 0.4 s) never keeps the executor from draining the
  subscriptions' ``queue_depth`` buffers.
- SIGINT/SIGTERM finalise the bag (summary, index, metadata). After SIGKILL the ``.mcap`` is
  readable up to its last chunk (chunks are written when ``chunk_size_kb`` full or
  ``chunk_max_age_s`` old) and ``metadata.yaml`` is the one of the last status period; run
  ``excavator_bag_repair <bag>``.
"""

# ruff: noqa: E402 - the stop-signal handlers are installed before the slow imports
from __future__ import annotations

# SIGINT/SIGTERM at any moment after start must leave a valid bag: when run as a program, the
# signals are caught before the (slow) imports below; a stop that comes before the bag exists
# is acted on as soon as it does (main() creates the bag, then finalises it at once).
import os as _os
import signal as _signal
import sys as _sys

_STOP_SIGNALS: list[int] = []


def _on_stop_signal(signum: int, _frame: object) -> None:
    _STOP_SIGNALS.append(signum)


def install_stop_handlers() -> None:
    """Record SIGINT/SIGTERM (acted on once the bag exists) instead of dying."""
    for sig in (_signal.SIGINT, _signal.SIGTERM):
        _signal.signal(sig, _on_stop_signal)


if __name__ == "__main__" or _os.path.basename(_sys.argv[0]) == "recorder":
    install_stop_handlers()
    # (a signal before this line, while the interpreter itself starts, kills it: no bag yet)
    print(
        "[recorder] starting: SIGINT/SIGTERM from now on end the recording cleanly",
        file=_sys.stderr,
        flush=True,
    )

import sys
import time
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from excavator_control.core.bagfile import (
    BagWriter,
    DefinitionSource,
    MessageDefinitionError,
    TopicInfo,
    normalize_type,
)
from excavator_control.core.recorder_config import (
    DEFAULT_TOPICS,
    GOAL_TOPICS,
    STATUS_TOPIC,
    RecorderParams,
    TopicSpec,
    parse_topic_spec,
    throughput_line,
    topic_status,
)
from excavator_control.node_kit.common import (
    diagnostic_array,
    diagnostic_status,
    timer_callback,
)
from excavator_control.node_kit.qos import LATCHED, qos_to_bag_dict
from excavator_control.nodes.recorder_support import (
    BagThread,
    declare_dataclass_params,
    import_message_type,
    run_recorder,
    subscription_qos,
    type_hash_str,
)

__all__ = [
    "DEFAULT_TOPICS",
    "GOAL_TOPICS",
    "STATUS_TOPIC",
    "TopicSpec",
    "parse_topic_spec",
    "BagThread",
    "Recorder",
    "RecorderParams",
    "import_message_type",
    "main",
]

# --------------------------------------------------------------------------------------------
# Node
# --------------------------------------------------------------------------------------------


class _Topic:
    """What the recorder holds for one topic (executor thread only)."""

    def __init__(self, name: str, type_name: str, qos: QoSProfile) -> None:
        self.name = name
        self.type = type_name
        self.qos = qos
        self.sub: Any = None
        self.slot: int | None = None  # BagThread slot once the topic is in the bag


class Recorder(Node):
    """Records topics (serialized) into a rosbag2 MCAP bag; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("recorder", **kwargs)
        # parameters
        self.params = declare_dataclass_params(self, RecorderParams)
        p = self.params
        self._specs = p.topic_specs
        session = p.session or time.strftime("%Y%m%d-%H%M%S")
        # core objects
        self.bag_path = Path(p.bag_dir) / session
        self._defs = DefinitionSource()
        writer = BagWriter(
            self.bag_path,
            chunk_size_bytes=p.chunk_size_kb * 1024,
            # checked every 20 ms by the writer thread; 0.8 x leaves room for a slow disk
            chunk_max_age_s=0.8 * p.chunk_max_age_s,
            max_file_size_bytes=int(p.max_bag_size_mb * 1e6),
            max_file_duration_ns=int(p.max_bag_duration_s * 1e9),
            custom_data={"recorder": "excavator_osc", "session": session},
        ).open()
        self._bag = BagThread(writer, metadata_period_s=p.status_period_s)
        self._closed = False
        self._topics: dict[str, _Topic] = {}
        self._failed: set[str] = set()
        self._last_counts: dict[str, int] = {}
        self._last_status = (time.monotonic(), time.process_time())
        self._status_pub = self.create_publisher(DiagnosticArray, STATUS_TOPIC, LATCHED)
        self._published_state: dict[str, bool] | None = None
        self._status_slot: int | None = None
        self._next_status_pub = 0.0
        # recording starts with the session: every configured topic with a type, now
        for spec in self._specs.values():
            if spec.type:
                rel = (ReliabilityPolicy.RELIABLE if spec.reliability == "reliable"
                       else ReliabilityPolicy.BEST_EFFORT)
                qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=p.queue_depth,
                                 reliability=rel, durability=DurabilityPolicy.VOLATILE)
                self._subscribe(spec.name, spec.type, qos)
        # timers on wall time (with use_sim_time the node clock may not advance yet)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(p.discovery_period_s, timer_callback(self._discover), clock=steady)
        self.create_timer(0.2, timer_callback(self._check_writer), clock=steady)
        self.create_timer(p.status_period_s, timer_callback(self._status), clock=steady)
        self.create_timer(0.1, timer_callback(self._publish_status), clock=steady)
        self.get_logger().info(
            f"recording to {self.bag_path} "
            f"({'all topics' if not p.topics else f'{len(p.topics)} topics'}; "
            f"{sum(1 for t in self._topics.values() if t.sub is not None)} subscribed at start-up)"
        )
        self._discover()
        self._publish_status()

    # -- discovery
    def _wanted(self, topic: str) -> bool:
        if self.params.topics:
            return topic in self._specs
        return topic not in self.params.exclude_topics and topic != STATUS_TOPIC

    def _discover(self) -> None:
        if self._closed:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._failed or not self._wanted(topic):
                continue
            known = self._topics.get(topic)
            if known is not None and known.slot is not None and known.sub is not None:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue  # only subscribers so far: wait for a publisher (its QoS and type)
            if known is not None:
                self._publishers_found(known, infos)
                continue
            type_name = infos[0].topic_type or types[0]
            if len({i.topic_type for i in infos}) > 1 or len(types) > 1:
                self.get_logger().warning(
                    f"{topic}: several types {sorted(set(types))}; recording {type_name}"
                )
            qos = subscription_qos([i.qos_profile for i in infos], self.params.queue_depth)
            t = self._subscribe(topic, type_name, qos)
            if t is not None:
                self._add_to_bag(t, infos)

    def _publishers_found(self, t: _Topic, infos: list[Any]) -> None:
        """A pre-subscribed topic's publishers appeared: put it in the bag; re-subscribe if
        the configured QoS cannot match them."""
        offers = [i.qos_profile for i in infos]
        if t.qos.reliability == ReliabilityPolicy.RELIABLE and any(
            o.reliability != ReliabilityPolicy.RELIABLE for o in offers
        ):
            self.get_logger().warning(
                f"{t.name}: configured reliable but a publisher is best effort; "
                "re-subscribing best effort (fix the topics entry in the recorder config)"
            )
            if t.sub is not None:
                self.destroy_subscription(t.sub)
                t.sub = None
            t.qos = subscription_qos(offers, self.params.queue_depth)
            self._create_sub(t)
        if t.slot is None:
            self._add_to_bag(t, infos)

    def _subscribe(self, topic: str, type_name: str, qos: QoSProfile) -> _Topic | None:
        t = _Topic(topic, normalize_type(type_name), qos)
        if not self._create_sub(t):
            return None
        self._topics[topic] = t
        self.get_logger().info(
            f"subscribed {topic} [{t.type}] "
            f"({qos.reliability.name.lower()}, {qos.durability.name.lower()})"
        )
        return t

    def _create_sub(self, t: _Topic) -> bool:
        try:
            msg_cls = import_message_type(t.type)
        except (ImportError, AttributeError, ValueError) as exc:
            self._failed.add(t.name)
            self.get_logger().error(f"{t.name}: cannot import type {t.type} ({exc}); not recorded")
            return False
        write = self._bag.write
        now = self.get_clock().now

        def on_message(data: bytes) -> None:
            if t.slot is None:  # first message of a topic subscribed before its publishers
                self._add_to_bag(t, self.get_publishers_info_by_topic(t.name))
            write(t.slot, now().nanoseconds, data)  # type: ignore[arg-type]  # queued

        try:
            t.sub = self.create_subscription(msg_cls, t.name, on_message, t.qos, raw=True)
        except Exception as exc:  # noqa: BLE001 - e.g. type support library missing
            self._failed.add(t.name)
            self.get_logger().error(f"{t.name}: cannot subscribe ({exc}); not recorded")
            return False
        return True

    def _add_to_bag(self, t: _Topic, infos: list[Any]) -> None:
        """Register the topic with the bag (channel and metadata: the publishers' QoS)."""
        if t.slot is not None:
            return
        offered = [qos_to_bag_dict(i.qos_profile) for i in infos]
        if not offered:
            # a message came before the graph cache knew its publisher: the subscription's
            # QoS is the best knowledge there is
            offered = [qos_to_bag_dict(t.qos)]
        published_hash = type_hash_str(infos[0].topic_type_hash) if infos else ""
        try:
            info = self._defs.topic_info(t.name, t.type, offered)
            if published_hash and info.type_description_hash != published_hash:
                self.get_logger().warning(
                    f"{t.name}: publisher's type hash {published_hash} differs from the "
                    f"installed definition's {info.type_description_hash}; recording the "
                    "publisher's"
                )
                info.type_description_hash = published_hash
        except MessageDefinitionError as exc:
            self.get_logger().error(
                f"{t.name}: no message definition for {t.type} ({exc}); recorded without it"
            )
            info = TopicInfo(t.name, t.type, offered, published_hash, "", "ros2msg")
        t.slot = self._bag.add_topic(info)
        self.get_logger().info(f"recording {t.name} [{info.type}]")

    # -- status
    def recording_state(self) -> dict[str, bool]:
        """Topic -> True once its subscription has matched at least one publisher."""
        out = {name: False for name in self._specs}
        for name, t in self._topics.items():
            try:
                out[name] = t.sub is not None and t.sub.get_publisher_count() > 0
            except Exception:  # noqa: BLE001 - subscription being destroyed
                out[name] = False
        return out

    def _publish_status(self) -> None:
        if self._closed:
            return
        state = self.recording_state()
        mono = time.monotonic()
        if state == self._published_state and mono < self._next_status_pub:
            return
        self._published_state = state
        self._next_status_pub = mono + self.params.status_period_s
        counts = self._bag.counts
        arr = diagnostic_array(self.get_clock().now().to_msg(), [
            diagnostic_status(*topic_status(
                name, rec, name in self._failed,
                t.type if (t := self._topics.get(name)) is not None else self._specs[name].type,
                counts.get(name, 0), str(self.bag_path)), hardware_id="recorder")
            for name, rec in state.items()])
        self._status_pub.publish(arr)
        # ... and into the bag, so the analysis knows when each topic's recording began
        if self._status_slot is None:
            try:
                info = self._defs.topic_info(
                    STATUS_TOPIC,
                    "diagnostic_msgs/msg/DiagnosticArray",
                    [qos_to_bag_dict(self._status_pub.qos_profile)],
                )
            except MessageDefinitionError:
                info = TopicInfo(STATUS_TOPIC, "diagnostic_msgs/msg/DiagnosticArray")
            self._status_slot = self._bag.add_topic(info)
        stamp_ns = self.get_clock().now().nanoseconds
        self._bag.write(self._status_slot, stamp_ns, serialize_message(arr))

    # -- timers
    def _check_writer(self) -> None:
        if not self._closed:
            self._bag.check()  # a disk error stops the node (main() reports it)

    def _status(self) -> None:
        if self._closed:
            return
        t, cpu = time.monotonic(), time.process_time()
        dt = max(1e-9, t - self._last_status[0])
        cpu_pct = 100.0 * (cpu - self._last_status[1]) / dt
        self._last_status = (t, cpu)
        counts = self._bag.counts
        self.get_logger().info(
            throughput_line(counts, self._last_counts, dt, cpu_pct, self._bag.max_backlog))
        self._last_counts = counts

    # -- shutdown
    def close(self) -> None:
        """Finalise the bag (idempotent). Called on shutdown."""
        if self._closed:
            return
        self._closed = True
        for t in self._topics.values():
            if t.sub is not None:
                self.destroy_subscription(t.sub)
                t.sub = None
        self._bag.close()  # writes what is still queued, finalises the bag
        counts = self._bag.counts
        line = (
            f"closed {self.bag_path}: {sum(counts.values())} messages in "
            f"{len(self._bag.files)} file(s), {len(counts)} topics"
        )
        if self._bag.error is not None:
            print(
                f"[ERROR] [recorder]: writing {self.bag_path} failed: {self._bag.error!r}",
                file=sys.stderr,
                flush=True,
            )
        if self.context.ok():
            self.get_logger().info(line)
        else:  # after Ctrl-C the context is shut down: /rosout is gone, log to stderr
            print(f"[INFO] [recorder]: {line}", file=sys.stderr, flush=True)


def main(args: list[str] | None = None) -> int:
    """Console script ``recorder``: spin until SIGINT/SIGTERM, then finalise the bag
    (:func:`~excavator_control.nodes.recorder_support.run_recorder`; exit 0 either way)."""
    install_stop_handlers()
    return run_recorder(Recorder, args, _STOP_SIGNALS)


if __name__ == "__main__":
    sys.exit(main())
