"""excavator_reset (tools/reset.py): hardware_interface's reset service from the shell.

The service's own behaviour (clearing a latched watchdog fault, neutral until fresh commands)
is tested in test_hardware_interface_node.py; here: the tool reaches it, prints its answer and
exits with the documented codes.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

import ros_helpers
from ros_helpers import RosGraph

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "hardware_interface.yaml"
SIM_CONFIG = ROOT / "config" / "valve_sim.yaml"
ros_graph = ros_helpers.ros_graph  # the per-test graph fixture


def _reset(g: RosGraph, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    exe = ros_helpers.console_script("excavator_reset")
    return subprocess.run(
        [exe, *args], env=dict(g.env), capture_output=True, text=True, timeout=timeout
    )


def test_usage_errors_exit_2(ros_graph: RosGraph) -> None:
    p = _reset(ros_graph, "--timeout", "0")
    assert p.returncode == 2 and "--timeout must be > 0" in p.stderr, p.stderr


def test_no_service_exits_3_naming_it(ros_graph: RosGraph) -> None:
    p = _reset(ros_graph, "--service", "/no_such/reset", "--timeout", "1")
    assert p.returncode == 3, p.stdout + p.stderr
    assert "no service /no_such/reset" in p.stderr


@pytest.mark.slow
def test_reset_answers_and_reports_an_active_sensor_timeout(ros_graph: RosGraph) -> None:
    sim = ros_graph.start("valve_sim", params_files=[SIM_CONFIG])
    hi = ros_graph.start("hardware_interface", params_files=[
        CONFIG, ROOT / "config" / "hardware_interface_realtime.yaml"])
    # nothing latched yet: the service answers success, "nothing to clear"
    p = _reset(ros_graph)
    assert p.returncode == 0, p.stdout + p.stderr + ros_graph.outputs()
    assert p.stdout.startswith("/hardware_interface/reset: nothing to clear"), p.stdout
    # the simulator dies: the HI reports a sensor timeout (a condition, not a latched fault),
    # and the reset's answer says it is still active
    sim.kill()
    assert hi.wait_for_output("sensor timeout", 20.0), ros_graph.outputs()
    p = _reset(ros_graph)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "sensor timeout still active" in p.stdout, p.stdout
