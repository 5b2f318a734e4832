"""driver:=external: the graph without valve_sim, driven by a third-party driver.

The driver (tests/contract_driver.py) is written from docs/driver_contract.md alone, with its
own hydraulic arm model (not valve_sim's code; it does not import excavator_sim). The graph is
started with the shipped launch file, ``driver:=external lockstep:=true`` (deterministic: the
driver owns /clock and steps only when the loop has answered), and a goal that starts at the
arm's pose must succeed. driver_wait must first report the wait, then the driver.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ros_helpers

ROOT = Path(__file__).resolve().parents[1]
DRIVER = ROOT / "tests" / "contract_driver.py"


def start_tip() -> tuple[float, float, float]:
    """Tip pose (x m, y m, theta deg) of the driver's start pose, from the controller's model."""
    sys.path.insert(0, str(ROOT / "tests"))
    import contract_driver
    from excavator_control.core.arm import ArmModel, load_arm_params
    from excavator_control.core.paths import config_dir

    arm = ArmModel(load_arm_params(config_dir() / "machine.yaml"))
    x, y, th = arm.tip_pose(np.radians(contract_driver.Q0_DEG))
    return float(x), float(y), float(np.degrees(th))


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_goal_succeeds_with_an_external_lockstep_driver(tmp_path: Path) -> None:
    g = ros_helpers.RosGraph(tmp_path, cwd=tmp_path)
    try:
        launch = g.start(["excavator_launch", "driver:=external", "lockstep:=true",
                          "record:=false"], name="launch")
        # the wait is visible before any driver runs
        assert launch.wait_for_output(r"\[driver_wait\] driver_wait: waiting for a valve "
                                      r"driver on /valve/sensors", 60), launch.output()
        assert "[valve_sim]" not in launch.output(), launch.output()
        drv = g.start([sys.executable, str(DRIVER), "--lockstep"], name="contract_driver")
        assert launch.wait_for_output(r"driver_wait: driver up after", 90), (
            launch.output()[-3000:] + drv.output()[-2000:])
        x, y, th = start_tip()
        waypoints = f"0,{x:.4f},{y:.4f},{th:.3f}; 2,{x + 0.03:.4f},{y:.4f},{th:.3f}; " \
                    f"2.5,{x + 0.03:.4f},{y:.4f},{th:.3f}"
        goal = subprocess.run(
            [ros_helpers.console_script("excavator_goal"), "--waypoints", waypoints,
             "--mode", "online", "--json", "--timeout", "240"],
            cwd=tmp_path, env=g.env, capture_output=True, text=True, timeout=300,
        )
        assert goal.returncode == 0, (goal.stdout[-2000:] + goal.stderr[-2000:]
                                      + launch.output()[-3000:] + drv.output()[-2000:])
        res = json.loads(goal.stdout.strip().splitlines()[-1])
        assert res["status"] == "succeeded", res
        assert drv.running and launch.running, g.outputs()[-4000:]
        assert launch.stop(timeout=30) == 0, launch.output()[-3000:]
    finally:
        g.close()
