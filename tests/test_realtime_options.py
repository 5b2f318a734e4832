"""node_kit/realtime.py: the scheduling options of the time-critical nodes, without ROS.

``os.sched_setscheduler`` is replaced in these tests: this process must not run at SCHED_FIFO
(on a machine that permits it, the test runner would then starve everything else).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from excavator_control.node_kit import realtime
from excavator_control.node_kit.realtime import RealtimeParams, apply_realtime


class _Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, msg: str) -> None:
        self.lines.append(("info", msg))

    def warning(self, msg: str) -> None:
        self.lines.append(("warning", msg))


@pytest.fixture
def calls(monkeypatch):
    """The (tid, policy, priority) calls of sched_setscheduler; the switch interval restored."""
    seen: list[tuple[int, int, int]] = []

    def fake(tid: int, policy: int, param: os.sched_param) -> None:
        seen.append((tid, policy, param.sched_priority))

    monkeypatch.setattr(realtime.os, "sched_setscheduler", fake)
    interval = sys.getswitchinterval()
    yield seen
    sys.setswitchinterval(interval)


def test_default_is_normal_scheduling(calls) -> None:
    p = RealtimeParams()
    assert p.thread_priority == 0 and p.executor == "events" and not p.lock_memory
    log = _Log()
    assert apply_realtime(p, log) == [] and calls == [] and log.lines == []
    assert sys.getswitchinterval() == pytest.approx(p.gil_switch_interval_s)


def test_priority_applied_to_every_thread(calls) -> None:
    p = RealtimeParams(thread_priority=50)
    log = _Log()
    assert apply_realtime(p, log) == []
    tids = {int(t) for t in os.listdir("/proc/self/task")}
    assert {c[0] for c in calls} == tids
    assert all(c[1:] == (os.SCHED_FIFO, 50) for c in calls)
    assert log.lines == [("info", "real-time scheduling: SCHED_FIFO 50")]


def test_lockstep_keeps_normal_scheduling_and_says_so_once(calls) -> None:
    log = _Log()
    assert apply_realtime(RealtimeParams(thread_priority=80), log, lockstep=True) == []
    assert calls == []
    assert len(log.lines) == 1 and log.lines[0][0] == "info"
    assert "lockstep: thread_priority 80 not applied" in log.lines[0][1]


def test_refused_priority_is_one_warning_and_normal_scheduling(monkeypatch, calls) -> None:
    def refuse(tid: int, policy: int, param: os.sched_param) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    log = _Log()
    refused = apply_realtime(RealtimeParams(thread_priority=50), log)
    assert len(refused) == 1 and refused[0].startswith("thread_priority 50 (Operation not "
                                                       "permitted; needs CAP_SYS_NICE")
    assert [lvl for lvl, _ in log.lines] == ["warning"]
    assert log.lines[0][1].endswith(": running with normal scheduling")


@pytest.mark.parametrize("bad, key", [
    ({"thread_priority": 100}, "thread_priority"),
    ({"thread_priority": -1}, "thread_priority"),
    ({"executor": "multi"}, "executor"),
    ({"gil_switch_interval_s": 0.0}, "gil_switch_interval_s"),
    ({"cpu_affinity": (1, 1)}, "cpu_affinity"),
    ({"stall_dump_s": 0.1}, "stall_dump_s"),
    ({"stall_dump_s": -1.0}, "stall_dump_s"),
])
def test_bad_values_name_their_key(bad: dict, key: str) -> None:
    with pytest.raises(ValueError, match=key):
        RealtimeParams(**bad)


def test_a_stalled_main_thread_dumps_every_threads_stack() -> None:
    """StallDump (run_nodes arms it around each executor wait): a main thread stuck for
    longer than stall_dump_s gets its Python stack (and the other threads') on stderr; a
    loop that keeps calling alive() gets none."""
    code = (
        "import sys, time\n"
        "sys.path.insert(0, {src!r})\n"
        "from excavator_control.node_kit.common import StallDump\n"
        "d = StallDump(0.5)\n"
        "t0 = time.monotonic()\n"
        "while time.monotonic() - t0 < 1.0:\n"
        "    d.alive(); time.sleep(0.01)\n"
        "print('alive loop done', flush=True)\n"
        "def stuck_in_a_call():\n"
        "    time.sleep(1.2)\n"
        "d.alive(); stuck_in_a_call(); d.cancel()\n"
    ).format(src=str(Path(__file__).resolve().parents[1] / "src"))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert "alive loop done" in r.stdout
    # one dump, after the loop stopped calling alive(), naming the function it is stuck in
    assert r.stderr.count("Timeout (") == 1, r.stderr
    assert "stuck_in_a_call" in r.stderr, r.stderr
