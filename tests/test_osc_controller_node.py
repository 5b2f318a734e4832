"""osc_controller: parameters, and the real node against a fake joint-state publisher.

The node runs as a process (isolated domain, bounded waits, every process ended:
tests/ros_helpers.py); the test's probe node publishes ``/joint_states`` itself:

- lockstep: the states a cycle runs on are answered (``lockstep_answer: due``), or every joint
  state (``every``; ``state_stamp`` = its stamp), duplicates too; the
  core steps every 1/rate_hz of stamp time (2 of every 5 states at 500 Hz / 200 Hz); the idle
  hold command is exactly ĝ(q); NaN / wrong-size / unknown-joint states are not answered;
  nothing is published before the first joint state;
- realtime: commands at ~rate_hz on the newest state, joint names in any order;
- goals: rejected (accepted, then aborted with ``rejected: <reason>``) for an unknown trajectory
  (listing the available ones), an unreachable or too fast waypoint, an unknown mode, a missing
  or corrupt or mismatched table, a start pose too far away; accepted goals give feedback,
  preempt each other, cancel to the measured pose; live gains; excavator_goal's exit status;
- /osc/status and /diagnostics.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

import ros_helpers
from excavator_control.core.arm import ArmModel
from excavator_control.core.cacher import controller_description
from excavator_control.core.kinematics import PlanarArmKinematics
from excavator_control.core.model import load_model_params
from excavator_control.core.table import FeedforwardTable, dict_hash
from excavator_control.core.trajectory import load_trajectory
from excavator_control.nodes.osc_controller import OscControllerParams
from excavator_control.nodes.params import field_names
from ros_helpers import RosGraph, RosProbe, stamp_ns

ros_graph = ros_helpers.ros_graph  # the per-test graph fixture
ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "osc_controller.yaml"
NAMES = ["boom", "arm", "bucket"]
TIMEOUT = 60.0  # upper bound of every wait for a condition (start-up on a loaded machine)


def _yaml() -> dict:
    data = yaml.safe_load(CONFIG.read_text())
    assert list(data) == ["/**"] and list(data["/**"]) == ["ros__parameters"]
    return data["/**"]["ros__parameters"]


MODEL, ARM = load_model_params(ROOT / "config" / "model.yaml")
KIN = PlanarArmKinematics(tuple(ARM.link_length_m), tuple(ARM.lower_rad), tuple(ARM.upper_rad))
HOLD_TEST = load_trajectory(ROOT / "config" / "trajectories" / "hold_test.yaml")
#: the arm at the first pose of hold_test / step_x (1.90, -0.40, -120 deg)
Q0 = KIN.ik(HOLD_TEST.sample(0.0)[0])


# --------------------------------------------------------------------------------------------
# helpers shared with test_graph.py
# --------------------------------------------------------------------------------------------


def msgs():
    """The message modules (imported lazily: rclpy only in ROS tests)."""
    from action_msgs.msg import GoalStatus
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from excavator_msgs.action import FollowTrajectory
    from excavator_msgs.msg import (
        ControllerStatus,
        JointTorqueCommand,
        TaskSpaceTracking,
        TaskSpaceWaypoint,
    )

    return dict(
        GoalStatus=GoalStatus,
        DiagnosticArray=DiagnosticArray,
        JointState=JointState,
        FollowTrajectory=FollowTrajectory,
        ControllerStatus=ControllerStatus,
        JointTorqueCommand=JointTorqueCommand,
        TaskSpaceTracking=TaskSpaceTracking,
        TaskSpaceWaypoint=TaskSpaceWaypoint,
    )


def make_goal(name: str = "", waypoints=(), mode: str = "none", table: str = ""):
    """A FollowTrajectory goal; ``waypoints`` as (t s, x m, y m, theta deg)."""
    m = msgs()
    g = m["FollowTrajectory"].Goal()
    g.trajectory_name = name
    g.waypoints = [
        m["TaskSpaceWaypoint"](
            time_from_start_s=float(t), x_m=float(x), y_m=float(y), theta_rad=math.radians(th)
        )
        for t, x, y, th in waypoints
    ]
    g.compensation_mode = mode
    g.table_path = str(table)
    return g


class GoalClient:
    """An action client on a probe: send goals, collect feedback, wait for results."""

    def __init__(self, probe: RosProbe) -> None:
        from rclpy.action import ActionClient

        self.probe = probe
        self.client = ActionClient(probe.node, msgs()["FollowTrajectory"], "/osc/follow_trajectory")
        assert probe.spin_until(self.client.server_is_ready, TIMEOUT), "no action server"

    #: a goal request without an answer for this long is sent again (see :meth:`send`), s
    RESEND_AFTER_S = 10.0

    def send(self, goal, timeout: float = TIMEOUT):
        """Send; return (goal handle, feedback list). The goal must be accepted.

        A request the server never saw is sent again after :attr:`RESEND_AFTER_S` (until
        ``timeout``): after a SIGKILL the dead server's endpoints stay in discovery until
        their lease ends, so ``server_is_ready`` can be true while the new server has not yet
        matched this client, and a request (volatile) written before that match is lost. A
        resent goal preempts the first if that one did arrive (osc_controller preempts)."""
        feedback: list = []
        deadline = time.monotonic() + timeout
        while True:
            fut = self.client.send_goal_async(
                goal, feedback_callback=lambda m: feedback.append(m.feedback)
            )
            left = deadline - time.monotonic()
            if self.probe.spin_until(fut.done, max(0.0, min(self.RESEND_AFTER_S, left))):
                break
            assert time.monotonic() < deadline, "no answer to the goal request"
            print(f"\nnote: no answer to a goal request within {self.RESEND_AFTER_S:g} s: "
                  "sent again")
        handle = fut.result()
        assert handle.accepted, "goal not accepted (osc_controller accepts every goal)"
        return handle, feedback

    def result(self, handle, timeout: float = TIMEOUT):
        """(status name, result) of an accepted goal."""
        fut = handle.get_result_async()
        assert self.probe.spin_until(fut.done, timeout), "no result"
        r = fut.result()
        GS = msgs()["GoalStatus"]
        name = {
            GS.STATUS_SUCCEEDED: "succeeded",
            GS.STATUS_CANCELED: "canceled",
            GS.STATUS_ABORTED: "aborted",
        }.get(r.status, str(r.status))
        return name, r.result

    def run(self, goal, timeout: float = TIMEOUT):
        handle, feedback = self.send(goal, timeout)
        status, res = self.result(handle, timeout)
        return status, res, feedback

    def rejected(self, goal) -> str:
        """The reason of a goal that must be rejected."""
        status, res, _ = self.run(goal)
        assert status == "aborted" and not res.success, (status, res.message)
        assert res.message.startswith("rejected: "), res.message
        return res.message

    def cancel(self, handle, timeout: float = TIMEOUT) -> None:
        fut = handle.cancel_goal_async()
        assert self.probe.spin_until(fut.done, timeout), "no answer to the cancel request"


def diag_values(arr, name: str) -> dict | None:
    """``{key: value}`` (plus ``_level``, ``_message``) of the status ``name`` in an array."""
    from excavator_control.nodes.common import level_int

    for s in arr.status:
        if s.name == name:
            d = {kv.key: kv.value for kv in s.values}
            d["_level"] = level_int(s.level)
            d["_message"] = s.message
            return d
    return None


def status_wait(probe: RosProbe, statuses, cond, timeout: float = TIMEOUT):
    """The first ControllerStatus received after now for which ``cond(msg)``, or None."""
    # (a log with maxlen stops growing once full: count what was received, not its length)
    n0 = statuses.received
    found: list = []

    def check() -> bool:
        for m in statuses.since(n0):
            if cond(m):
                found.append(m)
                return True
        return False

    probe.spin_until(check, timeout)
    return found[0] if found else None


# --------------------------------------------------------------------------------------------
# parameters (no ROS graph)
# --------------------------------------------------------------------------------------------


def test_yaml_keys_match_params_dataclass() -> None:
    from excavator_control.nodes.realtime import RealtimeParams

    assert sorted(_yaml()) == sorted(field_names(OscControllerParams)
                                     + field_names(RealtimeParams))
    defaults = OscControllerParams()
    rt = RealtimeParams()
    for k, v in _yaml().items():
        d = getattr(defaults, k) if hasattr(defaults, k) else getattr(rt, k)
        assert (list(d) if isinstance(d, tuple) else d) == v, f"{k}: yaml {v} != default {d}"


@pytest.mark.parametrize(
    "changes, word",
    [
        ({"rate_hz": 5000.0}, "rate_hz"),
        ({"natural_frequency_hz": (3.0, -1.0, 3.0)}, "natural_frequency_hz"),
        ({"damping_ratio": (0.7, 0.7, -0.1)}, "damping_ratio"),
        ({"elbow": "sideways"}, "elbow"),
        ({"joint_speed_margin": 1.5}, "joint_speed_margin"),
        ({"cache_step_s": 0.01}, "cache_step_s"),
        ({"settle_s": -1.0}, "settle_s"),
        ({"feedback_rate_hz": 0.0}, "feedback_rate_hz"),
    ],
)
def test_params_validation_names_the_parameter(changes: dict, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        OscControllerParams(**changes)


def test_table_lookup_hash_follows_the_cache_parameters() -> None:
    """The controller hash a table must carry is the cacher's controller description of the
    cache_* parameters (so a 12 Hz stiff cache is selected by parameters alone)."""
    p = OscControllerParams()
    assert p.cache_spec.gains.natural_frequency_hz == (3.0, 3.0, 3.0)
    h3 = dict_hash(controller_description(p.cache_spec, MODEL))
    p12 = OscControllerParams(cache_natural_frequency_hz=12.0, cache_compliant=False)
    assert dict_hash(controller_description(p12.cache_spec, MODEL)) != h3


def test_bad_parameter_fails_at_startup_naming_it(ros_graph: RosGraph) -> None:
    proc = ros_graph.start("osc_controller", params_files=[CONFIG], params={"rate_hz": 0.5})
    assert proc.wait(TIMEOUT) == 1, proc.output()
    assert re.search(r"osc_controller: parameter 'rate_hz'", proc.output()), proc.output()
    proc = ros_graph.start(
        "osc_controller", params_files=[CONFIG], params={"model_file": "nope.yaml"}
    )
    assert proc.wait(TIMEOUT) == 1, proc.output()
    assert "model_file" in proc.output() and "nope.yaml" in proc.output(), proc.output()


# --------------------------------------------------------------------------------------------
# lockstep
# --------------------------------------------------------------------------------------------


def _joint_state(stamp: int, q, qd=(0.0, 0.0, 0.0), order=(2, 0, 1)):
    """A JointState at ``stamp`` ns with the joints in ``order`` (not ours: map by name)."""
    from builtin_interfaces.msg import Time

    m = msgs()["JointState"]()
    m.header.stamp = Time(sec=stamp // 10**9, nanosec=stamp % 10**9)
    m.name = [NAMES[i] for i in order]
    m.position = [float(q[i]) for i in order]
    m.velocity = [float(qd[i]) for i in order]
    m.effort = [0.0, 0.0, 0.0]
    return m


def test_lockstep_due_answers_the_cycles_and_resent_states(ros_graph: RosGraph) -> None:
    """``lockstep_answer: due`` (default): a command for each state a cycle runs on (k = 0, 3,
    5, 8, 10, ...), ``header.stamp`` = the next due time; no answer to the states between; a
    state sent again gets the last command again."""
    from rosgraph_msgs.msg import Clock

    from excavator_control.nodes.qos import COMMAND, SENSOR

    m = msgs()
    ctl = ros_graph.start(
        "osc_controller", params_files=[CONFIG], params={"lockstep": True, "use_sim_time": True}
    )
    probe = ros_graph.probe()
    answered: dict[int, tuple[int, list[float]]] = {}

    def on_cmd(msg) -> None:
        answered[stamp_ns(msg.state_stamp)] = (stamp_ns(msg.header.stamp), list(msg.effort))

    probe.node.create_subscription(m["JointTorqueCommand"], "/joint_torque_command", on_cmd,
                                   COMMAND)
    pub_js = probe.publisher("/joint_states", m["JointState"], SENSOR)
    pub_clock = probe.publisher("/clock", Clock, SENSOR)
    assert probe.wait_for_subscribers("/joint_states", timeout=TIMEOUT), ctl.output()
    assert probe.wait_for_publishers("/joint_torque_command", timeout=TIMEOUT), ctl.output()
    t0, n, dt = 1_000_000_000, 100, 2_000_000
    due = [k for k in range(n) if k % 5 in (0, 3)]
    for k in range(n):
        t = t0 + dt * k
        js = _joint_state(t, Q0 + np.radians([0.01 * k, -0.02 * k, 0.015 * k]))
        pub_clock.publish(Clock(clock=js.header.stamp))
        pub_js.publish(js)
        if k in due:
            ok = probe.spin_until(lambda t=t: t in answered, 2.0)
            while not ok:  # best effort: the state was lost; a re-sent one is answered
                pub_js.publish(js)
                ok = probe.spin_until(lambda t=t: t in answered, 2.0)
            # stands until the next cycle: k = 0 -> 5 ms, k = 3 -> 10 ms, ...
            nxt = t0 + 5_000_000 * (k // 5 * 2 + (1 if k % 5 == 0 else 2))
            assert answered[t][0] == nxt, (k, answered[t][0] - t0, nxt - t0)
        elif k == 52:  # sent again (the HI waits on it after all): the last command again
            for _ in range(10):  # (best effort: until the controller has taken it twice)
                probe.spin_for(0.2)
                pub_js.publish(js)
                if probe.spin_until(lambda t=t: t in answered, 1.0):
                    break
            assert t in answered, ctl.output()
            assert answered[t][1] == answered[t0 + dt * 50][1]
            assert answered[t][0] == t0 + 5_000_000 * 21
        else:
            probe.spin_for(0.01)
    probe.spin_for(0.3)
    assert sorted(answered) == sorted([t0 + dt * k for k in due] + [t0 + dt * 52])
    assert ctl.stop() == 0, ctl.output()


def test_lockstep_every_answers_every_joint_state(ros_graph: RosGraph) -> None:
    """``lockstep_answer: every``: each joint state answered (the protocol before ``due``)."""
    from rosgraph_msgs.msg import Clock

    from excavator_control.nodes.qos import COMMAND, SENSOR, STATUS

    m = msgs()
    ctl = ros_graph.start(
        "osc_controller", params_files=[CONFIG],
        params={"lockstep": True, "use_sim_time": True, "lockstep_answer": "every"},
    )
    probe = ros_graph.probe()
    cmds = probe.subscribe("/joint_torque_command", m["JointTorqueCommand"], COMMAND)
    tracking = probe.subscribe("/osc/tracking", m["TaskSpaceTracking"], STATUS)
    statuses = probe.subscribe("/osc/status", m["ControllerStatus"], STATUS)
    diags = probe.subscribe("/diagnostics", m["DiagnosticArray"], STATUS)
    pub_js = probe.publisher("/joint_states", m["JointState"], SENSOR)
    pub_clock = probe.publisher("/clock", Clock, SENSOR)
    assert probe.wait_for_subscribers("/joint_states", timeout=TIMEOUT), ctl.output()
    assert probe.wait_for_publishers("/joint_torque_command", timeout=TIMEOUT), ctl.output()
    # Before any joint state: nothing (observe the status stream for a while).
    assert (
        status_wait(probe, statuses, lambda s: s.state == m["ControllerStatus"].STATE_FAULT)
        is not None
    )
    probe.spin_for(0.3)
    assert len(cmds) == 0 and len(tracking) == 0

    answered: dict[int, list[float]] = {}

    def on_cmd(msg) -> None:
        answered[stamp_ns(msg.state_stamp)] = list(msg.effort)

    probe.node.create_subscription(
        m["JointTorqueCommand"], "/joint_torque_command", on_cmd, COMMAND
    )
    t0 = 1_000_000_000
    n = 300
    q_of = [Q0 + np.radians([0.01 * k, -0.02 * k, 0.015 * k]) for k in range(n)]
    for k in range(n):
        t = t0 + 2_000_000 * k
        js = _joint_state(t, q_of[k])
        pub_clock.publish(Clock(clock=js.header.stamp))
        pub_js.publish(js)
        ok = probe.spin_until(lambda t=t: t in answered, 2.0)
        if not ok:  # best effort: publish once more (as valve_sim re-sends)
            pub_js.publish(js)
            ok = probe.spin_until(lambda t=t: t in answered, 5.0)
        assert ok, f"joint state {k} (t = {t * 1e-9:.3f} s) not answered\n{ctl.output()}"
        if k == 50:  # a duplicate is answered again, with the same effort
            first = answered.pop(t)
            pub_js.publish(js)
            assert probe.spin_until(lambda t=t: t in answered, 5.0)
            assert answered[t] == first
    efforts = [answered[t0 + 2_000_000 * k] for k in range(n)]
    # The core stepped at stamps k = 0, 3, 5, 8, 10, ... (t_k >= next_due, next_due += 5 ms):
    # the effort changes exactly there (q changes every state).
    changes = [k for k in range(1, n) if efforts[k] != efforts[k - 1]]
    expected = [k for k in range(1, n) if (k % 5) in (0, 3)]
    assert changes == expected
    # Idle hold at a pose held still: effort = g(q) exactly (PD error zero).
    g = ArmModel(ARM).gravity(q_of[0])
    np.testing.assert_allclose(efforts[0], g, rtol=1e-9, atol=1e-9)
    # tracking: one per step
    assert probe.spin_until(lambda: len(tracking) >= len(expected) + 1, 5.0)
    assert tracking[0].mode == "hold" and list(tracking[0].joint_names) == NAMES
    # A NaN / wrong-size / unknown-joint state is not answered (never commanded on); each is
    # counted with its reason on /diagnostics.
    unknown = _joint_state(t0 + 2_000_000 * (n + 3), Q0)
    unknown.name = ["boom", "arm", "stick"]
    bad_states = [
        (_joint_state(t0 + 2_000_000 * (n + 1), [math.nan, 0.0, 0.0]), "non-finite"),
        (_joint_state(t0 + 2_000_000 * (n + 2), Q0, order=(0, 1)), "do not match"),
        (unknown, "do not match"),
    ]

    def rejected(count: int, word: str) -> bool:
        for arr in list(diags)[-3:]:
            d = diag_values(arr, "osc_controller: joint states")
            if (
                d is not None
                and int(d["states_rejected"]) >= count
                and word in d["last_reject_reason"]
            ):
                return True
        return False

    for j, (bad, word) in enumerate(bad_states, 1):
        for _ in range(10):  # best effort, depth 1: re-publish until counted
            pub_js.publish(bad)
            if probe.spin_until(lambda j=j, word=word: rejected(j, word), 1.0):
                break
        assert rejected(j, word), (j, word, ctl.output())
    assert not any(stamp_ns(b.header.stamp) in answered for b, _ in bad_states)
    assert "JointState rejected" in ctl.output()
    st = status_wait(probe, statuses, lambda s: s.cycles >= len(expected) + 1)
    assert st is not None and st.overruns == 0 and st.rate_hz == 200.0
    assert st.state == m["ControllerStatus"].STATE_HOLD and st.mode == "hold"
    assert ctl.stop() == 0, ctl.output()


# --------------------------------------------------------------------------------------------
# realtime: one controller for the rest of the module
# --------------------------------------------------------------------------------------------


class FakeArm:
    """The probe publishes /joint_states at 500 Hz (system-time stamps), arm at ``q``."""

    def __init__(self, probe: RosProbe, q=Q0, rate_hz: float = 500.0) -> None:
        from excavator_control.nodes.qos import SENSOR

        self.probe = probe
        self.q = np.asarray(q, dtype=float)
        self.pub = probe.publisher("/joint_states", msgs()["JointState"], SENSOR)
        self.stamps: list[int] = []
        self.enabled = False
        self.timer = probe.node.create_timer(1.0 / rate_hz, self._tick)

    def _tick(self) -> None:
        if self.enabled:
            t = self.probe.now_ns()
            self.pub.publish(_joint_state(t, self.q))
            self.stamps.append(t)


@pytest.fixture(scope="module")
def rt(tmp_path_factory):
    """A realtime osc_controller (empty table dir), a probe with a fake arm at Q0."""
    from excavator_control.nodes.qos import COMMAND, STATUS

    tmp = tmp_path_factory.mktemp("osc_rt")
    (tmp / "tables").mkdir()
    g = RosGraph(tmp)
    try:
        m = msgs()
        ctl = g.start(
            "osc_controller", params_files=[CONFIG], params={"table_dir": str(tmp / "tables")}
        )
        probe = g.probe()
        ns = type("RT", (), {})()
        ns.graph, ns.ctl, ns.probe, ns.tmp = g, ctl, probe, tmp
        ns.cmds = probe.subscribe(
            "/joint_torque_command", m["JointTorqueCommand"], COMMAND, maxlen=5000
        )
        ns.statuses = probe.subscribe("/osc/status", m["ControllerStatus"], STATUS, maxlen=200)
        ns.diags = probe.subscribe("/diagnostics", m["DiagnosticArray"], STATUS, maxlen=50)
        ns.arm = FakeArm(probe)
        assert probe.wait_for_subscribers("/joint_states", timeout=TIMEOUT), ctl.output()
        assert probe.wait_for_publishers("/joint_torque_command", timeout=TIMEOUT), ctl.output()
        assert status_wait(probe, ns.statuses, lambda s: True) is not None, ctl.output()
        probe.spin_for(0.3)
        ns.cmds_before_state = len(ns.cmds)
        ns.arm.enabled = True
        assert probe.spin_until(lambda: len(ns.cmds) > 20, TIMEOUT), ctl.output()
        ns.goals = GoalClient(probe)
        yield ns
    finally:
        g.close()


def test_realtime_nothing_before_a_joint_state_then_commands_at_rate(rt) -> None:
    assert rt.cmds_before_state == 0
    n0, t0 = len(rt.cmds), rt.probe.now_ns()
    rt.probe.spin_for(2.0)
    seen = (len(rt.cmds) - n0) / ((rt.probe.now_ns() - t0) * 1e-9)
    # the rate as the controller measures it (the probe may drop samples on a loaded machine)
    assert rt.probe.spin_until(lambda: len(rt.diags) >= 1, 5.0)
    d = diag_values(rt.diags.last, "osc_controller: loop")
    rate = float(d["achieved_command_rate_hz"])
    states = float(diag_values(rt.diags.last, "osc_controller: joint states")["state_rate_hz"])
    # the cycle is synchronised to the joint states: min(rate_hz, the states' rate)
    want = min(200.0, states)
    print(f"\nrealtime: {rate:.1f} Hz commanded ({seen:.1f} Hz received by the probe) on "
          f"joint states at {states:.1f} Hz")
    # overloaded, the probe's fake arm publishes in bursts: states closer than half a period
    # to the previous cycle are (rightly) not cycles, so the rate is a benchmark figure then
    over, note = ros_helpers.machine_overloaded()
    assert (0.5 if over else 0.9) * want <= rate <= 1.1 * 200, (rate, states, note)
    assert seen >= 0.5 * want, (seen, want)
    published = set(rt.arm.stamps)
    recent = list(rt.cmds)[-100:]
    assert all(stamp_ns(c.state_stamp) in published for c in recent)
    assert all(list(c.joint_names) == NAMES for c in recent)
    g = ArmModel(ARM).gravity(Q0)
    np.testing.assert_allclose(recent[-1].effort, g, rtol=1e-6)


def test_status_and_diagnostics(rt) -> None:
    CS = msgs()["ControllerStatus"]
    st = status_wait(rt.probe, rt.statuses, lambda s: s.cycles > 100)
    assert st is not None
    assert st.state == CS.STATE_HOLD and st.mode == "hold" and st.rate_hz == 200.0
    assert 0.0 < st.period_dev_p50_s <= st.period_dev_p99_s <= st.period_dev_max_s < 1.0
    assert rt.probe.spin_until(lambda: len(rt.diags) >= 1, 5.0)
    d = diag_values(rt.diags.last, "osc_controller: loop")
    assert d is not None and d["mode"] == "realtime"
    for key in (
        "period_dev_p50_s",
        "period_dev_p99_s",
        "period_dev_max_s",
        "overruns",
        "compute_p99_s",
        "achieved_command_rate_hz",
    ):
        assert key in d
    assert diag_values(rt.diags.last, "osc_controller: joint states")["_level"] == 0
    assert diag_values(rt.diags.last, "osc_controller: goals") is not None


def test_goal_rejections_name_the_reason(rt) -> None:
    g = rt.goals
    why = g.rejected(make_goal("no_such_trajectory"))
    assert "unknown trajectory 'no_such_trajectory'" in why
    assert all(n in why for n in ("excavation", "hold_test", "step_x")), why
    why = g.rejected(make_goal("../config/model"))
    assert "unknown trajectory" in why
    why = g.rejected(make_goal(waypoints=[(0, 1.90, -0.40, -120), (2.0, 3.5, -0.40, -120)]))
    assert "unreachable at t =" in why and "pose (x=" in why, why
    why = g.rejected(make_goal(waypoints=[(0, 1.90, -0.40, -120), (0.1, 1.90, -0.40, -60)]))
    assert "too fast at t =" in why and "joint '" in why, why
    why = g.rejected(make_goal(waypoints=[(0, 1.90, -0.40, -120), (-1.0, 1.9, -0.4, -120)]))
    assert "waypoints[1].t" in why, why
    why = g.rejected(make_goal("hold_test", mode="feedforward"))
    assert "unknown compensation mode 'feedforward'" in why and "cached" in why, why
    why = g.rejected(make_goal("hold_test", mode="cached"))
    assert "no feedforward table" in why and "compensation cacher" in why, why
    why = g.rejected(make_goal("hold_test", waypoints=[(0, 1.9, -0.4, -120), (1, 1.9, -0.4, -120)]))
    assert "not both" in why
    why = g.rejected(make_goal("excavation"))  # starts at (2.20, -0.30, -90 deg)
    assert re.search(
        r"the arm is \d+\.\d cm / \d+\.\d deg from the trajectory's first pose", why
    ), why
    # the reason is on /osc/status too, and the arm keeps holding
    CS = msgs()["ControllerStatus"]
    st = status_wait(rt.probe, rt.statuses, lambda s: "first pose" in s.message)
    assert st is not None and st.state == CS.STATE_HOLD
    assert "goal rejected" in rt.ctl.output()


def _write_table(
    path: Path, traj, *, rate_hz: float = 500.0, controller: dict | None = None, names=NAMES
) -> Path:
    spec = OscControllerParams().cache_spec
    ctrl = controller if controller is not None else controller_description(spec, MODEL)
    n = int(round((traj.end_time_s + 1.0) * rate_hz)) + 1
    g = ArmModel(ARM).gravity(Q0)
    t = FeedforwardTable.create(
        np.tile(g, (n, 1)),
        rate_hz=rate_hz,
        joint_names=list(names),
        trajectory_name=traj.name,
        trajectory_hash=traj.content_hash,
        model=MODEL.identity(ARM),
        controller=ctrl,
        creator_tool="test",
        creator_version="0",
    )
    return t.save(path)


def test_cached_goal_tables_are_validated(rt) -> None:
    g, tmp = rt.goals, rt.tmp
    corrupt = tmp / "corrupt.fftable.npz"
    corrupt.write_bytes(b"PK\x03\x04 definitely not a table")
    why = g.rejected(make_goal("hold_test", mode="cached", table=corrupt))
    assert "corrupt.fftable.npz" in why, why
    good = _write_table(tmp / "good.fftable.npz", HOLD_TEST)
    data = good.read_bytes()
    trunc = tmp / "truncated.fftable.npz"
    trunc.write_bytes(data[: len(data) // 2])
    assert "truncated.fftable.npz" in g.rejected(make_goal("hold_test", mode="cached", table=trunc))
    other = _write_table(tmp / "other_ctrl.fftable.npz", HOLD_TEST, controller={"rate_hz": 1.0})
    why = g.rejected(make_goal("hold_test", mode="cached", table=other))
    assert "controller_hash mismatch" in why, why
    slow = _write_table(tmp / "slow.fftable.npz", HOLD_TEST, rate_hz=100.0)
    why = g.rejected(make_goal("hold_test", mode="cached", table=slow))
    assert "table rate 100 Hz is below the controller rate 200 Hz" in why, why
    step = load_trajectory(ROOT / "config" / "trajectories" / "step_x.yaml")
    wrong_traj = _write_table(tmp / "wrong_traj.fftable.npz", step)
    why = g.rejected(make_goal("hold_test", mode="cached", table=wrong_traj))
    assert "trajectory_hash mismatch" in why and "step_x" in why, why
    names = _write_table(tmp / "names.fftable.npz", HOLD_TEST, names=["a", "b", "c"])
    assert "joint_names mismatch" in g.rejected(make_goal("hold_test", mode="cached", table=names))
    why = g.rejected(make_goal("hold_test", mode="none", table=good))
    assert "only used in mode 'cached'" in why
    # the matching table is accepted (explicit path, and found in the library)
    handle, _ = g.send(make_goal("hold_test", mode="cached", table=good))
    g.cancel(handle)
    assert g.result(handle)[0] == "canceled"
    # a validated table is kept, but a changed file is loaded and validated again
    good.write_bytes(data[: len(data) // 2])
    assert "good.fftable.npz" in g.rejected(make_goal("hold_test", mode="cached", table=good))
    why = g.rejected(make_goal("hold_test", mode="cached", table=tmp / "missing.fftable.npz"))
    assert "missing.fftable.npz" in why and "No such file" in why, why
    _write_table(tmp / "tables" / "hold_test.fftable.npz", HOLD_TEST)
    handle, _ = g.send(make_goal("hold_test", mode="cached"))
    g.cancel(handle)
    status, res = g.result(handle)
    assert status == "canceled", res.message


def test_goal_feedback_preemption_and_cancel(rt) -> None:
    g = rt.goals
    CS = msgs()["ControllerStatus"]
    a, fb_a = g.send(make_goal("hold_test", mode="online"))
    assert rt.probe.spin_until(lambda: len(fb_a) >= 3, 5.0)
    assert 0.0 <= fb_a[-1].progress <= 1.0 and fb_a[-1].time_from_start_s > 0.0
    assert fb_a[-1].tip_error_m == pytest.approx(math.hypot(*fb_a[-1].error[:2]))
    st = status_wait(rt.probe, rt.statuses, lambda s: s.state == CS.STATE_FOLLOWING)
    assert st is not None and st.trajectory == "hold_test" and st.mode == "online"
    # A new valid goal preempts: the old one ends ABORTED ("preempted").
    b, fb_b = g.send(make_goal(waypoints=[(0, 1.90, -0.40, -120), (5.0, 1.92, -0.40, -120)]))
    status_a, res_a = g.result(a)
    assert status_a == "aborted" and "preempted" in res_a.message, res_a.message
    assert res_a.duration_s > 0.0
    # An invalid goal does not touch the running one.
    g.rejected(make_goal("no_such_trajectory"))
    assert rt.probe.spin_until(lambda: len(fb_b) >= 3, 5.0)
    # Cancel: CANCELED with the metrics so far; then holding.
    g.cancel(b)
    status_b, res_b = g.result(b)
    assert status_b == "canceled" and not res_b.success, res_b.message
    assert 0.0 < res_b.duration_s < 5.0 and math.isfinite(res_b.rms_tip_error_m)
    assert status_wait(rt.probe, rt.statuses, lambda s: s.state == CS.STATE_HOLD) is not None


def test_goal_succeeds_with_metrics(rt) -> None:
    # The fake arm does not move: the error grows to the 3 cm of hold_test; the goal still
    # ends after 2 s + settle_s 1 s with its metrics.
    status, res, fb = rt.goals.run(make_goal("hold_test", mode="none"), timeout=15.0)
    assert status == "succeeded" and res.success and res.message == "completed", res.message
    assert res.duration_s == pytest.approx(3.0, abs=0.26)  # a probe stall may delay the end
    assert res.max_tip_error_m == pytest.approx(0.03, abs=1e-3)
    assert res.final_error[0] == pytest.approx(0.03, abs=1e-3)
    assert 0.0 < res.rms_tip_error_m < res.max_tip_error_m
    assert len(fb) >= 10 and fb[-1].progress == pytest.approx(1.0)


def test_live_gains_and_read_only_parameters(rt) -> None:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    def set_param(name: str, value: ParameterValue):
        req = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
        res = rt.probe.call_service(SetParameters, "/osc_controller/set_parameters", req)
        assert res is not None
        return res.results[0]

    ok = set_param(
        "natural_frequency_hz",
        ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[4.0, 4.0, 2.0]
        ),
    )
    assert ok.successful, ok.reason
    bad = set_param(
        "natural_frequency_hz",
        ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[4.0, -4.0, 2.0]
        ),
    )
    assert not bad.successful and "natural_frequency_hz" in bad.reason
    ro = set_param(
        "rate_hz", ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=500.0)
    )
    assert not ro.successful and "read-only" in ro.reason
    assert rt.probe.spin_until(lambda: "live gains: [4.0, 4.0, 2.0]" in rt.ctl.output(), 5.0)
    set_param(
        "natural_frequency_hz",
        ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[3.0, 3.0, 3.0]
        ),
    )


def _run_cli(rt, *args: str, timeout: float = 60.0) -> tuple[int, str, str]:
    """Run excavator_goal while the probe keeps spinning (the fake arm keeps publishing)."""
    exe = ros_helpers.console_script("excavator_goal")
    out, err = rt.tmp / "cli.out", rt.tmp / "cli.err"
    with open(out, "w") as fo, open(err, "w") as fe:
        p = subprocess.Popen(
            [exe, *args], env=dict(rt.graph.env), stdout=fo, stderr=fe, stdin=subprocess.DEVNULL
        )
        try:
            assert rt.probe.spin_until(lambda: p.poll() is not None, timeout), (
                "excavator_goal hangs"
            )
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    return p.returncode, out.read_text(), err.read_text()


def test_excavator_goal_cli(rt) -> None:
    import json

    rc, out, err = _run_cli(rt, "no_such_trajectory", "--mode", "none")
    assert rc == 1, out + err
    assert "unknown trajectory 'no_such_trajectory'" in out and "goal rejected" in err, out + err
    rc, out, err = _run_cli(
        rt,
        "--waypoints",
        "0,1.90,-0.40,-120; 0.5,1.91,-0.40,-120",
        "--mode",
        "online",
        "--json",
        "--timeout",
        "30",
    )
    assert rc == 0, out + err
    lines = [json.loads(x) for x in out.splitlines() if x.strip()]
    assert lines[-1]["status"] == "succeeded" and lines[-1]["result"]["duration_s"] > 1.4
    assert any("feedback" in x for x in lines[:-1])
    rc, out, err = _run_cli(rt, "--waypoints", "0,1.9,-0.4", "--mode", "none")
    assert rc == 2 and "waypoint 1" in err, err
    rc, out, err = _run_cli(rt, "hold_test", "--mode", "none", "--timeout", "0.5")
    assert rc == 3 and "timeout" in err and "TIMEOUT" in out, out + err


def test_stops_commanding_when_joint_states_stop(rt) -> None:
    """Realtime: stale joint states -> no more commands (the HI watchdog takes over)."""
    CS = msgs()["ControllerStatus"]
    rt.arm.enabled = False
    st = status_wait(rt.probe, rt.statuses, lambda s: s.state == CS.STATE_FAULT, 5.0)
    assert st is not None and "stale" in st.message, rt.ctl.output()[-2000:]
    n = len(rt.cmds)
    rt.probe.spin_for(0.3)
    assert len(rt.cmds) == n
    rt.arm.enabled = True
    assert status_wait(rt.probe, rt.statuses, lambda s: s.state == CS.STATE_HOLD, 5.0) is not None
    assert rt.probe.spin_until(lambda: len(rt.cmds) > n + 20, 5.0)
    assert rt.ctl.stop() == 0, rt.ctl.output()[-3000:]
    assert "no further torque commands" in rt.ctl.output()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-v"]))


def test_the_action_thread_survives_a_failing_callback() -> None:
    """osc_goal_server.GoalServer._spin: an exception from one callback (a refused publish of
    the goal status array killed it once: the controller ran on without its action server)
    is logged, counted, and the loop goes on serving."""
    import threading
    from types import SimpleNamespace

    from excavator_control.nodes.osc_goal_server import GoalServer

    domain_id, lock = ros_helpers.reserve_domain_id()
    probe = ros_helpers.RosProbe(domain_id, name="goal_server_host")
    errors: list[str] = []

    class _Log:
        def error(self, text: str) -> None:
            errors.append(text)

        def info(self, text: str) -> None:
            pass

        warning = info

    # the controller's side as far as the helper node uses it; the timers never fire here
    ctl = SimpleNamespace(
        params=SimpleNamespace(status_rate_hz=1e-3, diagnostics_rate_hz=1e-3),
        context=probe.context, get_name=lambda: "osc_test", get_namespace=lambda: "/",
        get_logger=lambda: _Log(), counters={"action_thread_errors": 0})
    gs = GoalServer(ctl)  # type: ignore[arg-type]
    try:
        real = gs._executor.spin_once
        calls = {"n": 0}
        served = threading.Event()

        def flaky(timeout_sec: float = 0.05) -> None:
            calls["n"] += 1
            if calls["n"] <= 3:
                raise RuntimeError("Failed publish goal status array: cannot publish data")
            served.set()
            real(timeout_sec=timeout_sec)

        gs._executor.spin_once = flaky  # type: ignore[method-assign]
        assert served.wait(10.0), "the loop stopped after the failing callbacks"
        assert gs._thread.is_alive()
        assert ctl.counters["action_thread_errors"] == 3
        # one log line (throttled to one per second), naming the error
        assert len(errors) == 1 and "cannot publish data" in errors[0], errors
    finally:
        gs.destroy()
        probe.close()
        lock.close()
    assert not gs._thread.is_alive()
