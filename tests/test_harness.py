"""tests/ros_helpers.py ends every process a test starts, including a launcher's children."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import ros_helpers

#: a "launcher" that ignores SIGINT and starts a child in a session of its own (as
#: excavator_launch starts its nodes) that ignores SIGINT too
_LAUNCHER = (
    "import signal, subprocess, sys, time\n"
    "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
    "p = subprocess.Popen([sys.executable, '-c', 'import signal, time; "
    "signal.signal(signal.SIGINT, signal.SIG_IGN); time.sleep(120)'], start_new_session=True)\n"
    "print(p.pid, flush=True)\n"
    "time.sleep(120)\n"
)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_a_killed_launcher_takes_its_children_along(tmp_path: Path) -> None:
    g = ros_helpers.RosGraph(tmp_path)
    try:
        proc = g.start([sys.executable, "-c", _LAUNCHER], name="fake_launch")
        assert proc.wait_for_output(r"\d+\n", 20), proc.output()
        child = int(proc.output().split()[0])
        assert ros_helpers.descendants(proc.pid) == [child]
        assert os.getpgid(child) != os.getpgid(proc.pid)  # out of reach of killpg
        proc.stop(timeout=0.5)  # SIGINT ignored: SIGKILL, then its descendants
        assert not _alive(proc.pid)
        deadline = time.monotonic() + 5.0  # (SIGKILL is delivered, not awaited: not our child)
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not _alive(child)
    finally:
        g.close()
