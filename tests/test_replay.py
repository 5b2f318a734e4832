"""replay node: parameters, and the real node as a process publishing a bag to a receiver.

The bag is made here with BagWriter (JointState at 500 Hz, SensorReading at 100 Hz, 3 s). A
receiver process (use_sim_time) records each message's index, its DDS receive time and its
node clock. Checked: the replay publishes every message; the reliable SensorReadings all
arrive, in order, the best-effort JointStates in order and all of them except where the
receiver was stalled (its SensorReadings of that moment arrived late; on this shared VM a
process sometimes does not run for 0.1-0.8 s); the messages arrive with the bag's timing
(receive time minus bag time has the same floor throughout the bag: a stall makes messages
late, a replay ahead of or behind the bag's timing shifts the floor); /clock from the replay
drives the receiver's sim-time clock; topics filter, remap, rate and start offset. How precise
the timing is (percentiles of the error at the receiver, the replay's own scheduling error) is
a benchmark figure: ``python bench/bench_replay.py``.

Processes are isolated (own ROS_DOMAIN_ID, localhost discovery, log dir in tmp_path) and ended
by the fixture (SIGINT, wait, SIGKILL).
"""

from __future__ import annotations

import dataclasses
import json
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
import test_recorder  # noqa: E402
from test_recorder import Proc, ros_env, wait_for  # noqa: E402

procs = test_recorder.procs  # the fixtures (assignments: no ruff F401/F811)
domain_id = test_recorder.domain_id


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
                # reliable, keep last 1000: replayed with this QoS, so no stall of the
                # receiver overflows the writer's history (the test counts on every one)
                [bf.default_qos_dict(depth=1000)],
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


#: Timing checks. The bag's time is cut into TIMING_BINS bins; the floor of a bin is the 5th
#: percentile of (receive time - bag time / rate) over its messages. A stall of the machine only
#: delays messages (it can lift the floor of the bins it covers); the TIMING_BINS_SPARED highest
#: floors are left out (stalls of up to ~0.6 s of a 3 s bag), the others must lie within
#: FLOOR_SPREAD_S. A replay that publishes without waiting spreads the floors over the bag's
#: length; one at a rate 1 % off over 24 ms.
TIMING_BINS = 10
TIMING_BINS_SPARED = 2
FLOOR_SPREAD_S = 0.020
#: the receiver's sim clock within this of the bag time, for the best message of a bin
CLOCK_TOLERANCE_S = 0.050
#: a SensorReading this much later than its bin's floor: the receiver was stalled
STALL_S = 0.050


def _bins(rows: list[list]) -> np.ndarray:
    """The timing bin of each row (by bag time)."""
    t = np.array([bag_time(r[0], r[1]) for r in rows], dtype=float)
    edges = np.linspace(t.min(), t.max(), TIMING_BINS + 1)
    return np.clip(np.searchsorted(edges, t, side="right") - 1, 0, TIMING_BINS - 1)


def delays(rows: list[list], rate: float = 1.0) -> np.ndarray:
    """Per row: receive time - bag time / rate, s (a constant plus latency and stalls)."""
    return np.array([r[2] - bag_time(r[0], r[1]) / rate for r in rows], dtype=float) / 1e9


def delay_floors(rows: list[list], rate: float = 1.0) -> np.ndarray:
    """The bins' delay floors (5th percentile of :func:`delays` per bin), s."""
    d, b = delays(rows, rate), _bins(rows)
    return np.array([np.percentile(d[b == k], 5) for k in range(TIMING_BINS) if np.any(b == k)])


def floor_spread(rows: list[list], rate: float = 1.0) -> tuple[float, np.ndarray]:
    """(spread of the bins' delay floors without the TIMING_BINS_SPARED highest, s; the floors
    from the lowest, s)."""
    floors = delay_floors(rows, rate)
    kept = np.sort(floors)[: len(floors) - TIMING_BINS_SPARED]
    return float(kept[-1] - kept[0]), floors - floors.min()


@pytest.mark.slow
def test_replay_every_message_in_order_with_timing_and_clock(
    tmp_path: Path, procs, domain_id: int
) -> None:
    bag = tmp_path / "bag"
    n_js, n_sr = make_bag(bag, 3.0)
    rows, replay = run_replay(
        procs, domain_id, tmp_path, bag, n_js + n_sr, "-p", "publish_clock:=true", sim=True
    )
    assert f"published {n_js + n_sr} messages" in replay.output, replay.output
    js = [r for r in rows if r[0] == "js"]
    sr = [r for r in rows if r[0] == "sr"]
    assert [r[1] for r in sr] == list(range(n_sr)), "SensorReading lost or out of order"
    js_i = [r[1] for r in js]
    assert js_i == sorted(set(js_i)), "JointState out of order or duplicated"
    # a best-effort JointState may be missing only where the receiver was stalled: a
    # SensorReading due with it (bag time) arrived >= STALL_S later than the usual delay
    usual = float(np.median(delay_floors(rows)))
    late = {r[1]: dl - usual >= STALL_S for r, dl in zip(sr, delays(sr), strict=True)}
    missing = sorted(set(range(n_js)) - set(js_i))
    unexplained = [
        i
        for i in missing
        if not any(late.get((i * JS_PERIOD_NS) // SR_PERIOD_NS + k, True) for k in (0, 1))
    ]
    assert not unexplained, f"JointStates lost while the receiver was not stalled: {unexplained}"

    # timing: the floor of receive time - bag time is the same throughout the bag
    spread, floors = floor_spread(rows)
    print(
        f"\nreplay: {len(js)}/{n_js} JointState, {len(sr)}/{n_sr} SensorReading received; delay "
        f"floor per 0.3 s of bag (ms, from the lowest): {np.round(floors * 1e3, 1).tolist()}; "
        f"spread without the {TIMING_BINS_SPARED} highest {spread * 1e3:.1f} ms"
    )
    assert spread <= FLOOR_SPREAD_S, (spread, replay.output)

    # /clock: the receiver's sim-time clock follows bag time (in every bin but stalled ones)
    lag = np.abs(np.array([bag_time(r[0], r[1]) - r[3] for r in rows], dtype=float)) / 1e9
    bins = _bins(rows)
    best = np.array([lag[bins == k].min() for k in range(TIMING_BINS) if np.any(bins == k)])
    print(
        f"sim clock vs bag time at receipt, best per bin (ms): {np.round(best * 1e3, 1).tolist()}"
    )
    assert all(b2[3] >= a[3] for a, b2 in zip(rows, rows[1:], strict=False)), "sim clock went back"
    assert np.sum(best <= CLOCK_TOLERANCE_S) >= TIMING_BINS - TIMING_BINS_SPARED, (
        "the receiver's sim clock does not follow the bag's time"
    )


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
    # rate 2: the bag's timing at half the time scale (bag period 10 ms -> 5 ms apart)
    spread, floors = floor_spread(rows, rate=2.0)
    assert spread <= FLOOR_SPREAD_S, (spread, floors)
