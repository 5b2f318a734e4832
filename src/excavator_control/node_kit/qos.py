"""Named QoS profiles of the graph, and QoS <-> rosbag2 metadata conversion.

- :data:`SENSOR`: sensor streams (``/valve/sensors``, ``/joint_states``, ``/sim/true_state``):
  best effort, keep last 1, volatile. The newest sample is all that matters; a late one is
  worse than none.
- :data:`COMMAND`: commands (``/valve/command``, ``/joint_torque_command``): reliable, keep
  last 1, volatile. Only the newest command is valid; reliable so it is not silently dropped
  on a lossy link.
- :data:`LATCHED`: data a late joiner must still get (configuration, a fault latch): reliable,
  transient local, keep last 1.
- :data:`STATUS`: status and monitoring (``/osc/status``, ``/osc/tracking``, ``/diagnostics``):
  reliable, keep last 10, volatile.

Subscribers use the same profile as the publisher of the topic (a best-effort subscriber also
matches a reliable publisher).
"""

from __future__ import annotations

from typing import Any

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

__all__ = [
    "COMMAND",
    "LATCHED",
    "SENSOR",
    "STATUS",
    "qos_from_bag_dict",
    "qos_to_bag_dict",
]

SENSOR = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
COMMAND = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
STATUS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# rosbag2 writes "infinite" as this; DDS reports it in several ways (0, max int32 s, ...).
_INFINITE_NS = 9223372036854775807
_BAG_INFINITE = {"sec": 9223372036, "nsec": 854775807}


def _duration_to_bag(d: Duration) -> dict[str, int]:
    ns = int(d.nanoseconds)
    if ns <= 0 or ns >= _INFINITE_NS or ns >= 2147483647 * 10**9:
        return dict(_BAG_INFINITE)
    return {"sec": ns // 10**9, "nsec": ns % 10**9}


def _duration_from_bag(d: Any) -> Duration:
    if not isinstance(d, dict):
        return Duration(nanoseconds=0)
    sec, nsec = int(d.get("sec", 0)), int(d.get("nsec", 0))
    if (sec, nsec) == (_BAG_INFINITE["sec"], _BAG_INFINITE["nsec"]) or sec >= 2147483647:
        return Duration(nanoseconds=0)  # 0 = default = infinite in rclpy
    return Duration(seconds=sec, nanoseconds=nsec)


def _policy_name(value: Any) -> str:
    return str(getattr(value, "name", value)).lower()


def qos_to_bag_dict(profile: QoSProfile) -> dict[str, Any]:
    """An rclpy QoS profile as one rosbag2 (metadata v9) ``offered_qos_profiles`` entry."""
    return {
        "history": _policy_name(profile.history),
        "depth": int(profile.depth),
        "reliability": _policy_name(profile.reliability),
        "durability": _policy_name(profile.durability),
        "deadline": _duration_to_bag(profile.deadline),
        "lifespan": _duration_to_bag(profile.lifespan),
        "liveliness": _policy_name(profile.liveliness),
        "liveliness_lease_duration": _duration_to_bag(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def _enum(enum_cls: Any, name: Any, default: Any) -> Any:
    try:
        return enum_cls[str(name).upper()]
    except KeyError:
        return default


def qos_from_bag_dict(d: dict[str, Any]) -> QoSProfile:
    """A rosbag2 ``offered_qos_profiles`` entry as an rclpy QoS profile.

    Unknown or ``system_default`` policies fall back to reliable / volatile / keep-last.
    """
    history = _enum(HistoryPolicy, d.get("history", "keep_last"), HistoryPolicy.KEEP_LAST)
    if history not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL):
        history = HistoryPolicy.KEEP_LAST
    reliability = _enum(
        ReliabilityPolicy, d.get("reliability", "reliable"), ReliabilityPolicy.RELIABLE
    )
    if reliability not in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
        reliability = ReliabilityPolicy.RELIABLE
    durability = _enum(DurabilityPolicy, d.get("durability", "volatile"), DurabilityPolicy.VOLATILE)
    if durability not in (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL):
        durability = DurabilityPolicy.VOLATILE
    liveliness = _enum(
        LivelinessPolicy, d.get("liveliness", "automatic"), LivelinessPolicy.AUTOMATIC
    )
    if liveliness not in (LivelinessPolicy.AUTOMATIC, LivelinessPolicy.MANUAL_BY_TOPIC):
        liveliness = LivelinessPolicy.AUTOMATIC
    depth = max(1, int(d.get("depth", 10) or 10))
    return QoSProfile(
        history=history,
        depth=depth,
        reliability=reliability,
        durability=durability,
        deadline=_duration_from_bag(d.get("deadline")),
        lifespan=_duration_from_bag(d.get("lifespan")),
        liveliness=liveliness,
        liveliness_lease_duration=_duration_from_bag(d.get("liveliness_lease_duration")),
        avoid_ros_namespace_conventions=bool(d.get("avoid_ros_namespace_conventions", False)),
    )
