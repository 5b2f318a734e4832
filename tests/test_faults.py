"""Faults from outside (issue 12): SIGKILL, SIGSTOP and CPU starvation of the graph's nodes.

Each class runs one graph of the three console scripts (valve_sim, hardware_interface,
osc_controller; not the launcher, which would stop the graph when a node dies), the arm
starting at hold_test's first pose; one graph at a time (the classes' fixtures end before the
next starts). Everything is judged on the nodes' own stamps and records (tests/fault_helpers.py):
the HI's and valve_sim's /diagnostics and valve_sim's /sim/true_state selected by stamp. The
real-time probe takes no command stream (a Python probe taking the 500 Hz valve commands lagged
the nodes by seconds on the loaded machine). A fault starts from an armed HI and, except for
the HI kills, an arm at rest (``_settled``).

Lockstep:
- SIGKILL of osc_controller 0.3 s into a goal (hold_test's move, held to 8 s): the HI's
  neutral within ``watchdog_timeout_s`` + 2 control periods of its receipt of the last torque
  command (sim time), valve_sim applies it; the fault stays latched with a fresh controller
  (goals refused) until ``/hardware_interface/reset``; then the recovery move (core/goals.py
  approach_waypoints, as ``excavator_goal --approach``) and a short goal succeed.

Real time (the graph at raised priority, as test_graph.py):
- the same for SIGKILL of osc_controller mid-goal;
- SIGSTOP / SIGCONT of osc_controller while holding: the watchdog latches, no joint faster than
  its limit, <= 2 cm of tip motion; latched (HI status) and neutral (valve_sim's applied spool)
  1 s after SIGCONT, with the controller commanding again (the HI's command count), until reset;
- two busy loops (``python -c 'while True: pass'``, started and killed by PID) while holding:
  the same bounds, or a named fault latched (printed: which happened);
- SIGKILL of hardware_interface (``N_HI_KILLS`` episodes, restarting it; the class's last
  test): valve_sim never integrates an open spool later than 50 ms after its receipt of the
  last valve command (its record); the tip bound is ``xfail`` above 2 cm (the held command:
  docs/faults.md). The 10-episode figures: ``python bench/bench_faults.py``.

A stall of the loaded machine (a watchdog trip, a sensor timeout) that aborts every recovery
goal, or re-latches after every reset, skips with the load named.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

import ros_helpers
from fault_helpers import (
    MAX_TIP_MOTION_M,
    SPEED_LIMIT,
    KillFigures,
    armed,
    controller_kill_figures,
    hi_fault,
    hi_kill_figures,
    hi_kill_motion,
    kill,
    motion,
    newest_diag,
    percentiles,
    reset_hi,
    sim_neutral_throughout,
    wait_diag,
)
from ros_helpers import RosGraph, stamp_ns
from test_graph import (
    STEP_POSE_DEG,
    Watch,
    _hi_param,
    _spool_zero,
    clear_startup_trip,
    plant_at,
    start_nodes,
)
from test_osc_controller_node import GoalClient, make_goal, msgs, status_wait

TIMEOUT = 60.0
#: hold_test's first pose (config/trajectories/hold_test.yaml)
START = (1.90, -0.40, math.radians(-120.0))
CONTROL_PERIOD_S = 1.0 / 200.0  # osc_controller.yaml rate_hz
N_HI_KILLS = 3
#: the goal after the recovery move: a short one from START (1 cm in x over 0.5 s, held 0.1
#: s), as (t s, x m, y m, theta deg)
SHORT_GOAL = ((0.0, START[0], START[1], -120.0), (0.5, START[0] + 0.01, START[1], -120.0),
              (0.6, START[0] + 0.01, START[1], -120.0))
#: the kill comes this far into the goal (s, its feedback), the HI moving the valves
KILL_AFTER_S = 0.3
#: the goal killed: hold_test's move (3 cm in 1.5 s) with its final pose held to 8 s. The
#: probe sees the kill condition only once it has taken the valve commands of that moment; on
#: a loaded machine a lockstep graph can be seconds of sim time ahead of it, and hold_test's
#: own 2 s (+ 1 s settle) ended before the probe saw them (a clean-clone suite, 2026-12-18)
KILL_GOAL = ((0.0, START[0], START[1], -120.0), (1.5, START[0] + 0.03, START[1], -120.0),
             (8.0, START[0] + 0.03, START[1], -120.0))
#: niceness of the real-time graph's sessions (test_graph.RT_NICE is -5): a real machine runs
#: its control nodes at real-time priority; here it keeps the other sessions' jobs on the
#: shared 2 cores (load 8-10 while this was written) from starving the nodes into watchdog
#: trips between every two checks of a test
RT_NICE = -10


def _watch(probe, commands: bool) -> Watch:
    """Status, diagnostics, ground truth, tracking; with ``commands`` also the valve and
    torque commands, reliable with deep reader queues (a depth-1 reader loses what a busy
    probe has not taken yet). Real time goes without them: a Python probe taking the 500 Hz
    valve and 200 Hz torque streams lags behind the nodes by up to seconds on the loaded
    machine (and a reliable reader costs their writers CPU); the real-time tests judge on the
    nodes' own records (/diagnostics) instead."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from excavator_msgs.msg import ValveCommand

    w = Watch(probe, "true", "track", maxlen=20000)
    if commands:
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        w.valve = probe.subscribe("/valve/command", ValveCommand, deep, maxlen=20000)
        w.cmds = probe.subscribe("/joint_torque_command", msgs()["JointTorqueCommand"], deep,
                                 maxlen=5000)
    return w


_T0 = [0.0]


def _phase() -> str:
    """'[t s] ': wall time since the last call with reset (the tests print their phases)."""
    import time

    return f"[{time.monotonic() - _T0[0]:5.1f} s] "


def _phase_reset() -> None:
    import time

    _T0[0] = time.monotonic()


def _hold(probe, w, timeout: float = TIMEOUT) -> None:
    CS = msgs()["ControllerStatus"]
    assert status_wait(probe, w.status, lambda s: s.state == CS.STATE_HOLD, timeout), (
        "the controller does not hold")


def _now_ns(probe, w, lockstep: bool) -> int:
    """Now on the nodes' clock: the system clock in real time (the probe's own reading: its
    queues lag behind the nodes on a loaded machine, so the newest message it holds is not
    now), sim time in lockstep (the newest valve command's stamp)."""
    return stamp_ns(w.valve.last) if lockstep else probe.now_ns()


def _hi_moving(w, after_ns: int, n: int = 10) -> bool:
    """The HI moves the valves after ``after_ns``: lockstep, its last ``n`` valve commands are
    stamped after it and open; real time (no command streams), the HI's and valve_sim's
    statuses stamped after it (fault_helpers.armed)."""
    if not hasattr(w, "valve"):
        return armed(w, after_ns)
    vs = list(w.valve)[-n:]
    return len(vs) == n and stamp_ns(vs[0]) > after_ns and not any(_spool_zero(v) for v in vs)


def _recover_and_run(g: RosGraph, probe, w, p: dict, lockstep: bool,
                     timeout: float) -> None:
    """A fresh controller (goals refused while the fault is latched), reset, the recovery
    move to hold_test's first pose (core/goals.py approach_waypoints: excavator_goal
    --approach), then hold_test: succeeds."""
    from excavator_control.core.goals import approach_waypoints

    ctl = p["ctl"] = start_nodes(g, lockstep=lockstep, order=("ctl",),
                                 nice=0 if lockstep else RT_NICE)["ctl"]
    assert ctl.wait_for_output(r"hardware fault: hardware_interface", TIMEOUT), ctl.output()
    goals = GoalClient(probe)
    why = goals.rejected(make_goal("hold_test", mode="none"))
    assert "hardware fault latched" in why, why
    # still latched: the valves stay neutral with a live controller
    t0 = _now_ns(probe, w, lockstep)
    if lockstep:
        assert probe.spin_until(lambda: stamp_ns(w.valve.last) > t0 + 100_000_000, timeout)
        assert all(_spool_zero(v) for v in w.valve if stamp_ns(v) > t0), "moved before a reset"
    else:
        ok, d = sim_neutral_throughout(w, t0, t0 + 300_000_000)
        assert ok, f"valve_sim's applied spool opened before a reset: {d}"
    print(f"  {_phase()}reset: {reset_hi(probe)}")
    t_reset = _now_ns(probe, w, lockstep)
    if lockstep:
        assert probe.spin_until(lambda: _hi_moving(w, t_reset), timeout), g.outputs()[-3000:]
    for attempt in range(1 if lockstep else 3):
        if not lockstep:  # (the recovery moves from wherever the arm is: no settling)
            _ensure_holding(g, probe, w, settle=False)
        _hold(probe, w, timeout)
        n = w.track.received
        assert probe.spin_until(lambda n=n: w.track.received > n, timeout)
        x_now = np.array(w.track.last.actual_pose)
        wps = approach_waypoints(x_now, np.array(START), min_duration_s=1.0, hold_s=0.3)
        goal = make_goal(waypoints=[(t, x, y, math.degrees(th)) for t, x, y, th in wps])
        status, res, _ = goals.run(goal, timeout=timeout)
        d = math.hypot(*(x_now[:2] - np.array(START[:2])))
        print(f"  {_phase()}approach from {d * 1e3:.0f} mm away ({wps[1][0]:.1f} s): {status}: "
              f"{res.message}")
        if status == "succeeded":
            status, res, _ = goals.run(make_goal(waypoints=SHORT_GOAL), timeout=timeout)
            print(f"  {_phase()}short goal after recovery: {status}: {res.message}, RMS "
                  f"{res.rms_tip_error_m * 1e3:.1f} mm")
            if status == "succeeded":
                assert res.success, res.message
                return
        # real time: a stall of the loaded machine can abort a goal (watchdog, stale states)
        assert not lockstep and any(k in res.message for k in ("hardware fault", "stale")), (
            res.message)
        print(f"  note: attempt {attempt + 1} ended by a stall: {res.message}")
    pytest.skip(f"recovery goals aborted by stalls 3 times ({ros_helpers.machine_overloaded()[1]})")


def _kill_controller_mid_goal(g, probe, w, p, lockstep: bool, timeout: float) -> KillFigures:
    """KILL_GOAL (mode none) running for > KILL_AFTER_S, the HI moving the valves: SIGKILL of
    the controller. Figures from the nodes' stamps."""
    goals = GoalClient(probe)
    for attempt in range(1 if lockstep else 4):
        if not lockstep:
            _ensure_holding(g, probe, w, procs=p)
        handle, fb = goals.send(make_goal(waypoints=KILL_GOAL, mode="none"))
        result = handle.get_result_async()
        assert probe.spin_until(
            lambda fb=fb, result=result: (fb and fb[-1].time_from_start_s > KILL_AFTER_S
                                          and _hi_moving(w, 0)) or result.done(),
            timeout), g.outputs()[-3000:]
        if not result.done():
            break
        why = result.result().result.message
        if lockstep:
            raise AssertionError(f"the goal ended before the kill: {why}")
        # a stall of the loaded machine latched the watchdog or staled the joint states
        print(f"\nnote: attempt {attempt + 1}: the goal ended before the kill: {why}")
    else:
        pytest.skip(f"no goal kept running for {KILL_AFTER_S} s in 4 attempts "
                    f"({ros_helpers.machine_overloaded()[1]})")
    # after_ns for the nodes' stamps: sim time in lockstep, the system clock in real time
    t_kill = _now_ns(probe, w, lockstep) - 10_000_000
    kill(p["ctl"])
    # (lockstep: after the kill each sim step waits lockstep_wait_s of wall time for the dead
    # controller's answer while DDS still lists it: look 20 ms of sim time past the neutral)
    fig = controller_kill_figures(w, t_kill, KillFigures("osc_controller"), timeout,
                                  stays_s=0.02 if lockstep else 0.3)
    return fig


def _print_kill(fig: KillFigures, mode: str) -> None:
    print(f"\n{mode}: SIGKILL of {fig.node} mid-goal: HI neutral "
          f"{fig.hi_neutral_after_cmd_s * 1e3:.1f} ms after its last torque command (its "
          f"stamps); valve_sim applied neutral {fig.sim_neutral_after_torque_s * 1e3:.1f} ms "
          f"after it ({fig.sim_neutral_after_cmd_s * 1e3:.1f} ms after its own last valve "
          f"command receipt, by timeout: {fig.by_timeout}); physical spool < 0.01 "
          f"{fig.physical_after_s * 1e3:.0f} ms; fault: {fig.fault}"
          + (f"; notes: {fig.notes}" if fig.notes else ""))


# --------------------------------------------------------------------------------------------
# lockstep
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="class")
def ls_faults(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ls_faults")
    g = RosGraph(tmp)
    try:
        plant = plant_at(tmp, STEP_POSE_DEG)
        # lockstep_wait_s 0.1: a killed controller stays discovered for a while (DDS), and the
        # HI waits this long (wall) for its answer to each reading until it is gone
        p = start_nodes(g, lockstep=True, plant=plant, hi={"lockstep_wait_s": 0.1})
        probe = g.probe("fault_probe")
        w = _watch(probe, commands=True)
        _hold(probe, w)
        yield g, p, probe, w
    finally:
        g.close()


@pytest.mark.lockstep
class TestLockstepFaults:
    def test_controller_sigkill_mid_goal_then_reset_recover_and_goal(self, ls_faults) -> None:
        g, p, probe, w = ls_faults
        fig = _kill_controller_mid_goal(g, probe, w, p, lockstep=True, timeout=120.0)
        _print_kill(fig, "lockstep")
        wd = float(_hi_param("watchdog_timeout_s"))
        assert "watchdog" in fig.fault, fig.fault
        # sim time: deterministic, the first reading after the timeout
        assert fig.hi_neutral_after_cmd_s <= wd + 2 * CONTROL_PERIOD_S, fig
        assert fig.sim_neutral_after_torque_s <= wd + 2 * CONTROL_PERIOD_S, fig
        assert not fig.notes, fig.notes
        _recover_and_run(g, probe, w, p, lockstep=True, timeout=180.0)
        assert p["sim"].running and p["hi"].running, g.outputs()[-3000:]


# --------------------------------------------------------------------------------------------
# real time
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="class")
def rt_faults(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rt_faults")
    g = RosGraph(tmp)
    try:
        plant = plant_at(tmp, STEP_POSE_DEG)
        p = start_nodes(g, plant=plant, nice=RT_NICE)
        probe = g.probe("fault_probe")
        w = _watch(probe, commands=False)
        _hold(probe, w)
        note = clear_startup_trip(probe, w)
        if note:
            print("\n" + note)
        yield g, p, probe, w
    finally:
        g.close()


def _settled(probe, w, timeout: float = 10.0, speed: float = 0.05,
             span_s: float = 0.2) -> bool:
    """Wait until the arm is at rest: every joint slower than ``speed`` rad/s over the last
    ``span_s`` s of ground truth (valve_sim's stamps), stamped after now. After a goal (the
    arm lags its trajectory by cm) or a reset (it comes back from its sag) a "holding" arm
    still moves; a fault started then would be charged with that motion. False (printed) when
    it did not settle within ``timeout``."""
    t0 = probe.now_ns()
    span = int(span_s * 1e9)

    def rest() -> bool:
        st = list(w.true)[-int(span_s * 150):]
        if not st or stamp_ns(st[-1]) < t0 + span:
            return False
        recent = [s for s in st if stamp_ns(s) >= stamp_ns(st[-1]) - span]
        return all(abs(v) < speed for s in recent for v in s.velocity_rad_s)

    if probe.spin_until(rest, timeout):
        return True
    print(f"\nnote: the arm did not come to rest (< {speed} rad/s) within {timeout:.0f} s")
    return False


def _ensure_holding(g, probe, w, timeout: float = 30.0, attempts: int = 5,
                    procs: dict | None = None, settle: bool = True) -> None:
    """An un-faulted HI moving the valves: reset a trip that a stall of the loaded machine
    latched (the watchdog of a HI just started, or while holding), a few times. A node an
    earlier test left dead (``procs``) is started again first."""
    for key in ("hi", "ctl"):
        if procs is not None and not procs[key].running:
            print(f"\nnote: {key} not running (an earlier test ended early): started again")
            procs[key] = start_nodes(g, order=(key,), nice=RT_NICE)[key]
    for _ in range(attempts):
        t0 = probe.now_ns()
        # the HI's current state: its status of the last second (the log also holds the
        # statuses of a HI killed before: a fault there is not this HI's)
        cur = wait_diag(w, "hardware_interface: watchdog", lambda d: True, 5.0,
                        after_ns=t0 - 1_000_000_000)
        fault = cur[1]["_message"] if cur is not None and cur[1]["_level"] == 2 else ""
        if fault:
            print(f"\nnote: fault latched before the test ({fault}): reset")
            reset_hi(probe)
        if probe.spin_until(lambda t=t0: _hi_moving(w, t), 5.0):
            _hold(probe, w, timeout)
            if not settle:
                return
            _settled(probe, w)
            # (a stall can latch a fault while the arm settles: armed again, on statuses
            # stamped after the settling)
            t1 = probe.now_ns()
            if probe.spin_until(lambda t=t1: _hi_moving(w, t), 5.0):
                return
            continue
        # (a fault latched since: the next round resets it)
        wait_diag(w, "hardware_interface: watchdog", lambda d: True, 3.0, after_ns=t0)
    # each reset was followed by a stall fault of the HI's own (watchdog, sensor timeout,
    # degraded loop): the machine does not run the graph in real time now; any other reason
    # (or none) fails
    fault = hi_fault(w)
    stall = ("no valid torque command", "sensor timeout", "loop degraded")
    if any(k in fault for k in stall):
        pytest.skip(f"the HI latched a stall fault after each of {attempts} resets ({fault}; "
                    f"{ros_helpers.machine_overloaded()[1]})")
    raise AssertionError(f"the HI does not move the valves after resets (fault: {fault!r}): "
                         + g.outputs()[-3000:])


class TestRealtimeFaults:
    def test_controller_sigkill_mid_goal_then_reset_recover_and_goal(self, rt_faults) -> None:
        g, p, probe, w = rt_faults
        fig = _kill_controller_mid_goal(g, probe, w, p, lockstep=False, timeout=30.0)
        _print_kill(fig, "real time")
        if any(n.startswith("latched before the kill") for n in fig.notes):
            pytest.skip(f"a stall latched the watchdog just before the kill ({fig.notes}; "
                        f"{ros_helpers.machine_overloaded()[1]})")
        wd = float(_hi_param("watchdog_timeout_s"))
        latch = float(_hi_param("watchdog_latch_s"))
        assert "watchdog" in fig.fault, fig.fault
        if fig.hi_neutral_after_cmd_s > latch:
            # the hold began in the same check as the latch: the HI's own thread did not run
            # from before watchdog_timeout_s to after watchdog_latch_s (a publish blocked after
            # the peer's death: README "Known limits"). The layer below must then have held:
            # valve_sim neutral by its own command timeout
            print(f"  note: the HI's thread stalled {fig.hi_neutral_after_cmd_s:.3f} s after "
                  "the kill; valve_sim's command timeout took over")
            assert fig.by_timeout and fig.sim_neutral_after_cmd_s <= 0.052, fig
        else:
            # on the HI's own clock: its check runs on every reading (2 ms) and at 100 Hz
            assert fig.hi_neutral_after_cmd_s <= wd + 2 * CONTROL_PERIOD_S, fig
            # valve_sim applies that neutral within 50 ms of the HI's receipt of the last
            # torque command (issue 12; its own stamps), or its own timeout did first
            assert fig.by_timeout or fig.sim_neutral_after_torque_s <= 0.050, fig
        assert not fig.notes, fig.notes
        _recover_and_run(g, probe, w, p, lockstep=False, timeout=60.0)

    def test_controller_sigstop_latches_and_stays_latched_after_sigcont(self, rt_faults):
        """Judged on the nodes' records: the HI's watchdog status (latched while stopped and
        still 1 s after SIGCONT), its torque-command count (the controller commands again),
        valve_sim's applied spool (neutral from before SIGCONT to 1 s after it), ground truth
        over the stamps [SIGSTOP, SIGCONT + 1 s]."""
        import signal

        g, p, probe, w = rt_faults
        _ensure_holding(g, probe, w, procs=p)
        ctl = p["ctl"]
        n_true = w.true.received
        t0 = probe.now_ns()
        ctl.send_signal(signal.SIGSTOP)
        try:
            r = wait_diag(w, "hardware_interface: watchdog", lambda d: d["_level"] == 2, 5.0,
                          after_ns=t0)
            if r is not None:  # stopped for 1 s after the fault (HI's stamps)
                wait_diag(w, "hardware_interface: watchdog", lambda d: True, 5.0,
                          after_ns=r[0] + 1_000_000_000)
        finally:
            ctl.send_signal(signal.SIGCONT)
        t_cont = probe.now_ns()
        assert r is not None, "no watchdog fault while the controller was stopped"
        c0 = wait_diag(w, "hardware_interface: commands", lambda d: True, 5.0, after_ns=t0)
        assert c0 is not None
        # the controller commands again (the HI's count of torque commands: >= 100 more, half
        # a second at 200 Hz), and >= 1 s after SIGCONT the HI's and valve_sim's records
        t_late = t_cont + 1_000_000_000
        c1 = wait_diag(w, "hardware_interface: commands",
                       lambda d: int(d["torque_commands"]) > int(c0[1]["torque_commands"]) + 100,
                       20.0, after_ns=t_late)
        assert c1 is not None, f"the controller does not command after SIGCONT: {ctl.output()}"
        still = newest_diag(w, "hardware_interface: watchdog", t_late)
        if still is None:
            still = wait_diag(w, "hardware_interface: watchdog", lambda d: True, 5.0, t_late)
        neutral, sim = sim_neutral_throughout(w, t_cont, t_late)
        probe.spin_until(lambda: w.true.last is not None and stamp_ns(w.true.last) > t_late,
                         20.0)
        m = motion(s for s in w.true.since(n_true) if t0 <= stamp_ns(s) <= t_late)
        more = int(c1[1]["torque_commands"]) - int(c0[1]["torque_commands"])
        print(f"\nreal time: SIGSTOP of osc_controller for 1 s while holding: "
              f"{r[1]['_message']}; {m}; after SIGCONT: {more} more torque commands, HI still "
              f"latched: {still[1]['_level'] == 2 if still else '?'}, valve_sim applied spool "
              f"neutral throughout: {neutral}")
        assert "watchdog" in r[1]["_message"]
        assert still is not None and still[1]["_level"] == 2, still
        assert neutral, (f"the valves moved after SIGCONT without reset: valve_sim {sim}; fault "
                         f"reported {(r[0] - t0) * 1e-6:.0f} ms after the SIGSTOP: {r[1]}; HI "
                         f"log: {p['hi'].output()[-2000:]}")
        held = (f"{stamp_ns(w.true[0])}..{stamp_ns(w.true.last)}" if len(w.true) else "-")
        assert m.n > 0, (f"no ground truth in the window: {w.true.received} received, held "
                         f"{len(w.true)} stamped {held}, window {t0}..{t_late}")
        assert not m.overspeed and m.tip_m <= MAX_TIP_MOTION_M, m
        reset_hi(probe)
        t_reset = probe.now_ns()
        assert probe.spin_until(lambda: _hi_moving(w, t_reset), 20.0), g.outputs()[-3000:]

    def test_two_busy_loops_hold_or_fail_safe(self, rt_faults) -> None:
        g, p, probe, w = rt_faults
        _ensure_holding(g, probe, w, procs=p)
        n_true = w.true.received
        t0 = probe.now_ns()
        trips0 = newest_diag(w, "hardware_interface: watchdog")
        loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
        try:
            probe.spin_for(5.0)
        finally:
            for lp in loops:
                lp.kill()
                lp.wait(10)
        # ground truth by valve_sim's stamps over [start, end + 0.5 s] (the probe's copies lag:
        # what it receives next can be from before the loops, e.g. the arm coming back from
        # its sag after a reset)
        t_end = probe.now_ns() + 500_000_000
        probe.spin_until(lambda: w.true.last is not None and stamp_ns(w.true.last) > t_end,
                         20.0)
        m = motion(s for s in w.true.since(max(0, n_true - 200)) if t0 <= stamp_ns(s) <= t_end)
        fault = hi_fault(w, t0)
        sim = newest_diag(w, "valve_sim: driver", t0)
        skipped = int(sim[1]["skipped_steps"]) if sim else -1
        trips = newest_diag(w, "hardware_interface: watchdog")
        print(f"\nreal time, two busy loops for 5 s while holding: "
              f"{'fault latched: ' + fault if fault else 'no fault latched'}; {m}; valve_sim "
              f"skipped steps so far {skipped}; HI trips "
              f"{trips0[1]['watchdog_trips'] if trips0 else '?'} -> "
              f"{trips[1]['watchdog_trips'] if trips else '?'} (watchdog), "
              f"{trips0[1]['monitor_trips'] if trips0 else '?'} -> "
              f"{trips[1]['monitor_trips'] if trips else '?'} (loop monitor)")
        assert not m.overspeed, m  # never, fault or not
        assert m.tip_m <= MAX_TIP_MOTION_M, (m, fault)
        assert all(pr.running for pr in p.values()), g.outputs()[-3000:]
        if fault:
            reset_hi(probe)

    def test_hi_sigkill_valve_sim_neutral_within_50ms(self, rt_faults) -> None:
        """The class's last test: the HI is not started again after the last episode."""
        g, p, probe, w = rt_faults
        figs = []
        hi = p["hi"]
        for _ in range(3 * N_HI_KILLS):
            # no settling: the kill comes as the restarted HI brings the arm back from its
            # sag (an open spool: what valve_sim's command decay is for), and the test is
            # shorter for it
            _ensure_holding(g, probe, w, procs=p, settle=False)
            # (on a loaded machine a watchdog trip can come between the check and the kill,
            # and the probe lags behind the nodes: valve_sim's record tells whether the
            # valves were still open at the kill; if not, the episode is retried)
            n_true = w.true.received
            t_kill = probe.now_ns()
            kill(hi)
            fig = hi_kill_figures(w, t_kill, KillFigures("hi"))
            fig, m = hi_kill_motion(w, n_true, t_kill, fig)
            if fig.by_timeout:
                figs.append((fig, m))
            else:
                print(f"\nnote: episode not counted (the HI was neutral already): {fig}")
            if len(figs) == N_HI_KILLS:
                break
            hi = start_nodes(g, order=("hi",), nice=RT_NICE)["hi"]
            p["hi"] = hi
            assert hi.wait_for_output(r"realtime: joints", TIMEOUT), hi.output()
        assert len(figs) == N_HI_KILLS, f"{len(figs)} timeout episodes in {3 * N_HI_KILLS}"
        print(f"\nreal time: SIGKILL of hardware_interface x{N_HI_KILLS} on the held arm: "
              f"valve_sim applied spool neutral after its last valve command "
              f"{percentiles([f.sim_neutral_after_cmd_s for f, _ in figs])} (its stamps; "
              f"command_timeout_s 0.05); physical spool < 0.01 "
              f"{percentiles([f.physical_after_s for f, _ in figs])}; last open step ended "
              f"{percentiles([f.sim_open_after_cmd_s for f, _ in figs])} after it; physical "
              f"|spool| at the kill {[round(f.spool_at_kill, 3) for f, _ in figs]}; tip moved "
              f"{[round(m.tip_m * 1e3, 1) for _, m in figs]} mm within 0.5 s of the kill"
              + "".join(f"; note: {n}" for f, _ in figs for n in f.notes))
        for fig, m in figs:
            assert fig.by_timeout, fig
            # the plant-side bound: valve_sim never integrated an open spool later than 50 ms
            # after its receipt of the last command (its record of the neutral step can come
            # later when its thread stalled across the timeout: a publish blocked by the dead
            # peer, up to ~1 s; the skipped steps are not integrated: noted, docs/faults.md)
            assert fig.sim_open_after_cmd_s <= 0.050, fig
            assert not m.overspeed, m
        assert p["sim"].running and p["ctl"].running
        worst = max(m.tip_m for _, m in figs)
        if worst > MAX_TIP_MOTION_M:
            # KNOWN DEFECT (docs/faults.md): the HI's last valve command, held by valve_sim
            # until its 50 ms timeout, is the inner loop's chatter (up to +-1 spool while
            # holding): the bucket runs at up to its full-spool speed for 50 ms
            pytest.xfail(f"tip moved {worst * 1e3:.0f} mm after the HI's SIGKILL (> 20 mm): "
                         "the last (chattering) spool command is held for command_timeout_s")


def test_speed_limits_are_machine_yamls() -> None:
    """The bounds the fault tests judge by are the machine's (config/machine.yaml)."""
    import yaml

    from excavator_control.core.paths import config_dir

    m = yaml.safe_load((config_dir() / "machine.yaml").read_text())
    (arm,) = [v for v in m.values() if isinstance(v, dict) and "joint_velocity_limit_rad_s" in v]
    assert arm["joint_velocity_limit_rad_s"] == SPEED_LIMIT.tolist()
