"""hardware_interface: config, the parameter helper, and the real node against valve_sim.

Process tests (isolated domain, bounded waits, every process ended: tests/ros_helpers.py):
joint_states at the sensor rate with the right decoding; the watchdog (neutral within the
timeout, measured from stamps; latched; cleared only by reset + a fresh command); bad torque
commands rejected with a logged reason; SIGKILL of the sim -> sensor timeout on /diagnostics
and neutral commands; SIGINT/SIGTERM of the HI -> a neutral command before it exits; lockstep.
"""

from __future__ import annotations

import math
import signal
from pathlib import Path

import numpy as np
import pytest
import yaml

import ros_helpers
from excavator_control.core.hardware import HardwareParams
from excavator_control.nodes.hardware_interface import HardwareInterfaceParams
from excavator_control.nodes.params import (
    ParameterError,
    declare_dataclass,
    field_names,
    reject_unknown_parameters,
)
from excavator_sim.core.plant import load_plant_params
from ros_helpers import RosGraph, RosProbe, machine_overloaded, stamp_ns

ros_graph = ros_helpers.ros_graph  # the per-test graph fixture
ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "hardware_interface.yaml"
SIM_CONFIG = ROOT / "config" / "valve_sim.yaml"
NAMES = ["boom", "arm", "bucket"]
A = np.array([2.827e-3, 2.376e-3, 1.963e-3])
B = np.array([1.865e-3, 1.414e-3, 1.257e-3])
R = np.array([0.21, 0.19, 0.09])


def _hi_yaml() -> dict:
    data = yaml.safe_load(CONFIG.read_text())
    assert list(data) == ["/**"] and list(data["/**"]) == ["ros__parameters"]
    return data["/**"]["ros__parameters"]


# --------------------------------------------------------------------------------------------
# config (no ROS)
# --------------------------------------------------------------------------------------------


def test_yaml_keys_match_params_dataclasses() -> None:
    keys = sorted(_hi_yaml())
    assert keys == sorted(field_names(HardwareParams) + field_names(HardwareInterfaceParams))


def test_calibration_matches_the_simulated_machine() -> None:
    """The HI's calibration must decode what valve_sim's plant encodes (plant.yaml sensors,
    hydraulics, valve) and use the machine's limits (machine.yaml)."""
    y = {k: (float(v) if isinstance(v, str) else v) for k, v in _hi_yaml().items()}
    pp, arm = load_plant_params(ROOT / "config" / "plant.yaml")
    pairs = {
        "joint_names": list(arm.joint_names),
        "encoder_counts_per_rad": list(pp.sensors.encoder_counts_per_rad),
        "encoder_offset_counts": list(pp.sensors.encoder_offset_counts),
        "encoder_sign": list(pp.sensors.encoder_sign),
        "cap_area_m2": list(pp.hydraulics.cap_area_m2),
        "rod_area_m2": list(pp.hydraulics.rod_area_m2),
        "moment_arm_m": list(pp.hydraulics.moment_arm_m),
        "flow_gain_rad_s": list(pp.valve.flow_gain_rad_s),
        "joint_lower_deg": list(arm.joint_lower_deg),
        "joint_upper_deg": list(arm.joint_upper_deg),
        "effort_limit_nm": list(arm.joint_effort_limit_nm),
    }
    for k, want in pairs.items():
        assert y[k] == want, f"hardware_interface.yaml {k} = {y[k]} but the machine has {want}"
    # the YAML's values are valid parameters
    HardwareParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in y.items()
                      if k in field_names(HardwareParams)})


# --------------------------------------------------------------------------------------------
# nodes/params.py (an in-process node in a private context)
# --------------------------------------------------------------------------------------------


def _declare(cls, overrides: dict, strict: bool = False):
    import rclpy
    from rclpy.parameter import Parameter

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node(
            "hardware_interface", context=ctx, start_parameter_services=False,
            parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()],
        )
        try:
            out = declare_dataclass(node, cls)
            if strict:
                reject_unknown_parameters(node)
            return out
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_params_helper_defaults_and_overrides() -> None:
    p = _declare(HardwareParams, {})
    assert p == HardwareParams()
    # ints are accepted for floats (params files, -p x:=1), arrays come back as tuples
    p = _declare(HardwareParams, {"watchdog_timeout_s": 1, "effort_limit_nm": [1, 2, 3],
                                  "joint_names": ["a", "b", "c"]})
    assert p.watchdog_timeout_s == 1.0 and p.effort_limit_nm == (1.0, 2.0, 3.0)
    assert p.joint_names == ("a", "b", "c")


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"encoder_sign": [1, 1]}, "'encoder_sign': expected a list of 3 integers, got 2"),
        ({"watchdog_timeout_s": "fast"}, "'watchdog_timeout_s': expected a number"),
        ({"encoder_sign": [1.0, 1.0, 1.0]}, "'encoder_sign': expected a list of 3 integers"),
        ({"watchdog_timeout_s": -1.0}, "'watchdog_timeout_s': out of range"),
        ({"lockstep": 1}, "'lockstep': expected a boolean"),
        ({"joint_names": ["a", "a", "b"]}, "'joint_names': need 3 distinct"),
    ],
)
def test_params_helper_errors_name_node_and_parameter(overrides: dict, match: str) -> None:
    cls = HardwareInterfaceParams if "lockstep" in overrides else HardwareParams
    with pytest.raises(ParameterError) as ei:
        _declare(cls, overrides)
    msg = str(ei.value)
    assert msg.startswith("hardware_interface: parameter '"), msg
    assert match in msg, msg


def test_params_helper_rejects_unknown_parameters() -> None:
    with pytest.raises(ParameterError, match="'watchdog_timout_s': unknown parameter"):
        _declare(HardwareParams, {"watchdog_timout_s": 0.5}, strict=True)
    _declare(HardwareParams, {"use_sim_time": True}, strict=True)  # rclpy's own: fine


# --------------------------------------------------------------------------------------------
# the node as a process
# --------------------------------------------------------------------------------------------


def _graph(g: RosGraph, hi_params: dict | None = None, sim_params: dict | None = None,
           sim_env: dict | None = None):
    sim = g.start("valve_sim", params_files=[SIM_CONFIG], params=sim_params, env=sim_env)
    # these tests drive the HI with a few commands at a time: no arming delay unless asked
    # (the arming itself is tested in test_hardware_core.py)
    hi_params = {"watchdog_arm_s": 0.0, **(hi_params or {})}
    hi = g.start("hardware_interface", params_files=[CONFIG], params=hi_params)
    return sim, hi


def _subs(probe: RosProbe) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from excavator_control.nodes.qos import COMMAND, SENSOR, STATUS
    from excavator_msgs.msg import SensorReading, ValveCommand

    return {
        "rd": probe.subscribe("/valve/sensors", SensorReading, SENSOR),
        "js": probe.subscribe("/joint_states", JointState, SENSOR),
        "vc": probe.subscribe("/valve/command", ValveCommand, COMMAND),
        "dg": probe.subscribe("/diagnostics", DiagnosticArray, STATUS),
    }


def _status(dg, name_part: str):
    """The newest DiagnosticStatus whose name contains name_part (or None)."""
    for arr in reversed(dg):
        for s in arr.status:
            if name_part in s.name:
                return s
    return None


def _level(s) -> int:
    return s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)


def _torque_publisher(probe: RosProbe):
    from excavator_control.nodes.qos import COMMAND
    from excavator_msgs.msg import JointTorqueCommand

    pub = probe.publisher("/joint_torque_command", JointTorqueCommand, COMMAND)

    def send(effort, names=NAMES, state_stamp=None, until=None) -> int:
        """Publish once, or (``until``: a condition) re-publish until it holds (5 s)."""
        m = JointTorqueCommand(joint_names=list(names), effort=[float(x) for x in effort])
        m.header.stamp = probe.node.get_clock().now().to_msg()
        if state_stamp is not None:
            m.state_stamp = state_stamp
        if until is None:
            pub.publish(m)
        else:
            assert probe.publish_until(pub, m, until, 5.0)
        return probe.now_ns()

    return pub, send


def _command_for(probe: RosProbe, send, effort, seconds: float, period: float = 0.002,
                 log: list[int] | None = None) -> int:
    """Publish ``effort`` every ``period`` for ``seconds``; the time of the last publish
    (all publish times appended to ``log`` if given)."""
    import time

    end = time.monotonic() + seconds
    last = 0
    while time.monotonic() < end:
        last = send(effort)
        if log is not None:
            log.append(last)
        probe.spin_for(period)
    return last


@pytest.mark.slow
def test_joint_states_at_the_sensor_rate_with_correct_decoding(ros_graph: RosGraph) -> None:
    sim, hi = _graph(ros_graph)
    probe = ros_graph.probe()
    s = _subs(probe)
    assert probe.spin_until(lambda: len(s["js"]) >= 50, 20), ros_graph.outputs()
    for k in ("rd", "js", "vc"):
        s[k].clear()
    probe.spin_for(3.0)
    rd, js, vc = s["rd"], s["js"], s["vc"]
    by_stamp = {stamp_ns(m): m for m in rd}
    span = (stamp_ns(rd.last) - stamp_ns(rd[0])) * 1e-9
    rd_seq_rate = (rd.last.sequence - rd[0].sequence) / span
    js_rate = len(js) / 3.0
    rd_rate = len(rd) / 3.0
    print(f"\nreadings {rd_seq_rate:.1f}/s published, {rd_rate:.1f}/s received; joint_states "
          f"{js_rate:.1f}/s received; valve commands {len(vc) / 3.0:.1f}/s received")
    # every joint state comes from one reading (same stamp); rate like the readings' (both
    # streams are best-effort to this probe, so compare what arrived)
    assert js_rate >= 0.8 * rd_rate, (js_rate, rd_rate)
    matched = [(m, by_stamp[stamp_ns(m)]) for m in js if stamp_ns(m) in by_stamp]
    assert len(matched) >= 0.5 * len(js), (len(matched), len(js))
    for j, r in matched:
        assert list(j.name) == NAMES
        counts = np.array(r.encoder_counts, dtype=float)
        assert np.allclose(j.position, counts / 572.96, rtol=0, atol=1e-12)
        tau = (np.array(r.pressure_a_pa) * A - np.array(r.pressure_b_pa) * B) * R
        assert np.allclose(j.effort, tau, rtol=1e-12, atol=1e-9)
        assert len(j.velocity) == 3 and all(math.isfinite(v) for v in j.velocity)
    # at rest: the filtered velocity is ~0; the effort holds the arm up against gravity
    assert np.allclose(js.last.velocity, 0.0, atol=0.05)
    assert js.last.effort[0] > 500.0
    # a ValveCommand per reading, answering it (sensor_stamp), neutral without torque commands
    assert len(vc) >= 0.5 * len(rd)
    answered = [m for m in vc if stamp_ns(m.sensor_stamp) in by_stamp]
    assert len(answered) >= 0.5 * len(vc)
    assert all(list(m.spool) == [0.0, 0.0, 0.0] for m in vc)


@pytest.mark.slow
def test_watchdog_neutral_latched_and_reset(ros_graph: RosGraph) -> None:
    from std_srvs.srv import Trigger

    wd = 0.025  # a little above the default 0.010 s: the probe is Python on a loaded machine
    sim, hi = _graph(ros_graph, hi_params={"watchdog_timeout_s": wd})
    probe = ros_graph.probe()
    s = _subs(probe)
    pub, send = _torque_publisher(probe)
    assert probe.spin_until(lambda: len(s["js"]) > 10, 20), ros_graph.outputs()
    assert probe.wait_matched(pub, 1, 10)
    hold = np.array(s["js"].last.effort)
    effort = hold + np.array([0.0, 0.0, 150.0])  # bucket: spool ~ +0.04
    vc = s["vc"]
    vc.clear()
    sent: list[int] = []
    t_last = _command_for(probe, send, effort, 0.5, log=sent)
    ok = [m for m in vc if stamp_ns(m) <= t_last]
    assert ok and any(m.spool[2] > 0.005 for m in ok), [list(m.spool) for m in ok[-5:]]
    # commands stop: neutral within the watchdog timeout (+ one reading / check period)
    assert probe.spin_until(lambda: _status(s["dg"], "watchdog") is not None
                            and _level(_status(s["dg"], "watchdog")) == 2, 5), ros_graph.outputs()
    moving = next(i for i, m in enumerate(vc) if m.spool[2] > 0.005)
    after = vc[moving:]
    first_neutral = next(m for m in after if list(m.spool) == [0.0, 0.0, 0.0])
    # the reaction counts from the last torque command published before the neutral one (if
    # this Python probe stalled for longer than the timeout while commanding, that stall is
    # what the watchdog caught)
    t_cmd = max(t for t in sent if t < stamp_ns(first_neutral))
    reaction = (stamp_ns(first_neutral) - t_cmd) * 1e-9
    print(f"\nwatchdog {wd} s: first neutral ValveCommand {reaction * 1e3:.1f} ms after the "
          f"last torque command (stamps){'' if t_cmd == t_last else ' (probe stall)'}")
    overloaded, note = machine_overloaded()
    slack = 0.1 if overloaded else 0.015  # one reading / check period, + scheduling if starved
    assert wd - 0.001 <= reaction <= wd + slack, (reaction, note)
    i = after.index(first_neutral)
    assert all(list(m.spool) == [0.0, 0.0, 0.0] for m in after[i:])
    st = _status(s["dg"], "watchdog")
    assert "watchdog: no valid torque command" in st.message
    assert "watchdog: no valid torque command" in hi.output()
    # latched: fresh commands alone do not clear it
    vc.clear()
    _command_for(probe, send, effort, 0.3)
    assert vc and all(list(m.spool) == [0.0, 0.0, 0.0] for m in vc)
    # reset (commands stopped): cleared, but still neutral until a fresh command
    probe.spin_for(0.1)
    resp = probe.call_service(Trigger, "/hardware_interface/reset", Trigger.Request())
    assert resp is not None and resp.success, resp
    assert "cleared: watchdog" in resp.message, resp.message
    vc.clear()
    probe.spin_for(0.3)
    assert vc and all(list(m.spool) == [0.0, 0.0, 0.0] for m in vc)
    resp2 = probe.call_service(Trigger, "/hardware_interface/reset", Trigger.Request())
    assert "nothing to clear" in resp2.message
    # fresh commands after the reset: motion resumes
    vc.clear()
    _command_for(probe, send, hold - np.array([0.0, 0.0, 150.0]), 0.3)
    assert any(m.spool[2] < -0.005 for m in vc), [list(m.spool) for m in vc[-5:]]


@pytest.mark.slow
def test_bad_torque_commands_are_rejected_with_a_reason(ros_graph: RosGraph) -> None:
    sim, hi = _graph(ros_graph)
    probe = ros_graph.probe()
    s = _subs(probe)
    pub, send = _torque_publisher(probe)
    assert probe.spin_until(lambda: len(s["js"]) > 10, 20), ros_graph.outputs()
    assert probe.wait_matched(pub, 1, 10)
    # one at a time: COMMAND QoS keeps only the newest command (depth 1)
    for effort, names, logged in [
        ([math.nan, 0.0, 0.0], NAMES, "JointTorqueCommand rejected: non-finite effort"),
        ([0.0, 0.0], NAMES, "JointTorqueCommand rejected: effort has 2 values for 3 joint names"),
        ([0.0, 0.0, 0.0], ["boom", "arm", "swing"], "(unknown: ['swing'])"),
        ([1.0e7, 0.0, 0.0], NAMES, "beyond the sanity bound 100000.0 N m"),
    ]:
        send(effort, names=names, until=lambda s=logged: s in hi.output())
    s["js"].clear()
    s["vc"].clear()
    probe.spin_for(0.5)
    assert hi.running and len(s["js"]) > 50
    assert all(list(m.spool) == [0.0, 0.0, 0.0] for m in s["vc"]), "bad commands moved a valve"

    def rejected() -> bool:
        st = _status(s["dg"], "commands")
        return st is not None and any(kv.key == "torque_rejected" and int(kv.value) >= 4
                                      for kv in st.values)


    assert probe.spin_until(rejected, 3)


@pytest.mark.slow
def test_sim_killed_sensor_timeout_and_neutral(ros_graph: RosGraph) -> None:
    # UDP only for the sim: SIGKILL would leave its shared-memory files in /dev/shm
    sim, hi = _graph(ros_graph, sim_env={"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"})
    probe = ros_graph.probe()
    s = _subs(probe)
    assert probe.spin_until(lambda: len(s["js"]) > 10, 20), ros_graph.outputs()
    assert probe.spin_until(lambda: _status(s["dg"], "sensors") is not None
                            and _level(_status(s["dg"], "sensors")) == 0, 5)
    s["dg"].clear()
    t_kill = probe.now_ns()
    sim.kill()

    def timeout_reported() -> bool:
        st = _status(s["dg"], "sensors")
        return st is not None and _level(st) == 2 and "sensor timeout" in st.message

    assert probe.spin_until(timeout_reported, 5), hi.output()
    n0 = len(s["vc"])
    probe.spin_for(0.5)
    assert len(s["vc"]) - n0 >= 20, "neutral ValveCommands every check period (100 Hz)"
    assert "sensor timeout" in hi.output() and hi.running
    # the answers to the last readings, then a gap of ~sensor_timeout_s, then neutral
    # keepalives every check period (10 ms), all neutral
    vc = [m for m in s["vc"] if stamp_ns(m) > t_kill - 100_000_000]
    stamps = np.array([stamp_ns(m) for m in vc])
    gaps = np.diff(stamps) * 1e-9
    k = int(np.argmax(gaps))
    print(f"\nafter SIGKILL of the sim: first neutral keepalive {gaps[k] * 1e3:.1f} ms after "
          f"the last answered reading; keepalive period p50 "
          f"{np.median(gaps[k + 1:]) * 1e3:.1f} ms")
    overloaded, note = machine_overloaded()
    # under overload the answer to the last reading can itself leave late, which shortens the
    # gap: only the upper bound (neutral soon enough) is a safety property
    lower = 0.0 if overloaded else 0.045
    assert lower <= gaps[k] <= 0.05 + (0.3 if overloaded else 0.03), (gaps[k], note)
    assert all(list(m.spool) == [0.0, 0.0, 0.0] for m in vc[k + 1:])
    if not overloaded:
        assert np.median(gaps[k + 1:]) == pytest.approx(0.010, abs=0.003)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_stop_signal_publishes_neutral_before_exit(ros_graph: RosGraph, sig: int) -> None:
    # a long watchdog: the neutral must come from the shutdown path, not from a probe stall
    sim, hi = _graph(ros_graph, hi_params={"watchdog_timeout_s": 2.0})
    probe = ros_graph.probe()
    s = _subs(probe)
    pub, send = _torque_publisher(probe)
    assert probe.spin_until(lambda: len(s["js"]) > 10, 20), ros_graph.outputs()
    assert probe.wait_matched(pub, 1, 10)
    effort = np.array(s["js"].last.effort) + np.array([0.0, 0.0, 150.0])
    _command_for(probe, send, effort, 0.3)
    assert s["vc"] and s["vc"].last.spool[2] > 0.005, list(s["vc"].last.spool)
    hi.send_signal(sig)
    for _ in range(5000):  # keep commanding: the neutral must come from the shutdown path
        if not hi.running:
            break
        send(effort)
        probe.spin_for(0.002)
    assert hi.wait(10) == 0, hi.output()
    probe.spin_for(0.3)
    assert list(s["vc"].last.spool) == [0.0, 0.0, 0.0], list(s["vc"].last.spool)
    assert "published neutral ValveCommand on shutdown" in hi.output()


@pytest.mark.slow
def test_lockstep_answers_each_joint_state(ros_graph: RosGraph) -> None:
    sim, hi = _graph(
        ros_graph,
        sim_params={"time_mode": "lockstep", "lockstep_timeout_s": 2.0},
        hi_params={"lockstep": True, "use_sim_time": True, "lockstep_wait_s": 0.2},
    )
    probe = ros_graph.probe()
    s = _subs(probe)
    # no controller publisher: the HI answers at once and the sim runs freely
    assert probe.spin_until(lambda: s["rd"] and s["rd"].last.sequence > 200, 30), (
        ros_graph.outputs())
    # a "controller" answering every joint state with the holding torque
    pub, send = _torque_publisher(probe)
    answered: dict[int, object] = {}

    def on_js(m) -> None:
        answered[stamp_ns(m)] = m.header.stamp
        send(m.effort, state_stamp=m.header.stamp)

    from sensor_msgs.msg import JointState

    from excavator_control.nodes.qos import SENSOR

    probe.subscribe("/joint_states", JointState, SENSOR, callback=on_js)
    assert probe.wait_matched(pub, 1, 10)
    probe.spin_for(0.5)
    s["vc"].clear()
    seq0 = s["rd"].last.sequence
    probe.spin_for(1.5)
    steps = s["rd"].last.sequence - seq0
    print(f"\nlockstep with a Python controller answering: {steps / 1.5:.0f} steps/s of wall time")
    assert steps > (10 if machine_overloaded()[0] else 50)
    # every ValveCommand answers a joint state we answered (same stamp), stamped in sim time
    vc = s["vc"]
    assert vc and all(stamp_ns(m.sensor_stamp) in answered for m in vc)
    assert all(stamp_ns(m) == stamp_ns(m.sensor_stamp) for m in vc)
    wd = _status(s["dg"], "watchdog")
    assert wd is not None and _level(wd) == 0, wd
    # the controller stops answering: the HI answers after lockstep_wait_s (wall) and the
    # watchdog trips in sim time after 0.010 s = 5 steps
    for sub in list(probe.node.subscriptions):  # the torque publisher stays: no "answer now"
        if sub.topic_name == "/joint_states":
            probe.node.destroy_subscription(sub)

    def tripped() -> bool:
        st = _status(s["dg"], "watchdog")
        return st is not None and _level(st) == 2

    assert probe.spin_until(tripped, 10), hi.output()
    st = _status(s["dg"], "commands")
    waits = next(int(kv.value) for kv in st.values if kv.key == "lockstep_wait_timeouts")
    assert waits >= 5
