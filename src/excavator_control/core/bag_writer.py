"""Writing rosbag2 MCAP bag directories through the ``mcap`` library's ``Writer``. ROS-free.

A bag is a directory ``<bag_dir>/<session>/`` holding ``metadata.yaml`` (rosbag2 version 9,
:mod:`.bag_meta`) and ``<session>_0.mcap``, ``_1.mcap``, ... (one per split), laid out as
``rosbag2_storage_mcap`` writes them: profile ``ros2``; one schema per type (``ros2msg``, the
complete definition, :mod:`.bag_defs`); one channel per topic (``cdr``, metadata
``offered_qos_profiles`` (YAML) and ``topic_type_hash``); uncompressed chunks with message
indexes, chunk indexes, statistics and summary offsets; a ``rosbag2`` metadata record
(``serialized_metadata``, ``ROS_DISTRO``) at close.

Crash safety: ``mcap.Writer`` writes to its stream only at a chunk boundary (a chunk is
finished when it exceeds ``chunk_size``, or on ``Writer.flush()``) and for records outside
chunks; messages wait in its chunk builder. The stream handed to it here is unbuffered
(:class:`_UnbufferedFile`: every ``write`` is an ``os.write``), so each finished chunk is in
the OS as soon as the Writer finishes it: a process killed with SIGKILL loses at most the open
chunk. :meth:`BagWriter.flush_if_stale` (called from a timer) finishes a chunk whose first
message is older than ``chunk_max_age_s`` (``Writer.flush()``), which bounds that loss in time.
Schemas and channels go into the chunk of their topic's first message (``mcap.Writer`` puts
them in the chunk builder), so a truncated file still describes every message it holds.
``metadata.yaml`` is (re)written when the bag opens, when a topic or file is added, on
:meth:`BagWriter.write_metadata` and at close.

Times are integer nanoseconds throughout.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Mapping
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer

from .bag_defs import normalize_type
from .bag_meta import BagError, FileStats, TopicInfo, dump_metadata, write_yaml_atomic

__all__ = ["LIBRARY", "BagWriter", "McapFileWriter", "channel_metadata"]

LIBRARY = "excavator_osc bagfile (mcap)"
#: Bytes a message adds to a chunk besides its data (record header + fixed fields).
_MSG_OVERHEAD = 9 + 2 + 4 + 8 + 8


class _UnbufferedFile:
    """A write-only file whose ``write`` goes straight to the OS (no user-space buffer).

    Not an ``io.RawIOBase`` on purpose: ``mcap.Writer`` would wrap one in a
    ``BufferedWriter``, which would hold back finished chunks.
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0
        self.writes = 0  # number of write calls (a finished chunk shows up here)

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += len(data)
        self.writes += 1
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing to do: every write is already in the OS."""

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class McapFileWriter:
    """One ``.mcap`` file being written (``mcap.Writer`` on an unbuffered file).

    Attributes:
        pending: bytes (about) waiting in the open chunk: what a crash now loses.
        chunk_opened_at: monotonic time of the open chunk's first message.
    """

    def __init__(self, path: Path, chunk_size_bytes: int, profile: str = "ros2") -> None:
        self.path = path
        try:
            self._f = _UnbufferedFile(path)
        except FileExistsError:
            raise BagError(f"{path}: exists already, not overwriting") from None
        self._w = Writer(
            self._f,
            chunk_size=chunk_size_bytes,
            compression=CompressionType.NONE,
            enable_data_crcs=True,
        )
        self._w.start(profile=profile, library=LIBRARY)
        self._seq: dict[int, int] = {}
        self._schemas: dict[str, int] = {}
        self.pending = 0
        self.chunk_opened_at = 0.0
        self.message_count = 0
        self.start_ns = 0
        self.end_ns = 0

    @property
    def size_bytes(self) -> int:
        """Bytes written plus bytes pending in the open chunk."""
        return self._f.tell() + self.pending

    def schema_id(self, name: str, encoding: str, data: str) -> int:
        """The schema id of type ``name`` in this file (registered on first use)."""
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._schemas[name] = self._w.register_schema(
                name=name, encoding=encoding, data=data.encode("utf-8")
            )
        return sid

    def add_channel(
        self, schema_id: int, topic: str, encoding: str, metadata: Mapping[str, str]
    ) -> int:
        cid: int = self._w.register_channel(
            topic=topic, message_encoding=encoding, schema_id=schema_id, metadata=dict(metadata)
        )
        self._seq[cid] = 0
        return cid

    def add_message(self, cid: int, t: int, data: bytes) -> None:
        writes = self._f.writes
        if not self.pending:
            self.chunk_opened_at = time.monotonic()
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self._w.add_message(
            channel_id=cid, log_time=t, publish_time=t, data=data, sequence=seq & 0xFFFFFFFF
        )
        if self.message_count == 0:
            self.start_ns = self.end_ns = t
        else:
            self.start_ns = min(self.start_ns, t)
            self.end_ns = max(self.end_ns, t)
        self.message_count += 1
        # the Writer wrote (finished the chunk, this message included) or kept it pending
        self.pending = 0 if self._f.writes != writes else self.pending + len(data) + _MSG_OVERHEAD

    def close_chunk(self) -> None:
        """Finish the open chunk now (even if small): it is in the OS when this returns."""
        if self.pending:
            self._w.flush()
            self.pending = 0

    def close(self, metadata: Mapping[str, str] | None = None) -> None:
        """Last chunk, ``rosbag2`` metadata record, summary, footer; fsync; close."""
        try:
            self.close_chunk()
            if metadata is not None:
                self._w.add_metadata("rosbag2", dict(metadata))
            self._w.finish()
            self._f.fsync()
        finally:
            self._f.close()

    def abort(self) -> None:
        """Close the file as it is (no last chunk, no summary): as after a crash."""
        self._f.close()


def channel_metadata(info: TopicInfo) -> dict[str, str]:
    """An MCAP channel's metadata as rosbag2 writes it."""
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


class BagWriter:
    """Writes a rosbag2 MCAP bag directory.

    Args:
        path: the bag directory (``<bag_dir>/<session>``); must not exist.
        chunk_size_bytes: a chunk is written when its uncompressed size exceeds this.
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
        self._ids: dict[int, int] = {}  # our channel id -> the open file's channel id
        self._files: list[FileStats] = []
        self._file: McapFileWriter | None = None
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
        except OSError as exc:
            raise BagError(f"{self.path}: cannot create ({exc.strerror})") from exc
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
        self._file = McapFileWriter(self.path / fname, self.chunk_size_bytes)
        self._files.append(FileStats(fname))
        self._ids = {
            cid: self._register(info) for cid, info in sorted(self._topic_of_channel.items())
        }
        self.write_metadata()

    def _close_file(self) -> None:
        assert self._file is not None
        f, self._file = self._file, None
        stats = self._files[-1]
        meta = dump_metadata(self.topics, self.counts, self._files, custom_data=self.custom_data)
        info = meta["rosbag2_bagfile_information"]
        f.close(
            {
                "serialized_metadata": yaml.safe_dump(
                    info, default_flow_style=False, sort_keys=False
                ),
                "ROS_DISTRO": info["ros_distro"],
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
        self.topics.append(info)
        cid = len(self._channel_of_topic) + 1
        self._channel_of_topic[info.name] = cid
        self._topic_of_channel[cid] = info
        self.counts[info.name] = 0
        self._ids[cid] = self._register(info)
        self.write_metadata()
        return cid

    def _register(self, info: TopicInfo) -> int:
        """Schema (once per type and file) and channel of ``info`` in the open file."""
        f = self._file
        assert f is not None
        first = next(t for t in self.topics if t.type == info.type)  # as rosbag2: first wins
        sid = f.schema_id(first.type, first.msgdef_encoding, first.msgdef)
        return f.add_channel(sid, info.name, info.serialization_format, channel_metadata(info))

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
        f.add_message(self._ids[channel_id], timestamp_ns, data)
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
        write_yaml_atomic(
            self.path / "metadata.yaml",
            dump_metadata(self.topics, self.counts, self._files, custom_data=self.custom_data),
        )

    def abort(self) -> None:
        """Close the file without summary (as after a crash); for tests."""
        if self._file is not None:
            self._file.abort()
            self._file = None
        self._is_open = False
