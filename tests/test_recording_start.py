"""Recording starts with the session: a goal sent with ``excavator_goal --wait-recorder`` to a
lockstep graph started by the launcher is in the bag from its first sample.

The recorder subscribes its configured topics at start-up and reports "recording" on
``/recorder/status`` (also written into the bag); the goal tool waits for that and for the
controller's ``osc_controller: readers`` diagnostics to list the recorder (DDS matches the
writers' side separately: without that wait 3 of 8 clean-clone suites lost the goal's first
action status). The test
checks the bag: /osc/tracking was recorded before the goal was accepted, the goal's first
recorded tracking sample is its first control cycle (``time_from_start_s`` within
``START_TOLERANCE_PERIODS`` control periods, received around the acceptance), and the
feedback and status were recording before the acceptance (the recorder's status against the
acceptance's receive time: the recorder wrote the one before the goal was sent, so that
order is causal).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

import bag_readers
import ros_helpers
from excavator_control.core import analysis, goal_start

#: a lockstep graph only (sim time): scripts/test.sh runs it beside the ROS-free tests
pytestmark = pytest.mark.lockstep


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_goal_recorded_from_its_first_sample(tmp_path: Path) -> None:
    g = ros_helpers.RosGraph(tmp_path / "graph", cwd=tmp_path)
    try:
        launch = g.start(["excavator_launch", "lockstep:=true", "session:=rs"], name="launch")
        goal = subprocess.run(
            [
                ros_helpers.console_script("excavator_goal"),
                "--waypoints",  # a 3 cm move from the default plant's start pose
                "0,2.1998,-0.2988,-90; 1.5,2.2298,-0.2988,-90; 2,2.2298,-0.2988,-90",
                "--mode",
                "online",
                "--json",
                "--quiet",
                "--timeout",
                "600",
                "--server-timeout",
                "60",
                "--wait-recorder",
                "--recorder-timeout",
                "120",
            ],
            cwd=tmp_path,
            env=g.env,
            capture_output=True,
            text=True,
            timeout=800,
        )
        assert goal.returncode == 0, goal.stdout[-2000:] + goal.stderr[-2000:]
        res = json.loads(goal.stdout.strip().splitlines()[-1])
        assert res["status"] == "succeeded", res
        assert launch.stop(timeout=60) == 0, launch.output()[-3000:]
    finally:
        g.close()
    bag = tmp_path / "bags" / "rs"
    a = analysis.analyze_bag(bag)
    bt = analysis.load_topics(bag, [analysis.RECORDER_STATUS, analysis.TRACKING])
    goals = a.metrics["goals"]
    assert goals, "no goal in the bag"
    g0 = goals[-1]  # (a goal retried while the controller had no joint state comes first)
    st = g0["start"]
    print(
        f"\nfirst samples after the goal's acceptance: tracking "
        f"{st['first_tracking_offset_s'] * 1e3:+.1f} ms (time_from_start "
        f"{st['time_from_start_first_s'] * 1e3:.1f} ms), feedback "
        f"{(st['first_feedback_offset_s'] or float('nan')) * 1e3:+.1f} ms, status "
        f"{st['first_status_offset_s'] * 1e3:+.1f} ms"
    )
    assert g0["start_recorded"], st
    period = 1.0 / a.metrics["controller_status"]["rate_hz"]
    # the first recorded /osc/tracking sample of the goal is its first control cycle
    assert st["time_from_start_first_s"] <= analysis.START_TOLERANCE_PERIODS * period, st
    # ... and it came around the acceptance, by the bag's receive times (in lockstep the
    # action server stamps its goals with the system clock, the tracking is sim time: no
    # stamps to compare). The recorder receives two topics of two writers in no fixed order
    # (a first pass of a clean clone received the sample 6 ms before the acceptance; a
    # starved recorder 0.2 s): the analysis allows RECEIVE_SLACK_S for it
    assert -goal_start.RECEIVE_SLACK_S <= st["first_tracking_offset_s"] <= 0.5, st
    # (the bag's receive times do not order the hold's tracking samples against the
    # acceptance: a recorder sharing the CPU receives them late, and in lockstep its clock is
    # the sim's, which went on meanwhile; +50 ms measured. The evidence is the recorder's own
    # status:) the recorder said "recording" for every goal topic before the acceptance
    since: dict[str, int] = {}
    for t, arr in bt.get(analysis.RECORDER_STATUS):
        for s in arr.status:
            if s.message == "recording":
                since.setdefault(s.name, t)
    for topic in (
        analysis.TRACKING,
        analysis.ACTION_FEEDBACK,
        analysis.ACTION_STATUS,
        "/osc/status",
    ):
        assert since.get(topic, st["accepted_log_ns"] + 1) <= st["accepted_log_ns"], (topic, since)
    # third-party readers open the freshly recorded bag with the same topics and counts
    counts = bag_readers.metadata_counts(bag)
    assert counts and bag_readers.rosbags_counts(bag) == counts
    assert bag_readers.mcap_counts(bag) == counts
