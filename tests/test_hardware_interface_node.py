"""hardware_interface: config, the parameter helper, and the real node against valve_sim.

Process tests (isolated domain, bounded waits, every process ended: tests/ros_helpers.py):
joint_states at the sensor rate with the right decoding; the watchdog (neutral within the
timeout, measured from stamps; latched; cleared only by reset + a fresh command); bad torque
commands rejected with a logged reason; SIGKILL of the sim -> sensor timeout on /diagnostics
and neutral commands; SIGINT/SIGTERM of the HI -> a neutral command before it exits; lockstep.
"""

from __future__ import annotations

import math
import re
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
RT_CONFIG = ROOT / "config" / "hardware_interface_realtime.yaml"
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
    from excavator_control.core.safety import SafetyParams
    from excavator_control.nodes.realtime import RealtimeParams

    keys = sorted(_hi_yaml())
    assert keys == sorted(field_names(HardwareParams) + field_names(HardwareInterfaceParams)
                          + field_names(SafetyParams) + field_names(RealtimeParams))


def test_calibration_matches_the_simulated_machine() -> None:
    """The HI's calibration must decode what valve_sim's plant encodes (plant.yaml sensors,
    hydraulics, valve) and use the machine's limits (machine.yaml)."""
    y = {k: (float(v) if isinstance(v, str) and k != "executor" else v)
         for k, v in _hi_yaml().items()}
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
        "joint_velocity_limit_rad_s": list(arm.joint_velocity_limit_rad_s),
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
    p = _declare(HardwareParams, {"watchdog_timeout_s": 1, "watchdog_latch_s": 2,
                                  "effort_limit_nm": [1, 2, 3], "joint_names": ["a", "b", "c"]})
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
    # real time: the softer inner loop for the real-time delay, as the launch file
    hi = g.start("hardware_interface", params_files=[CONFIG, RT_CONFIG], params=hi_params)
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
        # the stamp of the reading a command answers: now (the HI refuses commands whose
        # stamps lie further than stamp_tolerance_s from its clock)
        m.state_stamp = state_stamp if state_stamp is not None else m.header.stamp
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
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from excavator_msgs.msg import SensorReading, ValveCommand

    sim, hi = _graph(ros_graph)
    probe = ros_graph.probe()
    # deep probe queues: a Python probe on a loaded machine takes messages late, and the
    # graph's depth-1 profiles would then drop whatever it had not taken yet
    deep_be = QoSProfile(depth=2000, reliability=ReliabilityPolicy.BEST_EFFORT)
    s = {
        "rd": probe.subscribe("/valve/sensors", SensorReading, deep_be),
        "js": probe.subscribe("/joint_states", JointState, deep_be),
        "vc": probe.subscribe("/valve/command", ValveCommand, QoSProfile(depth=2000)),
    }
    assert probe.spin_until(lambda: len(s["js"]) >= 50, 60), ros_graph.outputs()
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
    # a joint state for every reading the HI took: the readings it answered (the sensor_stamp
    # of its ValveCommands) have a joint state of the same stamp. Not a rate: a loaded machine
    # can make the HI itself miss readings (best effort, depth 1), which is not a fault.
    # (Messages the probe lost are lost from both streams alike; a HI publishing a joint state
    # for every other reading only would give 0.5.)
    js_stamps = {stamp_ns(m) for m in js}
    answered_stamps = {stamp_ns(m.sensor_stamp) for m in vc}
    t0, t1 = min(js_stamps), max(js_stamps)
    took = {t for t in answered_stamps if t0 <= t <= t1}
    with_js = len(took & js_stamps) / max(1, len(took))
    print(f"readings the HI answered with a joint state of their stamp: {with_js:.1%}")
    assert len(took) > 100 and with_js >= 0.8, (with_js, len(took))
    # decoding, on the joint states whose reading the probe also took: the probe's own
    # best-effort reader may lose most readings (133 of 500/s seen, the HI taking 100 %), so
    # what counts is enough pairs to check, not a share
    matched = [(m, by_stamp[stamp_ns(m)]) for m in js if stamp_ns(m) in by_stamp]
    assert len(matched) >= 100, (len(matched), len(js))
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
    # (pairs with the readings the probe's best-effort reader took: enough of them, not a
    # share, as above)
    answered = [m for m in vc if stamp_ns(m.sensor_stamp) in by_stamp]
    assert len(answered) >= 100, (len(answered), len(vc))
    assert all(list(m.spool) == [0.0, 0.0, 0.0] for m in vc)


def _command_until_moving(probe: RosProbe, send, effort, vc, sign: float,
                          seconds: float = 0.5, attempts: int = 5) -> int:
    """Command ``effort`` for ``seconds`` until the HI's valve commands of that time move the
    bucket's spool (sign of ``sign``); the probe's clock when the successful attempt began. A
    stall of this Python probe (longer than the watchdog timeout between two commands) can
    trip the watchdog before the HI moved: that is the watchdog working, so reset and command
    again."""
    from std_srvs.srv import Trigger

    ok: list = []
    for _ in range(attempts):
        vc.clear()
        t_start = probe.now_ns()
        t_last = _command_for(probe, send, effort, seconds)
        ok = [m for m in vc if stamp_ns(m) <= t_last]
        if any(sign * m.spool[2] > 0.005 for m in ok):
            return t_start
        assert probe.call_service(Trigger, "/hardware_interface/reset", Trigger.Request())
    raise AssertionError(f"the HI did not move in {attempts} attempts: "
                         f"{[list(m.spool) for m in ok[-5:]]}")


def _watchdog_graph(g: RosGraph, wd: float, latch: float):
    """valve_sim + the HI with these watchdog thresholds, a probe with its subscriptions and a
    matched torque publisher, joint states flowing: (hi, probe, subs, send)."""
    sim, hi = _graph(g, hi_params={"watchdog_timeout_s": wd, "watchdog_latch_s": latch})
    probe = g.probe()
    s = _subs(probe)
    pub, send = _torque_publisher(probe)
    assert probe.spin_until(lambda: len(s["js"]) > 10, 20), g.outputs()
    assert probe.wait_matched(pub, 1, 10)
    return hi, probe, s, send


@pytest.mark.slow
def test_a_pause_of_the_commands_holds_neutral_then_resumes(ros_graph: RosGraph) -> None:
    """Commands pause for longer than watchdog_timeout_s but less than watchdog_latch_s (a late
    controller, not a dead one): the HI goes neutral (a hold, counted and reported on its own
    clock), then moves again with the next commands, with no fault and no reset."""
    wd, latch = 0.020, 5.0  # the latch far off: a pause of this Python probe never reaches it
    hi, probe, s, send = _watchdog_graph(ros_graph, wd, latch)
    effort = np.array(s["js"].last.effort) + np.array([0.0, 0.0, 150.0])  # bucket: spool > 0
    vc = s["vc"]
    _command_until_moving(probe, send, effort, vc, +1.0, 0.3)
    t_pause = probe.now_ns()
    probe.spin_for(0.3)  # no commands: > 20 ms, < 2 s
    held = [m for m in vc if stamp_ns(m) > t_pause + 100_000_000]
    assert held and all(list(m.spool) == [0.0, 0.0, 0.0] for m in held), [
        list(m.spool) for m in held[-3:]]

    def holding() -> bool:
        st = _status(s["dg"], "watchdog")
        return st is not None and any(kv.key == "holding" and kv.value == "true"
                                      for kv in st.values)

    assert probe.spin_until(holding, 3), _status(s["dg"], "watchdog")
    st = _status(s["dg"], "watchdog")
    vals = {kv.key: kv.value for kv in st.values}
    assert _level(st) == 1 and st.message.startswith("holding neutral"), st
    assert int(vals["watchdog_holds"]) >= 1 and int(vals["watchdog_trips"]) == 0, vals
    assert wd <= float(vals["neutral_after_command_s"]) < latch, vals
    # commands again: moving, no reset
    vc.clear()
    t_resume = _command_for(probe, send, effort, 0.3)
    moved = [m for m in vc if stamp_ns(m) <= t_resume and m.spool[2] > 0.005]
    assert moved, [list(m.spool) for m in list(vc)[-5:]]
    st = _status(s["dg"], "watchdog")
    assert st is not None and _level(st) < 2, st  # never latched
    # the hold was logged (WARN), no latch
    assert hi.wait_for_output(r"watchdog: no valid torque command for [0-9.]+ s: spool neutral",
                              5.0), hi.output()
    assert "latched after" not in hi.output()


@pytest.mark.slow
def test_watchdog_neutral_latched_and_reset(ros_graph: RosGraph) -> None:
    """Commands stop: the HI goes neutral (a hold) and then latches the watchdog (3 times),
    never before watchdog_timeout_s / watchdog_latch_s after it received the last command and,
    in the best of the 3, within one check period of them (the HI's own measurements, in the
    fault message: a probe stall or a late delivery cannot blur them; one episode can be late
    by a stall of the HI on a loaded machine, all of them are not); neutral from then on; fresh
    commands do not clear it, a reset does; then motion resumes with fresh commands."""
    from std_srvs.srv import Trigger

    # 15 / 30 ms: not the defaults (the two thresholds apart by more than a check period)
    wd, latch = 0.015, 0.030
    check_s = 1.0 / float(_hi_yaml()["check_rate_hz"])  # 0.01 s
    hi, probe, s, send = _watchdog_graph(ros_graph, wd, latch)
    hold = np.array(s["js"].last.effort)
    effort = hold + np.array([0.0, 0.0, 150.0])  # bucket: spool > 0
    vc = s["vc"]
    ages = []
    def latch_report(t0: int):
        """(stamp, status) of the first watchdog ERROR on /diagnostics stamped after t0."""
        for a in list(s["dg"]):
            for st in a.status:
                if "watchdog" in st.name and _level(st) == 2 and stamp_ns(a) > t0:
                    return stamp_ns(a), st
        return None

    for episode in range(3):
        sign = 1.0 if episode % 2 == 0 else -1.0  # up, down, up: away from the joint limits
        # (reports from before the commands that moved the HI are stale: before a reset)
        t0 = _command_until_moving(probe, send, hold + sign * np.array([0.0, 0.0, 150.0]), vc,
                                   sign)
        # commands stop: the fault latches, reported with the command age the HI measured
        assert probe.spin_until(lambda t0=t0: latch_report(t0) is not None, 5), hi.output()
        t_report, st = latch_report(t0)
        m_age = re.search(r"watchdog: no valid torque command for ([0-9.]+) s \(neutral after "
                          r"([0-9.]+) s", st.message)
        assert m_age, st.message
        ages.append((float(m_age.group(2)), float(m_age.group(1))))
        # from the report on (stamped after the latch) neutral only (a neutral before it can
        # be a sensor timeout of a starved sim: not the watchdog)
        probe.spin_for(0.1)
        latched = [m for m in vc if stamp_ns(m) > t_report]
        assert latched and all(list(m.spool) == [0.0, 0.0, 0.0] for m in latched)
        if episode < 2:
            resp = probe.call_service(Trigger, "/hardware_interface/reset", Trigger.Request())
            assert resp is not None and "cleared: watchdog" in resp.message, resp
    print(f"\nwatchdog {wd} / {latch} s: neutral / latched at command ages "
          f"{[(round(a * 1e3), round(b * 1e3)) for a, b in ages]} ms (the HI's clock)")
    # never before the thresholds (the message rounds to 1 ms); in the best episode within the
    # next check (10 ms) or reading (2 ms)
    assert all(a >= wd and b >= latch for a, b in ages), ages
    assert min(a for a, _ in ages) <= wd + check_s + 0.002, ages
    assert min(b for _, b in ages) <= latch + check_s + 0.002, ages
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
    # fresh commands after the reset: motion resumes (the other way)
    _command_until_moving(probe, send, hold - np.array([0.0, 0.0, 150.0]), vc, -1.0, 0.3)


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
    # the HI keeps publishing (a count, not a rate: the probe drops best-effort samples)
    assert probe.spin_until(lambda: len(s["js"]) > 50, 10.0) and hi.running, hi.output()
    assert all(list(m.spool) == [0.0, 0.0, 0.0] for m in s["vc"]), "bad commands moved a valve"

    def rejected() -> bool:
        st = _status(s["dg"], "commands")
        return st is not None and any(kv.key == "torque_rejected" and int(kv.value) >= 4
                                      for kv in st.values)


    assert probe.spin_until(rejected, 3)


def _keepalive_groups(vc, t_from_ns: int, last: int | None = None) -> list[list[tuple[int, int]]]:
    """ValveCommands stamped after ``t_from_ns`` (of the ``last`` received, default all) as
    (header stamp, age = header stamp - sensor_stamp) ns, grouped by sensor_stamp, each group
    in header-stamp order. A reading is answered once: the members after the first of a group
    are neutral keep-alives sent because no newer reading came."""
    groups: dict[int, list[tuple[int, int]]] = {}
    for m in list(vc)[-last if last else 0 :]:
        h = stamp_ns(m)
        if h > t_from_ns:
            s = stamp_ns(m.sensor_stamp)
            groups.setdefault(s, []).append((h, h - s))
    return [sorted(g) for _, g in sorted(groups.items())]


@pytest.mark.slow
def test_sim_killed_sensor_timeout_and_neutral(ros_graph: RosGraph) -> None:
    """Readings stop (the sim paused 3 times with SIGSTOP, then SIGKILLed): the HI sends neutral
    keep-alives every check period, never before sensor_timeout_s after the last reading's
    stamp and, in the best episode, within timeout + check period + 10 ms (the HI's own
    stamps: header.stamp - sensor_stamp of its keep-alives; a single episode can be late by a
    stall of the loaded machine, all of them are not); readings back after SIGCONT; after the
    SIGKILL, ERROR "sensor timeout" on /diagnostics and the HI keeps running."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile

    from excavator_control.nodes.qos import COMMAND, STATUS
    from excavator_msgs.msg import ValveCommand

    timeout_s = float(_hi_yaml()["sensor_timeout_s"])  # 0.05 s
    check_s = 1.0 / float(_hi_yaml()["check_rate_hz"])  # 0.01 s
    # (no FASTDDS_BUILTIN_TRANSPORTS=UDPv4 for the sim: with localhost-only discovery
    # rmw_fastrtps installs SHM + UDP transports itself and ignores it)
    sim, hi = _graph(ros_graph)
    probe = ros_graph.probe()
    s = _subs(probe)
    # every ValveCommand (a depth-1 reader would drop some when the probe is slow)
    vc = probe.subscribe("/valve/command", ValveCommand, QoSProfile(
        reliability=COMMAND.reliability, durability=COMMAND.durability, depth=2000))
    dg = probe.subscribe("/diagnostics", DiagnosticArray, STATUS)
    assert probe.spin_until(lambda: len(s["js"]) > 10, 20), ros_graph.outputs()
    assert probe.spin_until(lambda: _status(dg, "sensors") is not None
                            and _level(_status(dg, "sensors")) == 0, 5)

    def keepalives_since(t_ns: int, n: int) -> bool:  # (the newest commands only: cheap)
        return any(len(g) > n for g in _keepalive_groups(vc, t_ns, last=2 * n))

    episodes: list[list[tuple[int, int]]] = []  # the keep-alive group of each episode
    try:
        for _ in range(3):
            t_stop = probe.now_ns()
            sim.send_signal(signal.SIGSTOP)
            assert probe.spin_until(lambda t=t_stop: keepalives_since(t, 3), 10), hi.output()
            episodes.append(max(_keepalive_groups(vc, t_stop), key=len))
            sim.send_signal(signal.SIGCONT)
            last = episodes[-1][0][0] - episodes[-1][0][1]  # its sensor_stamp
            # readings back: commands answering newer readings
            assert probe.spin_until(
                lambda last=last: any(stamp_ns(m.sensor_stamp) > last for m in list(vc)[-20:]),
                10), hi.output()
            probe.spin_for(0.2)
    finally:
        sim.send_signal(signal.SIGCONT)
    assert "sensor readings back" in hi.output()
    dg.clear()
    t_kill = probe.now_ns()
    sim.kill()

    def timeout_reported() -> bool:
        st = _status(dg, "sensors")
        return st is not None and _level(st) == 2 and "sensor timeout" in st.message

    assert probe.spin_until(timeout_reported, 5), hi.output()
    assert probe.spin_until(lambda: keepalives_since(t_kill, 20), 10), hi.output()
    episodes.append(max(_keepalive_groups(vc, t_kill), key=len))
    assert "sensor timeout" in hi.output() and hi.running

    # the first keep-alive's age, each episode (g[0] is the answer to the reading, unless the
    # probe missed that one)
    first = [(g[1][1] if g[0][1] <= timeout_s * 1e9 else g[0][1]) * 1e-9 for g in episodes]
    periods = np.concatenate([np.diff([h for h, _ in g[1:]]) for g in episodes]) * 1e-9
    print(f"\nreadings stopped: first neutral keep-alive {[round(a * 1e3, 1) for a in first]} "
          f"ms after the last reading's stamp (3 x SIGSTOP, SIGKILL); keep-alive period p50 "
          f"{np.median(periods) * 1e3:.1f} ms")
    # never before the timeout (exact: the HI compares its clock with the reading's stamp)
    assert all(a > timeout_s * 1e9 for g in episodes for _, a in g[1:]), episodes
    # soon after it (best episode: timeout + one check period + 10 ms of scheduling)
    assert min(first) <= timeout_s + check_s + 0.010, first
    # every check period (the median: a stall only stretches some periods), all neutral
    assert np.median(periods) == pytest.approx(check_s, abs=0.003), periods
    keep = [m for m in list(vc) if stamp_ns(m) > t_kill]
    assert keep and all(list(m.spool) == [0.0, 0.0, 0.0] for m in keep)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_stop_signal_publishes_neutral_before_exit(ros_graph: RosGraph, sig: int) -> None:
    # a long watchdog: the neutral must come from the shutdown path, not from a probe stall
    sim, hi = _graph(ros_graph, hi_params={"watchdog_timeout_s": 2.0, "watchdog_latch_s": 2.0})
    probe = ros_graph.probe()
    s = _subs(probe)
    pub, send = _torque_publisher(probe)
    assert probe.spin_until(lambda: len(s["js"]) > 10, 20), ros_graph.outputs()
    assert probe.wait_matched(pub, 1, 10)
    effort = np.array(s["js"].last.effort) + np.array([0.0, 0.0, 150.0])
    _command_until_moving(probe, send, effort, s["vc"], +1.0, 0.3)  # moving when the signal comes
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
def test_lockstep_command_stands_until_its_header_stamp(ros_graph: RosGraph) -> None:
    """A lockstep command whose header.stamp lies after its state_stamp stands until then: the
    HI answers the readings before that time itself (``lockstep_held``), and waits for the
    controller on the first reading at or after it (osc_controller ``lockstep_answer: due``)."""
    from sensor_msgs.msg import JointState

    from excavator_control.nodes.qos import SENSOR

    sim, hi = _graph(
        ros_graph,
        sim_params={"time_mode": "lockstep", "lockstep_timeout_s": 2.0},
        hi_params={"lockstep": True, "use_sim_time": True, "lockstep_wait_s": 1.5,
                   "lockstep_controller_wait_s": 0.0},  # (readings flow before our answers)
    )
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from excavator_msgs.msg import ValveCommand

    probe = ros_graph.probe()
    s = _subs(probe)
    # every valve command (COMMAND keeps the last 1: a lagging probe would keep each burst's
    # newest, a held one, and see too many held)
    s["vc"] = probe.subscribe("/valve/command", ValveCommand,
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    assert probe.spin_until(lambda: s["rd"] and s["rd"].last.sequence > 50, 30), (
        ros_graph.outputs())
    period = 7_000_000  # a "controller" at 1/7 ms: one cycle on every 3rd or 4th reading
    nxt = [0]
    answered: set[int] = set()
    seen = [0]
    pubs: list = []

    def on_js(m) -> None:
        seen[0] += 1
        if not pubs:
            return
        pub = pubs[0]
        t = stamp_ns(m)
        if t in answered or t >= nxt[0] - 1:  # due (or sent again): answer, stand until next
            answered.add(t)
            nxt[0] = max(nxt[0] + period, t + 1) if nxt[0] else t + period
            from builtin_interfaces.msg import Time

            cmd = JointTorqueCommand(joint_names=list(NAMES), effort=list(m.effort))
            cmd.state_stamp = m.header.stamp
            cmd.header.stamp = Time(sec=nxt[0] // 10**9, nanosec=nxt[0] % 10**9)
            pub.publish(cmd)

    from excavator_msgs.msg import JointTorqueCommand

    # listening before the HI sees a torque publisher: from then on it waits for our answers
    # (under load the subscription can match seconds after it is created, and a reading the
    # HI waits on meanwhile would time out before the measured window)
    probe.subscribe("/joint_states", JointState, SENSOR, callback=on_js)
    assert probe.spin_until(lambda: seen[0] > 0, 20), ros_graph.outputs()
    pub, send = _torque_publisher(probe)
    pubs.append(pub)
    assert probe.wait_matched(pub, 1, 10)

    def counters() -> dict:
        """The HI's lockstep counters from a /diagnostics array of the HI received after this
        call (valve_sim publishes /diagnostics too: wait for the HI's own)."""
        n = s["dg"].received
        ok = probe.spin_until(lambda: _status(s["dg"].since(n), "commands") is not None, 10)
        # (once in a clean clone no array of the HI arrived at all: say what did)
        assert ok, ("no /diagnostics array of the hardware_interface within 10 s; the probe "
                    f"received {s['dg'].received} arrays, statuses "
                    f"{sorted({st.name for a in s['dg'] for st in a.status})}; publishers of "
                    f"/diagnostics in the graph: {probe.node.count_publishers('/diagnostics')}\n"
                    + ros_graph.outputs()[-3000:])
        st = _status(s["dg"].since(n), "commands")
        return {kv.key: int(kv.value) for kv in st.values if kv.key.startswith("lockstep_")}

    # The HI waits for answers from the moment it discovers our publisher, which can be before
    # our writer has matched its reader (discovery is not symmetric): an answer sent in that
    # moment is lost and that one wait ends after lockstep_wait_s (1.5 s), a start-up event
    # of the protocol. Count from after it: one of our answers applied, then lockstep_wait_s.
    assert probe.spin_until(
        lambda: any(stamp_ns(m.sensor_stamp) in answered for m in s["vc"]), 20), (
        ros_graph.outputs())
    probe.spin_for(1.6)
    # A window with a wait timeout is one in which a joint state (best effort) or our answer
    # was lost or this probe stalled for lockstep_wait_s: the protocol's own recovery, seen
    # once in a clean clone on a loaded machine. Measure again then (at most 3 windows); the
    # assertions below hold for a window without one.
    for window in range(3):
        before = counters()
        s["vc"].clear()
        probe.spin_for(1.5)
        vc = list(s["vc"])
        after = counters()
        delta = {k: after[k] - before.get(k, 0) for k in after}
        if delta["lockstep_wait_timeouts"] == 0:
            break
        print(f"\nnote: window {window + 1} had {delta['lockstep_wait_timeouts']} lockstep "
              f"wait timeout(s) ({len(vc)} valve commands): measuring again")
    held = [m for m in vc if stamp_ns(m.sensor_stamp) not in answered]
    assert len(vc) > 20 and held, (len(vc), len(held), delta, hi.output())
    # between two answered states, 2-3 readings held: about 2/3 of the steps
    assert 0.4 <= len(held) / len(vc) <= 0.8, (len(held), len(vc), delta)
    assert delta["lockstep_held"] > 0 and delta["lockstep_wait_timeouts"] == 0, (
        delta, before)
    wd = _status(s["dg"], "watchdog")
    assert wd is not None and _level(wd) == 0, wd


def test_lockstep_answers_each_joint_state(ros_graph: RosGraph) -> None:
    sim, hi = _graph(
        ros_graph,
        sim_params={"time_mode": "lockstep", "lockstep_timeout_s": 2.0},
        # the watchdog latches 10 ms (5 steps) of sim time after the last command
        hi_params={"lockstep": True, "use_sim_time": True, "lockstep_wait_s": 0.2,
                   "watchdog_timeout_s": 0.004, "watchdog_latch_s": 0.010,
                   "lockstep_controller_wait_s": 1.0},
    )
    probe = ros_graph.probe()
    s = _subs(probe)
    # no controller publisher: the HI holds the first reading for 1 s (the sim waits with
    # it), then answers at once and the sim runs freely
    assert probe.spin_until(lambda: s["rd"] and s["rd"].last.sequence > 200, 30), (
        ros_graph.outputs())

    def lockstep_counters() -> dict:
        st = _status(s["dg"], "commands")
        return {} if st is None else {kv.key: int(kv.value) for kv in st.values
                                      if kv.key.startswith("lockstep_")}

    # (/diagnostics at 2 Hz: wait for an array from after the sim ran freely)
    probe.spin_until(lambda: lockstep_counters().get("lockstep_immediate", 0) > 0, 15)
    lc = lockstep_counters()
    assert lc.get("lockstep_controller_timeouts") == 1 and lc["lockstep_immediate"] > 0, lc
    assert "holding this reading" in hi.output() and "within 1 s" in hi.output(), hi.output()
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
    # the HI's status (2 Hz of wall time; the probe's reliable /diagnostics reader may match
    # its writer seconds late on a loaded machine: wait for one, do not assume it is there)
    assert probe.spin_until(lambda: _status(s["dg"], "watchdog") is not None, 15), (
        ros_graph.outputs()[-2000:])
    wd = _status(s["dg"], "watchdog")
    assert wd is not None and _level(wd) == 0, wd
    # the controller stops answering: the HI answers after lockstep_wait_s (wall) and the
    # watchdog latches in sim time after 0.010 s = 5 steps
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


def test_check_timer_slows_while_readings_arrive(monkeypatch) -> None:
    """Real time: while readings arrive the check runs every ``sensor_timeout_s`` (the
    reading path runs the watchdog on every reading); a gap of a check period or more puts it
    back at ``check_rate_hz`` at once (restarted), so a stopped stream is still seen within
    the sensor timeout + one check period (``test_sim_killed_sensor_timeout_and_neutral``)."""
    import rclpy
    from rclpy.serialization import serialize_message

    import excavator_control.nodes.hardware_interface as hi_module
    from excavator_control.nodes.hardware_interface import HardwareInterface
    from excavator_msgs.msg import SensorReading

    class _Clock:  # the node module's ``time``, driven by the test
        ns = 1_700_000_000 * 10**9

        def time_ns(self) -> int:
            return self.ns

        def monotonic(self) -> float:
            return self.ns * 1e-9

        perf_counter = staticmethod(__import__("time").perf_counter)

    clock = _Clock()
    monkeypatch.setattr(hi_module, "time", clock)
    domain_id, lock = ros_helpers.reserve_domain_id()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id, args=[
        "t", "--ros-args", "--params-file", str(CONFIG)])
    try:
        hi = HardwareInterface(context=ctx)
        fast = round(1e9 / float(_hi_yaml()["check_rate_hz"]))
        idle = round(1e9 * float(_hi_yaml()["sensor_timeout_s"]))
        assert hi._check_timer.timer_period_ns == fast  # (no reading yet)
        q = np.radians([16.3, -52.3, -84.0])
        msg = SensorReading(joint_names=list(NAMES),
                            encoder_counts=[int(c) for c in np.round(q * 572.96)],
                            pressure_a_pa=[5e6] * 3, pressure_b_pa=[1e5] * 3)

        def reading(k: int) -> None:
            msg.sequence = k
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(clock.ns, 1_000_000_000)
            clock.ns += 300_000
            hi._on_reading_raw(serialize_message(msg))

        for k in range(3):
            reading(k)
            clock.ns += 1_700_000
        hi._on_check()
        assert hi._check_timer.timer_period_ns == idle and not hi._stale
        clock.ns += fast + 1  # no reading for a check period
        hi._on_check()
        assert hi._check_timer.timer_period_ns == fast and not hi._stale
        clock.ns += idle  # the sensor timeout: still checked at the fast rate
        hi._on_check()
        assert hi._stale and hi._check_timer.timer_period_ns == fast
        reading(3)
        hi._on_check()
        assert hi._check_timer.timer_period_ns == idle and not hi._stale
        hi.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
        lock.close()


def test_lockstep_controller_appearing_gets_the_held_state(ros_graph: RosGraph) -> None:
    """Lockstep start-up with a simulator that sends its first reading once and does not
    re-send it (the contract says to re-send; this one does not): the HI holds the reading,
    and when a controller appears it publishes the held reading's joint state again, so the
    controller's answer completes the step (no ``lockstep_wait_s`` expiry)."""
    from sensor_msgs.msg import JointState

    from excavator_control.nodes.qos import COMMAND, SENSOR
    from excavator_msgs.msg import SensorReading, ValveCommand

    hi = ros_graph.start("hardware_interface", params_files=[CONFIG], params={
        "lockstep": True, "use_sim_time": True, "lockstep_wait_s": 2.0,
        "lockstep_sensor_timeout_s": 30.0, "lockstep_controller_wait_s": 30.0,
        "watchdog_arm_s": 0.0})
    probe = ros_graph.probe()
    s = _subs(probe)
    vc = probe.subscribe("/valve/command", ValveCommand, COMMAND)
    js = probe.subscribe("/joint_states", JointState, SENSOR)
    reading_pub = probe.publisher("/valve/sensors", SensorReading, SENSOR)
    assert probe.wait_matched(reading_pub, 1, 30), hi.output()
    assert probe.spin_until(lambda: probe.node.count_publishers("/joint_states") > 0, 30)
    q = np.radians([16.3, -52.3, -84.0])
    msg = SensorReading(joint_names=list(NAMES), sequence=0,
                        encoder_counts=[int(c) for c in np.round(q * 572.96)],
                        pressure_a_pa=[5e6] * 3, pressure_b_pa=[1e5] * 3)
    msg.header.stamp.sec = 1  # t_0 = 1.0 s of sim time
    # the one reading, re-sent only until this probe has its joint state (best effort, and our
    # /joint_states reader may match the HI's writer after its first message); from then on
    # nothing is re-sent
    assert probe.publish_until(reading_pub, msg, lambda: len(js) > 0, 10), hi.output()
    probe.spin_for(1.0)
    assert not [m for m in vc if stamp_ns(m.sensor_stamp) == 10**9], "answered without us"
    # a controller appears: it answers only joint states that arrive from now on
    n_js = len(js)
    pub, send = _torque_publisher(probe)
    assert probe.wait_matched(pub, 1, 30), hi.output()
    assert probe.spin_until(lambda: len(js) > n_js, 10), (
        "the HI did not publish the held joint state again for the new controller\n"
        + hi.output())
    state = list(js)[-1]
    send(state.effort, state_stamp=state.header.stamp)
    assert probe.spin_until(
        lambda: any(stamp_ns(m.sensor_stamp) == 10**9 for m in vc), 10), hi.output()

    def counters() -> dict:
        st = _status(s["dg"], "commands")
        return {} if st is None else {kv.key: int(kv.value) for kv in st.values
                                      if kv.key.startswith("lockstep_")}

    assert probe.spin_until(lambda: counters().get("lockstep_answers", 0) >= 1, 10), counters()
    c = counters()
    assert c["lockstep_wait_timeouts"] == 0 and c["lockstep_controller_timeouts"] == 0, c
    assert c["lockstep_immediate"] == 0, c
