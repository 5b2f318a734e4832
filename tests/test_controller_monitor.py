"""The osc_controller's ROS-free book-keeping (core/controller_monitor.py, controller_setup.py,
controller_config.with_live_gains), without a ROS graph."""

from __future__ import annotations

import numpy as np
import pytest

from excavator_control.core.controller_config import OscControllerParams, with_live_gains
from excavator_control.core.controller_monitor import (
    ERROR,
    OK,
    WARN,
    ControllerMonitor,
    GoalSlot,
    HwFaultLatch,
    JointOrder,
    State,
)
from excavator_control.core.controller_setup import build_controller, warm_up
from excavator_control.core.goals import GoalRequest


def test_joint_order_maps_names_and_refuses_mismatches() -> None:
    order = JointOrder(["boom", "arm", "bucket"])
    q, qd = order.reorder(["bucket", "boom", "arm"], [3.0, 1.0, 2.0], [30.0, 10.0, 20.0])
    assert q.tolist() == [1.0, 2.0, 3.0] and qd.tolist() == [10.0, 20.0, 30.0]
    with pytest.raises(ValueError, match="do not match"):
        order.reorder(["boom", "arm", "stick"], [0.0] * 3, [0.0] * 3)
    with pytest.raises(ValueError, match="2 positions"):
        order.reorder(["boom", "arm", "bucket"], [0.0] * 2, [0.0] * 3)


def test_hw_fault_latch_reports_changes_only() -> None:
    latch = HwFaultLatch()
    assert latch.update("other: status", ERROR, "x") is None
    assert latch.update("hardware_interface: watchdog", OK, "ok") is None
    assert latch.update("hardware_interface: watchdog", ERROR, "stale") == (
        "hardware_interface: watchdog: stale"
    )
    assert latch.update("hardware_interface: watchdog", ERROR, "stale") is None
    assert latch.update("hardware_interface: watchdog", OK, "ok") == ""
    assert latch.fault == ""


def test_monitor_status_and_diagnostics_levels() -> None:
    mon = ControllerMonitor(200.0, 1.0, lockstep=False)
    f = mon.status(None, None, has_state=False)
    assert f.state == "fault" and f.message.startswith("waiting for the first joint state")
    assert mon.start_refusal() == "not commanding (no valid joint state)"
    mon.commanding = True
    assert mon.status(None, None, has_state=True).state == "hold"
    assert mon.start_refusal() is None
    mon.finish_cycle(1.0)  # longer than a period: an overrun
    st = State(0, np.zeros(3), np.zeros(3), 0.0)
    loop, inputs, goals = mon.diagnostics(1.0, st, None, "sensor", {"model_hash": "abc"})
    assert loop[0] == "osc_controller: loop" and loop[1] == WARN and "1 overruns" in loop[2]
    assert inputs[1] == OK and goals[3]["model_hash"] == "abc" and goals[3]["mode"] == "hold"
    loop, _, _ = mon.diagnostics(1.0, st, None, "sensor", {})
    assert loop[1] == OK  # no new overrun since the last call


def test_goal_slot_start_preempt_finish_and_result_fields() -> None:
    p = OscControllerParams()
    parts = build_controller(p)
    warm_up(parts, p)
    slot = GoalSlot(parts.core)
    traj = parts.planner.load_trajectory(GoalRequest("excavation", [], "none", ""))
    first = slot.start("h1", "excavation", traj, "none", 0.0)
    second = slot.start("h2", "excavation", traj, "none", 0.0)
    assert first.done.is_set() and first.outcome == "aborted"
    assert "preempted" in first.result_fields()["message"]
    assert slot.active is second
    slot.cancel(second, None)
    fields = second.result_fields()
    assert second.outcome == "canceled" and fields["success"] is False
    assert slot.active is None and len(fields["final_error"]) == 3
    assert "canceled" in second.summary()


def test_with_live_gains_applies_only_the_live_parameters() -> None:
    p = OscControllerParams()
    new = with_live_gains(p, {"natural_frequency_hz": [4.0, 4.0, 4.0], "rate_hz": [1.0]})
    assert new.natural_frequency_hz == (4.0, 4.0, 4.0) and new.rate_hz == p.rate_hz
    with pytest.raises(ValueError):
        with_live_gains(p, {"damping_ratio": [0.7, 0.7]})
