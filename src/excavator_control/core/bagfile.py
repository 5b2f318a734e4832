"""Rosbag2 MCAP bag directories: write, read, repair. ROS-free. (The public face of
:mod:`.bag_meta`, :mod:`.bag_defs`, :mod:`.bag_writer`, :mod:`.bag_reader`,
:mod:`.bag_repair`.)

A bag is a directory ``<bag_dir>/<session>/`` holding ``metadata.yaml`` (rosbag2 version 9) and
``<session>_0.mcap``, ``<session>_1.mcap``, ... (one per split), as ``rosbag2_storage_mcap``
writes them, so ``ros2 bag info/play``, Foxglove (the ``mcap`` library, ``mcap_ros2``),
PlotJuggler and ``rosbags`` read them.

What the libraries do and what is ours:

- MCAP bytes are written by ``mcap``'s ``Writer`` (chunked, uncompressed, indexed, CRCs) on an
  unbuffered file, so each chunk it finishes is in the OS at once: SIGKILL loses at most the
  open chunk (:mod:`.bag_writer`); they are read by ``mcap``'s readers (``make_reader`` for
  complete files, ``StreamReader`` for truncated ones) (:mod:`.bag_reader`).
- Packages are found through ``ament_index_python``; ``.msg`` texts are parsed and RIHS01
  hashes computed by ``rosbags`` (:mod:`.bag_defs`). Ours: composing rosbag2's complete
  ``ros2msg`` definition from the verbatim texts, and the action sub-types from ``.action``
  files (no library reads those).
- Ours: ``metadata.yaml`` (rewritten while recording, for crash safety; no library writes it
  for a bag it does not write itself) (:mod:`.bag_meta`), and repairing a truncated bag (no
  Python library does) (:mod:`.bag_repair`).

Times are integer nanoseconds throughout.
"""

from __future__ import annotations

from .bag_defs import (
    SEPARATOR,
    DefinitionSource,
    MessageDefinitionError,
    ament_prefixes,
    compute_type_hash,
    normalize_type,
)
from .bag_meta import (
    INFINITE_TIME,
    METADATA_VERSION,
    BagError,
    FileStats,
    TopicInfo,
    default_qos_dict,
    dump_metadata,
    load_metadata,
    normalize_qos,
)
from .bag_reader import (
    MCAP_MAGIC,
    BagMessage,
    BagReader,
    McapScan,
    read_mcap_messages,
    read_mcap_summary,
)
from .bag_repair import FileRepair, RepairReport, repair_bag
from .bag_writer import LIBRARY, BagWriter, channel_metadata

__all__ = [
    "INFINITE_TIME",
    "LIBRARY",
    "MCAP_MAGIC",
    "METADATA_VERSION",
    "SEPARATOR",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "DefinitionSource",
    "FileRepair",
    "FileStats",
    "McapScan",
    "MessageDefinitionError",
    "RepairReport",
    "TopicInfo",
    "ament_prefixes",
    "channel_metadata",
    "compute_type_hash",
    "default_qos_dict",
    "dump_metadata",
    "load_metadata",
    "normalize_qos",
    "normalize_type",
    "read_mcap_messages",
    "read_mcap_summary",
    "repair_bag",
]
