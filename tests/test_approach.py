"""Recovery without relaunch: ``excavator_goal --approach`` brings the arm to where a goal can
start (a slow feedback-only move from the measured pose to the trajectory's first pose), in a
lockstep graph started by the launcher.

The default plant starts at the excavation pose, 32 cm and 30 deg from ``step_x``'s first
pose: the goal alone is refused with the start distance; with ``--approach`` the arm moves
there and the goal succeeds. Plus the planner of the move (no ROS).
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

import ros_helpers
from excavator_control.core.goals import GoalRejected, approach_waypoints


def test_approach_waypoints_are_slow_and_end_at_the_target() -> None:
    wps = approach_waypoints(np.array([2.2, -0.3, -math.pi / 2]),
                             np.array([1.9, -0.4, math.radians(-120)]), speed_m_s=0.05)
    (t0, *x0), (t1, *x1), (t2, *x2) = wps
    assert t0 == 0.0 and x0 == [2.2, -0.3, -math.pi / 2]
    assert x1 == x2 and abs(x1[0] - 1.9) < 1e-12 and abs(x1[2] - math.radians(-120)) < 1e-12
    assert t1 == pytest.approx(math.hypot(0.3, 0.1) / 0.05) and t2 == pytest.approx(t1 + 1.0)
    # the shorter way round for the bucket angle; never faster than min_duration_s
    wps = approach_waypoints(np.zeros(3), np.array([0.0, 0.0, 2 * math.pi - 0.1]))
    assert wps[1][3] == pytest.approx(-0.1) and wps[1][0] == 2.0
    with pytest.raises(GoalRejected):
        approach_waypoints(np.array([math.nan, 0, 0]), np.zeros(3))


def _goal(g: ros_helpers.RosGraph, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [ros_helpers.console_script("excavator_goal"), "step_x", "--mode", "none", "--json",
         "--quiet", "--timeout", "600", "--server-timeout", "60", *args],
        cwd=cwd, env=g.env, capture_output=True, text=True, timeout=800)


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.lockstep
def test_approach_then_goal_succeeds_in_lockstep(tmp_path: Path) -> None:
    g = ros_helpers.RosGraph(tmp_path / "graph", cwd=tmp_path)
    try:
        launch = g.start(["excavator_launch", "lockstep:=true", "record:=false"], name="launch")
        refused = _goal(g, tmp_path)
        assert refused.returncode == 1, refused.stdout[-2000:] + refused.stderr[-2000:]
        assert "from the trajectory's first pose" in refused.stderr, refused.stderr[-2000:]
        done = _goal(g, tmp_path, "--approach")
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
        res = json.loads(done.stdout.strip().splitlines()[-1])
        assert res["status"] == "succeeded", res
        r = res["result"]
        print(f"\napproach + step_x (feedback only): RMS {r['rms_tip_error_m'] * 1e3:.1f}"
              f" mm, final {math.hypot(*r['final_error'][:2]) * 1e3:.1f} mm")
        assert launch.stop(timeout=60) == 0, launch.output()[-3000:]
    finally:
        g.close()
