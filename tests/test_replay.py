"""replay node: parameters, and the real node as a process publishing a bag to a receiver.

The bag is made here with BagWriter (JointState at 500 Hz, SensorReading at 100 Hz, 3 s). A
receiver process (use_sim_time) records each message's index, its DDS receive time and its
node clock. Checked: every message arrives, in order; timing error at the receiver (receive
time minus bag time, around the median) p99 <= 5 ms at rate 1.0; /clock from the replay drives
the receiver's sim-time clock; topics filter, remap, rate and start offset.

Processes are isolated (own ROS_DOMAIN_ID, localhost discovery, log dir in tmp_path) and ended
by the fixture (SIGINT, wait, SIGKILL).
"""

from __future__ import annotations

import dataclasses
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from excavator_control.core import bagfile as bf

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_000_000_000  # bag start, ns
JS_PERIOD_NS = 2_000_000  # 500 Hz
SR_PERIOD_NS = 10_000_000  # 100 Hz
SR_OFFSET_NS = 300_000


# the process helpers are shared with the recorder tests (same module layout, tests/ on sys.path)
from test_recorder import Proc, domain_id, procs, ros_env, wait_for  # noqa: E402,F401


# Receiver: JointState on argv[2], SensorReading on argv[3] ("-" = not subscribed); stops
# after argv[4] messages or argv[5] s without a message; writes rows
# (topic, index, received_timestamp_ns, node_clock_now_ns) as JSON to argv[1].
RECV_SCRIPT = r"""
import json, sys, time
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from excavator_msgs.msg import SensorReading

out, js_topic, sr_topic = sys.argv[1], sys.argv[2], sys.argv[3]
expected, idle_s, sim = int(sys.argv[4]), float(sys.argv[5]), sys.argv[6] == "1"
rclpy.init()
node = Node("test_receiver", parameter_overrides=[Parameter("use_sim_time", value=sim)])
rows = []
clock = node.get_clock()
def on_js(msg, info):
    rows.append(("js", int(msg.position[0]), info["received_timestamp"], clock.now().nanoseconds))
def on_sr(msg, info):
    rows.append(("sr", int(msg.sequence), info["received_timestamp"], clock.now().nanoseconds))
if js_topic != "-":
    node.create_subscription(JointState, js_topic, on_js,
                             QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT))
if sr_topic != "-":
    node.create_subscription(SensorReading, sr_topic, on_sr, QoSProfile(depth=200))
print("READY", flush=True)
last = time.monotonic() + 60.0  # generous until the first message
n = 0
while len(rows) < expected and time.monotonic() - last < idle_s:
    rclpy.spin_once(node, timeout_sec=0.05)
    if len(rows) != n:
        n = len(rows)
        last = time.monotonic()
with open(out, "w") as f:
    json.dump(rows, f)
print("RECEIVED", len(rows), flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


def make_bag(path: Path, seconds: float) -> tuple[int, int]:
    """JointState (index in position[0]) every 2 ms, SensorReading (sequence) every 10 ms."""
    defs = bf.DefinitionSource()
    ts = get_typestore(Stores.EMPTY)
    for t in ("sensor_msgs/msg/JointState", "excavator_msgs/msg/SensorReading"):
        ts.register(get_types_from_msg(defs.full_text(t), t))
    JS, SR = ts.types["sensor_msgs/msg/JointState"], ts.types["excavator_msgs/msg/SensorReading"]
    H, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    n_js, n_sr = int(seconds * 500), int(seconds * 100)
    events = [(T0 + i * JS_PERIOD_NS, 0, i) for i in range(n_js)]
    events += [(T0 + i * SR_PERIOD_NS + SR_OFFSET_NS, 1, i) for i in range(n_sr)]
    events.sort()
    with bf.BagWriter(path) as w:
        cj = w.add_topic(
            defs.topic_info(
                "/joint_states",
                "sensor_msgs/msg/JointState",
                [bf.default_qos_dict(reliability="best_effort", depth=1)],
            )
        )
        cs = w.add_topic(
            defs.topic_info(
                "/valve/sensors",
                "excavator_msgs/msg/SensorReading",
                [bf.default_qos_dict(depth=10)],
            )
        )
        for t, kind, i in events:
            if kind == 0:
                m = JS(H(Time(0, 0), ""), ["boom"], np.array([float(i)]), np.zeros(1), np.zeros(1))
                w.write(cj, t, bytes(ts.serialize_cdr(m, "sensor_msgs/msg/JointState")))
            else:
                m = SR(
                    H(Time(0, 0), ""),
                    i,
                    ["boom"],
                    np.array([1], dtype=np.int32),
                    np.ones(1),
                    np.ones(1),
                )
                w.write(cs, t, bytes(ts.serialize_cdr(m, "excavator_msgs/msg/SensorReading")))
    return n_js, n_sr


def bag_time(kind: str, i: int) -> int:
    return T0 + (i * JS_PERIOD_NS if kind == "js" else i * SR_PERIOD_NS + SR_OFFSET_NS)


def run_replay(
    procs,
    domain_id: int,
    tmp_path: Path,
    bag: Path,
    expected: int,
    *params: str,
    js_topic: str = "/joint_states",
    sr_topic: str = "/valve/sensors",
    sim: bool = False,
) -> tuple[list[list], Proc]:
    env = ros_env(tmp_path, domain_id)
    script = tmp_path / "recv.py"
    script.write_text(RECV_SCRIPT)
    out = tmp_path / "rows.json"
    recv = procs(
        [
            sys.executable,
            str(script),
            str(out),
            js_topic,
            sr_topic,
            str(expected),
            "3.0",
            "1" if sim else "0",
        ],
        env,
        tmp_path,
    )
    wait_for(lambda: recv.has("^READY"), 60, "the receiver", recv)
    replay = procs(
        [
            sys.executable,
            "-m",
            "excavator_control.nodes.replay",
            "--ros-args",
            "--params-file",
            str(ROOT / "config" / "replay.yaml"),
            "-p",
            f"bag:={bag}",
            "-p",
            "wait_for_subscribers_s:=30.0",
            "-p",
            "start_delay_s:=0.5",
            *params,
        ],
        env,
        tmp_path,
    )
    assert replay.wait_exit(120) == 0, replay.output  # exits by itself when done
    assert recv.wait_exit(60) == 0, recv.output
    return json.loads(out.read_text()), replay


def _pcts(values: list[float]) -> tuple[float, float, float]:
    v = np.sort(np.abs(np.asarray(values)))
    return float(np.percentile(v, 50)), float(np.percentile(v, 99)), float(v[-1])


# ---------------------------------------------------------------------------------------------


def test_yaml_keys_match_params() -> None:
    from excavator_control.nodes.replay import ReplayParams

    data = yaml.safe_load((ROOT / "config" / "replay.yaml").read_text())
    params = data["/**"]["ros__parameters"]
    assert set(params) == {f.name for f in dataclasses.fields(ReplayParams)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
    values["bag"] = "x"
    assert ReplayParams(**values) == ReplayParams(bag="x")  # the file documents the defaults
    with pytest.raises(ValueError, match="bag"):
        ReplayParams()
    with pytest.raises(ValueError, match="rate"):
        ReplayParams(bag="x", rate=0.0)
    with pytest.raises(ValueError, match="remap"):
        ReplayParams(bag="x", remap=("a=b",))
    assert ReplayParams(bag="x", remap=("/a:=/b",)).remap_table() == {"/a": "/b"}


@pytest.mark.slow
def test_replay_every_message_in_order_with_timing_and_clock(
    tmp_path: Path, procs, domain_id: int
) -> None:
    bag = tmp_path / "bag"
    n_js, n_sr = make_bag(bag, 3.0)
    # SCHED_FIFO playback thread (granted as root, a warning otherwise): inside the full
    # suite the replay's own scheduling p99 reached 15 ms without it on this 2-core machine
    rows, replay = run_replay(
        procs, domain_id, tmp_path, bag, n_js + n_sr, "-p", "publish_clock:=true",
        "-p", "realtime_priority:=50", sim=True,
    )
    js = [r for r in rows if r[0] == "js"]
    sr = [r for r in rows if r[0] == "sr"]
    assert [r[1] for r in js] == list(range(n_js)), "JointState lost or out of order"
    assert [r[1] for r in sr] == list(range(n_sr)), "SensorReading lost or out of order"

    # timing at the receiver: (receive time - bag time) around its median
    delay = np.array([r[2] - bag_time(r[0], r[1]) for r in rows], dtype=float)
    err_ms = (delay - np.median(delay)) / 1e6
    p50, p99, mx = _pcts(err_ms)
    sched = re.search(r"scheduling error p50 (\d+) us, p99 (\d+) us, max (\d+) us", replay.output)
    print(
        f"\nreplay timing error at the receiver (ms): p50 {p50:.3f} p99 {p99:.3f} max {mx:.3f}; "
        f"replay's own scheduling error (us): {sched.groups() if sched else '?'}"
    )
    assert p99 <= 5.0

    # /clock: the receiver's sim-time clock follows bag time
    lag_ms = np.array([bag_time(r[0], r[1]) - r[3] for r in rows], dtype=float) / 1e6
    c50, c99, cmax = _pcts(lag_ms)
    print(f"sim clock vs bag time at receipt (ms): p50 {c50:.3f} p99 {c99:.3f} max {cmax:.3f}")
    assert all(r[3] > 0 for r in rows), "receiver's sim clock never set from /clock"
    assert c99 <= 5.0 + 5.0  # /clock at 200 Hz (<= 5 ms old) + delivery


@pytest.mark.slow
def test_replay_filter_remap_rate_offset(tmp_path: Path, procs, domain_id: int) -> None:
    bag = tmp_path / "bag"
    _, n_sr = make_bag(bag, 3.0)
    offset_s = 1.0
    expected = n_sr - int(offset_s * 100)
    over = tmp_path / "over.yaml"  # ':=' inside a value needs quoting: use a params file
    over.write_text(
        "/**:\n  ros__parameters:\n    topics: ['/valve/sensors']\n"
        "    remap: ['/valve/sensors:=/replayed/sensors']\n"
    )
    rows, _ = run_replay(
        procs,
        domain_id,
        tmp_path,
        bag,
        expected,
        "--params-file",
        str(over),
        "-p",
        "rate:=2.0",
        "-p",
        f"start_offset_s:={offset_s}",
        js_topic="/joint_states",
        sr_topic="/replayed/sensors",
    )
    assert all(r[0] == "sr" for r in rows), "a filtered-out topic was replayed"
    assert [r[1] for r in rows] == list(range(100, n_sr))
    # rate 2: bag period 10 ms -> 5 ms apart
    gaps_ms = np.diff([r[2] for r in rows]) / 1e6
    assert abs(float(np.median(gaps_ms)) - 5.0) < 0.5
    span_s = (rows[-1][2] - rows[0][2]) / 1e9
    assert abs(span_s - (expected - 1) * 0.005) < 0.05
