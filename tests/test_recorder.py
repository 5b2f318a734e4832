"""recorder node: parameters, QoS profiles, and the real node as a process.

The recorder records a test publisher process (JointState at 500 Hz with SENSOR QoS, the
custom SensorReading at 100 Hz, reliable): after SIGINT/SIGTERM every SensorReading is in the
bag, in order, and every JointState the transport delivered (best effort: on this shared VM
the recorder process is sometimes not scheduled for 0.1-0.4 s, and DDS may then drop
best-effort samples; a JointState may only be missing where the SensorReading published with
it arrived late, i.e. in such a stall); after SIGKILL, excavator_bag_repair recovers all but
the last (unwritten) chunk.

Every test that starts processes uses its own ROS_DOMAIN_ID, localhost-only discovery and a
log dir in tmp_path, waits on conditions with timeouts, and ends its processes (SIGINT, wait,
SIGKILL) in a fixture.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml

from excavator_control.core import bagfile as bf
from ros_helpers import reserve_domain_id, wait_until  # tests/ is on sys.path under pytest

ROOT = Path(__file__).resolve().parents[1]
#: the test publisher sends a SensorReading with every SR_EVERY-th JointState (500 / 100 Hz)
SR_EVERY = 5
#: a SensorReading received this much later than published: the recorder was stalled
STALL_S = 0.05


def ros_env(tmp_path: Path, domain_id: int, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env.update(
        ROS_DOMAIN_ID=str(domain_id),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_LOG_DIR=str(tmp_path / "ros_log"),
        PYTHONUNBUFFERED="1",
    )
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env.update(extra)
    return env


class Proc:
    """A child process whose output lines are collected by a thread."""

    def __init__(self, args: list[str], env: dict[str, str], cwd: Path) -> None:
        self.args = args
        self.popen = subprocess.Popen(
            args,
            env=env,
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
        )
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def has(self, pattern: str) -> bool:
        return any(re.search(pattern, line) for line in list(self.lines))

    def wait_exit(self, timeout: float) -> int:
        rc = self.popen.wait(timeout=timeout)
        self._thread.join(timeout=5)
        return rc


def wait_for(cond: Callable[[], bool], timeout: float, what: str, proc: Proc | None = None) -> None:
    """Poll ``cond`` until true; fail after ``timeout`` s naming ``what``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        if proc is not None and proc.popen.poll() is not None and not cond():
            pytest.fail(f"process ended ({proc.popen.returncode}) before {what}:\n{proc.output}")
        time.sleep(0.02)
    pytest.fail(
        f"timed out after {timeout} s waiting for {what}"
        + (f"\n--- output:\n{proc.output}" if proc is not None else "")
    )


@pytest.fixture
def domain_id() -> Iterator[int]:
    """A ROS_DOMAIN_ID reserved (lock file) for this test, so concurrent test runs on the
    machine never share it."""
    d, lock = reserve_domain_id()
    try:
        yield d
    finally:
        lock.close()


@pytest.fixture
def procs() -> Iterator[Callable[..., Proc]]:
    """Start processes; all still running at the end get SIGINT, then SIGKILL (by PID)."""
    started: list[Proc] = []

    def start(args: list[str], env: dict[str, str], cwd: Path) -> Proc:
        p = Proc(args, env, cwd)
        started.append(p)
        return p

    try:
        yield start
    finally:
        for p in started:
            if p.popen.poll() is None:
                p.popen.send_signal(signal.SIGINT)
        for p in started:
            try:
                p.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait(timeout=10)


# A publisher like the graph's: JointState (SENSOR QoS) and SensorReading (reliable, keep last
# 1000: a reliable stream is only lossless within its writer's history, so deep enough for any
# stall of the recorder), with the message index in position[0] / sequence and the publish time
# in header.stamp. One JointState every 2 ms and a SensorReading with every 5th; after a stall it
# catches up at most 10 messages at a time (not in one burst: a burst of more than queue_depth
# samples would overflow any subscriber's queue). Waits for a subscriber on both, publishes for
# DURATION s, prints the counts, lingers so reliable messages arrive, exits.
PUB_SCRIPT = r"""
import json, sys, time
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from excavator_msgs.msg import SensorReading

duration, js_hz, every = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
rclpy.init()
node = Node("test_publisher")
pj = node.create_publisher(JointState, "/joint_states",
                           QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
pc = node.create_publisher(SensorReading, "/valve/sensors",
                           QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
deadline = time.monotonic() + 60
while (pj.get_subscription_count() < 1 or pc.get_subscription_count() < 1):
    if time.monotonic() > deadline:
        print("NO SUBSCRIBER", flush=True); sys.exit(2)
    rclpy.spin_once(node, timeout_sec=0.02)
time.sleep(0.3)  # let the subscriber side finish matching too
print("START", flush=True)
js = JointState(name=["boom", "arm", "bucket"], position=[0.0] * 3, velocity=[0.0] * 3,
                effort=[0.0] * 3)
sr = SensorReading(joint_names=["boom", "arm", "bucket"], encoder_counts=[1, 2, 3],
                   pressure_a_pa=[1e5] * 3, pressure_b_pa=[2e5] * 3)
clock = node.get_clock()
period = 1.0 / js_hz
t0 = time.monotonic()
due = t0
nj = nc = 0
while time.monotonic() - t0 < duration:
    stamp = clock.now().to_msg()
    js.header.stamp = stamp
    js.position[0] = float(nj)
    pj.publish(js); nj += 1
    if (nj - 1) % every == 0:
        sr.header.stamp = stamp
        sr.sequence = nc
        pc.publish(sr); nc += 1
    due = max(due + period, time.monotonic() - 10 * period)  # catch up <= 10 at a time
    time.sleep(max(0.0, due - time.monotonic()))
print("DONE " + json.dumps({"joint_states": nj, "sensors": nc}), flush=True)
end = time.monotonic() + 1.0
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
node.destroy_node()
rclpy.try_shutdown()
"""


#: The test publisher's topics as recorder ``topics`` entries (subscribed at start-up): its
#: /valve/sensors is reliable (best effort in the graph, config/recorder.yaml).
TEST_TOPICS = (
    "/joint_states sensor_msgs/msg/JointState best_effort",
    "/valve/sensors excavator_msgs/msg/SensorReading reliable",
)


def start_recorder(
    start: Callable[..., Proc], tmp_path: Path, env: dict[str, str], *extra: str
) -> Proc:
    if not extra:
        own = tmp_path / "test_topics.yaml"
        own.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"topics": list(TEST_TOPICS)}}}))
        extra = ("--params-file", str(own))
    args = [
        sys.executable,
        "-m",
        "excavator_control.nodes.recorder",
        "--ros-args",
        "--params-file",
        str(ROOT / "config" / "recorder.yaml"),
        "-p",
        f"bag_dir:={tmp_path / 'bags'}",
        "-p",
        "session:=s",
        "-p",
        "discovery_period_s:=0.2",
        "-p",
        "status_period_s:=1.0",
        *extra,
    ]
    rec = start(args, env, tmp_path)
    wait_for(lambda: rec.has(r"recording to "), 30, "the recorder to start", rec)
    return rec


def start_publisher(
    start: Callable[..., Proc], tmp_path: Path, env: dict[str, str], duration_s: float
) -> Proc:
    script = tmp_path / "pub.py"
    script.write_text(PUB_SCRIPT)
    pub = start([sys.executable, str(script), str(duration_s), "500", str(SR_EVERY)], env, tmp_path)
    wait_for(lambda: pub.has(r"^START"), 60, "the publisher to find the recorder", pub)
    return pub


def _decoded(bag: Path) -> dict[str, list[tuple[int, int, int]]]:
    """Per topic (``js``, ``sr``): (index, publish stamp ns, receive time ns) in bag order."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    reader = bf.BagReader(bag)
    store = get_typestore(Stores.EMPTY)
    for topic in ("/joint_states", "/valve/sensors"):
        info = reader.topics[topic]
        store.register(get_types_from_msg(info.msgdef, info.type))
    out: dict[str, list[tuple[int, int, int]]] = {"js": [], "sr": []}
    for m in reader.messages(["/joint_states", "/valve/sensors"]):
        if m.topic == "/joint_states":
            d = store.deserialize_cdr(m.data, "sensor_msgs/msg/JointState")
            out["js"].append((int(d.position[0]), _ns(d.header.stamp), m.timestamp_ns))
        else:
            d = store.deserialize_cdr(m.data, "excavator_msgs/msg/SensorReading")
            out["sr"].append((int(d.sequence), _ns(d.header.stamp), m.timestamp_ns))
    return out


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _decoded_indices(bag: Path) -> tuple[list[int], list[int]]:
    d = _decoded(bag)
    return [r[0] for r in d["js"]], [r[0] for r in d["sr"]]


def _unexplained_losses(rows: dict[str, list[tuple[int, int, int]]], n_js: int) -> list[int]:
    """JointState indices < ``n_js`` missing from ``rows`` although the SensorReadings published
    with them (the same or the next loop step) reached the recorder within STALL_S: losses a
    stall of the recorder does not explain."""
    latency = {k: rx - pub for k, pub, rx in rows["sr"]}
    missing = sorted(set(range(n_js)) - {r[0] for r in rows["js"]})
    return [
        m for m in missing if max(latency.get(m // SR_EVERY + d, 0) for d in (0, 1)) < STALL_S * 1e9
    ]


def _cpu_figures(rec: Proc) -> list[int]:
    return [int(m.group(1)) for line in rec.lines if (m := re.search(r"cpu (\d+)%", line))]


# ---------------------------------------------------------------------------------------------


def test_yaml_keys_match_params() -> None:
    from excavator_control.nodes.recorder import RecorderParams

    data = yaml.safe_load((ROOT / "config" / "recorder.yaml").read_text())
    params = data["/**"]["ros__parameters"]
    assert set(params) == {f.name for f in dataclasses.fields(RecorderParams)}
    built = RecorderParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in params.items()})
    assert built == RecorderParams()  # the file documents the defaults
    with pytest.raises(ValueError, match="chunk_max_age_s"):
        RecorderParams(chunk_max_age_s=0.0)
    with pytest.raises(ValueError, match="absolute"):
        RecorderParams(topics=("joint_states",))
    with pytest.raises(ValueError, match="executor"):
        RecorderParams(executor="multi")


def test_qos_profiles_and_bag_conversion() -> None:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from excavator_control.nodes.qos import (
        COMMAND,
        LATCHED,
        SENSOR,
        STATUS,
        qos_from_bag_dict,
        qos_to_bag_dict,
    )
    from excavator_control.nodes.recorder import subscription_qos

    assert (SENSOR.reliability, SENSOR.depth, SENSOR.durability) == (
        ReliabilityPolicy.BEST_EFFORT,
        1,
        DurabilityPolicy.VOLATILE,
    )
    assert (COMMAND.reliability, COMMAND.depth) == (ReliabilityPolicy.RELIABLE, 1)
    assert (LATCHED.durability, LATCHED.depth) == (DurabilityPolicy.TRANSIENT_LOCAL, 1)
    assert (STATUS.reliability, STATUS.depth) == (ReliabilityPolicy.RELIABLE, 10)
    for prof in (SENSOR, COMMAND, LATCHED, STATUS):
        d = qos_to_bag_dict(prof)
        assert d["deadline"] == bf.INFINITE_TIME
        back = qos_from_bag_dict(d)
        assert (back.reliability, back.durability, back.depth) == (
            prof.reliability,
            prof.durability,
            prof.depth,
        )
    # rosbag2's matching rule
    assert subscription_qos([SENSOR, COMMAND], 50).reliability == ReliabilityPolicy.BEST_EFFORT
    assert subscription_qos([COMMAND], 50).reliability == ReliabilityPolicy.RELIABLE
    assert subscription_qos([LATCHED], 50).durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert subscription_qos([LATCHED, COMMAND], 50).durability == DurabilityPolicy.VOLATILE


class _BlockingWriter:
    """A BagWriter stand-in whose writes block until ``release`` is set (a stalled disk)."""

    def __init__(self, fail_on_write: bool = False) -> None:
        self.release = threading.Event()
        self.fail_on_write = fail_on_write
        self.topics: list[str] = []
        self.written: list[tuple[int, int, bytes]] = []
        self.counts: dict[str, int] = {}
        self.files = ["s_0.mcap"]
        self.closed = False

    def add_topic(self, info) -> int:
        self.release.wait()
        self.topics.append(info.name)
        self.counts[info.name] = 0
        return 10 + len(self.topics)  # channel ids of its own, not the caller's slots

    def write(self, cid: int, t: int, data: bytes) -> None:
        self.release.wait()
        if self.fail_on_write:
            raise OSError(28, "No space left on device")
        self.written.append((cid, t, data))
        self.counts[self.topics[cid - 11]] += 1

    def flush_if_stale(self) -> bool:
        return False

    def write_metadata(self) -> None:
        self.release.wait()

    def close(self) -> None:
        self.closed = True


def test_bag_thread_never_blocks_the_caller_on_the_disk() -> None:
    """The executor only queues: with the disk stalled, add_topic/write return, and everything
    queued is written in order once it is back (a recorder whose callbacks waited for a split's
    fsync lost best-effort messages past queue_depth)."""
    from excavator_control.nodes.recorder import BagThread

    w = _BlockingWriter()
    bag = BagThread(w, metadata_period_s=0.01)  # type: ignore[arg-type]
    done = threading.Event()

    def executor() -> None:
        a = bag.add_topic(bf.TopicInfo("/a", "std_msgs/msg/Empty"))
        b = bag.add_topic(bf.TopicInfo("/b", "std_msgs/msg/Empty"))
        for i in range(500):
            bag.write(a if i % 2 else b, i, b"%d" % i)
        done.set()

    threading.Thread(target=executor, daemon=True).start()
    # a generous timeout, not a speed bound: a caller blocked on the disk never gets there
    assert done.wait(10.0), "BagThread.write/add_topic blocked while the disk was stalled"
    assert w.written == [] and bag.backlog > 0
    w.release.set()
    bag.close()
    assert w.closed and w.topics == ["/a", "/b"]
    # in order, each on its own topic's channel (/a = 11, /b = 12)
    assert [(cid, d) for cid, _, d in w.written] == [
        (11 if i % 2 else 12, b"%d" % i) for i in range(500)
    ]
    assert bag.counts == {"/a": 250, "/b": 250} and bag.max_backlog > 0
    bag.check()  # no error

    bad = _BlockingWriter(fail_on_write=True)
    bad.release.set()
    bag = BagThread(bad, metadata_period_s=1.0)  # type: ignore[arg-type]
    bag.write(bag.add_topic(bf.TopicInfo("/a", "std_msgs/msg/Empty")), 0, b"x")
    assert wait_until(lambda: bag.error is not None, 10.0)
    with pytest.raises(bf.BagError, match="No space left"):
        bag.check()
    bag.close()
    assert bad.closed  # the bag is still finalised as far as it goes


def test_import_message_type() -> None:
    from excavator_control.nodes.recorder import import_message_type

    fm = import_message_type("excavator_msgs/action/FollowTrajectory_FeedbackMessage")
    assert fm.__name__.endswith("FeedbackMessage")
    assert import_message_type("sensor_msgs/JointState").__name__ == "JointState"
    with pytest.raises(ImportError):
        import_message_type("sensor_msgs/msg/NoSuchType")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_record_then_signal_loses_nothing(
    tmp_path: Path, procs, domain_id: int, sig: signal.Signals
) -> None:
    env = ros_env(tmp_path, domain_id)
    extra: list[str] = []
    if sig == signal.SIGTERM:
        # auto-discovery mode (topics: [] in a params file), splitting by duration
        auto = tmp_path / "auto.yaml"
        auto.write_text("/**:\n  ros__parameters:\n    topics: []\n    max_bag_duration_s: 1.0\n")
        extra = ["--params-file", str(auto)]
    rec = start_recorder(procs, tmp_path, env, *extra)
    duration = 4.0 if sig == signal.SIGINT else 2.5
    pub = start_publisher(procs, tmp_path, env, duration)
    wait_for(lambda: pub.has(r"^DONE"), 60, "the publisher to finish", pub)
    sent = json.loads(next(ln for ln in pub.lines if ln.startswith("DONE"))[5:])
    assert pub.wait_exit(30) == 0, pub.output
    rec.popen.send_signal(sig)
    assert rec.wait_exit(30) == 0, rec.output
    assert rec.has(r"closed .*messages"), rec.output

    bag = tmp_path / "bags" / "s"
    rows = _decoded(bag)
    js, sr = [r[0] for r in rows["js"]], [r[0] for r in rows["sr"]]
    # reliable: everything, in order (a recorder that drops messages or loses its last chunk
    # to the signal fails here)
    assert sr == list(range(sent["sensors"])), "SensorReading lost or out of order"
    # best effort: in order without duplicates, and nothing missing except while the recorder
    # was stalled: the SensorReadings published with a lost JointState arrived >= STALL_S late
    assert js == sorted(set(js)), "JointState out of order or duplicated"
    unexplained = _unexplained_losses(rows, sent["joint_states"])
    lat = sorted(rx - pub for _, pub, rx in rows["sr"])
    print(
        f"\n{sig.name}: JointState {len(js)}/{sent['joint_states']} recorded (the rest lost in "
        f"recorder stalls), SensorReading {len(sr)}/{sent['sensors']}; SensorReading latency "
        f"p50 {lat[len(lat) // 2] / 1e6:.1f} ms, max {lat[-1] / 1e6:.1f} ms"
    )
    assert not unexplained, (
        f"JointStates lost while the recorder received in time: {unexplained[:20]}",
        rec.output,
    )

    info = bf.load_metadata(bag)
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics["/joint_states"]["message_count"] == len(js)
    assert topics["/valve/sensors"]["message_count"] == sent["sensors"]
    js_meta = topics["/joint_states"]["topic_metadata"]
    sr_meta = topics["/valve/sensors"]["topic_metadata"]
    assert js_meta["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert sr_meta["offered_qos_profiles"][0]["reliability"] == "reliable"
    defs = bf.DefinitionSource()
    assert js_meta["type_description_hash"] == defs.type_hash("sensor_msgs/msg/JointState")
    assert sr_meta["type_description_hash"] == defs.type_hash("excavator_msgs/msg/SensorReading")
    assert not rec.has("differs from the installed definition"), rec.output
    if sig == signal.SIGTERM:
        assert len(info["relative_file_paths"]) >= 2  # split by duration
    else:
        assert info["relative_file_paths"] == ["s_0.mcap"]
    cpu = _cpu_figures(rec)
    print(f"\nrecorder CPU per status period (500 Hz + 100 Hz): {cpu} %")


@pytest.mark.slow
def test_sigkill_then_repair_recovers_all_but_last_chunk(
    tmp_path: Path, procs, domain_id: int
) -> None:
    # (FASTDDS_BUILTIN_TRANSPORTS=UDPv4 would not keep the SIGKILLed recorder off /dev/shm:
    # with localhost-only discovery rmw_fastrtps installs SHM + UDP transports itself)
    env = ros_env(tmp_path, domain_id)
    rec = start_recorder(procs, tmp_path, env)
    start_publisher(procs, tmp_path, env, 10.0)
    t_start = time.monotonic()

    def js_count() -> int:
        counts = [
            int(m.group(1))
            for line in list(rec.lines)
            if (m := re.search(r"/joint_states (\d+) \(", line))
        ]
        return counts[-1] if counts else 0

    wait_for(lambda: js_count() >= 1500, 60, "3 s of recording", rec)
    t_kill_ns = time.time_ns()  # the publisher's stamps are system time too
    t_kill = time.monotonic()
    rec.popen.kill()
    rec.wait_exit(10)
    at_status = js_count()

    bag = tmp_path / "bags" / "s"
    assert (bag / "metadata.yaml").exists()  # written while recording
    assert (bag / "s_0.mcap").exists()
    with pytest.raises(bf.BagError):
        list(bf.read_mcap_messages(bag / "s_0.mcap"))  # no footer: not a finished file

    res = subprocess.run(
        [sys.executable, "-m", "excavator_control.tools.bag_repair", str(bag)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "recovered" in res.stdout, res.stdout

    rows = _decoded(bag)
    js, sr = [r[0] for r in rows["js"]], [r[0] for r in rows["sr"]]
    assert sr == list(range(len(sr))), "recovered SensorReading not a gap-free prefix"
    assert js == sorted(set(js)), "recovered JointState out of order or duplicated"
    unexplained = _unexplained_losses(rows, js[-1])
    assert not unexplained, f"JointStates lost while the recorder received in time: {unexplained}"
    # what is lost is what was published after the last chunk the recorder wrote (from stamps)
    lost_s = (t_kill_ns - rows["js"][-1][1]) * 1e-9
    print(
        f"\nSIGKILL after ~{t_kill - t_start:.2f} s: {at_status} JointState counted at the last "
        f"status line, {len(js)} recovered; the last recovered one was published {lost_s:.2f} s "
        f"before the kill\n{res.stdout}"
    )
    # a chunk is written once its first message is 0.8 x chunk_max_age_s = 0.8 s old (writer
    # thread, checked every 20 ms): at most ~0.8 s of data is lost, + 0.6 s for a stall
    assert lost_s <= 1.4, lost_s
    info = bf.load_metadata(bag)
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics["/joint_states"]["message_count"] == len(js)
    assert topics["/joint_states"]["topic_metadata"]["offered_qos_profiles"]


@pytest.mark.parametrize("delay_s", [0.0, 0.3, 1.0, 3.0])
def test_sigint_at_any_moment_after_start_leaves_a_valid_bag(
    tmp_path: Path, procs, domain_id: int, delay_s: float
) -> None:
    """SIGINT ``delay_s`` after the recorder's module starts (while it imports rclpy, while the
    node is created, or while it spins): the recorder exits 0 and leaves a complete bag (maybe
    empty) that the mcap and rosbags readers open. (Before its first line, while the
    interpreter itself starts, Python dies of a signal and there is no bag.)"""
    env = ros_env(tmp_path, domain_id)
    args = [
        sys.executable,
        "-m",
        "excavator_control.nodes.recorder",
        "--ros-args",
        "--params-file",
        str(ROOT / "config" / "recorder.yaml"),
        "-p",
        f"bag_dir:={tmp_path / 'bags'}",
        "-p",
        "session:=s",
    ]
    rec = procs(args, env, tmp_path)
    wait_for(lambda: rec.has(r"\[recorder\] starting"), 60, "the recorder module to start", rec)
    time.sleep(delay_s)  # the moment of the signal is what is tested, not a wait for a state
    rec.popen.send_signal(signal.SIGINT)
    assert rec.wait_exit(60) == 0, rec.output
    assert "Traceback" not in rec.output, rec.output
    bag = tmp_path / "bags" / "s"
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    info = bf.load_metadata(bag)
    (name,) = info["relative_file_paths"]
    with open(bag / name, "rb") as f:
        assert make_reader(f, validate_crcs=True).get_summary() is not None
    with Reader(bag) as r:
        assert r.message_count == info["message_count"]
    list(bf.BagReader(bag).messages())
