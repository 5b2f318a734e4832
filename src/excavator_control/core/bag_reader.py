"""Reading rosbag2 MCAP bags through the ``mcap`` library's readers. ROS-free.

- A complete file (footer and summary) is read with ``mcap.reader.make_reader`` (the indexed
  ``SeekingReader``: summary, chunk indexes, messages in file order, CRCs checked).
- A file without a valid footer (a recorder killed with SIGKILL, a torn copy) is read with
  ``mcap.stream_reader.StreamReader`` record by record (chunk CRCs checked), which stops at the
  first incomplete or corrupt record; with ``recover`` that is where reading ends quietly
  (:class:`McapScan` says why and how many bytes were good), else it is a :class:`BagError`.

Ours: only the glue: merging ``metadata.yaml`` with the files' channels (types, QoS, hashes,
definitions), the split files' order, and turning every failure of the libraries (they raise
``McapError``, ``struct.error``, ``ValueError``, ...) into one :class:`BagError` that names the
file and says what is wrong. ``rosbags.rosbag2.Reader`` reads the same bags (tests check it),
but needs a valid ``metadata.yaml`` and a complete file, which a crashed recording lacks.

Times are integer nanoseconds throughout.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from .bag_meta import BagError, TopicInfo, load_metadata, normalize_qos

__all__ = [
    "MCAP_MAGIC",
    "BagMessage",
    "BagReader",
    "McapScan",
    "bag_files",
    "read_mcap_messages",
    "read_mcap_summary",
    "topics_from_scan",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 9 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc


@dataclass
class McapScan:
    """What reading one MCAP file found.

    Attributes:
        schemas: id -> (name, encoding, data text).
        channels: id -> (topic, message_encoding, schema_id, metadata).
        complete: the file ended with a valid footer and magic.
        error: why reading stopped early ("" if it did not).
        good_bytes: offset just past the last record that was read completely.
        size_bytes: file size.
        message_count: messages yielded.
        chunks: complete chunks read.
        metadata: MCAP metadata records, name -> key/values.
        corrupt_chunks: chunks skipped with ``recover`` (CRC mismatch, bad records inside):
            where and why.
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
    corrupt_chunks: list[str] = field(default_factory=list)


def _why(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _open(p: Path) -> BinaryIO:
    try:
        return open(p, "rb")  # noqa: SIM115 - closed by the callers
    except IsADirectoryError:
        raise BagError(f"{p}: is a directory, not an MCAP file") from None
    except OSError as exc:
        raise BagError(f"{p}: cannot open ({exc.strerror})") from exc


def has_footer(fh: BinaryIO) -> bool:
    """Does the file end with a footer record and the MCAP magic?"""
    size = os.fstat(fh.fileno()).st_size
    if size < 2 * len(MCAP_MAGIC) + _FOOTER_LEN:
        return False
    fh.seek(size - len(MCAP_MAGIC) - _FOOTER_LEN)
    tail = fh.read(len(MCAP_MAGIC) + _FOOTER_LEN)
    fh.seek(0)
    return tail[-len(MCAP_MAGIC) :] == MCAP_MAGIC and tail[0] == 0x02


def _add_schema(scan: McapScan, rec: Any) -> None:
    scan.schemas[rec.id] = (rec.name, rec.encoding, bytes(rec.data).decode("utf-8"))


def _add_channel(scan: McapScan, rec: Any) -> None:
    scan.channels[rec.id] = (rec.topic, rec.message_encoding, rec.schema_id, dict(rec.metadata))


def read_mcap_messages(
    path: str | os.PathLike[str],
    *,
    recover: bool = False,
    scan: McapScan | None = None,
    channels: set[int] | None = None,
) -> Iterator[tuple[int, int, bytes]]:
    """Yield ``(channel_id, log_time_ns, data)`` of an MCAP file in file order (each chunk's
    messages sorted by log time), reading it record by record (``mcap`` ``StreamReader``).

    Args:
        path: the ``.mcap`` file.
        recover: stop quietly at the first incomplete or corrupt record (truncated file after a
            crash) instead of raising, ``scan.error`` then says why; skip a chunk whose
            contents are corrupt (``scan.corrupt_chunks``) and read on after it.
        scan: filled with schemas, channels and what was found, as reading proceeds.
        channels: yield only these channel ids (None = all).

    Raises:
        BagError: not an MCAP file (also with ``recover``, unless shorter than the magic); or
            (without ``recover``) truncated or corrupt. The message names the file.
    """
    from mcap.records import Channel, Chunk, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    scan = scan if scan is not None else McapScan(str(path))
    p = Path(path)
    with _open(p) as fh:
        size = os.fstat(fh.fileno()).st_size
        scan.size_bytes = size
        head = fh.read(len(MCAP_MAGIC))
        fh.seek(0)
        if size == 0:
            scan.error = "empty file (0 bytes)"
        elif head != MCAP_MAGIC[: len(head)] or (size >= len(MCAP_MAGIC) and head != MCAP_MAGIC):
            raise BagError(f"{p}: not an MCAP file (bad magic)")
        elif size < len(MCAP_MAGIC):
            scan.error = "file shorter than the MCAP magic"
        if scan.error:
            if recover:
                return
            raise BagError(f"{p}: truncated ({scan.error})")
        scan.good_bytes = len(MCAP_MAGIC)
        reader = StreamReader(fh, emit_chunks=True, validate_crcs=True)
        records = iter(reader.records)
        while True:
            try:
                rec = next(records)
                if isinstance(rec, Chunk):
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except Exception as exc:  # noqa: BLE001 - CRC mismatch, bad records
                        if not recover:
                            raise
                        # the chunk's framing is intact: skip it, keep reading after it
                        scan.corrupt_chunks.append(f"offset {scan.good_bytes} ({_why(exc)})")
                        scan.good_bytes = fh.tell()
                        continue
            except StopIteration:
                scan.complete = True
                return
            except Exception as exc:  # noqa: BLE001 - mcap raises many kinds on bad input
                at = scan.good_bytes
                if fh.tell() >= size or "EndOfFile" in type(exc).__name__:
                    scan.error = (
                        "file ends after its last complete record, without data end and footer"
                        if at == size
                        else f"truncated: the record at offset {at} runs past the end of the file"
                    )
                else:
                    scan.error = f"corrupt record at offset {at} ({_why(exc)})"
                if recover:
                    return
                raise BagError(f"{p}: {scan.error}") from None
            if isinstance(rec, Chunk):
                msgs = []
                for r in inner:
                    if isinstance(r, Message):
                        if channels is None or r.channel_id in channels:
                            msgs.append((r.channel_id, r.log_time, bytes(r.data)))
                    elif isinstance(r, Schema):
                        _add_schema(scan, r)
                    elif isinstance(r, Channel):
                        _add_channel(scan, r)
                scan.chunks += 1
                scan.good_bytes = fh.tell()
                msgs.sort(key=lambda m: m[1])
                for m in msgs:
                    scan.message_count += 1
                    yield m
                continue
            scan.good_bytes = fh.tell()
            if isinstance(rec, Message):
                if channels is None or rec.channel_id in channels:
                    scan.message_count += 1
                    yield rec.channel_id, rec.log_time, bytes(rec.data)
            elif isinstance(rec, Schema):
                _add_schema(scan, rec)
            elif isinstance(rec, Channel):
                _add_channel(scan, rec)
            elif isinstance(rec, Metadata):
                scan.metadata[rec.name] = dict(rec.metadata)


def read_mcap_summary(path: str | os.PathLike[str], scan: McapScan | None = None) -> McapScan:
    """Schemas, channels and metadata of an MCAP file: from its summary section if it has one
    (``mcap`` ``SeekingReader``), else by reading it through (tolerating truncation)."""
    from mcap.reader import make_reader

    scan = scan if scan is not None else McapScan(str(path))
    p = Path(path)
    with _open(p) as fh:
        scan.size_bytes = os.fstat(fh.fileno()).st_size
        if has_footer(fh):
            try:
                summary = make_reader(fh).get_summary()
            except Exception:  # noqa: BLE001 - a damaged summary: read the file through
                summary = None
            if summary is not None and summary.channels:
                for s in summary.schemas.values():
                    _add_schema(scan, s)
                for c in summary.channels.values():
                    _add_channel(scan, c)
                scan.complete = True
                scan.good_bytes = scan.size_bytes
                return scan
    for _ in read_mcap_messages(p, recover=True, scan=scan, channels=set()):
        pass
    return scan


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: topic, receive time (ns) and serialized bytes."""

    topic: str
    timestamp_ns: int
    data: bytes


def bag_files(bag_dir: Path, meta: Mapping[str, Any] | None) -> list[Path]:
    """The bag's ``.mcap`` files: those of the metadata first, then any others by split index."""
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
    return [bag_dir / n for n in names if (bag_dir / n).is_file()]


def topics_from_scan(scan: McapScan) -> dict[str, TopicInfo]:
    """Topic -> :class:`TopicInfo` from a file's channels and schemas."""
    out = {}
    for _cid, (topic, enc, sid, md) in sorted(scan.channels.items()):
        name, schema_enc, text = scan.schemas.get(sid, ("", "", ""))
        try:
            qos = normalize_qos(md.get("offered_qos_profiles", ""))
        except BagError:
            qos = []
        out[topic] = TopicInfo(
            name=topic,
            type=name,
            offered_qos_profiles=qos,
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
    :func:`~excavator_control.core.bag_repair.repair_bag`, or with ``recover=True``.

    Raises:
        BagError: no such bag, no ``.mcap`` files, unreadable ``metadata.yaml``, a file that is
            not MCAP (here or while iterating :meth:`messages`).
    """

    def __init__(self, path: str | os.PathLike[str], *, recover: bool = False) -> None:
        p = Path(path)
        if p.is_file():
            self.path = p.parent
            self.files = [p]
            self.metadata: dict[str, Any] = {}
        elif p.is_dir():
            self.path = p
            self.metadata = load_metadata(p) if (p / "metadata.yaml").exists() else {}
            self.files = bag_files(p, self.metadata)
        else:
            raise BagError(f"{p}: no such bag directory or file")
        if not self.files:
            raise BagError(f"{p}: no .mcap files")
        self.recover = recover
        self.topics: dict[str, TopicInfo] = {}
        self.counts: dict[str, int] = {}
        try:
            self._merge_metadata()
        except (TypeError, ValueError, AttributeError) as exc:
            if isinstance(exc, BagError):
                raise
            raise BagError(f"{p / 'metadata.yaml'}: malformed ({_why(exc)})") from None
        # definitions and any topics the metadata does not list: from the files
        for f in self.files:
            for name, info in topics_from_scan(read_mcap_summary(f)).items():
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

    def _merge_metadata(self) -> None:
        for entry in self.metadata.get("topics_with_message_count") or []:
            tm = entry.get("topic_metadata", {})
            name = tm.get("name")
            if not name:
                continue
            self.topics[name] = TopicInfo(
                name=name,
                type=tm.get("type", ""),
                offered_qos_profiles=normalize_qos(tm.get("offered_qos_profiles")),
                type_description_hash=tm.get("type_description_hash", "") or "",
                serialization_format=tm.get("serialization_format", "cdr") or "cdr",
            )
            self.counts[name] = int(entry.get("message_count", 0) or 0)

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
        """Messages file by file, each file in its order (the order they were written),
        optionally filtered.

        Args:
            topics: only these topics (None = all).
            start_ns: skip messages stamped earlier than this (absolute bag time, ns).

        Raises:
            BagError: a file is corrupt or (without ``recover``) truncated.
        """
        want = None if topics is None else set(topics)
        for f in self.files:
            yield from self._file_messages(f, want, start_ns)

    def _file_messages(
        self, f: Path, want: set[str] | None, start_ns: int | None
    ) -> Iterator[BagMessage]:
        from mcap.reader import make_reader

        with _open(f) as fh:
            indexed = has_footer(fh)
            if indexed:
                try:
                    reader = make_reader(fh, validate_crcs=True)
                    summary = reader.get_summary()
                    indexed = summary is not None and bool(summary.chunk_indexes)
                except Exception:  # noqa: BLE001 - damaged summary: read record by record
                    indexed = False
            if indexed:
                it = reader.iter_messages(
                    topics=None if want is None else sorted(want),
                    start_time=start_ns,
                    # file order (chunks as written; a recorder writes in receive order):
                    # the log-time heap would cost twice the reading
                    log_time_order=False,
                )
                while True:
                    try:
                        _schema, channel, message = next(it)
                    except StopIteration:
                        return
                    except Exception as exc:  # noqa: BLE001 - mcap raises many kinds
                        raise BagError(f"{f}: corrupt MCAP data ({_why(exc)})") from None
                    yield BagMessage(channel.topic, message.log_time, bytes(message.data))
                return
        scan = McapScan(str(f))
        # channels are known only once their records are read: filter by topic lazily
        for cid, t, data in read_mcap_messages(f, recover=self.recover, scan=scan):
            if start_ns is not None and t < start_ns:
                continue
            ch = scan.channels.get(cid)
            if ch is None or (want is not None and ch[0] not in want):
                continue
            yield BagMessage(ch[0], t, data)
