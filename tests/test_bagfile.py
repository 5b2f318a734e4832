"""Bag files (core/bagfile.py, tools/bag_repair.py): ROS-free, plain pytest.

Round trip through our writer and two independent readers (rosbags, mcap/mcap_ros2), rosbag2
metadata fields, message definitions and type hashes, decoding custom types from the embedded
definitions alone (in a subprocess that cannot import excavator_msgs), splitting, and repair of a
truncated (crashed) bag.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from excavator_control.core import bagfile as bf
from excavator_control.tools import bag_repair

T0 = 1_700_000_000_000_000_000

GRAPH_TYPES = {
    "/valve/command": "excavator_msgs/msg/ValveCommand",
    "/valve/sensors": "excavator_msgs/msg/SensorReading",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/joint_torque_command": "excavator_msgs/msg/JointTorqueCommand",
    "/osc/tracking": "excavator_msgs/msg/TaskSpaceTracking",
    "/osc/status": "excavator_msgs/msg/ControllerStatus",
    "/sim/true_state": "excavator_msgs/msg/TrueState",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/osc/follow_trajectory/_action/feedback": (
        "excavator_msgs/action/FollowTrajectory_FeedbackMessage"
    ),
    "/osc/follow_trajectory/_action/status": "action_msgs/msg/GoalStatusArray",
}


@pytest.fixture(scope="module")
def defs() -> bf.DefinitionSource:
    src = bf.DefinitionSource()
    try:
        src.share_dir("excavator_msgs")
    except bf.MessageDefinitionError as exc:
        pytest.fail(f"excavator_msgs not installed in the ament prefix: {exc}")
    return src


@pytest.fixture(scope="module")
def store(defs: bf.DefinitionSource):
    """A rosbags typestore knowing the graph's types (from our gathered definitions)."""
    ts = get_typestore(Stores.EMPTY)
    for t in GRAPH_TYPES.values():
        ts.register(get_types_from_msg(defs.full_text(t), t))
    return ts


def _joint_state(ts, i: int) -> object:
    JS = ts.types["sensor_msgs/msg/JointState"]
    H = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    return JS(
        H(Time(i, 7), "base"),
        ["boom", "arm", "bucket"],
        np.array([float(i), 0.5, -0.25]),
        np.array([0.0, 0.0, 0.0]),
        np.array([1.0, 2.0, 3.0]),
    )


def _sensor(ts, i: int) -> object:
    SR = ts.types["excavator_msgs/msg/SensorReading"]
    H = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    return SR(
        H(Time(i, 0), ""),
        i,
        ["boom", "arm", "bucket"],
        np.array([i, -i, 3], dtype=np.int32),
        np.array([1e5, 2e5, 3e5]),
        np.array([4e5, 5e5, 6e5]),
    )


def _feedback(ts, i: int) -> object:
    FM = ts.types["excavator_msgs/action/FollowTrajectory_FeedbackMessage"]
    FB = ts.types["excavator_msgs/action/FollowTrajectory_Feedback"]
    UUID = ts.types["unique_identifier_msgs/msg/UUID"]
    return FM(
        UUID(np.arange(16, dtype=np.uint8)), FB(i / 100.0, i * 0.01, np.array([1.0, 2.0, 3.0]), 0.1)
    )


MAKERS = {
    "/joint_states": _joint_state,
    "/valve/sensors": _sensor,
    "/osc/follow_trajectory/_action/feedback": _feedback,
}


def write_test_bag(
    path: Path, defs: bf.DefinitionSource, ts, n: int = 300, **writer_kw
) -> list[tuple[str, int, int]]:
    """Bag with JointState every 2 ms, SensorReading every 10 ms, feedback every 50 ms.

    Returns the written (topic, timestamp_ns, index) in order.
    """
    qos = {
        "/joint_states": [bf.default_qos_dict(reliability="best_effort", depth=1)],
        "/valve/sensors": [bf.default_qos_dict(depth=1)],
        "/osc/follow_trajectory/_action/feedback": [bf.default_qos_dict(depth=10)],
    }
    written: list[tuple[str, int, int]] = []
    with bf.BagWriter(path, **writer_kw) as w:
        cids = {
            topic: w.add_topic(defs.topic_info(topic, GRAPH_TYPES[topic], qos[topic]))
            for topic in MAKERS
        }
        counters = dict.fromkeys(MAKERS, 0)
        for k in range(n):
            t = T0 + k * 2_000_000
            due = ["/joint_states"]
            if k % 5 == 0:
                due.append("/valve/sensors")
            if k % 25 == 0:
                due.append("/osc/follow_trajectory/_action/feedback")
            for topic in due:
                i = counters[topic]
                counters[topic] += 1
                data = bytes(ts.serialize_cdr(MAKERS[topic](ts, i), GRAPH_TYPES[topic]))
                w.write(cids[topic], t, data)
                written.append((topic, t, i))
    return written


# ---------------------------------------------------------------------------------------------


def test_definitions_are_rosbag2_msgdef_format(defs: bf.DefinitionSource) -> None:
    text = defs.full_text("sensor_msgs/msg/JointState")
    share = defs.share_dir("sensor_msgs")
    root = (share / "msg" / "JointState.msg").read_text()
    assert text.startswith(root)
    sep = "\n" + "=" * 80 + "\nMSG: "
    names = [part.split("\n", 1)[0] for part in text.split(sep)[1:]]
    assert names == ["std_msgs/Header", "builtin_interfaces/Time"]  # depth-first, each once
    # nested types of our own package, bare names resolved in the package
    fb = defs.full_text("excavator_msgs/action/FollowTrajectory_FeedbackMessage")
    assert "MSG: excavator_msgs/action/FollowTrajectory_Feedback\n" in fb
    assert "MSG: unique_identifier_msgs/UUID\n" in fb


@pytest.mark.parametrize("topic", sorted(GRAPH_TYPES))
def test_type_hashes_match_rosidl(defs: bf.DefinitionSource, topic: str) -> None:
    """The hash computed from the gathered text equals rosidl's (the installed .json)."""
    t = GRAPH_TYPES[topic]
    installed = defs.type_hash(t)
    assert installed.startswith("RIHS01_") and len(installed) == 7 + 64
    assert bf.compute_type_hash(t, defs.full_text(t)) == installed


def test_round_trip_rosbags_and_mcap(tmp_path: Path, defs, store) -> None:
    bag = tmp_path / "rt"
    written = write_test_bag(bag, defs, store, n=500, chunk_size_bytes=8 * 1024)
    assert (bag / "rt_0.mcap").exists()

    # rosbags (rosbag2 reader: metadata.yaml + mcap storage plugin)
    from rosbags.rosbag2 import Reader

    got = []
    with Reader(bag) as reader:
        assert reader.message_count == len(written)
        for conn, t, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            got.append((conn.topic, t, msg))
    assert [(g[0], g[1]) for g in got] == [(w[0], w[1]) for w in written]
    for (topic, _t, i), (_, _, msg) in zip(written, got, strict=True):
        ref = MAKERS[topic](store, i)
        if topic == "/joint_states":
            assert msg.position[0] == float(i) and list(msg.name) == ["boom", "arm", "bucket"]
        elif topic == "/valve/sensors":
            assert msg.sequence == i and list(msg.encoder_counts) == [i, -i, 3]
        else:
            assert msg.feedback.progress == ref.feedback.progress

    # mcap (indexed reader, CRCs checked) + mcap_ros2 decoding from the embedded schemas
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(bag / "rt_0.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(written)
        assert reader.get_header().profile == "ros2"
        # mcap_ros2's vendored rosidl parser rejects the action types' names
        # ("FollowTrajectory_FeedbackMessage": underscore), so decode the others with it.
        plain = [t for t in MAKERS if "/_action/" not in t]
        decoded = list(reader.iter_decoded_messages(topics=plain, log_time_order=True))
        raw = list(reader.iter_messages(log_time_order=True))
    assert [(c.topic, m.log_time) for _, c, m in raw] == [(w[0], w[1]) for w in written]
    wanted = [w for w in written if w[0] in plain]
    assert [(c.topic, m.log_time) for _, c, m, _ in decoded] == [(w[0], w[1]) for w in wanted]
    for (topic, _t, i), (schema, _c, _m, msg) in zip(wanted, decoded, strict=True):
        assert schema.encoding == "ros2msg"
        if topic == "/joint_states":
            assert msg.position[0] == float(i)
        elif topic == "/valve/sensors":
            assert msg.sequence == i

    # our own reader
    reader = bf.BagReader(bag)
    assert [(m.topic, m.timestamp_ns) for m in reader.messages()] == [(w[0], w[1]) for w in written]
    assert [m.topic for m in reader.messages(topics=["/valve/sensors"])] == [
        "/valve/sensors"
    ] * sum(1 for w in written if w[0] == "/valve/sensors")


def test_metadata_has_rosbag2_fields(tmp_path: Path, defs, store) -> None:
    bag = tmp_path / "meta"
    written = write_test_bag(bag, defs, store, n=100)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["meta_0.mcap"]
    assert info["message_count"] == len(written)
    assert info["starting_time"]["nanoseconds_since_epoch"] == written[0][1]
    assert info["duration"]["nanoseconds"] == written[-1][1] - written[0][1]
    assert info["files"][0]["message_count"] == len(written)
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == set(MAKERS)
    for name, entry in topics.items():
        tm = entry["topic_metadata"]
        assert tm["type"] == GRAPH_TYPES[name]
        assert tm["serialization_format"] == "cdr"
        assert entry["message_count"] == sum(1 for w in written if w[0] == name)
        assert tm["type_description_hash"] == defs.type_hash(GRAPH_TYPES[name])
        (qos,) = tm["offered_qos_profiles"]
        assert set(qos) >= {"history", "depth", "reliability", "durability", "deadline"}
    assert (
        topics["/joint_states"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"]
        == "best_effort"
    )
    # rosbags parses the QoS back
    from rosbags.interfaces import QosReliability
    from rosbags.rosbag2 import Reader

    with Reader(bag) as r:
        conn = next(c for c in r.connections if c.topic == "/joint_states")
        assert conn.ext.offered_qos_profiles[0].reliability == QosReliability.BEST_EFFORT
        assert conn.digest == defs.type_hash("sensor_msgs/msg/JointState")


def test_metadata_written_at_open(tmp_path: Path, defs) -> None:
    """A bag that is never closed (crash) still has a metadata.yaml naming its topics."""
    w = bf.BagWriter(tmp_path / "open").open()
    w.add_topic(defs.topic_info("/joint_states", GRAPH_TYPES["/joint_states"]))
    info = bf.load_metadata(tmp_path / "open")
    assert [t["topic_metadata"]["name"] for t in info["topics_with_message_count"]] == [
        "/joint_states"
    ]
    w.abort()


DECODE_SCRIPT = textwrap.dedent(
    """
    import importlib.abc, json, sys

    class Block(importlib.abc.MetaPathFinder):
        BLOCKED = ("excavator_msgs", "rclpy", "sensor_msgs", "std_msgs", "rosidl_runtime_py",
                   "excavator_control", "ament_index_python")
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in self.BLOCKED:
                raise ModuleNotFoundError(f"blocked for this test: {name}")
            return None

    sys.meta_path.insert(0, Block())
    try:
        import excavator_msgs  # noqa: F401
        print("excavator_msgs importable!"); sys.exit(3)
    except ImportError:
        pass
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.EMPTY)   # nothing built in: only what the bag carries
    out = {}
    with Reader(sys.argv[1]) as reader:
        for c in reader.connections:
            store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        for c, t, raw in reader.messages():
            m = store.deserialize_cdr(raw, c.msgtype)
            if c.topic == "/valve/sensors":
                out.setdefault("seq", []).append(int(m.sequence))
            elif c.topic == "/osc/follow_trajectory/_action/feedback":
                out.setdefault("progress", []).append(float(m.feedback.progress))
    from mcap_ros2.reader import read_ros2_messages
    import glob
    out["mcap_ros2"] = sum(1 for _ in read_ros2_messages(
        glob.glob(sys.argv[1] + "/*.mcap")[0], topics=["/joint_states", "/valve/sensors"]))
    print(json.dumps(out))
    """
)


def test_custom_types_decode_from_embedded_definitions_alone(tmp_path: Path, defs, store) -> None:
    bag = tmp_path / "custom"
    written = write_test_bag(bag, defs, store, n=100)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("AMENT", "PYTHON"))}
    env["AMENT_PREFIX_PATH"] = str(tmp_path / "no_prefix")  # no share/ with our .msg files
    # -I: isolated (no PYTHONPATH, no user site, no cwd); our packages are blocked on import.
    res = subprocess.run(
        [sys.executable, "-I", "-c", DECODE_SCRIPT, str(bag)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    n_sr = sum(1 for w in written if w[0] == "/valve/sensors")
    assert out["seq"] == list(range(n_sr))
    assert out["progress"] == [
        i / 100.0 for i in range(sum(1 for w in written if "feedback" in w[0]))
    ]
    assert out["mcap_ros2"] == sum(1 for w in written if "/_action/" not in w[0])


def test_split_by_size_and_duration(tmp_path: Path, defs, store) -> None:
    bag = tmp_path / "split"
    written = write_test_bag(
        bag, defs, store, n=1000, chunk_size_bytes=4096, max_file_size_bytes=40_000
    )
    info = bf.load_metadata(bag)
    files = info["relative_file_paths"]
    assert len(files) >= 3
    assert files == [f"split_{i}.mcap" for i in range(len(files))]
    assert sum(f["message_count"] for f in info["files"]) == len(written)
    for f in files:
        # approximate, like rosbag2: + the last message, indexes and the summary (schemas again)
        assert (bag / f).stat().st_size < 40_000 + 20_000
    from rosbags.rosbag2 import Reader

    with Reader(bag) as r:
        assert [(c.topic, t) for c, t, _ in r.messages()] == [(w[0], w[1]) for w in written]

    bag2 = tmp_path / "split2"
    written = write_test_bag(bag2, defs, store, n=1000, max_file_duration_ns=500_000_000)
    info = bf.load_metadata(bag2)
    assert len(info["relative_file_paths"]) == 4  # 2 s of data, 0.5 s per file
    for f in info["files"]:
        assert f["duration"]["nanoseconds"] < 500_000_000
    assert [m.timestamp_ns for m in bf.BagReader(bag2).messages()] == [w[1] for w in written]


def test_repair_truncated_bag(tmp_path: Path, defs, store, capsys) -> None:
    """A crash leaves chunks on disk and a torn last record: repair keeps every whole chunk."""
    bag = tmp_path / "crash"
    w = bf.BagWriter(bag, chunk_size_bytes=8 * 1024).open()
    cid = w.add_topic(
        defs.topic_info(
            "/joint_states",
            GRAPH_TYPES["/joint_states"],
            [bf.default_qos_dict(reliability="best_effort", depth=1)],
        )
    )
    sid = w.add_topic(defs.topic_info("/valve/sensors", GRAPH_TYPES["/valve/sensors"]))
    n_js = 0
    for k in range(2000):
        w.write(
            cid,
            T0 + k * 2_000_000,
            bytes(store.serialize_cdr(_joint_state(store, k), GRAPH_TYPES["/joint_states"])),
        )
        n_js += 1
        if k % 5 == 0:
            w.write(
                sid,
                T0 + k * 2_000_000 + 1,
                bytes(store.serialize_cdr(_sensor(store, k // 5), GRAPH_TYPES["/valve/sensors"])),
            )
    w.write_metadata()
    pending = w._file.pending  # noqa: SLF001 - bytes that a crash now loses
    assert pending > 0
    w.abort()  # as if killed: no last chunk, no summary, no footer
    mcap = bag / "crash_0.mcap"
    size_before = mcap.stat().st_size
    with open(mcap, "ab") as f:  # a torn write: half a chunk record
        f.write(bytes([0x06]) + (5000).to_bytes(8, "little") + b"\0" * 100)
    with pytest.raises(bf.BagError):
        list(bf.read_mcap_messages(mcap))

    assert bag_repair.main([str(bag)]) == 0
    out = capsys.readouterr().out
    assert "recovered" in out and "/joint_states" in out

    assert (bag / "crash_0.mcap.orig").exists()
    from mcap.reader import make_reader

    with open(mcap, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    recovered = summary.statistics.message_count
    js = [
        int(store.deserialize_cdr(m.data, GRAPH_TYPES["/joint_states"]).position[0])
        for m in bf.BagReader(bag).messages(["/joint_states"])
    ]
    assert js == list(range(len(js)))  # a gap-free prefix, in order
    assert 0.9 * n_js < len(js) < n_js  # all but the unwritten last chunk
    info = bf.load_metadata(bag)
    assert info["message_count"] == recovered
    tm = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert tm["/joint_states"]["message_count"] == len(js)
    assert tm["/joint_states"]["topic_metadata"]["type_description_hash"] == defs.type_hash(
        GRAPH_TYPES["/joint_states"]
    )
    assert (
        tm["/joint_states"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"]
        == "best_effort"
    )
    from rosbags.rosbag2 import Reader

    with Reader(bag) as r:
        assert sum(1 for _ in r.messages()) == recovered
    assert size_before > 0

    # repairing again is a no-op on a now complete file
    report = bf.repair_bag(bag)
    assert [f.status for f in report.files] == ["ok"]
    assert report.message_count == recovered


def test_reader_errors(tmp_path: Path) -> None:
    with pytest.raises(bf.BagError):
        bf.BagReader(tmp_path / "missing")
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "x_0.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(bf.BagError, match="not an MCAP"):
        list(bf.BagReader(tmp_path / "x").messages())
    with pytest.raises(bf.BagError, match="exists"):
        bf.BagWriter(tmp_path / "x").open()
    with pytest.raises(bf.MessageDefinitionError):
        bf.DefinitionSource().full_text("no_such_pkg/msg/Nothing")
