"""Rosbag2 MCAP bag directories: write, read, repair. ROS-free.

A bag is a directory ``<bag_dir>/<session>/`` holding ``metadata.yaml`` (rosbag2 version 9) and
``<session>_0.mcap``, ``<session>_1.mcap``, ... (one per split). The files follow what
``rosbag2_storage_mcap`` writes, so ``ros2 bag info/play``, Foxglove, PlotJuggler, ``rosbags``
and the ``mcap`` library read them:

- MCAP profile ``ros2``; one schema per message type (``name`` = ``pkg/msg/Type``, encoding
  ``ros2msg``, data = the complete message definition: the type's ``.msg`` text followed by every
  nested type's text, each preceded by a line of 80 ``=`` and ``MSG: pkg/Type``, the format of
  rosbag2's ``LocalMessageDefinitionSource``); one channel per topic (encoding ``cdr``, metadata
  ``offered_qos_profiles`` (YAML) and ``topic_type_hash`` (RIHS01)).
- Messages (serialized CDR bytes, untouched) in uncompressed chunks. A chunk is written and
  flushed to the OS when it reaches ``chunk_size_bytes`` or when its oldest message is older than
  ``chunk_max_age_s`` (call :meth:`BagWriter.flush_if_stale` from a timer), so a process killed
  with SIGKILL loses at most that much; :func:`repair_bag` makes such a file whole again.
- Schema and channel records are written to the data section (outside chunks) as soon as a
  topic is added, so a truncated file still describes every message it contains.
- ``metadata.yaml`` is written when the bag opens, whenever a topic or file is added, on
  :meth:`BagWriter.write_metadata` and at close (atomically: temp file + rename).

Message definitions come from ``share/<pkg>/msg/<Type>.msg`` of the ament prefixes
(``AMENT_PREFIX_PATH``, else this Python's prefix), as rosbag2 does; action sub-types
(``pkg/action/X_FeedbackMessage`` etc.) are built from ``share/<pkg>/action/X.action``. Type
hashes come from the ``.json`` type descriptions that rosidl installs beside them, else they are
computed (RIHS01) from the definitions with ``rosbags``.

Times are integer nanoseconds throughout.
"""

from __future__ import annotations

import dataclasses
import json
import mmap
import os
import re
import struct
import sys
import time
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import yaml

__all__ = [
    "BagError",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "DefinitionSource",
    "FileRepair",
    "McapScan",
    "MessageDefinitionError",
    "RepairReport",
    "TopicInfo",
    "ament_prefixes",
    "default_qos_dict",
    "dump_metadata",
    "load_metadata",
    "read_mcap_messages",
    "read_mcap_summary",
    "repair_bag",
]

SEPARATOR = "=" * 80
MCAP_MAGIC = b"\x89MCAP0\r\n"
METADATA_VERSION = 9
LIBRARY = "excavator_osc bagfile"
#: rosbag2's "infinite" duration, as written in metadata.yaml.
INFINITE_TIME = {"sec": 9223372036, "nsec": 854775807}

PRIMITIVE_TYPES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
        "wstring",
    }
)

# MCAP opcodes
_OP_HEADER = 0x01
_OP_FOOTER = 0x02
_OP_SCHEMA = 0x03
_OP_CHANNEL = 0x04
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_MESSAGE_INDEX = 0x07
_OP_CHUNK_INDEX = 0x08
_OP_STATISTICS = 0x0B
_OP_METADATA = 0x0C
_OP_METADATA_INDEX = 0x0D
_OP_SUMMARY_OFFSET = 0x0E
_OP_DATA_END = 0x0F

_REC = struct.Struct("<BQ")  # opcode, length
_MSG_HDR = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log_time, publish_time
_MSG_FIXED = 2 + 4 + 8 + 8
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


class BagError(ValueError):
    """A bag directory or MCAP file is missing, malformed or used wrongly."""


class MessageDefinitionError(BagError):
    """A message type's definition (``.msg``/``.action``) cannot be found or parsed."""


# --------------------------------------------------------------------------------------------
# QoS as rosbag2 metadata (version 9) dictionaries
# --------------------------------------------------------------------------------------------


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


def _normalize_qos(profiles: Any) -> list[dict[str, Any]]:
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


# --------------------------------------------------------------------------------------------
# Message definitions (ament index) and type hashes
# --------------------------------------------------------------------------------------------


def ament_prefixes() -> list[Path]:
    """Install prefixes to search: ``AMENT_PREFIX_PATH``, else this interpreter's prefix."""
    env = os.environ.get("AMENT_PREFIX_PATH", "")
    prefixes = [Path(p) for p in env.split(os.pathsep) if p]
    if not prefixes:
        prefixes = [Path(sys.prefix)]
    return prefixes


def _split_type(type_name: str) -> tuple[str, str, str]:
    """``pkg/Type`` or ``pkg/ns/Type`` -> (pkg, ns, Type)."""
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise MessageDefinitionError(f"message type name not understood: {type_name!r}")


def normalize_type(type_name: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type``; full names unchanged."""
    pkg, ns, name = _split_type(type_name)
    return f"{pkg}/{ns}/{name}"


_ACTION_SUFFIXES = ("_FeedbackMessage", "_Feedback", "_Goal", "_Result")


def _strip_comment(line: str) -> str:
    # A '#' starts a comment unless it is inside a quoted string constant/default.
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            return line[:i]
    return line


def _field_type(line: str) -> str | None:
    """The non-primitive type of a ``.msg`` field line (array/bound stripped), else None."""
    code = _strip_comment(line).strip()
    if not code or code.startswith("---"):
        return None
    tokens = code.split()
    if len(tokens) < 2 or "=" in tokens[1]:
        return None  # not a field, or a constant (constants are always primitive)
    typ = re.sub(r"\[[^\]]*\]$", "", tokens[0])
    typ = re.sub(r"<=\d+$", "", typ)
    if typ in PRIMITIVE_TYPES:
        return None
    return typ


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a ``.msg`` text, as written; bare names get ``package/``
    (``Header`` is ``std_msgs/Header``). Sorted and unique, like rosbag2 (a ``std::set``)."""
    deps: set[str] = set()
    for line in text.splitlines():
        typ = _field_type(line)
        if typ is None:
            continue
        if typ == "Header":
            typ = "std_msgs/Header"
        deps.add(typ if "/" in typ else f"{package}/{typ}")
    return sorted(deps)


def _qualify_bare_types(text: str, package: str) -> str:
    """Prefix bare field types with ``package/`` (keeps comments and layout)."""
    out = []
    for line in text.splitlines(keepends=True):
        typ = _field_type(line)
        if typ is not None and "/" not in typ and typ != "Header":
            indent = len(line) - len(line.lstrip())
            line = line[:indent] + f"{package}/" + line[indent:]
        out.append(line)
    return "".join(out)


class DefinitionSource:
    """Finds ``.msg`` texts, complete definitions and type hashes in ament prefixes.

    Args:
        prefixes: install prefixes (each with ``share/<pkg>/...``); default :func:`ament_prefixes`.
        share_dirs: explicit ``{package: share_dir}`` overrides (e.g. a source tree in tests).
    """

    def __init__(
        self,
        prefixes: Sequence[str | os.PathLike[str]] | None = None,
        share_dirs: Mapping[str, str | os.PathLike[str]] | None = None,
    ) -> None:
        self.prefixes = [Path(p) for p in (prefixes if prefixes is not None else ament_prefixes())]
        self._share: dict[str, Path] = {k: Path(v) for k, v in (share_dirs or {}).items()}
        self._texts: dict[str, str] = {}
        self._full: dict[str, str] = {}
        self._hashes: dict[str, str] = {}

    def share_dir(self, package: str) -> Path:
        """The package's share directory (ament index marker first, then plain share dir)."""
        if package in self._share:
            return self._share[package]
        for prefix in self.prefixes:
            marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
            if marker.exists():
                self._share[package] = prefix / "share" / package
                return self._share[package]
        for prefix in self.prefixes:
            cand = prefix / "share" / package
            if (cand / "package.xml").exists() or cand.is_dir():
                self._share[package] = cand
                return cand
        raise MessageDefinitionError(
            f"package {package!r} not found in the ament prefixes "
            f"({os.pathsep.join(map(str, self.prefixes))}); set AMENT_PREFIX_PATH"
        )

    def _action_sections(self, package: str, action: str) -> list[str]:
        path = self.share_dir(package) / "action" / f"{action}.action"
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise MessageDefinitionError(f"{path}: cannot read action definition") from exc
        sections = re.split(r"^---[ \t]*\r?\n?", text, flags=re.MULTILINE)
        if len(sections) != 3:
            raise MessageDefinitionError(f"{path}: expected 3 sections separated by '---'")
        return [s.rstrip("\n") + "\n" if s.strip() else "" for s in sections]

    def msg_text(self, type_name: str) -> str:
        """The ``.msg`` text of one type (for action sub-types: synthesized from ``.action``)."""
        full = normalize_type(type_name)
        if full in self._texts:
            return self._texts[full]
        pkg, ns, name = _split_type(full)
        if ns == "action":
            for suffix in _ACTION_SUFFIXES:
                if name.endswith(suffix):
                    base = name[: -len(suffix)]
                    break
            else:
                raise MessageDefinitionError(
                    f"{full}: only action Goal/Result/Feedback/FeedbackMessage types are supported"
                )
            if suffix == "_FeedbackMessage":
                # A bare name: resolved in the action's own namespace by rosbags
                # (pkg/action/...) and by mcap_ros2/Foxglove (pkg/...), unlike pkg/action/T.
                text = f"unique_identifier_msgs/UUID goal_id\n{base}_Feedback feedback\n"
            else:
                goal, result, feedback = self._action_sections(pkg, base)
                text = {"_Goal": goal, "_Result": result, "_Feedback": feedback}[suffix]
                # bare names in .action files mean pkg/msg/T: say so explicitly
                text = _qualify_bare_types(text, pkg)
        else:
            path = self.share_dir(pkg) / ns / f"{name}.msg"
            try:
                text = path.read_text(encoding="utf-8")
            except OSError as exc:
                raise MessageDefinitionError(f"{path}: no .msg definition for {full}") from exc
        self._texts[full] = text
        return text

    def full_text(self, type_name: str) -> str:
        """The complete definition in rosbag2's ``ros2msg`` format (root text + nested types)."""
        full = normalize_type(type_name)
        if full in self._full:
            return self._full[full]
        seen: set[str] = set()

        def append(tname: str, depth: int) -> str:
            if depth <= 0:
                raise MessageDefinitionError(f"{full}: definition nests too deeply")
            text = self.msg_text(tname)
            pkg, ns, name = _split_type(tname)
            out = text
            for dep in msg_dependencies(text, pkg):
                key = header = normalize_type(dep)
                if key.startswith(f"{pkg}/msg/"):
                    header = dep  # as written, like rosbag2
                    short = key.split("/")[-1]
                    if ns == "action" and short.startswith(name.split("_")[0] + "_"):
                        # bare action-internal name (X_Feedback in X_FeedbackMessage)
                        key = header = f"{pkg}/action/{short}"
                elif not key.startswith(f"{pkg}/"):
                    header = dep
                if key in seen:
                    continue
                seen.add(key)
                out += f"\n{SEPARATOR}\nMSG: {header}\n" + append(key, depth - 1)
            return out

        result = append(full, 50)
        self._full[full] = result
        return result

    def type_hash(self, type_name: str) -> str:
        """RIHS01 hash: from the installed ``.json`` type description, else computed."""
        full = normalize_type(type_name)
        if full in self._hashes:
            return self._hashes[full]
        pkg, ns, name = _split_type(full)
        jsons = [self.share_dir(pkg) / ns / f"{name}.json"]
        if ns == "action":
            jsons.append(self.share_dir(pkg) / ns / f"{name.split('_')[0]}.json")
        for path in jsons:
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            for entry in data.get("type_hashes", []):
                if entry.get("type_name") == full and entry.get("hash_string"):
                    self._hashes[full] = entry["hash_string"]
                    return self._hashes[full]
        self._hashes[full] = compute_type_hash(full, self.full_text(full))
        return self._hashes[full]

    def topic_info(
        self, topic: str, type_name: str, offered_qos_profiles: Sequence[Mapping[str, Any]] = ()
    ) -> TopicInfo:
        """A :class:`TopicInfo` with the definition and hash of ``type_name`` filled in."""
        full = normalize_type(type_name)
        return TopicInfo(
            name=topic,
            type=full,
            offered_qos_profiles=[dict(q) for q in offered_qos_profiles],
            type_description_hash=self.type_hash(full),
            msgdef=self.full_text(full),
        )


def compute_type_hash(type_name: str, msgdef: str) -> str:
    """RIHS01 type hash of ``type_name`` computed from a complete ``ros2msg`` definition."""
    try:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError as exc:  # pragma: no cover - rosbags is a hard dependency
        raise MessageDefinitionError("computing a type hash needs the 'rosbags' package") from exc
    store = get_typestore(Stores.EMPTY)
    try:
        store.register(get_types_from_msg(msgdef, normalize_type(type_name)))
        return store.hash_rihs01(normalize_type(type_name))
    except Exception as exc:  # noqa: BLE001 - rosbags raises various parse errors
        raise MessageDefinitionError(f"{type_name}: cannot parse definition: {exc}") from exc


# --------------------------------------------------------------------------------------------
# Topics and metadata.yaml
# --------------------------------------------------------------------------------------------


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
class _FileStats:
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
    files: Sequence[_FileStats],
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


def _write_yaml_atomic(path: Path, data: Any) -> None:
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
    except yaml.YAMLError as exc:
        raise BagError(f"{path}: invalid YAML: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("rosbag2_bagfile_information"), dict):
        raise BagError(f"{path}: no 'rosbag2_bagfile_information' mapping")
    return data["rosbag2_bagfile_information"]


# --------------------------------------------------------------------------------------------
# MCAP writing
# --------------------------------------------------------------------------------------------


def _str(s: str) -> bytes:
    b = s.encode("utf-8")
    return _U32.pack(len(b)) + b


def _bytes(b: bytes) -> bytes:
    return _U32.pack(len(b)) + b


def _map_str(m: Mapping[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in m.items())
    return _U32.pack(len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return _REC.pack(op, len(body)) + body


class _McapFile:
    """One MCAP file being written (chunked, uncompressed, indexed, CRCs)."""

    def __init__(self, path: Path, chunk_size_bytes: int, profile: str = "ros2") -> None:
        self.path = path
        self._f: BinaryIO = open(path, "xb")  # noqa: SIM115 - closed in close()
        self._pos = 0
        self._crc = 0
        self.chunk_size = chunk_size_bytes
        self._schemas: dict[int, bytes] = {}
        self._channels: dict[int, bytes] = {}
        self._chunk_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}
        self.message_count = 0
        self.start_ns = 0
        self.end_ns = 0
        self._new_chunk()
        self._write(MCAP_MAGIC + _record(_OP_HEADER, _str(profile) + _str(LIBRARY)), flush=True)

    # -- low level
    def _write(self, data: bytes, flush: bool = False) -> None:
        self._f.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)
        if flush:
            self._f.flush()

    def _new_chunk(self) -> None:
        self._buf = bytearray()
        self._idx: dict[int, list[int]] = {}
        self._chunk_start_ns = 0
        self._chunk_end_ns = 0
        self.chunk_opened_at = 0.0  # monotonic time of the chunk's first message

    @property
    def size_bytes(self) -> int:
        """Bytes written plus bytes pending in the open chunk."""
        return self._pos + len(self._buf)

    @property
    def pending(self) -> int:
        return len(self._buf)

    # -- records
    def add_schema(self, sid: int, name: str, encoding: str, data: str) -> None:
        rec = _record(
            _OP_SCHEMA, _U16.pack(sid) + _str(name) + _str(encoding) + _bytes(data.encode())
        )
        self._schemas[sid] = rec
        self._write(rec, flush=True)

    def add_channel(
        self, cid: int, sid: int, topic: str, encoding: str, metadata: Mapping[str, str]
    ) -> None:
        rec = _record(
            _OP_CHANNEL,
            _U16.pack(cid) + _U16.pack(sid) + _str(topic) + _str(encoding) + _map_str(metadata),
        )
        self._channels[cid] = rec
        self._counts.setdefault(cid, 0)
        self._write(rec, flush=True)

    def add_message(self, cid: int, t: int, data: bytes) -> None:
        buf = self._buf
        if not buf:
            self._chunk_start_ns = self._chunk_end_ns = t
            self.chunk_opened_at = time.monotonic()
        elif t < self._chunk_start_ns:
            self._chunk_start_ns = t
        elif t > self._chunk_end_ns:
            self._chunk_end_ns = t
        idx = self._idx.get(cid)
        if idx is None:
            idx = self._idx[cid] = []
        idx.append(t)
        idx.append(len(buf))
        n = self._counts[cid]
        self._counts[cid] = n + 1
        buf += _MSG_HDR.pack(_OP_MESSAGE, _MSG_FIXED + len(data), cid, n & 0xFFFFFFFF, t, t)
        buf += data
        if self.message_count == 0:
            self.start_ns = self.end_ns = t
        elif t < self.start_ns:
            self.start_ns = t
        elif t > self.end_ns:
            self.end_ns = t
        self.message_count += 1
        if len(buf) >= self.chunk_size:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Write the pending chunk and its message indexes, and flush them to the OS."""
        if not self._buf:
            return
        data = bytes(self._buf)
        chunk_start = self._pos
        head = (
            struct.pack(
                "<QQQI", self._chunk_start_ns, self._chunk_end_ns, len(data), zlib.crc32(data)
            )
            + _str("")
            + _U64.pack(len(data))
        )
        chunk = _REC.pack(_OP_CHUNK, len(head) + len(data)) + head
        out = [chunk, data]
        chunk_len = len(chunk) + len(data)
        offsets = []
        pos = chunk_start + chunk_len
        for cid in sorted(self._idx):
            entries = self._idx[cid]
            body = (
                _U16.pack(cid)
                + _U32.pack(len(entries) * 8)
                + struct.pack(f"<{len(entries)}Q", *entries)
            )
            rec = _record(_OP_MESSAGE_INDEX, body)
            offsets.append((cid, pos))
            pos += len(rec)
            out.append(rec)
        index_len = pos - chunk_start - chunk_len
        offs = b"".join(_U16.pack(c) + _U64.pack(o) for c, o in offsets)
        self._chunk_indexes.append(
            _record(
                _OP_CHUNK_INDEX,
                struct.pack(
                    "<QQQQ", self._chunk_start_ns, self._chunk_end_ns, chunk_start, chunk_len
                )
                + _U32.pack(len(offs))
                + offs
                + _U64.pack(index_len)
                + _str("")
                + _U64.pack(len(data))
                + _U64.pack(len(data)),
            )
        )
        self._write(b"".join(out), flush=True)
        self._new_chunk()

    def close(self, metadata: Mapping[str, str] | None = None) -> None:
        """Write the last chunk, data end, summary (schemas, channels, statistics, chunk
        indexes, metadata index), summary offsets and footer; close the file."""
        self.close_chunk()
        meta_index = b""
        if metadata is not None:
            meta_off = self._pos
            rec = _record(_OP_METADATA, _str("rosbag2") + _map_str(metadata))
            self._write(rec)
            meta_index = _record(
                _OP_METADATA_INDEX, _U64.pack(meta_off) + _U64.pack(len(rec)) + _str("rosbag2")
            )
        self._write(_record(_OP_DATA_END, _U32.pack(self._crc)))
        summary_start = self._pos
        groups: list[tuple[int, bytes]] = [
            (_OP_SCHEMA, b"".join(self._schemas[k] for k in sorted(self._schemas))),
            (_OP_CHANNEL, b"".join(self._channels[k] for k in sorted(self._channels))),
        ]
        counts = b"".join(_U16.pack(c) + _U64.pack(n) for c, n in sorted(self._counts.items()))
        stats = _record(
            _OP_STATISTICS,
            _U64.pack(self.message_count)
            + _U16.pack(len(self._schemas))
            + struct.pack(
                "<IIII",
                len(self._channels),
                0,
                1 if metadata is not None else 0,
                len(self._chunk_indexes),
            )
            + _U64.pack(self.start_ns)
            + _U64.pack(self.end_ns)
            + _U32.pack(len(counts))
            + counts,
        )
        groups.append((_OP_STATISTICS, stats))
        groups.append((_OP_CHUNK_INDEX, b"".join(self._chunk_indexes)))
        groups.append((_OP_METADATA_INDEX, meta_index))
        summary = bytearray()
        offsets = bytearray()
        for op, blob in groups:
            if blob:
                offsets += _record(
                    _OP_SUMMARY_OFFSET,
                    bytes([op]) + _U64.pack(summary_start + len(summary)) + _U64.pack(len(blob)),
                )
                summary += blob
        summary_offset_start = summary_start + len(summary)
        summary += offsets
        footer_head = (
            _REC.pack(_OP_FOOTER, 20) + _U64.pack(summary_start) + _U64.pack(summary_offset_start)
        )
        crc = zlib.crc32(footer_head, zlib.crc32(bytes(summary)))
        self._f.write(bytes(summary) + footer_head + _U32.pack(crc) + MCAP_MAGIC)
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()

    def abort(self) -> None:
        try:
            self._f.close()
        except OSError:
            pass


class BagWriter:
    """Writes a rosbag2 MCAP bag directory.

    Args:
        path: the bag directory (``<bag_dir>/<session>``); must not exist.
        chunk_size_bytes: a chunk is written when its uncompressed size reaches this.
        chunk_max_age_s: :meth:`flush_if_stale` writes a chunk older than this (s).
        max_file_size_bytes: start a new ``_N.mcap`` file past this size (0 = never).
        max_file_duration_ns: start a new file when a message is this much later than the
            file's first message (0 = never).
        custom_data: ``custom_data`` of ``metadata.yaml``.

    Use as a context manager or call :meth:`open` and :meth:`close`. Not thread-safe.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size_bytes: int = 256 * 1024,
        chunk_max_age_s: float = 1.0,
        max_file_size_bytes: int = 0,
        max_file_duration_ns: int = 0,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        if chunk_size_bytes <= 0:
            raise BagError(f"chunk_size_bytes must be > 0, got {chunk_size_bytes}")
        if chunk_max_age_s <= 0:
            raise BagError(f"chunk_max_age_s must be > 0, got {chunk_max_age_s}")
        if max_file_size_bytes < 0 or max_file_duration_ns < 0:
            raise BagError("max_file_size_bytes and max_file_duration_ns must be >= 0")
        self.path = Path(path)
        self.name = self.path.name
        self.chunk_size_bytes = int(chunk_size_bytes)
        self.chunk_max_age_s = float(chunk_max_age_s)
        self.max_file_size_bytes = int(max_file_size_bytes)
        self.max_file_duration_ns = int(max_file_duration_ns)
        self.custom_data = dict(custom_data or {})
        self.topics: list[TopicInfo] = []
        self.counts: dict[str, int] = {}
        self._channel_of_topic: dict[str, int] = {}
        self._topic_of_channel: dict[int, TopicInfo] = {}
        self._schema_of_type: dict[str, int] = {}
        self._files: list[_FileStats] = []
        self._file: _McapFile | None = None
        self._is_open = False

    # -- lifecycle
    def open(self) -> BagWriter:
        """Create the directory, the first file and an initial ``metadata.yaml``."""
        if self._is_open:
            raise BagError(f"{self.path}: already open")
        try:
            self.path.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            raise BagError(f"{self.path}: exists already, not overwriting") from None
        self._is_open = True
        self._open_file()
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._is_open

    @property
    def files(self) -> list[str]:
        return [f.path for f in self._files]

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def _open_file(self) -> None:
        fname = f"{self.name}_{len(self._files)}.mcap"
        self._file = _McapFile(self.path / fname, self.chunk_size_bytes)
        self._files.append(_FileStats(fname))
        for type_name, sid in sorted(self._schema_of_type.items(), key=lambda kv: kv[1]):
            info = self._first_topic_of_type(type_name)
            self._file.add_schema(sid, info.type, info.msgdef_encoding, info.msgdef)
        for cid, info in sorted(self._topic_of_channel.items()):
            self._file.add_channel(
                cid,
                self._schema_of_type[info.type],
                info.name,
                info.serialization_format,
                _channel_metadata(info),
            )
        self.write_metadata()

    def _first_topic_of_type(self, type_name: str) -> TopicInfo:
        return next(t for t in self.topics if t.type == type_name)

    def _close_file(self) -> None:
        assert self._file is not None
        f, self._file = self._file, None
        stats = self._files[-1]
        meta = dump_metadata(self.topics, self.counts, self._files, custom_data=self.custom_data)
        f.close(
            {
                "serialized_metadata": yaml.safe_dump(
                    meta["rosbag2_bagfile_information"], default_flow_style=False, sort_keys=False
                ),
                "ROS_DISTRO": meta["rosbag2_bagfile_information"]["ros_distro"],
            }
        )
        stats.message_count = f.message_count
        stats.start_ns, stats.end_ns = f.start_ns, f.end_ns

    def close(self) -> None:
        """Finish the current file (summary, footer) and write the final ``metadata.yaml``."""
        if not self._is_open:
            return
        try:
            if self._file is not None:
                self._close_file()
        finally:
            self._is_open = False
            self.write_metadata(force=True)

    # -- topics and messages
    def add_topic(self, info: TopicInfo) -> int:
        """Register a topic (schema for its type if new, channel); returns the channel id."""
        if not self._is_open or self._file is None:
            raise BagError(f"{self.path}: not open")
        if info.name in self._channel_of_topic:
            raise BagError(f"{self.path}: topic {info.name} added twice")
        info = dataclasses.replace(info, type=normalize_type(info.type))
        sid = self._schema_of_type.get(info.type)
        if sid is None:
            sid = len(self._schema_of_type) + 1
            self._schema_of_type[info.type] = sid
            self.topics.append(info)
            self._file.add_schema(sid, info.type, info.msgdef_encoding, info.msgdef)
        else:
            self.topics.append(info)
        cid = len(self._channel_of_topic) + 1
        self._channel_of_topic[info.name] = cid
        self._topic_of_channel[cid] = info
        self.counts[info.name] = 0
        self._file.add_channel(
            cid, sid, info.name, info.serialization_format, _channel_metadata(info)
        )
        self.write_metadata()
        return cid

    def channel_id(self, topic: str) -> int:
        return self._channel_of_topic[topic]

    def write(self, channel_id: int, timestamp_ns: int, data: bytes) -> None:
        """Append one serialized message (receive time ``timestamp_ns``)."""
        f = self._file
        if f is None:
            raise BagError(f"{self.path}: not open")
        if (
            self.max_file_size_bytes
            and f.size_bytes >= self.max_file_size_bytes
            and f.message_count
        ) or (
            self.max_file_duration_ns
            and f.message_count
            and timestamp_ns - f.start_ns >= self.max_file_duration_ns
        ):
            self.split()
            f = self._file
            assert f is not None
        f.add_message(channel_id, timestamp_ns, data)
        self._files[-1].add(timestamp_ns)
        self.counts[self._topic_of_channel[channel_id].name] += 1

    def split(self) -> None:
        """Close the current file and continue in the next ``<name>_<N>.mcap``."""
        self._close_file()
        self._open_file()

    def flush(self) -> None:
        """Write the open chunk now (even if small)."""
        if self._file is not None:
            self._file.close_chunk()

    def flush_if_stale(self, now_monotonic: float | None = None) -> bool:
        """Write the open chunk if its first message is older than ``chunk_max_age_s``."""
        f = self._file
        if f is None or not f.pending:
            return False
        now = time.monotonic() if now_monotonic is None else now_monotonic
        if now - f.chunk_opened_at >= self.chunk_max_age_s:
            f.close_chunk()
            return True
        return False

    def write_metadata(self, force: bool = False) -> None:
        """(Re)write ``metadata.yaml`` with what is known now (counts include the open chunk)."""
        if not (self._is_open or force):
            return
        _write_yaml_atomic(
            self.path / "metadata.yaml",
            dump_metadata(self.topics, self.counts, self._files, custom_data=self.custom_data),
        )

    def abort(self) -> None:
        """Close the file without summary (as after a crash); for tests."""
        if self._file is not None:
            self._file.abort()
            self._file = None
        self._is_open = False


def _channel_metadata(info: TopicInfo) -> dict[str, str]:
    md = {
        "offered_qos_profiles": yaml.safe_dump(
            info.offered_qos_profiles, default_flow_style=False, sort_keys=False
        ).strip()
        if info.offered_qos_profiles
        else "",
    }
    if info.type_description_hash:
        md["topic_type_hash"] = info.type_description_hash
    return md


# --------------------------------------------------------------------------------------------
# MCAP reading (scanning; tolerant of truncation in recover mode)
# --------------------------------------------------------------------------------------------


@dataclass
class McapScan:
    """What a scan of one MCAP file found (filled while :func:`read_mcap_messages` runs).

    Attributes:
        schemas: id -> (name, encoding, data text).
        channels: id -> (topic, message_encoding, schema_id, metadata).
        complete: the file ended with a valid footer and magic.
        error: why the scan stopped early ("" if it did not).
        good_bytes: offset just past the last record that was read completely.
        size_bytes: file size.
        message_count: messages yielded.
        chunks: complete chunks read.
    """

    path: str
    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    channels: dict[int, tuple[str, str, int, dict[str, str]]] = field(default_factory=dict)
    complete: bool = False
    error: str = ""
    good_bytes: int = 0
    size_bytes: int = 0
    message_count: int = 0
    chunks: int = 0
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def _rd_str(buf: memoryview | bytes, p: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, p)
    p += 4
    if p + n > len(buf):
        raise BagError("string runs past its record")
    return bytes(buf[p : p + n]).decode("utf-8"), p + n


def _rd_map(buf: memoryview | bytes, p: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, p)
    p += 4
    end = p + n
    out: dict[str, str] = {}
    while p < end:
        k, p = _rd_str(buf, p)
        v, p = _rd_str(buf, p)
        out[k] = v
    return out, end


def _decompress(data: memoryview, compression: str, size: int) -> bytes | memoryview:
    if not compression:
        return data
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]
        except ImportError:
            try:
                from backports import zstd  # type: ignore[import-not-found,no-redef]
            except ImportError:
                import zstandard as zstd  # type: ignore[import-not-found,no-redef]
        return zstd.decompress(bytes(data))
    if compression == "lz4":
        import lz4.frame  # type: ignore[import-not-found]

        return lz4.frame.decompress(bytes(data))
    raise BagError(f"unsupported chunk compression {compression!r}")


def read_mcap_messages(
    path: str | os.PathLike[str],
    *,
    recover: bool = False,
    scan: McapScan | None = None,
    channels: set[int] | None = None,
) -> Iterator[tuple[int, int, bytes]]:
    """Yield ``(channel_id, log_time_ns, data)`` of an MCAP file, in file order
    (messages of each chunk sorted by log time).

    Args:
        path: the ``.mcap`` file.
        recover: stop quietly at the first incomplete or corrupt record (truncated file after a
            crash) instead of raising; ``scan.error`` then says why.
        scan: filled with schemas, channels and what was found, as the scan proceeds.
        channels: yield only these channel ids (None = all).

    Raises:
        BagError: not an MCAP file; or (without ``recover``) truncated/corrupt.
    """
    scan = scan if scan is not None else McapScan(str(path))
    p = Path(path)
    try:
        fh = open(p, "rb")  # noqa: SIM115
    except OSError as exc:
        raise BagError(f"{p}: cannot open ({exc.strerror})") from exc
    with fh:
        size = os.fstat(fh.fileno()).st_size
        scan.size_bytes = size
        if size < len(MCAP_MAGIC) or fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            if recover and size < len(MCAP_MAGIC):
                scan.error = "file shorter than the MCAP magic"
                return
            raise BagError(f"{p}: not an MCAP file (bad magic)")
        if size == len(MCAP_MAGIC):
            scan.good_bytes = size
            scan.error = "no records after the magic"
            if recover:
                return
            raise BagError(f"{p}: truncated ({scan.error})")
        mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        buf = memoryview(mm)
        try:
            yield from _scan_records(p, buf, size, recover, scan, channels)
        finally:
            buf.release()
            mm.close()


def _scan_records(
    p: Path,
    buf: memoryview,
    size: int,
    recover: bool,
    scan: McapScan,
    channels: set[int] | None,
) -> Iterator[tuple[int, int, bytes]]:
    pos = len(MCAP_MAGIC)
    scan.good_bytes = pos

    def fail(reason: str) -> None:
        scan.error = reason
        if not recover:
            raise BagError(f"{p}: {reason} at offset {pos}")

    while True:
        if pos == size:
            fail("file ends after its last complete record, without data end and footer")
            return
        if pos + 9 > size:
            fail("truncated: file ends inside a record header")
            return
        op, length = _REC.unpack_from(buf, pos)
        body = pos + 9
        end = body + length
        if end > size:
            fail(f"truncated: record 0x{op:02x} of {length} bytes runs past the end of the file")
            return
        rec = buf[body:end]
        try:
            if op == _OP_MESSAGE:
                cid, _seq, lt, _pt = struct.unpack_from("<HIQQ", rec, 0)
                if channels is None or cid in channels:
                    scan.message_count += 1
                    yield cid, lt, bytes(rec[_MSG_FIXED:])
            elif op == _OP_CHUNK:
                msgs = _parse_chunk(rec, scan, channels)
                scan.chunks += 1
                scan.good_bytes = end
                for m in msgs:
                    scan.message_count += 1
                    yield m
            elif op == _OP_SCHEMA:
                _parse_schema(rec, scan)
            elif op == _OP_CHANNEL:
                _parse_channel(rec, scan)
            elif op == _OP_METADATA:
                name, q = _rd_str(rec, 0)
                scan.metadata[name], _ = _rd_map(rec, q)
            elif op == _OP_DATA_END:
                scan.good_bytes = end
                # Summary and footer follow; the file is complete if it ends with the magic.
                scan.complete = (
                    size >= 2 * len(MCAP_MAGIC) + 29
                    and bytes(buf[size - len(MCAP_MAGIC) : size]) == MCAP_MAGIC
                    and buf[size - len(MCAP_MAGIC) - 29] == _OP_FOOTER
                )
                if not scan.complete:
                    scan.error = "summary or footer missing after data end"
                    if not recover:
                        raise BagError(f"{p}: {scan.error}")
                return
            elif op == _OP_FOOTER:
                scan.good_bytes = end
                scan.complete = bytes(buf[end : end + len(MCAP_MAGIC)]) == MCAP_MAGIC
                if not scan.complete:
                    fail("footer not followed by the MCAP magic")
                return
            # other records (header, indexes, attachments, statistics, ...) are skipped
        except (struct.error, UnicodeDecodeError, BagError, ValueError) as exc:
            fail(f"corrupt record 0x{op:02x}: {exc}")
            return
        finally:
            rec.release()
        scan.good_bytes = end
        pos = end


def _footer(fh: BinaryIO, size: int) -> tuple[int, int] | None:
    """(summary_start, summary_offset_start) if the file ends with a footer and the magic."""
    tail = len(MCAP_MAGIC) + 29
    if size < len(MCAP_MAGIC) + tail:
        return None
    fh.seek(size - tail)
    data = fh.read(tail)
    if data[-len(MCAP_MAGIC) :] != MCAP_MAGIC:
        return None
    op, length, s0, s1 = struct.unpack_from("<BQQQ", data, 0)
    if op != _OP_FOOTER or length != 20:
        return None
    return s0, s1


def _has_footer(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return _footer(fh, os.fstat(fh.fileno()).st_size) is not None
    except OSError:
        return False


def read_mcap_summary(path: str | os.PathLike[str], scan: McapScan | None = None) -> McapScan:
    """Schemas and channels of an MCAP file: from its summary section if it has one (fast),
    else by scanning the file (tolerating truncation)."""
    scan = scan if scan is not None else McapScan(str(path))
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            ft = _footer(fh, size)
            if ft is not None and ft[0]:
                start, off_start = ft
                end = off_start if off_start else size - len(MCAP_MAGIC) - 29
                fh.seek(start)
                blob = fh.read(max(0, end - start))
                pos = 0
                while pos + 9 <= len(blob):
                    op, length = _REC.unpack_from(blob, pos)
                    rec = memoryview(blob)[pos + 9 : pos + 9 + length]
                    if op == _OP_SCHEMA:
                        _parse_schema(rec, scan)
                    elif op == _OP_CHANNEL:
                        _parse_channel(rec, scan)
                    pos += 9 + length
                scan.size_bytes = size
                scan.complete = True
                if scan.channels:
                    return scan
    except (OSError, struct.error, UnicodeDecodeError):
        pass
    for _ in read_mcap_messages(p, recover=True, scan=scan, channels=set()):
        pass
    return scan


def _parse_schema(rec: memoryview, scan: McapScan) -> None:
    (sid,) = _U16.unpack_from(rec, 0)
    name, q = _rd_str(rec, 2)
    enc, q = _rd_str(rec, q)
    (n,) = _U32.unpack_from(rec, q)
    scan.schemas[sid] = (name, enc, bytes(rec[q + 4 : q + 4 + n]).decode("utf-8"))


def _parse_channel(rec: memoryview, scan: McapScan) -> None:
    cid, sid = struct.unpack_from("<HH", rec, 0)
    topic, q = _rd_str(rec, 4)
    enc, q = _rd_str(rec, q)
    md, _ = _rd_map(rec, q)
    scan.channels[cid] = (topic, enc, sid, md)


def _parse_chunk(
    rec: memoryview, scan: McapScan, channels: set[int] | None
) -> list[tuple[int, int, bytes]]:
    _t0, _t1, usize, crc = struct.unpack_from("<QQQI", rec, 0)
    comp, q = _rd_str(rec, 28)
    (csize,) = _U64.unpack_from(rec, q)
    q += 8
    if q + csize > len(rec):
        raise BagError("chunk data runs past its record")
    data = _decompress(rec[q : q + csize], comp, usize)
    if len(data) != usize:
        raise BagError(f"chunk uncompressed size {len(data)} != {usize}")
    if crc and zlib.crc32(data) != crc:
        raise BagError("chunk CRC mismatch")
    out: list[tuple[int, int, bytes]] = []
    p = 0
    n = len(data)
    unpack_rec = _REC.unpack_from
    unpack_msg = struct.Struct("<HIQQ").unpack_from
    while p < n:
        op, length = unpack_rec(data, p)
        b = p + 9
        e = b + length
        if e > n:
            raise BagError("record inside chunk runs past the chunk")
        if op == _OP_MESSAGE:
            cid, _seq, lt, _pt = unpack_msg(data, b)
            if channels is None or cid in channels:
                out.append((cid, lt, bytes(data[b + _MSG_FIXED : e])))
        elif op == _OP_SCHEMA:
            _parse_schema(memoryview(data)[b:e], scan)
        elif op == _OP_CHANNEL:
            _parse_channel(memoryview(data)[b:e], scan)
        p = e
    if any(out[i][1] > out[i + 1][1] for i in range(len(out) - 1)):
        out.sort(key=lambda m: m[1])
    return out


# --------------------------------------------------------------------------------------------
# Bag reading
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: topic, receive time (ns) and serialized bytes."""

    topic: str
    timestamp_ns: int
    data: bytes


def _bag_files(bag_dir: Path, meta: Mapping[str, Any] | None) -> list[Path]:
    names: list[str] = []
    if meta:
        names = [str(x) for x in meta.get("relative_file_paths") or []]
    found = [p.name for p in bag_dir.glob("*.mcap")]

    def order(n: str) -> tuple[int, str]:
        m = re.search(r"_(\d+)\.mcap$", n)
        return (int(m.group(1)) if m else 1 << 30, n)

    for n in sorted(found, key=order):
        if n not in names:
            names.append(n)
    return [bag_dir / n for n in names if (bag_dir / n).exists()]


def _topics_from_scan(scan: McapScan) -> dict[str, TopicInfo]:
    out = {}
    for _cid, (topic, enc, sid, md) in sorted(scan.channels.items()):
        name, schema_enc, text = scan.schemas.get(sid, ("", "", ""))
        out[topic] = TopicInfo(
            name=topic,
            type=name,
            offered_qos_profiles=_normalize_qos(md.get("offered_qos_profiles", "")),
            type_description_hash=md.get("topic_type_hash", ""),
            msgdef=text,
            msgdef_encoding=schema_enc or "ros2msg",
            serialization_format=enc or "cdr",
        )
    return out


class BagReader:
    """Reads a rosbag2 MCAP bag directory (or a single ``.mcap`` file).

    ``topics`` merges ``metadata.yaml`` (types, QoS, hashes, counts) with the files' schemas and
    channels (definitions; topics the metadata lacks). Read a crashed bag after
    :func:`repair_bag`, or with ``recover=True``.
    """

    def __init__(self, path: str | os.PathLike[str], *, recover: bool = False) -> None:
        p = Path(path)
        if p.is_file():
            self.path = p.parent
            self.files = [p]
            self.metadata: dict[str, Any] = {}
        elif p.is_dir():
            self.path = p
            try:
                self.metadata = load_metadata(p)
            except BagError:
                if not (p / "metadata.yaml").exists():
                    self.metadata = {}
                else:
                    raise
            self.files = _bag_files(p, self.metadata)
        else:
            raise BagError(f"{p}: no such bag directory or file")
        if not self.files:
            raise BagError(f"{p}: no .mcap files")
        self.recover = recover
        self.topics: dict[str, TopicInfo] = {}
        self.counts: dict[str, int] = {}
        for entry in self.metadata.get("topics_with_message_count") or []:
            tm = entry.get("topic_metadata", {})
            name = tm.get("name")
            if not name:
                continue
            self.topics[name] = TopicInfo(
                name=name,
                type=tm.get("type", ""),
                offered_qos_profiles=_normalize_qos(tm.get("offered_qos_profiles")),
                type_description_hash=tm.get("type_description_hash", "") or "",
                serialization_format=tm.get("serialization_format", "cdr") or "cdr",
            )
            self.counts[name] = int(entry.get("message_count", 0) or 0)
        # definitions and any topics the metadata does not list: from the files' headers
        for f in self.files:
            scan = read_mcap_summary(f)
            for name, info in _topics_from_scan(scan).items():
                known = self.topics.get(name)
                if known is None:
                    self.topics[name] = info
                else:
                    known.msgdef = known.msgdef or info.msgdef
                    known.msgdef_encoding = info.msgdef_encoding
                    known.offered_qos_profiles = (
                        known.offered_qos_profiles or info.offered_qos_profiles
                    )
                    known.type_description_hash = (
                        known.type_description_hash or info.type_description_hash
                    )

    @property
    def start_ns(self) -> int:
        return int((self.metadata.get("starting_time") or {}).get("nanoseconds_since_epoch", 0))

    @property
    def duration_ns(self) -> int:
        return int((self.metadata.get("duration") or {}).get("nanoseconds", 0))

    @property
    def message_count(self) -> int:
        return int(self.metadata.get("message_count", sum(self.counts.values())))

    def messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None
    ) -> Iterator[BagMessage]:
        """Messages in time order (file by file; chunks in file order), optionally filtered.

        Args:
            topics: only these topics (None = all).
            start_ns: skip messages stamped earlier than this (absolute bag time, ns).
        """
        want = None if topics is None else set(topics)
        for f in self.files:
            scan = McapScan(str(f))
            # channels are known only once their records are read: filter by topic lazily
            for cid, t, data in read_mcap_messages(f, recover=self.recover, scan=scan):
                if start_ns is not None and t < start_ns:
                    continue
                ch = scan.channels.get(cid)
                if ch is None:
                    continue
                if want is not None and ch[0] not in want:
                    continue
                yield BagMessage(ch[0], t, data)


# --------------------------------------------------------------------------------------------
# Repair
# --------------------------------------------------------------------------------------------


@dataclass
class FileRepair:
    """What :func:`repair_bag` did with one file."""

    path: str
    status: str  # "ok" (was complete), "recovered", "empty"
    message_count: int
    start_ns: int
    end_ns: int
    chunks: int
    bytes_dropped: int
    reason: str = ""
    backup: str = ""


@dataclass
class RepairReport:
    """What :func:`repair_bag` found and wrote."""

    bag: str
    files: list[FileRepair]
    counts: dict[str, int]
    previous_counts: dict[str, int]
    topics: list[TopicInfo]

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        """Human-readable report."""
        lines = [f"bag {self.bag}:"]
        for f in self.files:
            dur = max(0, f.end_ns - f.start_ns) / 1e9
            line = (
                f"  {f.path}: {f.status}, {f.message_count} messages in {f.chunks} chunks, "
                f"{dur:.3f} s"
            )
            if f.status == "recovered":
                line += f"; dropped {f.bytes_dropped} trailing bytes ({f.reason})"
                if f.backup:
                    line += f"; original kept as {f.backup}"
            lines.append(line)
        lines.append(f"  topics ({len(self.topics)}):")
        for t in self.topics:
            prev = self.previous_counts.get(t.name)
            was = (
                f" (metadata said {prev})"
                if prev is not None and prev != self.counts.get(t.name, 0)
                else ""
            )
            lines.append(f"    {t.name} [{t.type}]: {self.counts.get(t.name, 0)}{was}")
        prev_total = sum(self.previous_counts.values()) if self.previous_counts else None
        total = f"  total: {self.message_count} messages"
        if prev_total is not None and prev_total != self.message_count:
            total += (
                f" ({prev_total} in the last metadata.yaml written before the crash; "
                f"{max(0, prev_total - self.message_count)} not recovered)"
            )
        lines.append(total)
        return "\n".join(lines)


def repair_bag(
    bag_dir: str | os.PathLike[str],
    *,
    keep_backup: bool = True,
    definitions: DefinitionSource | None = None,
) -> RepairReport:
    """Make a crashed bag directory whole again.

    Every ``.mcap`` without a valid footer is read up to its last complete chunk and rewritten
    as a valid, indexed file (the original is kept as ``<file>.orig`` if ``keep_backup``);
    ``metadata.yaml`` is regenerated from all files (counts, times, topics, types, QoS and type
    hashes from the channels or the old metadata, or looked up/computed from the definitions).

    Raises:
        BagError: no such directory or no ``.mcap`` files.
    """
    bag = Path(bag_dir)
    if not bag.is_dir():
        raise BagError(f"{bag}: not a directory")
    try:
        old_meta = load_metadata(bag)
    except BagError:
        old_meta = {}
    files = _bag_files(bag, old_meta)
    if not files:
        raise BagError(f"{bag}: no .mcap files")
    old_topics: dict[str, dict[str, Any]] = {}
    previous_counts: dict[str, int] = {}
    for entry in old_meta.get("topics_with_message_count") or []:
        tm = entry.get("topic_metadata") or {}
        if tm.get("name"):
            old_topics[tm["name"]] = tm
            previous_counts[tm["name"]] = int(entry.get("message_count", 0) or 0)

    topics: dict[str, TopicInfo] = {}
    counts: dict[str, int] = {}
    stats: list[_FileStats] = []
    reports: list[FileRepair] = []
    for f in files:
        scan = McapScan(str(f))
        fst = _FileStats(f.name)
        complete = _has_footer(f)
        tmp = f.with_name(f.name + ".repair.tmp")
        writer: _McapFile | None = None
        done_schemas: set[int] = set()
        done_channels: set[int] = set()
        batch: list[tuple[int, int, bytes]] = []
        try:
            for m in read_mcap_messages(f, recover=True, scan=scan):
                ch = scan.channels.get(m[0])
                if ch is not None:
                    counts[ch[0]] = counts.get(ch[0], 0) + 1
                fst.add(m[1])
                if not complete:
                    batch.append(m)
                    if len(batch) >= 4096:
                        writer = _flush_recovered(
                            tmp, writer, scan, batch, done_schemas, done_channels
                        )
                        batch = []
            complete = complete and scan.complete
            if not complete:
                if writer is None or batch:
                    writer = _flush_recovered(tmp, writer, scan, batch, done_schemas, done_channels)
                else:
                    _flush_recovered(tmp, writer, scan, [], done_schemas, done_channels)
                writer.close(None)
        except BaseException:
            if writer is not None:
                writer.abort()
            tmp.unlink(missing_ok=True)
            raise
        for name, info in _topics_from_scan(scan).items():
            topics.setdefault(name, info)
            counts.setdefault(name, 0)
        status = "ok"
        backup = ""
        if not complete:
            if keep_backup:
                backup_path = f.with_name(f.name + ".orig")
                os.replace(f, backup_path)
                backup = backup_path.name
            os.replace(tmp, f)
            status = "recovered" if fst.message_count else "empty"
        stats.append(fst)
        reports.append(
            FileRepair(
                path=f.name,
                status=status,
                message_count=fst.message_count,
                start_ns=fst.start_ns,
                end_ns=fst.end_ns,
                chunks=scan.chunks,
                bytes_dropped=0 if complete else scan.size_bytes - scan.good_bytes,
                reason="" if complete else scan.error,
                backup=backup,
            )
        )

    # fill in what the channels lack from the old metadata or the definitions
    defs = definitions
    for name, info in topics.items():
        old = old_topics.get(name, {})
        if not info.offered_qos_profiles and old.get("offered_qos_profiles"):
            info.offered_qos_profiles = _normalize_qos(old["offered_qos_profiles"])
        if not info.type_description_hash:
            info.type_description_hash = old.get("type_description_hash", "") or ""
        if not info.type_description_hash and info.type:
            try:
                if info.msgdef and info.msgdef_encoding == "ros2msg":
                    info.type_description_hash = compute_type_hash(info.type, info.msgdef)
                else:
                    defs = defs or DefinitionSource()
                    info.type_description_hash = defs.type_hash(info.type)
            except MessageDefinitionError:
                pass
    # topics in the old metadata but with no channel in any file (never received a message)
    for name, tm in old_topics.items():
        if name not in topics:
            topics[name] = TopicInfo(
                name=name,
                type=tm.get("type", ""),
                offered_qos_profiles=_normalize_qos(tm.get("offered_qos_profiles")),
                type_description_hash=tm.get("type_description_hash", "") or "",
            )
            counts[name] = 0
    topic_list = list(topics.values())
    custom = old_meta.get("custom_data") or None
    meta = dump_metadata(
        topic_list,
        counts,
        stats,
        custom_data=custom,
        ros_distro=str(old_meta.get("ros_distro", "") or ""),
    )
    _write_yaml_atomic(bag / "metadata.yaml", meta)
    return RepairReport(str(bag), reports, counts, previous_counts, topic_list)


def _flush_recovered(
    tmp: Path,
    writer: _McapFile | None,
    scan: McapScan,
    msgs: list[tuple[int, int, bytes]],
    written_schemas: set[int],
    written_channels: set[int],
) -> _McapFile:
    """Append recovered messages to the repaired file (schemas/channels first, as found)."""
    if writer is None:
        tmp.unlink(missing_ok=True)
        writer = _McapFile(tmp, 1 << 62)
    for sid, (name, enc, text) in sorted(scan.schemas.items()):
        if sid not in written_schemas:
            writer.add_schema(sid, name, enc, text)
            written_schemas.add(sid)
    for cid, (topic, enc, sid, md) in sorted(scan.channels.items()):
        if cid not in written_channels:
            writer.add_channel(cid, sid, topic, enc, md)
            written_channels.add(cid)
    for cid, t, data in msgs:
        writer.add_message(cid, t, data)
    writer.close_chunk()
    return writer
