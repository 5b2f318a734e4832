"""valve_sim: parameters, the ROS-free driver logic, and the real node as a process.

Process tests (isolated domain, bounded waits, every process ended: tests/ros_helpers.py):
realtime publishes sensors at about the configured rate with exact 1/rate stamp steps;
lockstep publishes /clock, does not advance before the first answer, and gives the same sensor
stream bit for bit for the same command sequence; a lockstep timeout steps with the spool
neutral; the command timeout takes the spool to neutral in realtime; bad commands are rejected
with a logged reason.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

import ros_helpers
from excavator_control.core.paths import config_dir
from excavator_control.nodes.params import field_names
from excavator_sim.core.plant import Plant, load_plant_params
from excavator_sim.nodes.valve_sim import CommandInvalid, SimDriver, ValveSimParams
from ros_helpers import RosGraph, RosProbe, machine_overloaded, stamp_ns

ros_graph = ros_helpers.ros_graph  # the per-test graph fixture
ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "valve_sim.yaml"
NAMES = ["boom", "arm", "bucket"]


# --------------------------------------------------------------------------------------------
# parameters and driver logic (no ROS)
# --------------------------------------------------------------------------------------------


def test_yaml_keys_match_params_dataclass() -> None:
    data = yaml.safe_load(CONFIG.read_text())
    assert list(data) == ["/**"] and list(data["/**"]) == ["ros__parameters"]
    keys = list(data["/**"]["ros__parameters"])
    from excavator_control.nodes.realtime import RealtimeParams

    assert sorted(keys) == sorted(field_names(ValveSimParams) + field_names(RealtimeParams))
    # the file's values are the dataclass defaults (the YAML documents them)
    defaults, rt = ValveSimParams(), RealtimeParams()
    for k, v in data["/**"]["ros__parameters"].items():
        d = getattr(defaults, k) if hasattr(defaults, k) else getattr(rt, k)
        assert (list(d) if isinstance(d, tuple) else d) == v, k


@pytest.mark.parametrize(
    "kwargs, word",
    [({"time_mode": "fast"}, "time_mode"), ({"sensor_rate_hz": 0.0}, "sensor_rate_hz"),
     ({"true_state_rate_hz": 1000.0}, "true_state_rate_hz"),
     ({"command_timeout_s": 0.0}, "command_timeout_s"),
     ({"max_catchup_steps": 0}, "max_catchup_steps")],
)
def test_params_validation(kwargs: dict, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        ValveSimParams(**kwargs)


@pytest.fixture(scope="module")
def plant() -> Plant:
    pp, arm = load_plant_params(config_dir() / "plant.yaml")
    return Plant(pp, arm)


def test_driver_validates_commands(plant: Plant) -> None:
    d = SimDriver(plant, tuple(NAMES), 0.05)
    for names, spool, word in [
        (NAMES, [math.nan, 0, 0], "non-finite"),
        (NAMES, [0, 0, math.inf], "non-finite"),
        (NAMES, [0, 0], "2 spool values for 3"),
        (["boom", "arm", "stick"], [0, 0, 0], "unknown joint names \\['stick'\\]"),
        (["boom", "boom", "arm"], [0, 0, 0], "exactly once"),
        (["boom", "arm"], [0, 0], "exactly once"),
        ([], [], "exactly once"),
    ]:
        with pytest.raises(CommandInvalid, match=word):
            d.set_command(1.0, names, spool)
    assert d.counters["rejected"] == 7 and d.t_cmd is None
    # any order is accepted and mapped onto the plant's; |u| > 1 is saturated and counted
    u = d.set_command(1.0, ["bucket", "boom", "arm"], [0.5, 2.0, -0.1])
    assert u.tolist() == [1.0, -0.1, 0.5]
    assert d.counters["saturated"] == 1 and d.saturated_per_joint == [1, 0, 0]


def test_driver_command_timeout_goes_neutral(plant: Plant) -> None:
    d = SimDriver(plant, tuple(NAMES), 0.05)
    assert d.commanded_spool(0.0).tolist() == [0, 0, 0]  # nothing yet: neutral
    d.set_command(10.0, NAMES, [0.2, 0.0, -0.3])
    assert d.commanded_spool(10.049).tolist() == [0.2, 0.0, -0.3]
    assert d.commanded_spool(10.051).tolist() == [0, 0, 0]


def test_driver_starts_at_rest_at_the_plant_files_pose(plant: Plant) -> None:
    d = SimDriver(plant, tuple(NAMES), 0.05)
    q0 = np.radians(plant.params.initial_joint_deg)
    counts0 = d.reading[0].copy()
    assert np.allclose(d.state.q, q0)
    for _ in range(250):  # 0.5 s neutral
        d.step(np.zeros(3), 0.002)
    assert np.max(np.abs(d.reading[0] - counts0)) <= 1  # equilibrium: at most quantisation


# --------------------------------------------------------------------------------------------
# the node as a process
# --------------------------------------------------------------------------------------------


def _sensor_log(probe: RosProbe):
    from excavator_control.nodes.qos import SENSOR
    from excavator_msgs.msg import SensorReading

    return probe.subscribe("/valve/sensors", SensorReading, SENSOR)


@pytest.mark.slow
def test_realtime_publishes_sensors_at_the_configured_rate(ros_graph: RosGraph) -> None:
    """At 200 Hz (the mechanism, with CPU to spare on a loaded test machine; the 500 Hz
    default's achieved rate and CPU are benchmark figures, see the report/docs)."""
    from excavator_control.nodes.qos import SENSOR
    from excavator_msgs.msg import TrueState

    rate_hz = 200.0
    sim = ros_graph.start("valve_sim", params_files=[CONFIG],
                          params={"sensor_rate_hz": rate_hz, "true_state_rate_hz": 50.0})
    probe = ros_graph.probe()
    rd = _sensor_log(probe)
    ts = probe.subscribe("/sim/true_state", TrueState, SENSOR)
    assert probe.spin_until(lambda: len(rd) >= 20, 60), sim.output()
    rd.clear()
    ts.clear()
    probe.spin_for(3.0)
    st = np.array([stamp_ns(m) for m in rd])
    seq = np.array([m.sequence for m in rd])
    span = (st[-1] - st[0]) * 1e-9
    rate = (seq[-1] - seq[0]) / span  # the sim's own publishing rate
    rx_wall = (np.array(rd.times_ns[-1]) - rd.times_ns[0]) * 1e-9
    sim_rtf = span / rx_wall  # sim time keeps up with the wall clock
    steps = np.diff(st)
    overloaded, note = machine_overloaded()
    print(f"\nrealtime {rate_hz:g} Hz: {rate:.1f} readings/s (sequence), {len(rd) / 3.0:.1f} "
          f"received/s, sim/wall {sim_rtf:.3f}, {len(ts) / 3.0:.1f} true_state/s; {note}")
    assert np.all(np.diff(seq) > 0) and np.all(steps > 0)
    assert np.all(steps % 5_000_000 == 0), "stamps are on the 5 ms integration grid"
    assert rate <= 1.02 * rate_hz, rate
    if not overloaded:  # a starved sim batches steps: fewer readings (timing, not logic)
        assert 0.85 * rate_hz <= rate, (rate, note)
        assert 0.95 <= sim_rtf <= 1.05, (sim_rtf, note)
        assert 0.5 * 50 <= len(ts) / 3.0 <= 1.05 * 50
    m = rd.last
    assert list(m.joint_names) == NAMES and len(m.encoder_counts) == 3
    assert all(0 <= p <= 18.0e6 for p in [*m.pressure_a_pa, *m.pressure_b_pa])
    # starts at the plant file's pose (initial_joint_deg: 16.4, -39.4, -67.0 deg), at rest
    assert list(m.encoder_counts) == [round(math.radians(a) * 572.96) for a in (16.4, -39.4, -67.0)]
    assert np.allclose(ts.last.velocity_rad_s, 0.0, atol=1e-3)


def _driver_diag(dg, n0: int = 0) -> list[tuple[int, dict]]:
    """(stamp ns, values) of the ``valve_sim: driver`` statuses in ``dg[n0:]``."""
    out = []
    for arr in list(dg)[n0:]:
        for st in arr.status:
            if st.name == "valve_sim: driver":
                out.append((stamp_ns(arr.header.stamp), {kv.key: kv.value for kv in st.values}))
    return out


@pytest.mark.slow
def test_realtime_command_timeout_takes_the_spool_to_neutral(ros_graph: RosGraph) -> None:
    """The driver's own safety (docs/driver_contract.md section 7), measured on the driver's
    clock: its receipt of the last command (from /diagnostics: stamp - command_age_s) and the
    stamps of /sim/true_state. The spool stays commanded until command_timeout_s after the last
    command and is neutral within the contract's 0.5 s of it, and stays neutral."""
    from diagnostic_msgs.msg import DiagnosticArray

    from excavator_control.nodes.qos import COMMAND, SENSOR, STATUS
    from excavator_msgs.msg import TrueState, ValveCommand

    timeout_s = ValveSimParams().command_timeout_s  # 0.05 s (config/valve_sim.yaml)
    # the timeout alone: the command decay (on by default, test_driver_command_decay) off, so
    # that the last command is held in full until the timeout
    sim = ros_graph.start("valve_sim", params_files=[CONFIG], params={"command_decay_tau_s": 0.0})
    probe = ros_graph.probe()
    ts = probe.subscribe("/sim/true_state", TrueState, SENSOR)
    dg = probe.subscribe("/diagnostics", DiagnosticArray, STATUS)
    pub = probe.publisher("/valve/command", ValveCommand, COMMAND)
    assert probe.wait_matched(pub, 1, 20), sim.output()
    assert probe.spin_until(lambda: len(ts) > 5 and _driver_diag(dg), 20), sim.output()
    # command (~100 Hz) until the spool is open: right after discovery the sim's side of the
    # match can take a while on a loaded machine, so wait for the effect, not a count
    cmd = ValveCommand(joint_names=NAMES, spool=[0.0, 0.0, 0.2])
    t0 = probe.now_ns()
    t_sent = 0  # probe clock just before the last publish: the sim received it after this

    def spool_open() -> bool:
        return bool(ts) and stamp_ns(ts.last) > t0 and ts.last.spool[2] > 0.15

    deadline = time.monotonic() + 20.0
    while not spool_open() and time.monotonic() < deadline:
        t_sent = probe.now_ns()
        pub.publish(cmd)
        probe.spin_for(0.01)
    assert spool_open(), (list(ts.last.spool) if ts else None, sim.output())
    ts.clear()
    n_dg = len(dg)
    skipped0 = int(_driver_diag(dg)[-1][1]["skipped_steps"])  # the last status before

    def neutral_seen() -> bool:
        return any(stamp_ns(m) > t_sent and abs(m.spool[2]) < 0.01 for m in ts)

    def receipt_known() -> bool:  # a driver status after the timeout: the last command's age
        return any(s > t_sent + timeout_s * 1e9 for s, _ in _driver_diag(dg, n_dg))

    assert probe.spin_until(lambda: neutral_seen() and receipt_known(), 5.0), (
        [round(m.spool[2], 4) for m in ts][-20:], sim.output())
    probe.spin_for(0.2)  # and it stays neutral
    stamp, values = next(
        (s, v) for s, v in _driver_diag(dg, n_dg) if s > t_sent + timeout_s * 1e9)
    t_rx = stamp - int(float(values["command_age_s"]) * 1e9)
    skipped = int(values["skipped_steps"]) - skipped0
    t = np.array([stamp_ns(m) for m in ts])
    spool = np.array([m.spool[2] for m in ts])
    i_neutral = int(np.flatnonzero((t > t_sent) & (np.abs(spool) < 0.01))[0])
    delay = (t[i_neutral] - t_rx) * 1e-9
    print(
        f"\nspool < 0.01 {delay:.3f} s after the sim received the last command (timeout "
        f"{timeout_s:g} s + valve; received {(t_rx - t_sent) * 1e-9:.3f} s after it was sent; "
        f"{skipped} integration steps skipped around it)"
    )
    assert t_sent <= t_rx, "receipt before sending: the diagnostics' command age is wrong"
    # the last command stays in force until the timeout (exact in stamp time: a sample stamped
    # s integrated the command in force at s - 1/rate)
    assert np.all(spool[t <= t_sent + timeout_s * 1e9] > 0.15), spool[t <= t_sent + timeout_s * 1e9]
    # ... then neutral, and it stays neutral
    assert np.all(np.abs(spool[i_neutral:]) < 0.01), spool[i_neutral:]
    # within the contract's bound (docs/driver_contract.md: the joint stops within 0.5 s), on
    # the sim's own clock; alone ~0.07 s. Steps a starved sim skipped (its stamps jump by them
    # without integrating the valve) are sim time in which it did not run, not time the spool
    # was kept open: they extend the bound
    skipped_s = skipped / ValveSimParams().sensor_rate_hz
    assert delay <= 0.5 + skipped_s, (delay, skipped_s)


def _answerer(probe: RosProbe, spool_of_k, start_ns: int, dt_ns: int,
              stop_after: int | None = None):
    """Answer each lockstep reading k with spool_of_k(k) (re-sends get the same answer)."""
    from excavator_control.nodes.qos import COMMAND
    from excavator_msgs.msg import ValveCommand

    pub = probe.publisher("/valve/command", ValveCommand, COMMAND)

    def answer(msg) -> None:
        k = (stamp_ns(msg) - start_ns) // dt_ns
        if stop_after is not None and k >= stop_after:
            return
        out = ValveCommand(joint_names=NAMES, spool=[float(x) for x in spool_of_k(k)])
        out.header.stamp = msg.header.stamp
        out.sensor_stamp = msg.header.stamp
        pub.publish(out)

    return pub, answer


def _lockstep_run(g: RosGraph, n_steps: int, spool_of_k) -> list[tuple]:
    """Start a lockstep sim, answer n_steps readings, return the sensor stream."""
    from excavator_control.nodes.qos import SENSOR
    from excavator_msgs.msg import SensorReading

    sim = g.start("valve_sim", params_files=[CONFIG], params={"time_mode": "lockstep"})
    probe = g.probe()
    _, answer = _answerer(probe, spool_of_k, 1_000_000_000, 2_000_000, stop_after=n_steps)
    rd = probe.subscribe("/valve/sensors", SensorReading, SENSOR, callback=answer)
    assert probe.spin_until(lambda: rd and rd.last.sequence >= n_steps, 60), sim.output()
    stream = {}
    for m in rd:
        stream[m.sequence] = (stamp_ns(m), tuple(m.encoder_counts), tuple(m.pressure_a_pa),
                              tuple(m.pressure_b_pa))
    sim.stop()
    probe.close()
    return [stream.get(k) for k in range(n_steps + 1)]


@pytest.mark.slow
def test_lockstep_waits_for_the_graph_and_publishes_clock(ros_graph: RosGraph) -> None:
    from rosgraph_msgs.msg import Clock

    from excavator_control.nodes.qos import SENSOR

    sim = ros_graph.start("valve_sim", params_files=[CONFIG],
                          params={"time_mode": "lockstep", "lockstep_resend_s": 0.05})
    probe = ros_graph.probe()
    rd = _sensor_log(probe)
    ck = probe.subscribe("/clock", Clock, SENSOR)
    assert probe.spin_until(lambda: len(rd) >= 3, 20), sim.output()
    probe.spin_for(1.0)
    # nothing advances before the first answer: the same reading (stamp, sequence) re-sent
    assert {(stamp_ns(m), m.sequence) for m in rd} == {(1_000_000_000, 0)}
    assert ck and {stamp_ns(c.clock) for c in ck} == {1_000_000_000}
    # answer 50 steps
    _, answer = _answerer(probe, lambda k: (0.0, 0.0, 0.0), 1_000_000_000, 2_000_000)
    rd2 = probe.subscribe("/valve/sensors", type(rd.last), SENSOR, callback=answer)
    assert probe.spin_until(lambda: rd2 and rd2.last.sequence >= 50, 30), sim.output()
    # /clock advanced with the readings; readings are 2 ms of sim time apart, sequence +1
    assert stamp_ns(ck.last.clock) >= 1_000_000_000 + 50 * 2_000_000
    assert all(stamp_ns(m) == 1_000_000_000 + m.sequence * 2_000_000 for m in rd2)


@pytest.mark.slow
@pytest.mark.lockstep
def test_lockstep_same_commands_give_identical_sensor_streams(tmp_path: Path) -> None:
    def spool(k: int) -> tuple[float, float, float]:
        return (0.3 * math.sin(k / 40.0), -0.2 * math.cos(k / 25.0), 0.4 if (k // 60) % 2 else -0.4)

    n = 300
    runs = []
    for i in range(2):
        g = RosGraph(tmp_path / f"run{i}")
        try:
            runs.append(_lockstep_run(g, n, spool))
        finally:
            g.close()
    a, b = runs
    assert all(x is not None for x in a), "readings lost (lockstep should re-send)"
    assert a == b, "lockstep is not deterministic"
    counts = np.array([x[1] for x in a])
    assert np.ptp(counts[:, 0]) > 5 and np.ptp(counts[:, 2]) > 5, "commands did move the arm"


@pytest.mark.slow
def test_lockstep_timeout_steps_with_the_spool_neutral(ros_graph: RosGraph) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    from excavator_control.nodes.qos import SENSOR, STATUS
    from excavator_msgs.msg import SensorReading, TrueState

    sim = ros_graph.start("valve_sim", params_files=[CONFIG],
                          params={"time_mode": "lockstep", "lockstep_timeout_s": 0.2})
    probe = ros_graph.probe()
    _, answer = _answerer(probe, lambda k: (0.0, 0.0, 0.5), 1_000_000_000, 2_000_000,
                          stop_after=100)
    rd = probe.subscribe("/valve/sensors", SensorReading, SENSOR, callback=answer)
    ts = probe.subscribe("/sim/true_state", TrueState, SENSOR)
    dg = probe.subscribe("/diagnostics", DiagnosticArray, STATUS)
    assert probe.spin_until(lambda: rd and rd.last.sequence >= 100, 30), sim.output()
    # no more answers: one step per 0.2 s of wall time, with the spool neutral
    assert probe.spin_until(lambda: rd.last.sequence >= 104, 5), sim.output()

    def timeouts() -> int:
        for arr in dg:
            for s in arr.status:
                for kv in s.values:
                    if kv.key == "lockstep_timeouts" and int(kv.value) >= 3:
                        return True
        return False

    assert probe.spin_until(timeouts, 5), "lockstep timeouts not reported on /diagnostics"
    assert probe.spin_until(lambda: ts and abs(ts.last.spool[2]) < 0.45, 10)
    assert "stepping with the spool neutral" in sim.output()


@pytest.mark.slow
def test_bad_commands_are_rejected_with_a_reason(ros_graph: RosGraph) -> None:
    from excavator_control.nodes.qos import COMMAND
    from excavator_msgs.msg import ValveCommand

    sim = ros_graph.start("valve_sim", params_files=[CONFIG])
    probe = ros_graph.probe()
    rd = _sensor_log(probe)
    pub = probe.publisher("/valve/command", ValveCommand, COMMAND)
    assert probe.wait_matched(pub, 1, 20), sim.output()
    for names, spool, logged in [
        (NAMES, [math.nan, 0.0, 0.0], "ValveCommand rejected: non-finite spool"),
        (NAMES, [0.0, 0.0], "ValveCommand rejected: 2 spool values for 3 joint names"),
        (["boom", "arm", "swing"], [0.0, 0.0, 0.0], "unknown joint names ['swing']"),
    ]:
        msg = ValveCommand(joint_names=names, spool=spool)
        assert probe.publish_until(pub, msg, lambda s=logged: s in sim.output(), 5), sim.output()
    n0 = len(rd)
    probe.spin_for(0.5)
    assert len(rd) - n0 >= 5 and sim.running, "the driver must keep publishing"


def test_driver_command_decay(plant: Plant) -> None:
    """A stale command decays toward neutral after decay_after_s (exp, tau) and is neutral at
    the timeout either way; fresh commands are in force in full; each decayed command counted
    once, and once more below 10 %."""
    d = SimDriver(plant, tuple(NAMES), 0.05)
    d.set_command(10.0, NAMES, [0.8, 0.0, -0.4])
    # the driver class's default: no decay (the node configures it from its parameters)
    assert d.commanded_spool(10.049).tolist() == [0.8, 0.0, -0.4]
    d.configure_decay(0.006, 0.005)
    assert d.commanded_spool(10.0059).tolist() == [0.8, 0.0, -0.4]
    u = d.commanded_spool(10.011)  # 5 ms into the decay: e^-1
    assert np.allclose(u, np.array([0.8, 0.0, -0.4]) * math.exp(-1.0))
    assert d.counters["decayed"] == 1 and d.counters["decayed_below_10pct"] == 0
    u = d.commanded_spool(10.030)  # 24 ms: < 1 %
    assert np.all(np.abs(u) < 0.01 * 0.8) and np.all(u * [0.8, 0.0, -0.4] >= 0)  # same sign
    assert d.counters["decayed"] == 1 and d.counters["decayed_below_10pct"] == 1
    assert d.commanded_spool(10.051).tolist() == [0, 0, 0]  # the timeout: neutral
    d.set_command(10.060, NAMES, [0.1, 0.2, 0.3])  # a fresh one: in full
    assert d.commanded_spool(10.062).tolist() == [0.1, 0.2, 0.3]
    d.commanded_spool(10.070)
    assert d.counters["decayed"] == 2
    # never larger than the held command, and monotone toward neutral
    xs = [float(d.commanded_spool(10.060 + k * 1e-3)[2]) for k in range(51)]
    assert all(0 <= b <= a <= 0.3 for a, b in zip(xs, xs[1:], strict=False))


def test_params_decay_validation() -> None:
    with pytest.raises(ValueError, match="command_decay_after_s"):
        ValveSimParams(command_decay_after_s=0.06)
    with pytest.raises(ValueError, match="command_decay_tau_s"):
        ValveSimParams(command_decay_tau_s=-1.0)
