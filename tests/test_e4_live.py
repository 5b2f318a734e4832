"""E4 live: the excavation trajectory through the real graph (lockstep processes), cached
compensation vs feedback only, recorded as bags, compared with the offline experiment.

Each mode gets a fresh graph (the arm starts at the trajectory's first pose), launched from the
shipped launch file with the recorder on; the tip error is taken against the simulator's TRUE
tip pose (/sim/true_state), as offline. Agreement with offline (same plant, same chain, but the
goal starts at a different sim time, so sensor noise and control ticks differ): RMS within
20 % + 1 mm.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ros_helpers
from excavator_control.core.bagfile import BagReader
from excavator_control.core.cacher import CacherParams, run_batch
from excavator_control.core.paths import config_dir
from excavator_sim.core.experiments import load_setup, make_cache, run_case

#: lockstep graphs only (sim time): scripts/test.sh runs them beside the ROS-free tests
pytestmark = pytest.mark.lockstep

REPO = Path(__file__).resolve().parents[1]


def _deserialize(rows, msg_type):
    from rclpy.serialization import deserialize_message

    return [(t, deserialize_message(data, msg_type)) for t, data in rows]


def true_tip_error(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, |tip error| m) over the goal.

    Desired from /osc/tracking, actual from /sim/true_state."""
    from excavator_msgs.msg import TaskSpaceTracking, TrueState

    rows: dict[str, list] = {"/osc/tracking": [], "/sim/true_state": []}
    for m in BagReader(bag).messages(topics=list(rows)):
        rows[m.topic].append((m.timestamp_ns, m.data))
    tr = _deserialize(rows["/osc/tracking"], TaskSpaceTracking)
    ts = _deserialize(rows["/sim/true_state"], TrueState)
    goal = [m for _, m in tr if m.mode != "hold"]
    assert goal, f"no goal samples in {bag}"
    t_tr = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in goal])
    xd = np.array([m.desired_pose for m in goal])
    t_ts = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in ts])
    tip = np.array([m.tip_pose for _, m in ts])
    x = np.interp(t_tr, t_ts, tip[:, 0])
    y = np.interp(t_tr, t_ts, tip[:, 1])
    return t_tr - t_tr[0], np.hypot(xd[:, 0] - x, xd[:, 1] - y)


def run_live(tmp_path: Path, mode: str) -> Path:
    g = ros_helpers.RosGraph(tmp_path / mode, cwd=tmp_path)
    try:
        launch = g.start(
            ["excavator_launch", "lockstep:=true", f"session:=e4_{mode}"], name="launch"
        )
        goal = subprocess.run(
            [
                ros_helpers.console_script("excavator_goal"),
                "excavation",
                "--mode",
                mode,
                "--json",
                "--timeout",
                "240",
                "--wait-recorder",  # the bag holds the goal from its first sample
            ],
            cwd=tmp_path,
            env=g.env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert goal.returncode == 0, (
            goal.stdout[-2000:] + goal.stderr[-2000:] + launch.output()[-3000:]
        )
        res = json.loads(goal.stdout.strip().splitlines()[-1])
        assert res["status"] == "succeeded", res
        assert launch.stop(timeout=30) == 0, launch.output()[-3000:]
    finally:
        g.close()
    bag = tmp_path / "bags" / f"e4_{mode}"
    assert (bag / "metadata.yaml").is_file()
    return bag


@pytest.fixture(scope="module")
def offline():
    setup = load_setup(config_dir())
    cache = make_cache(setup, setup.excavation)
    return {
        "cached": run_case(setup, "cached", setup.excavation, "cached", table=cache).metrics,
        "none": run_case(setup, "none", setup.excavation, "none").metrics,
    }


@pytest.mark.timeout(600)
def test_e4_live_cached_beats_feedback_only_and_agrees_with_offline(tmp_path, offline):
    run_batch(
        CacherParams(trajectories=("excavation",), table_dir=str(tmp_path / "tables")),
        log=lambda m: None,
    )
    rms = {}
    for mode in ("cached", "none"):
        t, e = true_tip_error(run_live(tmp_path, mode))
        assert t[-1] > 12.0, f"goal too short: {t[-1]:.1f} s"
        rms[mode] = float(np.sqrt(np.mean(e**2)))
    sys.stderr.write(
        f"E4 live RMS: cached {rms['cached'] * 1000:.2f} mm, "
        f"feedback only {rms['none'] * 1000:.2f} mm; "
        f"offline {offline['cached']['rms_tip_error_m'] * 1000:.2f} / "
        f"{offline['none']['rms_tip_error_m'] * 1000:.2f} mm\n"
    )
    assert rms["cached"] <= rms["none"] / 3.0
    for mode in ("cached", "none"):
        off = offline[mode]["rms_tip_error_m"]
        assert abs(rms[mode] - off) <= 0.2 * off + 1e-3, (mode, rms[mode], off)
