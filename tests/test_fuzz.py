"""Fuzz from outside: malformed-but-typed messages on every input topic of the running graph.

A real-time graph holds its pose (valve_sim, hardware_interface, osc_controller as started by
the launcher, no recorder). A probe then sends, per input, ``N_PER_INPUT`` messages of the
input's own type, each malformed one way (NaN / inf / huge values, empty and mismatched
arrays, unknown and duplicate joints, stamps zero, far past and far future, the arm's
q = 0, encoder counts at int32 min/max, pressures of -1e8 / 1e300 Pa):

- ``/valve/sensors`` (hardware_interface), ``/joint_torque_command`` (hardware_interface),
- ``/joint_states`` (osc_controller), ``/valve/command`` (valve_sim).

Each input also gets bytes that are no message of its type (``Publisher.publish`` sends bytes
as they are): empty, the bare encapsulation header, a valid message cut short, its byte order
flag flipped, random bytes; the nodes read their inputs as bytes (node_kit/wire.py) and must
reject these like any other malformed message.

Checks: every node is still running; each node counted rejections (their /diagnostics; the
graph's depth-1 profiles overwrite a burst, so a node sees a fraction of what was sent);
and no bad input moved the arm: the true tip (``/sim/true_state``) stays within
``MAX_TIP_MOTION_M`` of where it held, and no joint exceeds its speed limit. A latched fault
(neutral spools: the watchdog on a starved machine, the loop monitor) is safe and allowed.
The counts are printed.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

import ros_helpers
from ros_helpers import RosGraph, stamp_ns

N_PER_INPUT = 10_000
MAX_TIP_MOTION_M = 0.02
NAMES = ["boom", "arm", "bucket"]
SPEED_LIMIT = np.array([1.4, 1.85, 4.7])
I32 = 2**31 - 1


def _stamp(ns: int):
    from builtin_interfaces.msg import Time

    ns = max(0, ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _h(m, stamp):
    """``m`` with ``header.stamp`` set."""
    m.header.stamp = stamp
    return m


def _bad_stamps(now_ns: int) -> list[int]:
    return [0, now_ns - 3600 * 10**9, now_ns + 3600 * 10**9, now_ns - 10 * 10**9]


def _sensor_cases(now_ns: int) -> list:
    from excavator_msgs.msg import SensorReading

    ok_c, ok_p = [163, -523, -840], [5.0e6, 3.0e6, 1.0e6]
    cases = []
    for counts in ([I32, -523, -840], [-I32 - 1, 0, 0], [0, 0, 0], [163, -523]):
        cases.append(dict(encoder_counts=counts, pressure_a_pa=ok_p, pressure_b_pa=ok_p))
    for p in ([math.nan, 0, 0], [math.inf, 0, 0], [-1e8, 0, 0], [1e300, 1e5, 1e5], []):
        cases.append(dict(encoder_counts=ok_c, pressure_a_pa=p, pressure_b_pa=ok_p))
    for names in (["boom", "arm", "swing"], ["boom", "boom", "arm"], [], ["boom", "arm"]):
        cases.append(dict(joint_names=names, encoder_counts=ok_c, pressure_a_pa=ok_p,
                          pressure_b_pa=ok_p))
    out = []
    for k, c in enumerate(cases):
        m = SensorReading(joint_names=c.pop("joint_names", NAMES), sequence=10**9 + k, **c)
        out.append(m)
    for s in _bad_stamps(now_ns):  # plausible content, impossible stamps
        out.append(_h(SensorReading(joint_names=NAMES, encoder_counts=ok_c,
                                    pressure_a_pa=ok_p, pressure_b_pa=ok_p), _stamp(s)))
    return out


def _torque_cases(now_ns: int) -> list:
    from excavator_msgs.msg import JointTorqueCommand

    now = _stamp(now_ns)
    cases = [_h(JointTorqueCommand(joint_names=NAMES, effort=e, state_stamp=now), now)
             for e in ([math.nan, 0, 0], [math.inf, 0, 0], [1e9, 0, 0], [-1e300, 0, 0],
                       [0.0, 0.0], [])]
    for names in (["boom", "arm", "swing"], ["arm", "arm", "bucket"], []):
        cases.append(_h(JointTorqueCommand(joint_names=names, effort=[0.0, 0.0, 0.0],
                                           state_stamp=now), now))
    for s in _bad_stamps(now_ns):
        cases.append(_h(JointTorqueCommand(joint_names=NAMES, effort=[9000.0, 7000.0, 3000.0],
                                           state_stamp=_stamp(s)), _stamp(s)))
    return cases


def _state_cases(now_ns: int) -> list:
    from sensor_msgs.msg import JointState

    q = [0.28, -0.91, -1.47]
    now = _stamp(now_ns)
    cases = [_h(JointState(name=NAMES, position=p, velocity=[0.0] * 3), now)
             for p in ([0.0, 0.0, 0.0], [math.nan, 0, 0], [1e300, 0, 0], [math.inf] * 3,
                       [0.1, 0.2], [])]
    for names in (["boom", "arm", "swing"], ["boom", "boom", "arm"], []):
        cases.append(_h(JointState(name=names, position=q, velocity=[0.0] * 3), now))
    for s in _bad_stamps(now_ns):
        cases.append(_h(JointState(name=NAMES, position=q, velocity=[0.0] * 3), _stamp(s)))
    return cases


def _valve_cases(now_ns: int) -> list:
    from excavator_msgs.msg import ValveCommand

    return [ValveCommand(joint_names=n, spool=s)
            for n, s in ((NAMES, [math.nan, 0.0, 0.0]), (NAMES, [math.inf, 0, 0]),
                         (NAMES, [0.0, 0.0]), (NAMES, []), (["boom", "arm", "swing"], [0.0] * 3),
                         (["boom", "boom", "arm"], [0.0] * 3), ([], []))]


def _garbage(valid) -> list[bytes]:
    """Bytes that no message of ``valid``'s type serializes to (or that decode to nonsense)."""
    import random

    from rclpy.serialization import serialize_message

    raw = serialize_message(valid)
    rng = random.Random(len(raw))
    return [b"", b"\x00\x01\x00\x00", raw[: len(raw) // 2], b"\x00\x00" + raw[2:],
            bytes(rng.randrange(256) for _ in range(len(raw))),
            raw[:4] + b"\xff\xff\xff\x7f" * ((len(raw) - 4) // 4)]


def _with_garbage(make):
    """``make``'s cases followed by undecodable bytes built from its first case."""
    def cases(now_ns: int) -> list:
        typed = make(now_ns)
        return typed + _garbage(typed[0])
    return cases


def _counter(diags, status: str, key: str) -> int:
    best = 0
    for arr in diags:
        for s in arr.status:
            if s.name == status:
                for kv in s.values:
                    if kv.key == key:
                        best = max(best, int(float(kv.value)))
    return best


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_fuzzed_inputs_never_crash_a_node_nor_move_the_arm(tmp_path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from excavator_control.nodes.qos import COMMAND, SENSOR, STATUS
    from excavator_msgs.msg import JointTorqueCommand, SensorReading, TrueState, ValveCommand

    g = RosGraph(tmp_path)
    try:
        launch = g.start(["excavator_launch", "record:=false"], name="launch")
        probe = g.probe("fuzz_probe")
        deep = QoSProfile(depth=2000, reliability=ReliabilityPolicy.BEST_EFFORT)
        true = probe.subscribe("/sim/true_state", TrueState, deep, maxlen=None)
        diags = probe.subscribe("/diagnostics", DiagnosticArray, STATUS, maxlen=None)
        assert probe.spin_until(lambda: len(true) > 50, 60.0), g.outputs()[-3000:]
        probe.spin_for(1.0)
        inputs = [
            ("/valve/sensors", SensorReading, SENSOR, _with_garbage(_sensor_cases)),
            ("/joint_torque_command", JointTorqueCommand, COMMAND, _with_garbage(_torque_cases)),
            ("/joint_states", JointState, SENSOR, _with_garbage(_state_cases)),
            ("/valve/command", ValveCommand, COMMAND, _with_garbage(_valve_cases)),
        ]
        pubs = {t: probe.publisher(t, typ, qos) for t, typ, qos, _ in inputs}
        for t in pubs:
            assert probe.wait_matched(pubs[t], 1, 20.0), (t, g.outputs()[-3000:])
        n0 = true.received
        tip0 = np.array(true.last.tip_pose)
        sent = {}
        t_start = time.monotonic()
        for topic, _typ, _qos, make in inputs:
            k = 0
            while k < N_PER_INPUT:
                for m in make(probe.now_ns()):
                    pubs[topic].publish(m)
                    k += 1
                probe.spin_once(0.0)
            sent[topic] = k
        probe.spin_for(1.0)
        wall = time.monotonic() - t_start
        states = true.since(n0)
        tips = np.array([s.tip_pose for s in states])
        vel = np.array([s.velocity_rad_s for s in states])
        motion = float(np.max(np.hypot(*(tips[:, :2] - tip0[:2]).T))) if len(tips) else math.nan
        fastest = np.max(np.abs(vel), axis=0) if len(vel) else np.full(3, math.nan)
        rejected = {
            "hardware_interface readings": _counter(diags, "hardware_interface: sensors",
                                                    "readings_rejected"),
            "hardware_interface torque": _counter(diags, "hardware_interface: commands",
                                                  "torque_rejected"),
            "osc_controller states": _counter(diags, "osc_controller: joint states",
                                              "states_rejected"),
            "valve_sim commands": _counter(diags, "valve_sim: driver", "commands_rejected"),
        }
        print(f"\nfuzz: sent {sent} in {wall:.1f} s; rejected (as counted by the nodes) "
              f"{rejected}; true tip moved at most {motion * 1e3:.2f} mm over "
              f"{len(states)} ground-truth samples; fastest joints {fastest.round(3).tolist()} "
              f"rad/s")
        assert launch.running, launch.output()[-4000:]
        out = launch.output()
        assert "Traceback" not in out and "exited with code" not in out, out[-4000:]
        assert len(states) > 10 and stamp_ns(states[-1]) > stamp_ns(states[0])
        assert motion < MAX_TIP_MOTION_M, (motion, out[-3000:])
        assert np.all(fastest <= SPEED_LIMIT), fastest
        # every input reached its node (keep-last-1 profiles overwrite a burst: the nodes see
        # and count a fraction of what was sent, the rest never arrives)
        assert all(v > 0 for v in rejected.values()), rejected
        assert launch.stop(timeout=60) == 0, launch.output()[-3000:]
    finally:
        g.close()
        ros_helpers.machine_overloaded()
