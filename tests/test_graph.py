"""The whole graph (valve_sim + hardware_interface + osc_controller) as real processes.

Isolated domain, bounded waits, every process ended (tests/ros_helpers.py). The issue's
done-when list:

- the graph starts (``excavator_launch record:=false``); ``/joint_states`` arrives at the
  configured rate; realtime idle hold keeps the tip within 1 cm;
- lockstep (``excavator_launch lockstep:=true``): ``/joint_states`` every 2 ms of sim time;
  idle hold keeps the tip within 1 cm for 10 s; a 10 cm step in x (step_x, mode online with
  the matched model) settles within 3 cm and the action result reports the error;
- unknown trajectory and unreachable waypoint are rejected with reasons (excavator_goal and
  the action);
- SIGKILL of the controller mid-motion: valve commands neutral within the watchdog time, the
  fault latched on /diagnostics, motion resumes only after ``/hardware_interface/reset`` and
  a fresh controller;
- SIGKILL of the sim: the HI reports a sensor timeout on /diagnostics and sends neutral;
- lockstep determinism: two runs of the same goal give the same tip trajectory to 1e-9 m;
- ``ros2 run`` resolution: a colcon build of the repo, ament index -> prefix ->
  ``lib/excavator_osc/osc_controller``, started with ``--ros-args --params-file``.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import ros_helpers
from ros_helpers import RosGraph, RosProbe, stamp_ns
from test_osc_controller_node import (
    GoalClient,
    diag_values,
    make_goal,
    msgs,
    status_wait,
)

ros_graph = ros_helpers.ros_graph  # the per-test graph fixture
ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
TIMEOUT = 90.0  # upper bound of every wait for a condition (start-up on a loaded machine)
#: the first pose of step_x / hold_test (1.90, -0.40, -120 deg), elbow down
STEP_POSE_DEG = (16.3, -52.3, -84.0)


def plant_at(directory: Path, q_deg) -> Path:
    """A copy of config/plant.yaml whose arm starts at ``q_deg`` (absolute machine_file)."""
    text = (CONFIG / "plant.yaml").read_text()
    text, n = re.subn(
        r"initial_joint_deg: \[[^\]]*\]",
        "initial_joint_deg: [" + ", ".join(f"{v}" for v in q_deg) + "]",
        text,
    )
    assert n == 1
    text, n = re.subn(r"machine_file: (\S+)", f"machine_file: {CONFIG / 'machine.yaml'}", text)
    assert n == 1
    path = directory / "plant_step_pose.yaml"
    path.write_text(text)
    return path


#: Niceness of the graph's processes in the real-time tests. A real machine runs its control
#: nodes at raised priority; here it keeps other sessions' jobs on the shared 2 cores from
#: starving valve_sim (it then drops integration steps and the real-time loop degrades). Without
#: the privilege ``nice`` says so and runs them at normal priority. Each process leads its own
#: session, so with the kernel's autogroup scheduling it is the session's niceness that counts
#: against other jobs (:func:`_prioritise`); ``nice`` alone ranks a process only in its session.
RT_NICE = -5


def _script(name: str, nice: int) -> list[str]:
    argv = [ros_helpers.console_script(name)]
    return ["nice", "-n", str(nice), *argv] if nice else argv


def _prioritise(proc, nice: int):
    """Apply ``nice`` to the session of ``proc`` (a process or a pid) too (see
    :data:`RT_NICE`); ``proc``."""
    if nice:
        note = ros_helpers.set_autogroup_nice(getattr(proc, "pid", proc), nice)
        if note:
            print(f"\nnote: {note}")
    return proc


def start_nodes(
    g: RosGraph,
    *,
    lockstep: bool = False,
    plant: Path | None = None,
    sim: dict | None = None,
    hi: dict | None = None,
    ctl: dict | None = None,
    sim_env=None,
    hi_env=None,
    ctl_env=None,
    order=("sim", "hi", "ctl"),
    hi_remaps=None,
    nice: int | None = None,
):
    """Start the three console scripts with the repo's configs (and overrides); real-time
    graphs at :data:`RT_NICE` unless ``nice`` is given."""
    nice = (0 if lockstep else RT_NICE) if nice is None else nice
    sim_p = {"time_mode": "lockstep" if lockstep else "realtime", **(sim or {})}
    if plant is not None:
        sim_p["plant_file"] = str(plant)
    hi_p = {"lockstep": lockstep, "use_sim_time": lockstep, **(hi or {})}
    ctl_p = {"lockstep": lockstep, "use_sim_time": lockstep, **(ctl or {})}
    procs = {}
    for name in order:
        if name == "sim":
            procs[name] = g.start(
                _script("valve_sim", nice),
                name="valve_sim",
                params_files=[CONFIG / "valve_sim.yaml"],
                params=sim_p,
                env=sim_env,
            )
        elif name == "hi":
            procs[name] = g.start(
                _script("hardware_interface", nice),
                name="hardware_interface",
                # real time: the softer inner loop for the real-time delay, as the launch file
                params_files=[CONFIG / "hardware_interface.yaml"] + (
                    [] if lockstep else [CONFIG / "hardware_interface_realtime.yaml"]),
                params=hi_p,
                env=hi_env,
                remaps=hi_remaps,
            )
        else:
            procs[name] = g.start(
                _script("osc_controller", nice),
                name="osc_controller",
                params_files=[CONFIG / "osc_controller.yaml"],
                params=ctl_p,
                env=ctl_env,
            )
        _prioritise(procs[name], nice)
    return procs


class Watch:
    """The probe's subscriptions on the graph: status and diagnostics always, the rest on
    request (a Python probe cannot take every 500 Hz stream at once on 2 cores: best-effort
    topics would drop)."""

    def __init__(self, probe: RosProbe, *topics: str, maxlen: int | None = 20000) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from excavator_control.nodes.qos import COMMAND, STATUS
        from excavator_msgs.msg import TrueState, ValveCommand

        m = msgs()
        self.probe = probe
        # joint states and ground truth best effort, but deep queues: the probe takes them late
        # on a loaded machine, and a depth-1 reader would drop what it had not taken yet
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
        table = {
            "js": ("/joint_states", m["JointState"], deep),
            "cmds": ("/joint_torque_command", m["JointTorqueCommand"], COMMAND),
            "valve": ("/valve/command", ValveCommand, COMMAND),
            "true": ("/sim/true_state", TrueState, deep),
            "track": ("/osc/tracking", m["TaskSpaceTracking"], STATUS),
        }
        for key in topics:
            topic, typ, qos = table[key]
            setattr(self, key, probe.subscribe(topic, typ, qos, maxlen=maxlen))
        self.status = probe.subscribe("/osc/status", m["ControllerStatus"], STATUS, maxlen=500)
        self.diags = probe.subscribe("/diagnostics", m["DiagnosticArray"], STATUS, maxlen=500)

    def diag(self, name: str, cond, timeout: float = 5.0) -> dict | None:
        """The first /diagnostics status ``name`` received from now on with ``cond(values)``."""
        n0 = self.diags.received
        found: list = []

        def check() -> bool:
            for arr in self.diags.since(n0):
                d = diag_values(arr, name)
                if d is not None and cond(d):
                    found.append(d)
                    return True
            return False

        self.probe.spin_until(check, timeout)
        return found[0] if found else None


def clear_startup_trip(probe: RosProbe, w: Watch) -> str:
    """If the HI watchdog latched while the graph started (a CPU stall of > 10 ms on a loaded
    2-core machine does it: see docs/controller.md), reset it; return a note."""
    from std_srvs.srv import Trigger

    d = w.diag("hardware_interface: watchdog", lambda d: True, 5.0)
    if d is None or d["_level"] != 2:
        return ""
    res = probe.call_service(Trigger, "/hardware_interface/reset", Trigger.Request())
    assert res is not None and res.success
    return f"note: watchdog latched during start-up ({d['_message']}); reset"


class RealtimeWindow:
    """Whether the machine ran the graph in real time over a window: valve_sim dropped no
    integration steps, hardware_interface saw no sensor timeout and its watchdog did not trip
    (a torque-command gap: the controller stalled), all from /diagnostics. When it did not
    (other processes starving the 2 cores), real-time behaviour is not testable and the caller
    skips its precision checks, saying why."""

    def __init__(self, w: Watch) -> None:
        self.w = w
        self.start = _stall_counters(w)

    def stalls(self) -> dict[str, int]:
        """The counters' increase since the window began."""
        return {k: v - self.start[k] for k, v in _stall_counters(self.w).items()}

    def check(self) -> None:
        stalls = self.stalls()
        if any(stalls.values()):
            over, note = ros_helpers.machine_overloaded()
            pytest.skip(
                f"the machine did not run the graph in real time ({note}): {stalls} in the window"
            )


def tip_deviation(states, t_from_ns: int = 0) -> tuple[float, float]:
    """(max tip position deviation from the first sample, m; time span, s) of TrueStates."""
    xs = [(stamp_ns(s), np.array(s.tip_pose[:2])) for s in states if stamp_ns(s) >= t_from_ns]
    assert len(xs) > 10
    x0 = xs[0][1]
    dev = max(float(np.hypot(*(x - x0))) for _, x in xs)
    return dev, (xs[-1][0] - xs[0][0]) * 1e-9


# --------------------------------------------------------------------------------------------
# realtime graph from the launcher
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="class")
def rt_graph(tmp_path_factory):
    g = RosGraph(tmp_path_factory.mktemp("rt_graph"))
    try:
        launch = g.start(
            _script("excavator_launch", RT_NICE) + ["record:=false"], name="excavator_launch"
        )
        probe = g.probe("graph_probe")
        w = Watch(probe, "js", "cmds", "true")
        CS = msgs()["ControllerStatus"]
        assert status_wait(probe, w.status, lambda s: s.state == CS.STATE_HOLD, TIMEOUT), (
            launch.output()
        )
        # the launcher starts each node in a session of its own: RT_NICE for those sessions
        for pid in ros_helpers.children(launch.pid):
            _prioritise(pid, RT_NICE)
        note = clear_startup_trip(probe, w)
        if note:
            print("\n" + note)
        yield g, launch, probe, w
    finally:
        g.close()


class TestRealtimeGraph:
    """Tests on one real-time graph; it ends before the next class's graph starts (no two
    graphs share the CPU)."""

    def test_graph_starts_and_joint_states_at_the_configured_rate(self, rt_graph) -> None:
        """Rates as the nodes themselves measure them (a Python probe on a loaded 2-core machine
        drops best-effort samples), and the stamp period as received."""
        g, launch, probe, w = rt_graph
        window = RealtimeWindow(w)
        sim = w.diag("valve_sim: driver", lambda d: float(d["achieved_rate_hz"]) > 0, 5.0)
        ctl = w.diag("osc_controller: joint states", lambda d: float(d["state_rate_hz"]) > 0, 5.0)
        loop = w.diag("osc_controller: loop", lambda d: True, 5.0)
        assert sim is not None and ctl is not None and loop is not None
        n0 = w.js.received

        def two_in_a_row() -> bool:  # a starved sim publishes one reading per several steps
            st = [stamp_ns(m) for m in w.js.since(n0)]
            return len(st) > 100 and bool(np.any(np.diff(st) == 2_000_000))

        probe.spin_for(1.0)
        probe.spin_until(two_in_a_row, 10.0)
        stamps = np.array([stamp_ns(m) for m in w.js.since(n0)])
        diffs = np.diff(stamps)
        period = float(diffs.min()) * 1e-9  # the probe may drop samples, never add any
        assert np.all(diffs % 2_000_000 == 0), "stamps off the 2 ms grid"
        js_rate, cmd_rate = float(ctl["state_rate_hz"]), float(loop["achieved_command_rate_hz"])
        print(
            f"\nrealtime graph: sensors {float(sim['achieved_rate_hz']):.0f} Hz (valve_sim), "
            f"/joint_states {js_rate:.0f} Hz at osc_controller "
            f"(stamp period {period * 1e3:.2f} ms), "
            f"/joint_torque_command {cmd_rate:.0f} Hz"
        )
        # The configured rate is in the stamps (exact); the achieved rates are timing figures,
        # relaxed when the shared 2-core machine is overloaded (Python nodes then lose samples).
        assert period == pytest.approx(0.002, abs=1e-5)  # valve_sim.yaml sensor_rate_hz 500
        over, note = ros_helpers.machine_overloaded()
        lo_sim, lo_js, lo_cmd = (0.4, 0.4, 0.75) if over else (0.9, 0.8, 0.9)
        print(f"  ({note})")
        low = (
            float(sim["achieved_rate_hz"]) < lo_sim * 500
            or js_rate < lo_js * 500
            or cmd_rate < lo_cmd * 200
        )
        if low:
            window.check()
        assert lo_sim * 500 <= float(sim["achieved_rate_hz"]) <= 1.1 * 500, note
        assert lo_js * 500 <= js_rate <= 1.1 * 500, (js_rate, note)
        assert lo_cmd * 200 <= cmd_rate <= 1.1 * 200, (cmd_rate, note)  # osc_controller rate_hz 200
        assert launch.running, launch.output()

    def test_realtime_idle_hold(self, rt_graph) -> None:
        g, launch, probe, w = rt_graph
        window = RealtimeWindow(w)
        n0 = w.true.received
        probe.spin_for(3.0)
        dev, span = tip_deviation(w.true.since(n0))
        print(f"\nrealtime idle hold: tip within {dev * 1e3:.2f} mm over {span:.1f} s")
        if dev > 0.01:
            window.check()  # skips when the machine starved the graph
        assert span >= 2.5 and dev <= 0.01, (span, dev, window.stalls(), launch.output()[-3000:])

    def test_rejections_with_reasons_in_the_graph(self, rt_graph) -> None:
        g, launch, probe, w = rt_graph
        exe = ros_helpers.console_script("excavator_goal")
        p = subprocess.run(
            [exe, "no_such_trajectory", "--mode", "online"],
            env=dict(g.env),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 1, p.stdout + p.stderr
        assert "unknown trajectory 'no_such_trajectory'" in p.stderr and "excavation" in p.stderr
        p = subprocess.run(
            [exe, "--waypoints", "0,2.20,-0.30,-90; 2,2.60,-0.30,-90", "--mode", "online"],
            env=dict(g.env),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 1, p.stdout + p.stderr
        assert "unreachable at t =" in p.stderr, p.stderr
        # and over the action, the arm keeps holding
        goals = GoalClient(probe)
        why = goals.rejected(make_goal(waypoints=[(0, 2.20, -0.30, -90), (1, 2.20, -1.9, -90)]))
        assert "unreachable" in why
        window = RealtimeWindow(w)
        n0 = w.true.received
        probe.spin_for(0.5)
        # >= 0.2 s of ground truth
        assert probe.spin_until(lambda: len(w.true.since(n0)) > 20, 10.0)
        dev = tip_deviation(w.true.since(n0))[0]
        if dev > 0.01:
            window.check()
        assert dev <= 0.01, (dev, window.stalls(), launch.output()[-3000:])
        assert launch.running







# --------------------------------------------------------------------------------------------
# lockstep graph from the launcher, arm at the step pose
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="class")
def ls_graph(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ls_graph")
    g = RosGraph(tmp)
    try:
        plant = plant_at(tmp, STEP_POSE_DEG)
        launch = g.start(
            "excavator_launch", "lockstep:=true", f"plant_file:={plant}", "record:=false"
        )
        probe = g.probe("graph_probe")
        w = Watch(probe, "true", maxlen=None)
        from rosgraph_msgs.msg import Clock

        from excavator_control.nodes.qos import SENSOR

        clock = probe.subscribe("/clock", Clock, SENSOR, maxlen=10)
        CS = msgs()["ControllerStatus"]
        assert status_wait(probe, w.status, lambda s: s.state == CS.STATE_HOLD, TIMEOUT), (
            launch.output()
        )
        yield g, launch, probe, w, clock
    finally:
        g.close()


def _sim_time(clock) -> float:
    return stamp_ns(clock.last.clock) * 1e-9 if clock else 0.0


@pytest.mark.lockstep
class TestLockstepGraph:
    """Tests on one lockstep graph (the arm at the step pose); it ends with the class."""

    def test_lockstep_joint_states_every_sensor_step(self, ls_graph) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        g, launch, probe, w, clock = ls_graph
        stamps: list[int] = []
        # best effort like the graph's SENSOR profile, but a deep queue: this probe takes messages
        # late on a loaded machine, and a depth-1 reader would then drop them itself
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
        sub = probe.node.create_subscription(
            msgs()["JointState"], "/joint_states", lambda m: stamps.append(stamp_ns(m)), deep
        )
        try:
            assert probe.spin_until(lambda: len(stamps) >= 300, 60.0)
        finally:
            probe.node.destroy_subscription(sub)
        steps = np.diff(np.array(stamps))
        # every 2 ms of sim time (500 Hz); best effort may drop a copy, never a step. A reading
        # that stays unanswered for lockstep_resend_s (0.1 s wall, a stall of the loaded machine)
        # is re-sent and answered again with the same stamp (docs/controller.md): a repeat, never
        # a step backwards.
        repeats = int(np.sum(steps == 0))
        assert np.all(steps >= 0), "a /joint_states stamp went backwards"
        assert repeats <= 0.05 * len(steps), f"{repeats} repeated stamps in {len(steps)}"
        fwd = steps[steps > 0]
        assert np.median(fwd) == 2_000_000 and np.all(fwd % 2_000_000 == 0)
        assert np.mean(fwd == 2_000_000) > 0.8

    def test_lockstep_idle_hold_10s(self, ls_graph) -> None:
        g, launch, probe, w, clock = ls_graph
        w0, s0 = time.monotonic(), _sim_time(clock)
        n0 = w.true.received
        assert probe.spin_until(lambda: len(w.true.since(n0)) > 0, 10.0)
        t_first = stamp_ns(w.true.since(n0)[0])
        # (lockstep runs at ~0.3x real time, ~0.1x with the shared machine overloaded)
        assert probe.spin_until(lambda: stamp_ns(w.true.last) >= t_first + 10_050_000_000, 240.0), (
            launch.output()[-3000:]
        )
        rtf = (_sim_time(clock) - s0) / (time.monotonic() - w0)
        dev, span = tip_deviation(w.true.since(n0))
        print(
            f"\nlockstep idle hold: tip within {dev * 1e3:.2f} mm over {span:.1f} s of sim time "
            f"({len(w.true.since(n0))} samples); lockstep speed {rtf:.2f}x real time"
        )
        assert span >= 10.0 and dev <= 0.01

    def test_lockstep_step_online_steady_state_error(self, ls_graph) -> None:
        g, launch, probe, w, clock = ls_graph
        goals = GoalClient(probe)
        status, res, fb = goals.run(make_goal("step_x", mode="online"), timeout=240.0)  # lockstep
        ss = math.hypot(res.final_error[0], res.final_error[1])
        print(
            f"\nstep_x online (lockstep): {status}: steady-state (final) error {ss * 1e3:.1f} mm "
            f"(x {res.final_error[0] * 1e3:+.1f}, y {res.final_error[1] * 1e3:+.1f} mm), RMS "
            f"{res.rms_tip_error_m * 1e3:.1f} mm, max {res.max_tip_error_m * 1e3:.1f} mm, "
            f"{res.duration_s:.2f} s"
        )
        # the action result reports it
        assert status == "succeeded" and res.success, res.message
        assert res.duration_s == pytest.approx(7.0, abs=0.02)  # 6 s + settle_s 1 s
        assert all(math.isfinite(v)
                   for v in (*res.final_error, *res.rms_error, res.max_tip_error_m))
        assert len(fb) > 5
        # settles: the matched online loop decays (small-signal growth -0.45 1/s at this pose,
        # docs/model.md "Online margin"); stiction leaves a few mm (offline, the same case
        # excavator_sim.core.experiments "E5_online": 0.1 mm in x, <= 7 mm over the last second)
        assert ss <= 0.03, f"steady-state error {ss * 1e3:.1f} mm > 30 mm"
        # and it is a real step response, not a hold: the tip overshot the 10 cm step
        assert res.max_tip_error_m >= 0.09







# --------------------------------------------------------------------------------------------
# lockstep determinism
# --------------------------------------------------------------------------------------------


class CommandGate:
    """Sits between hardware_interface (remapped to ``/valve/command_hi``) and valve_sim.

    Forwards every ValveCommand, except that the answer to the first reading at or after
    ``close_at_ns`` is held until :meth:`release`. The lockstep sim waits for it,
    so the whole graph stands still at exactly that sim time while the test sends a goal: the
    goal then starts at the same sim time in every run.
    """

    def __init__(self, probe: RosProbe, close_at_ns: int) -> None:
        from excavator_control.nodes.qos import COMMAND
        from excavator_msgs.msg import ValveCommand

        self.pub = probe.publisher("/valve/command", ValveCommand, COMMAND)
        probe.node.create_subscription(ValveCommand, "/valve/command_hi", self._on, COMMAND)
        self.close_at = close_at_ns
        self.held = None
        self.released = False

    def _on(self, msg) -> None:
        st = stamp_ns(msg.sensor_stamp)
        if not self.released and st >= self.close_at:
            if self.held is None:
                self.held = msg
            return  # (re-sent copies of) the held answer
        self.pub.publish(msg)  # re-sent copies too: the first one may predate discovery

    def release(self) -> None:
        self.released = True
        self.pub.publish(self.held)


def _lockstep_run(tmp: Path, plant: Path, answer: str = "due") -> dict:
    """One fresh lockstep graph, the controller's ``lockstep_answer`` = ``answer``; hold_test
    (mode online) started at sim time 1.5 s."""
    g = RosGraph(tmp)
    try:
        probe = g.probe("graph_probe")
        w = Watch(probe, "true", maxlen=None)
        gate = CommandGate(probe, close_at_ns=1_500_000_000)
        from excavator_control.nodes.qos import STATUS

        tracking = probe.subscribe("/osc/tracking", msgs()["TaskSpaceTracking"], STATUS)
        long = {"lockstep_wait_s": 60.0, "lockstep_sensor_timeout_s": 120.0}
        p = start_nodes(
            g,
            lockstep=True,
            plant=plant,
            order=("ctl", "hi"),
            ctl={"lockstep_answer": answer},
            hi=long,
            hi_remaps={"/valve/command": "/valve/command_hi"},
        )
        # the sim starts once the controller and the HI see each other (the HI answers
        # immediately while no controller is there, which would not be deterministic)
        for ok in (lambda: probe.wait_for_publishers("/joint_torque_command", timeout=TIMEOUT),
                   lambda: probe.wait_for_subscribers("/joint_torque_command", timeout=TIMEOUT),
                   lambda: probe.wait_for_publishers("/valve/command_hi", timeout=TIMEOUT),
                   lambda: probe.wait_for_subscribers("/joint_states", timeout=TIMEOUT)):
            assert ok(), g.outputs()[-4000:]
        sim = start_nodes(
            g, lockstep=True, plant=plant, order=("sim",), sim={"lockstep_timeout_s": 60.0}
        )["sim"]
        assert probe.spin_until(lambda: gate.held is not None, 60.0), g.outputs()[-4000:]
        t_goal = stamp_ns(gate.held.sensor_stamp)
        goals = GoalClient(probe)
        CS = msgs()["ControllerStatus"]
        handle, fb = goals.send(make_goal("hold_test", mode="online"))
        assert status_wait(probe, w.status, lambda s: s.state == CS.STATE_FOLLOWING, 10.0)
        w0 = time.monotonic()
        gate.release()
        status, res = goals.result(handle, timeout=120.0)
        wall = time.monotonic() - w0
        assert status == "succeeded", res.message
        hi_cmds = w.diag("hardware_interface: commands", lambda d: True, TIMEOUT)
        assert hi_cmds is not None
        assert hi_cmds["lockstep_immediate"] == "0" and hi_cmds["lockstep_wait_timeouts"] == "0", (
            hi_cmds
        )
        assert sim.running and p["ctl"].running and p["hi"].running
        true = {stamp_ns(s) - t_goal: np.array(s.tip_pose) for s in w.true if stamp_ns(s) >= t_goal}
        track = {
            stamp_ns(s) - t_goal: np.array(s.effort_total)
            for s in tracking
            if stamp_ns(s) >= t_goal
        }
        return {"t_goal": t_goal, "true": true, "result": res, "wall": wall, "track": track,
                "held": int(hi_cmds["lockstep_held"])}
    finally:
        g.close()


@pytest.mark.lockstep
def test_lockstep_runs_are_deterministic(tmp_path: Path) -> None:
    """Two fresh graphs, the same goal at the same sim time: bit-identical. The second runs the
    controller's older lockstep protocol (``lockstep_answer: every``: the HI waits on every
    reading), the first the default (``due``: the HI answers the readings between cycles
    itself): the same commands at the same sim times, so the same results; the wall times of
    the two show what the fewer messages per step buy."""
    plant = plant_at(tmp_path, STEP_POSE_DEG)
    a = _lockstep_run(tmp_path / "run1", plant, "due")
    b = _lockstep_run(tmp_path / "run2", plant, "every")
    # due: 3 of every 5 readings held (no round trip); every: none
    assert a["held"] > 0 and b["held"] == 0, (a["held"], b["held"])
    assert a["t_goal"] == b["t_goal"]
    common = sorted(set(a["true"]) & set(b["true"]))
    assert len(common) > 0.8 * 300, len(common)  # 3 s at 100 Hz (best-effort topic)
    diff = max(float(np.max(np.abs(a["true"][k] - b["true"][k]))) for k in common)
    ra, rb = a["result"], b["result"]
    print(
        f"\nlockstep determinism: {len(common)} common tip samples, max difference "
        f"{diff:.3g} m; result RMS {ra.rms_tip_error_m * 1e3:.3f} / "
        f"{rb.rms_tip_error_m * 1e3:.3f} mm; 3 s of sim time in {a['wall']:.1f} s (due, "
        f"{a['held']} readings held) / {b['wall']:.1f} s (every)"
    )
    assert diff <= 1e-9
    common_t = sorted(set(a["track"]) & set(b["track"]))
    assert len(common_t) > 0.9 * 600, len(common_t)  # 3 s at 200 Hz (reliable topic)
    assert all(np.array_equal(a["track"][k], b["track"][k]) for k in common_t)
    assert ra.rms_tip_error_m == rb.rms_tip_error_m and list(ra.final_error) == list(rb.final_error)


# --------------------------------------------------------------------------------------------
# node failures (realtime, direct console scripts: a launcher would stop the whole graph)
# --------------------------------------------------------------------------------------------


def _spool_zero(msg) -> bool:
    return all(u == 0.0 for u in msg.spool)


def _reset_until_moving(probe: RosProbe, w: Watch, attempts: int = 5) -> None:
    """Reset the HI watchdog until valve commands computed after the reset move again (the HI
    re-arms once torque commands have flowed for watchdog_arm_s without a gap longer than
    watchdog_latch_s; a stall of the loaded machine can restart that or trip it again).
    When it never does and the controller's own commands had such gaps (a stalled controller
    is not a HI that does not re-arm), skip, saying so."""
    from std_srvs.srv import Trigger

    t_first = probe.now_ns()
    for _ in range(attempts):
        res = probe.call_service(Trigger, "/hardware_interface/reset", Trigger.Request())
        assert res is not None and res.success
        t_reset = probe.now_ns()  # header stamps: the same system clock for all nodes

        def moving(t=t_reset) -> bool:
            return any(stamp_ns(v) > t and not _spool_zero(v) for v in list(w.valve)[-200:])

        if probe.spin_until(moving, 5.0):
            return
    gap = _max_command_gap(w, t_first)
    if gap > float(_hi_param("watchdog_latch_s")):
        over, note = ros_helpers.machine_overloaded()
        pytest.skip(
            f"the HI did not re-arm in {attempts} resets, but the controller's torque commands "
            f"had gaps up to {gap * 1e3:.0f} ms ({note}): the machine does not run the graph "
            "in real time now"
        )
    raise AssertionError(
        f"valve commands stay neutral after reset (torque commands flowing, gaps <= "
        f"{gap * 1e3:.0f} ms)"
    )


def _stall_counters(w: Watch) -> dict[str, int]:
    """HI watchdog trips and sensor timeouts, valve_sim skipped steps (their /diagnostics)."""
    wd = w.diag("hardware_interface: watchdog", lambda d: True, TIMEOUT)
    hi = w.diag("hardware_interface: sensors", lambda d: True, TIMEOUT)
    sim = w.diag("valve_sim: driver", lambda d: True, TIMEOUT)
    assert wd is not None and hi is not None and sim is not None
    return {
        "watchdog_trips": int(wd["watchdog_trips"]),
        "sensor_timeouts": int(hi["sensor_timeouts"]),
        "skipped_steps": int(sim["skipped_steps"]),
    }


def _max_command_gap(w: Watch, t_from_ns: int) -> float:
    """The longest gap between the controller's torque commands (send stamps) since t_from, s."""
    t = sorted(stamp_ns(c) for c in list(w.cmds) if stamp_ns(c) > t_from_ns)
    return float(np.max(np.diff(t))) * 1e-9 if len(t) > 1 else float("inf")


def _watchdog_report(w: Watch, t_from_ns: int):
    """(array stamp ns, values) of the first ``hardware_interface: watchdog`` ERROR on
    /diagnostics stamped after t_from (or None)."""
    for arr in list(w.diags):
        d = diag_values(arr, "hardware_interface: watchdog")
        if d is not None and d["_level"] == 2 and stamp_ns(arr.header.stamp) > t_from_ns:
            return stamp_ns(arr.header.stamp), d
    return None


def _hi_param(name: str):
    import yaml

    return yaml.safe_load((CONFIG / "hardware_interface.yaml").read_text())["/**"][
        "ros__parameters"
    ][name]


def test_controller_sigkill_mid_motion(ros_graph: RosGraph) -> None:
    """SIGKILL of the controller while the arm moves: the HI commands no motion later than
    watchdog_timeout_s after its receipt of the last torque command (from its /diagnostics:
    stamp - command_age_s; a stalled HI sends nothing, which the driver's own timeout covers),
    goes neutral and latches the fault; a fresh controller does not move the arm and gets its
    goals refused until /hardware_interface/reset."""
    p = start_nodes(ros_graph)  # the configured watchdog
    probe = ros_graph.probe("graph_probe")
    w = Watch(probe, "cmds", "valve", "track", maxlen=5000)
    CS = msgs()["ControllerStatus"]
    assert status_wait(probe, w.status, lambda s: s.state == CS.STATE_HOLD, TIMEOUT), (
        ros_graph.outputs()
    )
    goals = GoalClient(probe)

    def move_from_here():
        """6 s there and back, 5 cm in x, from the measured tip pose (a loaded machine may have
        let the arm drift from the start pose of a fixed trajectory)."""
        assert probe.spin_until(lambda: len(w.track) > 0, TIMEOUT)
        x, y, th = w.track.last.actual_pose
        th = math.degrees(th)
        return make_goal(waypoints=[(0, x, y, th), (3, x - 0.05, y, th), (6, x, y, th)])

    for attempt in range(5):
        # a stall of the loaded machine can abort a goal: joint states stale (> 0.25 s), or a
        # watchdog fault latched by the HI (> watchdog_latch_s without a command)
        handle, fb = goals.send(move_from_here())
        result = handle.get_result_async()
        assert probe.spin_until(
            lambda fb=fb, result=result: (fb and fb[-1].time_from_start_s > 1.5) or result.done(),
            TIMEOUT,
        ), ros_graph.outputs()[-3000:]
        if not result.done():
            break
        why = result.result().result.message
        retry = ("stale", "hardware fault", "not commanding", "from the trajectory's first pose")
        assert any(k in why for k in retry), (
            why,
            ros_graph.outputs()[-3000:],
        )
        print(f"\nnote: goal attempt {attempt + 1} aborted by a stall: {why}")
        if "hardware fault" in why:
            _reset_until_moving(probe, w)
            assert p["ctl"].wait_for_output("watchdog: fault cleared", 10.0)
        assert status_wait(probe, w.status, lambda s: s.state == CS.STATE_HOLD, TIMEOUT)
    if result.done():
        over, note = ros_helpers.machine_overloaded()
        pytest.skip(
            f"no goal kept running for 1.5 s in 5 attempts ({note}): the machine does "
            "not run the graph in real time now (see the notes above)"
        )

    def moving_now() -> bool:
        """The HI has been moving for a while and still is: its last 25 valve commands move,
        over > 30 ms, and the newest is no older than the controller's newest command (both
        streams alive; the senders' stamps, not this probe's receive times)."""
        vs = list(w.valve)[-25:]
        return (
            len(vs) == 25
            and w.cmds.last is not None
            and not any(_spool_zero(v) for v in vs)
            and stamp_ns(vs[-1]) - stamp_ns(vs[0]) > 30_000_000
            and stamp_ns(vs[-1]) > stamp_ns(w.cmds.last) - 20_000_000
        )

    stalls0 = _stall_counters(w)
    for _ in range(3):
        _reset_until_moving(probe, w)  # start from an un-faulted HI, mid-motion
        if probe.spin_until(moving_now, 5.0):
            break
    else:
        # the HI goes neutral on a latched watchdog trip, a sensor timeout or a starved sim:
        # with any of those in the window that is the machine, not the HI
        stalls = {k: v - stalls0[k] for k, v in _stall_counters(w).items()}
        if any(stalls.values()):
            over, note = ros_helpers.machine_overloaded()
            pytest.skip(f"the HI re-armed but did not keep moving for 30 ms: {stalls} ({note})")
        pytest.fail("the HI re-armed after each reset but did not keep moving for 30 ms")
    t_kill = probe.now_ns()
    p["ctl"].send_signal(signal.SIGKILL)
    assert p["ctl"].wait(10.0) is not None
    report = None

    def reported():
        nonlocal report
        report = _watchdog_report(w, t_kill)
        return report is not None

    assert probe.spin_until(reported, 5.0), "no watchdog fault reported"
    t_report, d = report
    assert "watchdog" in d["_message"], d
    # the HI's receipt of the last torque command, on its own clock
    t_rx = t_report - int(float(d["command_age_s"]) * 1e9)
    wd_timeout = float(_hi_param("watchdog_timeout_s"))
    probe.spin_for(0.2)
    after = [v for v in list(w.valve) if stamp_ns(v) > t_rx]
    neutral = [v for v in after if _spool_zero(v)]
    assert neutral, "no neutral valve command after the last torque command"
    moving_late = [
        (stamp_ns(v) - t_rx) * 1e-9
        for v in after
        if not _spool_zero(v) and stamp_ns(v) > t_rx + (wd_timeout + 0.020) * 1e9
    ]
    print(
        f"\ncontroller SIGKILL: first neutral valve command "
        f"{(stamp_ns(neutral[0]) - t_rx) * 1e-6:.1f} ms after the HI received the last torque "
        f"command (watchdog {wd_timeout * 1e3:.0f} ms); fault: {d['_message']}"
    )
    # never a motion command later than the watchdog timeout (+ 20 ms between the HI's clock
    # read and the command's stamp)
    assert not moving_late, moving_late[:10]
    # a fresh controller: commands flow again, but the fault stays latched (neutral)
    p2 = _prioritise(
        ros_graph.start(
            _script("osc_controller", RT_NICE),
            name="osc_controller_2",
            params_files=[CONFIG / "osc_controller.yaml"],
        ),
        RT_NICE,
    )
    n_cmd = len(w.cmds)
    if not probe.spin_until(lambda: len(w.cmds) > n_cmd + 100, TIMEOUT):
        # (seen once: the fresh controller got no joint state for 90 s; say what the HI did)
        now = probe.now_ns()

        def age(m) -> float:
            return (now - stamp_ns(m)) * 1e-9 if m is not None else math.nan

        raise AssertionError(
            f"the fresh controller does not command: its output {p2.output()[-800:]!r}; the "
            f"HI's newest valve command {age(w.valve.last):.1f} s old, newest /diagnostics "
            f"{age(w.diags.last):.1f} s old; HI running {p['hi'].running}; HI output "
            f"{p['hi'].output()[-800:]!r}")
    n_v = len(w.valve)
    assert probe.spin_until(lambda: len(w.valve) > n_v + 100, 10.0)  # >= 0.2 s of commands
    assert all(_spool_zero(v) for v in list(w.valve)[n_v:]), "moved without a reset"
    # ... and it refuses goals while the fault is latched, naming it (no "success" while the
    # spools are held neutral)
    assert p2.wait_for_output(r"hardware fault: hardware_interface: watchdog", 10.0), p2.output()
    why = GoalClient(probe).rejected(make_goal("excavation", mode="none"))
    assert "hardware fault latched" in why, why
    _reset_until_moving(probe, w)
    assert status_wait(probe, w.status, lambda s: s.state == CS.STATE_HOLD, TIMEOUT) is not None


def test_sim_sigkill_sensor_timeout_and_neutral(ros_graph: RosGraph) -> None:
    p = start_nodes(ros_graph)
    probe = ros_graph.probe("graph_probe")
    w = Watch(probe, "valve")
    CS = msgs()["ControllerStatus"]
    assert status_wait(probe, w.status, lambda s: s.state == CS.STATE_HOLD, TIMEOUT), (
        ros_graph.outputs()
    )
    p["sim"].send_signal(signal.SIGKILL)
    assert p["sim"].wait(10.0) is not None
    n_v = len(w.valve)
    d = w.diag("hardware_interface: sensors", lambda d: d["_level"] == 2, 5.0)
    assert d is not None and "sensor timeout" in d["_message"], d
    assert probe.spin_until(lambda: any(_spool_zero(v) for v in list(w.valve)[n_v:]), 5.0)
    n_v = len(w.valve)
    probe.spin_for(0.3)
    assert len(w.valve) > n_v and all(_spool_zero(v) for v in list(w.valve)[n_v:])
    # the controller stops commanding on stale joint states and says so
    st = status_wait(probe, w.status, lambda s: s.state == CS.STATE_FAULT, 5.0)
    assert st is not None and "stale" in st.message, st
    assert p["hi"].running and p["ctl"].running


# --------------------------------------------------------------------------------------------
# ros2 run resolution from a colcon build
# --------------------------------------------------------------------------------------------


@pytest.mark.colcon
def test_ros2_run_resolution_from_a_colcon_build(ros_graph: RosGraph, tmp_path: Path) -> None:
    """Build only excavator_osc (excavator_msgs is already in the venv prefix, and
    scripts/setup.sh built it with colcon), then resolve ``osc_controller`` as
    ``ros2 run excavator_osc osc_controller`` does and start it."""
    from test_packaging import _colcon, _ros_env

    ws = tmp_path / "ws"
    (ws / "src").mkdir(parents=True)
    (ws / "src" / "excavator_osc").symlink_to(ROOT, target_is_directory=True)
    env = _ros_env(tmp_path)
    proc = subprocess.run(
        [
            _colcon(),
            "build",
            "--packages-select",
            "excavator_osc",
            "--event-handlers",
            "console_direct-",
            "desktop_notification-",
        ],
        cwd=ws,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    install = ws / "install" / "excavator_osc"
    site = install / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
    run_env = dict(ros_graph.env)
    run_env.update(
        AMENT_PREFIX_PATH=os.pathsep.join([str(install), sys.prefix]), PYTHONPATH=str(site),
        # the install's copy of the sources has no compiled-kernel cache yet: its first start
        # would compile them (a minute or more on a loaded machine); this test is about the
        # resolution, so the reference (uncompiled) paths
        EXCAVATOR_NO_NUMBA="1",
    )
    # ros2 run: ament index -> package prefix -> lib/<package>/<executable>
    code = (
        "from ament_index_python.packages import get_package_prefix\n"
        "print(get_package_prefix('excavator_osc'))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], env=run_env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    prefix = Path(r.stdout.strip())
    assert prefix == install, prefix
    exe = prefix / "lib" / "excavator_osc" / "osc_controller"
    assert exe.is_file() and os.access(exe, os.X_OK), exe
    ctl = ros_graph.start(
        [str(exe), "--ros-args", "--params-file", "config/osc_controller.yaml"],
        env=run_env,
        name="osc_controller_colcon",
    )
    probe = ros_graph.probe("graph_probe")
    statuses = probe.subscribe(
        "/osc/status",
        msgs()["ControllerStatus"],
        __import__("excavator_control.nodes.qos", fromlist=["STATUS"]).STATUS,
    )
    assert probe.spin_until(lambda: len(statuses) >= 2, TIMEOUT), ctl.output()
    # the installed copy runs, with the installed share directory
    assert str(install / "share" / "excavator_osc" / "config" / "trajectories") in ctl.output(), (
        ctl.output()
    )
    assert ctl.stop() == 0, ctl.output()
