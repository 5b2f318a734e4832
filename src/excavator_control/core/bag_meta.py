"""rosbag2 ``metadata.yaml`` (version 9) and topic descriptions. ROS-free.

Ours because no library writes it: ``rosbags`` reads ``metadata.yaml`` (its writer writes one
only for the bags rosbags itself creates, at close), but a recorder that must stay readable
after SIGKILL rewrites it while the bag grows (atomically: temp file + rename), and
:func:`~excavator_control.core.bag_repair.repair_bag` regenerates it from what a truncated file
still holds. The layout follows rosbag2 (Kilted, version 9): ``offered_qos_profiles`` as a list
of mappings with policy names, durations as ``{sec, nsec}`` (rosbag2's "infinite" when unset),
``type_description_hash`` (RIHS01), ``custom_data``, ``ros_distro``; older files (QoS as a
YAML string with integer enums) are read too.

Times are integer nanoseconds throughout.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import ExcavatorError

__all__ = [
    "INFINITE_TIME",
    "METADATA_VERSION",
    "BagError",
    "FileStats",
    "TopicInfo",
    "default_qos_dict",
    "dump_metadata",
    "load_metadata",
    "normalize_qos",
    "write_yaml_atomic",
]

METADATA_VERSION = 9
#: rosbag2's "infinite" duration, as written in metadata.yaml.
INFINITE_TIME = {"sec": 9223372036, "nsec": 854775807}


class BagError(ExcavatorError):
    """A bag directory or MCAP file is missing, malformed or used wrongly; the message names
    the file."""


def default_qos_dict(
    *,
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 10,
) -> dict[str, Any]:
    """One offered-QoS entry in rosbag2 v9 form (durations unset = rosbag2's infinite)."""
    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": dict(INFINITE_TIME),
        "lifespan": dict(INFINITE_TIME),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(INFINITE_TIME),
        "avoid_ros_namespace_conventions": False,
    }


_QOS_ENUMS = {
    "history": ["system_default", "keep_last", "keep_all", "unknown"],
    "reliability": ["system_default", "reliable", "best_effort", "unknown", "best_available"],
    "durability": ["system_default", "transient_local", "volatile", "unknown", "best_available"],
    "liveliness": [
        "system_default",
        "automatic",
        "manual_by_node",
        "manual_by_topic",
        "unknown",
        "best_available",
    ],
}


def normalize_qos(profiles: Any) -> list[dict[str, Any]]:
    """Offered QoS from metadata (v9 list, or the older YAML string with integer enums)."""
    if not profiles:
        return []
    if isinstance(profiles, str):
        try:
            profiles = yaml.safe_load(profiles)
        except yaml.YAMLError as exc:
            raise BagError(f"offered_qos_profiles is not valid YAML: {exc}") from exc
        if not profiles:
            return []
    if not isinstance(profiles, list):
        raise BagError(f"offered_qos_profiles must be a list, got {type(profiles).__name__}")
    out = []
    for prof in profiles:
        if not isinstance(prof, Mapping):
            raise BagError(f"offered_qos_profiles entry must be a mapping, got {prof!r}")
        d = default_qos_dict()
        for key, value in prof.items():
            if key in _QOS_ENUMS and isinstance(value, int) and not isinstance(value, bool):
                names = _QOS_ENUMS[key]
                value = names[value] if 0 <= value < len(names) else "unknown"
            elif key in _QOS_ENUMS and isinstance(value, str):
                value = value.lower()
            d[key] = value
        out.append(d)
    return out


@dataclass
class TopicInfo:
    """One recorded topic: what ``metadata.yaml`` and the MCAP schema/channel say about it.

    Attributes:
        name: topic name, e.g. ``/joint_states``.
        type: full type name, e.g. ``sensor_msgs/msg/JointState``.
        offered_qos_profiles: the publishers' QoS, rosbag2 v9 dicts.
        type_description_hash: ``RIHS01_<hex>`` or ``""`` if unknown.
        msgdef: complete message definition text (may be ``""`` if unknown).
        msgdef_encoding: ``ros2msg`` (or ``ros2idl``).
        serialization_format: ``cdr``.
    """

    name: str
    type: str
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ""
    msgdef: str = ""
    msgdef_encoding: str = "ros2msg"
    serialization_format: str = "cdr"


@dataclass
class FileStats:
    """Messages and time span of one ``.mcap`` file of a bag (``files`` of the metadata)."""

    path: str
    message_count: int = 0
    start_ns: int = 0
    end_ns: int = 0

    def add(self, t: int, n: int = 1) -> None:
        if self.message_count == 0:
            self.start_ns = self.end_ns = t
        else:
            if t < self.start_ns:
                self.start_ns = t
            if t > self.end_ns:
                self.end_ns = t
        self.message_count += n


def dump_metadata(
    topics: Sequence[TopicInfo],
    counts: Mapping[str, int],
    files: Sequence[FileStats],
    *,
    custom_data: Mapping[str, str] | None = None,
    ros_distro: str = "",
) -> dict[str, Any]:
    """The ``metadata.yaml`` mapping (rosbag2 version 9) for a bag."""
    nonempty = [f for f in files if f.message_count]
    start = min((f.start_ns for f in nonempty), default=0)
    end = max((f.end_ns for f in nonempty), default=0)
    return {
        "rosbag2_bagfile_information": {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": max(0, end - start)},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": sum(f.message_count for f in files),
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": t.serialization_format,
                        "offered_qos_profiles": [dict(q) for q in t.offered_qos_profiles],
                        "type_description_hash": t.type_description_hash,
                    },
                    "message_count": int(counts.get(t.name, 0)),
                }
                for t in topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f.path for f in files],
            "files": [
                {
                    "path": f.path,
                    "starting_time": {"nanoseconds_since_epoch": f.start_ns},
                    "duration": {"nanoseconds": max(0, f.end_ns - f.start_ns)},
                    "message_count": f.message_count,
                }
                for f in files
            ],
            "custom_data": dict(custom_data) if custom_data else None,
            "ros_distro": ros_distro or os.environ.get("ROS_DISTRO", "kilted"),
        }
    }


def write_yaml_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        yaml.safe_dump(data, f, default_flow_style=False, sort_keys=False)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_metadata(bag_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of a bag directory's ``metadata.yaml``.

    Raises:
        BagError: missing, unreadable or not a rosbag2 metadata file.
    """
    path = Path(bag_dir) / "metadata.yaml"
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise BagError(f"{path}: cannot read ({exc.strerror})") from exc
    except UnicodeDecodeError:
        raise BagError(f"{path}: not a text file (binary data, not UTF-8)") from None
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BagError(f"{path}: invalid YAML ({first})") from exc
    if not isinstance(data, dict) or not isinstance(data.get("rosbag2_bagfile_information"), dict):
        raise BagError(f"{path}: no 'rosbag2_bagfile_information' mapping")
    info: dict[str, Any] = data["rosbag2_bagfile_information"]
    for key in ("topics_with_message_count", "relative_file_paths", "files"):
        if info.get(key) is not None and not isinstance(info[key], list):
            raise BagError(f"{path}: '{key}' must be a list, got {type(info[key]).__name__}")
    return info
