"""Repair of crashed rosbag2 MCAP bags. ROS-free.

Ours because no library does it: the ``mcap`` CLI's ``recover`` is a Go tool (not a pinned
Python dependency) and rosbag2's ``ros2 bag reindex`` needs a full ROS install and rebuilds
only ``metadata.yaml``. :func:`repair_bag` reads every ``.mcap`` without a valid footer up to its
last complete chunk (``mcap``'s ``StreamReader``, :func:`.bag_reader.read_mcap_messages` with
``recover``), rewrites it as a complete, indexed file with ``mcap``'s ``Writer``
(:class:`.bag_writer.McapFileWriter`), and regenerates ``metadata.yaml`` (:mod:`.bag_meta`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .bag_defs import DefinitionSource, MessageDefinitionError, compute_type_hash
from .bag_meta import (
    BagError,
    FileStats,
    TopicInfo,
    dump_metadata,
    load_metadata,
    normalize_qos,
    write_yaml_atomic,
)
from .bag_reader import McapScan, bag_files, has_footer, read_mcap_messages, topics_from_scan
from .bag_writer import McapFileWriter

__all__ = ["FileRepair", "RepairReport", "repair_bag"]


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
        BagError: no such directory, no ``.mcap`` files, a file that is not MCAP.
    """
    bag = Path(bag_dir)
    if not bag.is_dir():
        raise BagError(f"{bag}: not a directory")
    try:
        old_meta = load_metadata(bag)
    except BagError:
        old_meta = {}
    files = bag_files(bag, old_meta)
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
    stats: list[FileStats] = []
    reports: list[FileRepair] = []
    for f in files:
        scan = McapScan(str(f))
        fst = FileStats(f.name)
        with open(f, "rb") as fh:
            complete = has_footer(fh)
        tmp = f.with_name(f.name + ".repair.tmp")
        rewrite = _Rewrite(tmp) if not complete else None
        try:
            for m in read_mcap_messages(f, recover=True, scan=scan):
                ch = scan.channels.get(m[0])
                if ch is not None:
                    counts[ch[0]] = counts.get(ch[0], 0) + 1
                fst.add(m[1])
                if rewrite is not None:
                    rewrite.add(scan, *m)
            if complete and (not scan.complete or scan.corrupt_chunks):  # damaged inside
                complete = False
                rewrite = _Rewrite(tmp)
                for m in read_mcap_messages(f, recover=True, scan=McapScan(str(f))):
                    rewrite.add(scan, *m)
            if rewrite is not None:
                rewrite.finish(scan)
        except BaseException:
            if rewrite is not None:
                rewrite.abort()
            raise
        for name, info in topics_from_scan(scan).items():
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
                reason=""
                if complete
                else "; ".join(
                    [scan.error] * bool(scan.error)
                    + [f"skipped corrupt chunk at {c}" for c in scan.corrupt_chunks]
                ),
                backup=backup,
            )
        )

    # fill in what the channels lack from the old metadata or the definitions
    defs = definitions
    for name, info in topics.items():
        old = old_topics.get(name, {})
        if not info.offered_qos_profiles and old.get("offered_qos_profiles"):
            info.offered_qos_profiles = normalize_qos(old["offered_qos_profiles"])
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
                offered_qos_profiles=normalize_qos(tm.get("offered_qos_profiles")),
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
    write_yaml_atomic(bag / "metadata.yaml", meta)
    return RepairReport(str(bag), reports, counts, previous_counts, topic_list)


class _Rewrite:
    """The repaired copy of one file: schemas and channels as they were found (new ids),
    messages in the order read, one chunk per ~4 MiB."""

    def __init__(self, tmp: Path) -> None:
        tmp.unlink(missing_ok=True)
        self.tmp = tmp
        self.w = McapFileWriter(tmp, 4 << 20)
        self._sids: dict[int, int] = {}
        self._cids: dict[int, int] = {}

    def _channel(self, scan: McapScan, cid: int) -> int:
        new = self._cids.get(cid)
        if new is None:
            topic, enc, sid, md = scan.channels[cid]
            name, senc, text = scan.schemas.get(sid, ("", "", ""))
            nsid = self._sids.get(sid)
            if nsid is None:
                nsid = self._sids[sid] = self.w.schema_id(name, senc, text) if sid else 0
            new = self._cids[cid] = self.w.add_channel(nsid, topic, enc, md)
        return new

    def add(self, scan: McapScan, cid: int, t: int, data: bytes) -> None:
        if cid in scan.channels:
            self.w.add_message(self._channel(scan, cid), t, data)

    def finish(self, scan: McapScan) -> None:
        for cid in sorted(scan.channels):  # channels that had no message recovered too
            self._channel(scan, cid)
        self.w.close(None)

    def abort(self) -> None:
        self.w.abort()
        self.tmp.unlink(missing_ok=True)
