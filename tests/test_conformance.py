"""excavator_conformance against valve_sim (passes) and a broken driver (fails, clearly).

Each test runs the driver and the conformance tool as real processes on an isolated domain
(tests/ros_helpers.py). The tool's rate tolerance is widened to 30 % here: valve_sim is Python
on a shared 2-core test machine and loses ticks under load; a real driver is held to 10 %.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

import ros_helpers
from excavator_control.tools.conformance import parse_args
from ros_helpers import RosGraph, machine_overloaded

ros_graph = ros_helpers.ros_graph  # the per-test graph fixture
ROOT = Path(__file__).resolve().parents[1]
BROKEN = ROOT / "tests" / "broken_valve_driver.py"
FAST = ["--duration", "2", "--rate-tolerance", "0.3"]


def _run_conformance(g: RosGraph, *extra: str, timeout: float = 90.0) -> tuple[int, str]:
    fast = list(FAST)
    overloaded, note = machine_overloaded()
    if overloaded:  # a starved Python sim cannot hold its rate: judge the logic, not the rate
        print(f"\n{note}: conformance rate tolerance widened to 95 %")
        fast[fast.index("--rate-tolerance") + 1] = "0.95"
    proc = g.start("excavator_conformance", *fast, *extra, name="conformance")
    rc = proc.wait(timeout)
    assert rc is not None, f"conformance did not finish in {timeout} s\n{g.outputs()}"
    return rc, proc.output()


def _lines(out: str, verdict: str) -> list[str]:
    return [ln for ln in out.splitlines() if ln.startswith(verdict + "  ")]


@pytest.mark.slow
def test_conformance_passes_against_valve_sim(ros_graph: RosGraph) -> None:
    sim = ros_graph.start("valve_sim", params_files=[ROOT / "config" / "valve_sim.yaml"])
    rc, out = _run_conformance(ros_graph)
    # 3 = inconclusive: the load evidence says this machine could not run the check in real
    # time (tested under two busy loops below); never a FAIL
    assert rc in (0, 3), f"conformance failed against valve_sim:\n{out}\n{sim.output()}"
    assert not _lines(out, "FAIL"), out
    names = {ln.split()[1].rstrip(":") for ln in _lines(out, "PASS") + _lines(out, "INCONCLUSIVE")}
    for check in ("discovery", "sensor_rate", "stamps", "sequence", "fields", "pressures",
                  "motion", "neutral_on_stale_commands", "bad_command[nan]",
                  "bad_command[unknown_joint]", "bad_command[too_few_values]"):
        assert check in names, f"check {check} missing:\n{out}"
    assert sim.running, "valve_sim died during the conformance run"
    # the sim logged its reasons for the bad commands (if the loaded machine let them arrive)
    log = sim.output()
    if "PASS  bad_command[nan]" in out:
        assert "ValveCommand rejected: non-finite spool" in log, log
    if "PASS  bad_command[unknown_joint]" in out:
        assert "unknown joint names" in log, log


@pytest.mark.slow
def test_conformance_fails_against_driver_that_ignores_the_command_timeout(
    ros_graph: RosGraph,
) -> None:
    drv = ros_graph.start([sys.executable, str(BROKEN)], name="broken_driver",
                          params_files=[ROOT / "config" / "valve_sim.yaml"])
    assert drv.wait_for_output("BROKEN DRIVER", 20), drv.output()
    rc, out = _run_conformance(ros_graph)
    assert rc == 1, out
    fails = _lines(out, "FAIL")
    assert len(fails) == 1 and fails[0].startswith("FAIL  neutral_on_stale_commands"), out
    assert "does not go neutral when commands stop" in fails[0], out
    # the rest of the contract holds: the motion check passed, so the failure is conclusive
    assert any(ln.startswith(("PASS  motion", "INCONCLUSIVE  motion"))
               for ln in out.splitlines()), out
    assert out.rstrip().splitlines()[-1].startswith("FAIL:"), out


def test_conformance_without_driver_fails_discovery(ros_graph: RosGraph) -> None:
    rc, out = _run_conformance(ros_graph, "--discovery-timeout-s", "1.5", timeout=30)
    assert rc == 1, out
    assert "FAIL  discovery: no publisher of /valve/sensors" in out, out


def test_conformance_refuses_to_run_beside_a_hardware_interface(ros_graph: RosGraph) -> None:
    ros_graph.start("valve_sim")
    ros_graph.start("hardware_interface")
    probe = ros_graph.probe()
    assert probe.wait_for_publishers("/valve/command", 1, 20), ros_graph.outputs()
    rc, out = _run_conformance(ros_graph, timeout=40)
    assert rc == 1, out
    assert "other node(s) publish /valve/command" in out, out


def test_parse_args() -> None:
    a = parse_args(["--duration", "1", "--joint-names", "a", "b", "--ros-args", "-r", "x:=y"])
    assert a.duration == 1.0 and a.joint_names == ["a", "b"] and a.pulse_joint == "a"
    with pytest.raises(SystemExit):
        parse_args(["--pulse-joint", "swing"])
    with pytest.raises(SystemExit):
        parse_args(["--joint-names", "a", "a"])


# -- under load: a slow machine is not a bad driver ----------------------------------------


@pytest.fixture
def two_busy_loops():
    """Two CPU-bound processes (``while True: pass``) for the test's duration, ended by PID."""
    loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        yield [p.pid for p in loops]
    finally:
        for p in loops:
            p.kill()
            p.wait(timeout=10)


def _run_default(g: RosGraph, timeout: float = 150.0) -> tuple[int, str]:
    """The check with its default tolerances (no widening: the load judgement is under test)."""
    proc = g.start("excavator_conformance", "--duration", "2", name="conformance")
    rc = proc.wait(timeout)
    assert rc is not None, f"conformance did not finish in {timeout} s\n{g.outputs()}"
    return rc, proc.output()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_conformance_under_two_busy_loops_passes_or_is_inconclusive_for_valve_sim(
    ros_graph: RosGraph, two_busy_loops: list[int]
) -> None:
    sim = ros_graph.start("valve_sim", params_files=[ROOT / "config" / "valve_sim.yaml"])
    rc, out = _run_default(ros_graph)
    summary = [ln for ln in out.splitlines() if ln.startswith(("INCONCLUSIVE", "machine"))]
    print("\n" + "\n".join(summary))
    assert not _lines(out, "FAIL"), f"valve_sim FAILED under load:\n{out}\n{sim.output()[-2000:]}"
    assert rc in (0, 3), out
    last = out.rstrip().splitlines()[-1]
    assert last.startswith("PASS:" if rc == 0 else "INCONCLUSIVE:"), out
    for ln in _lines(out, "INCONCLUSIVE"):  # each with its evidence, or its dependency on one
        assert ("the machine could not run the check in real time (" in ln
                or "the motion check failed" in ln), ln


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_conformance_under_two_busy_loops_still_fails_the_broken_driver(
    ros_graph: RosGraph, two_busy_loops: list[int]
) -> None:
    drv = ros_graph.start([sys.executable, str(BROKEN)], name="broken_driver",
                          params_files=[ROOT / "config" / "valve_sim.yaml"])
    assert drv.wait_for_output("BROKEN DRIVER", 60), drv.output()
    rc, out = _run_default(ros_graph)
    assert rc == 1, out
    fails = _lines(out, "FAIL")
    assert any(ln.startswith("FAIL  neutral_on_stale_commands") and
               "does not go neutral when commands stop" in ln for ln in fails), out
    assert out.rstrip().splitlines()[-1].startswith("FAIL:"), out


# -- the load evidence alone (no ROS) ---------------------------------------------------------


def test_load_judgement_rules() -> None:
    from excavator_control.tools import conformance_load as cl

    quiet = cl.LoadEvidence(0.0, 1.0, late_p50_s=1e-4, late_p99_s=2e-3, late_max_s=3e-3,
                            cpu_available=0.97, cpu_pressure=0.05)
    assert cl.judge(quiet) == []
    for change, words in [
        ({"late_p99_s": 0.03}, "probe timer woke 30.0 ms late"),
        ({"cpu_available": 0.3}, "got 30 % of a core"),
        ({"cpu_pressure": 0.9}, "waited for a CPU 90 %"),
        ({"driver_counters": {"skipped_steps": 12}}, "skipped_steps +12"),
        ({"rx_stall_s": 0.4}, "received nothing for 400 ms"),
    ]:
        e = cl.LoadEvidence(**{**quiet.__dict__, **change})
        reasons = cl.judge(e)
        assert len(reasons) == 1 and words in reasons[0], (change, reasons)
    # the driver's counters: increase over the window, from 1-2 Hz samples
    samples = [(0.0, {"skipped_steps": "5", "late_ticks": "1"}),
               (1.0, {"skipped_steps": "5", "late_ticks": "1"}),
               (2.0, {"skipped_steps": "9", "late_ticks": "x"})]
    assert cl.driver_counter_increase(samples, 1.0, 1.8) == {"skipped_steps": 4}
    assert cl.driver_counter_increase(samples[:2], 0.5, 1.0) == {}
    assert cl.driver_counter_increase([], 0.0, 1.0) == {}


def test_load_probe_measures_its_own_scheduling() -> None:
    from excavator_control.tools.conformance_load import LoadProbe

    p = LoadProbe(period_s=0.002, busy_s=0.002, busy_every=5).start()
    try:
        t0 = time.monotonic()
        assert ros_helpers.wait_until(
            lambda: p.evidence(t0, time.monotonic()).cpu_available == p.evidence(
                t0, time.monotonic()).cpu_available, 10.0)
    finally:
        p.stop()
    e = p.evidence(t0, time.monotonic())
    assert 0.0 < e.cpu_available <= 1.0 and e.late_p50_s >= 0.0 and e.late_max_s >= e.late_p99_s
    assert "probe timer late" in e.summary()
