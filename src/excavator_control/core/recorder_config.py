"""Parameters of the ``recorder`` node and its topic list, ROS-free: the default topics of the
graph, the ``"TOPIC [TYPE [RELIABILITY]]"`` entries, the status topic, and its per-topic status.

The node (:mod:`excavator_control.nodes.recorder`, which re-exports these names) declares one
ROS parameter per field of :class:`RecorderParams`; tools that wait for the recording to start
(``excavator_goal --wait-recorder``, the main job) read :data:`GOAL_TOPICS` and
:data:`STATUS_TOPIC`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .bag_meta import BagError
from .bagfile import normalize_type

__all__ = [
    "DEFAULT_TOPICS",
    "GOAL_TOPICS",
    "RELIABILITIES",
    "STATUS_TOPIC",
    "RecorderParams",
    "TopicSpec",
    "parse_topic_spec",
    "throughput_line",
    "topic_status",
]

#: The topics of the graph (README "Running the graph", docs/bags.md) with their types and the
#: reliability their publishers offer, recorded by default (subscribed at start-up).
DEFAULT_TOPICS: tuple[str, ...] = (
    "/valve/command excavator_msgs/msg/ValveCommand reliable",
    "/valve/sensors excavator_msgs/msg/SensorReading best_effort",
    "/joint_states sensor_msgs/msg/JointState best_effort",
    "/joint_torque_command excavator_msgs/msg/JointTorqueCommand reliable",
    "/osc/tracking excavator_msgs/msg/TaskSpaceTracking reliable",
    "/osc/status excavator_msgs/msg/ControllerStatus reliable",
    "/sim/true_state excavator_msgs/msg/TrueState best_effort",
    "/diagnostics diagnostic_msgs/msg/DiagnosticArray reliable",
    "/clock rosgraph_msgs/msg/Clock best_effort",
    "/osc/follow_trajectory/_action/feedback "
    "excavator_msgs/action/FollowTrajectory_FeedbackMessage reliable",
    "/osc/follow_trajectory/_action/status action_msgs/msg/GoalStatusArray reliable",
)

#: The recorder's own status topic (see the module docstring).
STATUS_TOPIC = "/recorder/status"

#: Topics a goal's report is made of: a goal is sent only once these are "recording".
GOAL_TOPICS: tuple[str, ...] = (
    "/osc/tracking",
    "/osc/status",
    "/osc/follow_trajectory/_action/feedback",
    "/osc/follow_trajectory/_action/status",
)

RELIABILITIES = ("reliable", "best_effort")


@dataclass(frozen=True)
class TopicSpec:
    """One entry of the ``topics`` parameter: ``"TOPIC [TYPE [RELIABILITY]]"``.

    Attributes:
        name: absolute topic name.
        type: full type name (``pkg/msg/T``); "" = found by discovery (subscribed when its
            publishers appear).
        reliability: ``reliable`` or ``best_effort`` (default ``reliable``): the subscription's
            reliability before any publisher is known; must be what the publishers offer
            (a reliable subscription does not match a best-effort publisher).
    """

    name: str
    type: str = ""
    reliability: str = "reliable"


def parse_topic_spec(text: str) -> TopicSpec:
    """``"/t pkg/msg/T best_effort"`` -> :class:`TopicSpec`.

    Raises:
        ValueError: naming the entry and what is wrong.
    """
    parts = text.split()
    if not parts or len(parts) > 3:
        raise ValueError(f"topics entry {text!r}: expected 'TOPIC [TYPE [reliable|best_effort]]'")
    name = parts[0]
    if not name.startswith("/"):
        raise ValueError(f"topic names must be absolute ('/...'), got {name!r}")
    type_name = parts[1] if len(parts) > 1 else ""
    if type_name:
        try:
            type_name = normalize_type(type_name)
        except BagError as exc:
            raise ValueError(f"topics entry {text!r}: {exc}") from None
    rel = parts[2] if len(parts) > 2 else "reliable"
    if rel not in RELIABILITIES:
        raise ValueError(
            f"topics entry {text!r}: reliability must be one of {RELIABILITIES}, got {rel!r}"
        )
    return TopicSpec(name, type_name, rel)


@dataclass(frozen=True)
class RecorderParams:
    """Recorder parameters (ROS parameters of the same names).

    Attributes:
        topics: topics to record, each ``"TOPIC [TYPE [reliable|best_effort]]"``
            (:class:`TopicSpec`; with a type: subscribed at start-up); empty = every topic
            found (except ``exclude_topics``).
        exclude_topics: never recorded in auto-discovery mode.
        session: bag name; "" = local time ``YYYYmmdd-HHMMSS``.
        bag_dir: directory the bag directory is created in.
        discovery_period_s: graph discovery period, s.
        status_period_s: period of the status log line and of the metadata.yaml update, s.
        chunk_size_kb: an MCAP chunk is written when it reaches this size, KiB.
        chunk_max_age_s: ... or when its first message is this old, s (bounds what SIGKILL
            loses).
        max_bag_size_mb: start a new ``_N.mcap`` file past this size, MB (0 = no split).
        max_bag_duration_s: start a new file after this much recorded time, s (0 = no split).
        queue_depth: subscription history depth (local buffer while the recorder is busy).
        executor: ``events`` (rclpy's EventsExecutor, spun with a finite timeout: the
            cheaper per message) or ``single`` (``rclpy.spin`` on a SingleThreadedExecutor).
    """

    topics: tuple[str, ...] = DEFAULT_TOPICS
    exclude_topics: tuple[str, ...] = ("/parameter_events",)
    session: str = ""
    bag_dir: str = "bags"
    discovery_period_s: float = 1.0
    status_period_s: float = 10.0
    chunk_size_kb: int = 256
    chunk_max_age_s: float = 1.0
    max_bag_size_mb: float = 0.0
    max_bag_duration_s: float = 0.0
    queue_depth: int = 100
    executor: str = "events"

    def __post_init__(self) -> None:
        for name in ("discovery_period_s", "status_period_s", "chunk_max_age_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.chunk_size_kb < 1:
            raise ValueError(f"chunk_size_kb must be >= 1, got {self.chunk_size_kb}")
        if self.max_bag_size_mb < 0 or self.max_bag_duration_s < 0:
            raise ValueError("max_bag_size_mb and max_bag_duration_s must be >= 0")
        if self.queue_depth < 1:
            raise ValueError(f"queue_depth must be >= 1, got {self.queue_depth}")
        if self.executor not in ("events", "single"):
            raise ValueError(f"executor must be 'events' or 'single', got {self.executor!r}")
        specs = [parse_topic_spec(t) for t in self.topics]
        names = [sp.name for sp in specs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"topics: listed more than once: {dup}")
        for t in self.exclude_topics:
            if not t.startswith("/"):
                raise ValueError(f"topic names must be absolute ('/...'), got {t!r}")
        if "/" in self.session or self.session in (".", ".."):
            raise ValueError(f"session must be a plain directory name, got {self.session!r}")

    @property
    def topic_specs(self) -> dict[str, TopicSpec]:
        """``topics`` parsed, by topic name."""
        return {sp.name: sp for sp in (parse_topic_spec(t) for t in self.topics)}


def topic_status(
    name: str, recording: bool, failed: bool, type_name: str, messages: int, bag: str
) -> tuple[str, int, str, dict[str, Any]]:
    """``(name, level, message, values)`` of one topic on ``/recorder/status`` (level 0 OK when
    its subscription has matched a publisher, else 1 WARN)."""
    if recording:
        message = "recording"
    elif failed:
        message = "not recorded (see the recorder log)"
    else:
        message = "waiting for a publisher"
    values = {"type": type_name, "messages": messages, "bag": bag}
    return name, 0 if recording else 1, message, values


def throughput_line(
    counts: dict[str, int], last_counts: dict[str, int], dt_s: float, cpu_pct: float,
    backlog_max: int,
) -> str:  # fmt: skip
    """The recorder's periodic log line: messages per topic and their rates over ``dt_s``."""
    per = ", ".join(
        f"{k} {v} ({(v - last_counts.get(k, 0)) / dt_s:.0f}/s)" for k, v in counts.items()
    )
    return (
        f"{sum(counts.values())} messages, cpu {cpu_pct:.0f}%, writer backlog max "
        f"{backlog_max}: {per or 'no topics yet'}"
    )
