"""The hardware_interface node's book-keeping (core/interface_figures.py), without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from excavator_control.core.hardware import HardwareCore, HardwareParams
from excavator_control.core.interface_figures import ERROR, OK, WARN, InterfaceFigures
from excavator_control.core.safety import LoopMonitor, SafetyParams

NAMES = ["boom", "arm", "bucket"]


def _parts() -> tuple[InterfaceFigures, HardwareCore, LoopMonitor]:
    hp = HardwareParams()
    lo, hi = np.radians(hp.joint_lower_deg), np.radians(hp.joint_upper_deg)
    return InterfaceFigures(), HardwareCore(hp), LoopMonitor(SafetyParams(), NAMES, lo, hi)


def _by_name(statuses):
    return {name: (level, message, values) for name, level, message, values in statuses}


def test_readings_gaps_duplicates_and_rejections_are_counted() -> None:
    f, core, mon = _parts()
    for w, seq in ((0.000, 0), (0.002, 1), (0.008, 4)):  # readings 2 and 3 lost
        f.reading_accepted(w, seq)
    f.duplicate_reading(0.009)
    f.reading_rejected("field sizes 2/3/3 (counts/p_a/p_b) for 3 joints")
    s = _by_name(f.statuses(0.010, 0.0, core, mon, stale=False, last_spool=np.zeros(3),
                            lockstep_counters=None))
    level, message, v = s["hardware_interface: sensors"]
    assert (level, message) == (OK, "ok")
    assert v["readings"] == 3 and v["last_sequence"] == 4 and v["reading_gaps"] == 2
    assert v["duplicate_readings"] == 1 and v["readings_rejected"] == 1
    assert v["last_reading_reject"].startswith("field sizes")
    assert v["last_reading_wall_age_s"] == pytest.approx(0.001)


def test_command_gaps_are_counted_above_each_threshold() -> None:
    f, core, mon = _parts()
    w = 0.0
    for gap in (0.0, 0.005, 0.015, 0.025, 0.060):
        w += gap
        f.command_accepted(w)
    assert f.gaps_over == {10: 3, 20: 2, 50: 1}
    s = _by_name(f.statuses(w, 0.0, core, mon, stale=False, last_spool=np.zeros(3),
                            lockstep_counters={"lockstep_held": 7}))
    _, _, v = s["hardware_interface: commands"]
    assert v["command_gap_max_s"] == pytest.approx(0.060)
    assert v["command_gaps_over_20ms"] == 2 and v["mode"] == "lockstep"
    assert v["lockstep_held"] == 7


def test_blocking_publishes_are_counted_with_the_longest() -> None:
    f, core, mon = _parts()
    for t in (0.00002, 0.004, 0.0051, 0.097, 0.00003):
        f.published(t)
    _, _, v = _by_name(f.statuses(0.0, 0.0, core, mon, stale=False, last_spool=np.zeros(3),
                                  lockstep_counters=None))["hardware_interface: commands"]
    assert v["publish_max_s"] == pytest.approx(0.097) and v["publishes_over_5ms"] == 2


def test_sensor_timeout_is_an_error_only_after_readings_and_a_fault_is_the_watchdog_error() -> None:
    f, core, mon = _parts()
    kw = {"stale": True, "last_spool": np.zeros(3), "lockstep_counters": None}
    level, message, _ = _by_name(f.statuses(0.0, 0.0, core, mon, **kw))[
        "hardware_interface: sensors"]
    assert (level, message) == (WARN, "no SensorReading yet")
    f.reading_accepted(0.0, 0)
    level, message, _ = _by_name(f.statuses(1.0, 1.0, core, mon, **kw))[
        "hardware_interface: sensors"]
    assert (level, message) == (ERROR, "sensor timeout: spool neutral")
    core.fault = "watchdog: no valid torque command for 0.060 s (timeout 0.050 s)"
    level, message, v = _by_name(f.statuses(1.0, 1.0, core, mon, **kw))[
        "hardware_interface: watchdog"]
    assert level == ERROR and message.startswith("watchdog:") and v["command_age_s"] == -1.0


def test_a_hold_is_a_warning_with_its_figures_and_a_latch_the_error() -> None:
    f, core, mon = _parts()
    kw = {"stale": False, "last_spool": np.zeros(3), "lockstep_counters": None}
    p = core.p
    core.armed = True  # (a stream established)
    core.set_command(0.0, list(p.joint_names), np.zeros(3))
    assert core.check_timeouts(p.watchdog_timeout_s + 0.001)
    level, message, v = _by_name(f.statuses(0.0, p.watchdog_timeout_s + 0.001, core, mon, **kw))[
        "hardware_interface: watchdog"]
    assert level == WARN and message.startswith("holding neutral"), message
    assert v["holding"] is True and v["watchdog_holds"] == 1
    assert v["neutral_after_command_s"] == pytest.approx(p.watchdog_timeout_s + 0.001)
    assert v["watchdog_latch_s"] == p.watchdog_latch_s
    core.check_timeouts(p.watchdog_latch_s + 0.001)
    level, message, v = _by_name(f.statuses(0.0, p.watchdog_latch_s + 0.001, core, mon, **kw))[
        "hardware_interface: watchdog"]
    assert level == ERROR and message.startswith("watchdog: no valid torque command"), message
    assert v["watchdog_trips"] == 1
