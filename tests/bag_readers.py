"""Per-topic message counts of a rosbag2 MCAP bag as three independent readers see them: the
``rosbags`` rosbag2 reader (decoding every message with the typestore built from the bag's
own definitions), Foxglove's ``mcap`` reader with ``mcap-ros2-support``'s decoder (every
message decoded), and the bag's ``metadata.yaml``. Shared by the tests that check bags
third-party tools must open (test_bag_interop.py, test_recording_start.py)."""

from __future__ import annotations

from pathlib import Path

import yaml


def metadata_counts(bag: Path) -> dict[str, int]:
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {t["topic_metadata"]["name"]: int(t["message_count"])
            for t in info["topics_with_message_count"]}


def rosbags_typestore(reader):
    """A rosbags typestore of exactly the types a bag embeds (every connection's definition)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    for c in reader.connections:
        store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
    return store


def rosbags_counts(bag: Path) -> dict[str, int]:
    """Counts from rosbags, every message deserialised (types from the bag's definitions)."""
    from rosbags.rosbag2 import Reader

    counts: dict[str, int] = {}
    with Reader(bag) as r:
        store = rosbags_typestore(r)
        for conn, _t, raw in r.messages():
            store.deserialize_cdr(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    return counts


def mcap_counts(bag: Path) -> dict[str, int]:
    """Counts from Foxglove's mcap reader; each message decoded by mcap-ros2-support, except
    the action types' (its parser refuses ``_`` in a type name: docs/bags.md, known limits)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    decoders: dict[int, object] = {}
    counts: dict[str, int] = {}
    for f in sorted(bag.glob("*.mcap")):
        with f.open("rb") as fh:
            for schema, channel, message in make_reader(fh).iter_messages():
                if schema is not None and "_" not in schema.name.rsplit("/", 1)[-1]:
                    if schema.id not in decoders:
                        decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
                    decoders[schema.id](message.data)  # type: ignore[operator]
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts
