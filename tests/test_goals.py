"""core/goals.py: the state gate and the sensor-synchronised cycle clock (no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from excavator_control.core.goals import CycleClock, StateGate

LO = np.radians([-27.1, -148.1, -164.2])
HI = np.radians([62.6, -29.2, 44.9])
Q = np.radians([16.3, -52.3, -84.0])
Z = np.zeros(3)


def test_state_gate_refuses_implausible_states() -> None:
    g = StateGate(LO, HI, math.radians(5.0), stamp_tolerance_s=0.1, max_jump_s=1.0)
    g.check(10.0, Q, Z, now=10.01)
    with pytest.raises(ValueError, match="implausible position"):
        g.check(10.0, np.zeros(3), Z, now=10.0)  # q = 0 is not a pose of this arm
    with pytest.raises(ValueError, match="non-finite"):
        g.check(10.0, Q, np.array([0.0, math.nan, 0.0]), now=10.0)
    with pytest.raises(ValueError, match="ahead of"):
        g.check(10.0 + 3600.0, Q, Z, now=10.0)
    with pytest.raises(ValueError, match="behind"):
        g.check(0.0, Q, Z, now=10.0)


def test_state_gate_lockstep_refuses_jumps() -> None:
    g = StateGate(LO, HI, 0.1, stamp_tolerance_s=0.1, max_jump_s=1.0)
    g.check(1.000, Q, Z, now=None)
    g.check(1.002, Q, Z, now=None)
    with pytest.raises(ValueError, match="jumps"):
        g.check(3601.0, Q, Z, now=None)
    g.check(1.004, Q, Z, now=None)  # the stream goes on


def test_cycle_clock_200hz_on_500hz_stamps() -> None:
    c = CycleClock(200.0)
    stamps = [1.0 + k * 0.002 for k in range(5000)]
    due = [t for t in stamps if c.due(t)]
    assert abs(len(due) / (stamps[-1] - stamps[0]) - 200.0) < 1.0
    gaps = np.diff(due)
    assert gaps.min() >= 0.004 - 1e-9 and gaps.max() <= 0.006 + 1e-9


def test_cycle_clock_rephases_after_a_gap() -> None:
    c = CycleClock(200.0)
    assert c.due(1.0)
    assert not c.due(1.002)
    assert c.due(2.0)  # a 1 s gap: one cycle, then the period from there (no burst)
    assert not c.due(2.002) and not c.due(2.004)
    assert c.due(2.006)
