"""core/safety.py: plausibility of decoded inputs and the loop-health checks (no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from excavator_control.core.safety import LoopMonitor, SafetyParams

NAMES = ["boom", "arm", "bucket"]
LO = np.radians([-27.1, -148.1, -164.2])
HI = np.radians([62.6, -29.2, 44.9])
Q = np.radians([16.3, -52.3, -84.0])
V0 = np.zeros(3)


def monitor(**kw) -> LoopMonitor:
    return LoopMonitor(SafetyParams(**kw), NAMES, LO, HI)


def test_plausible_reading_passes_and_implausible_ones_are_named() -> None:
    m = monitor()
    pa, pb = np.full(3, 5e6), np.full(3, 1e5)
    m.check_reading(Q, pa, pb)
    with pytest.raises(ValueError, match="implausible angle of 'arm'"):
        m.check_reading(np.array([Q[0], 2.0**31 / 572.96, Q[2]]), pa, pb)
    with pytest.raises(ValueError, match="outside the joint range"):
        m.check_reading(np.zeros(3), pa, pb)  # q = 0: the arm joint cannot be at 0 deg
    with pytest.raises(ValueError, match="implausible pressure_a of 'bucket'"):
        m.check_reading(Q, np.array([5e6, 5e6, 1e300]), pb)
    with pytest.raises(ValueError, match="implausible pressure_b of 'boom'"):
        m.check_reading(Q, pa, np.array([-1e8, 1e5, 1e5]))
    with pytest.raises(ValueError, match="implausible pressure_a of 'arm': nan"):
        m.check_reading(Q, np.array([5e6, np.nan, 1e5]), pb)  # NaN fails every comparison
    with pytest.raises(ValueError, match="implausible pressure_b of 'boom': inf"):
        m.check_reading(Q, pa, np.array([np.inf, 1e5, 1e5]))
    assert m.counters["implausible"] == 6


def test_stamps_in_the_past_and_future_are_rejected() -> None:
    m = monitor(stamp_tolerance_s=0.1)
    m.check_stamp("x", 100.05, 100.0)
    m.check_stamp("x", 99.95, 100.0)
    with pytest.raises(ValueError, match="ahead of"):
        m.check_stamp("x", 100.0 + 3600.0, 100.0)
    with pytest.raises(ValueError, match="behind"):
        m.check_stamp("x", 0.0, 100.0)
    with pytest.raises(ValueError, match="behind"):
        m.check_stamp("x", 90.0, 100.0)


def test_overspeed_latches_naming_the_joint() -> None:
    m = monitor()
    assert m.after_cycle(0.0, np.array([0.1, 0.1, 4.0]), np.full(3, 0.5), 0.001) == ""
    fault = m.after_cycle(0.002, np.array([0.1, 0.1, 7.9]), np.full(3, 0.5), 0.001)
    assert fault.startswith("overspeed: 'bucket'") and "4.70" in fault


def test_degraded_rate_latches_only_while_moving() -> None:
    m = monitor(expected_sensor_rate_hz=500.0, rate_window_s=0.25)
    u = np.full(3, 0.2)
    t = 0.0
    # healthy at 500 Hz for 1 s
    for _ in range(500):
        t += 0.002
        assert m.after_cycle(t, V0, u, 0.001) == ""
    # neutral (not moving) at 20 Hz: no fault
    for _ in range(40):
        t += 0.05
        assert m.after_cycle(t, V0, None, None) == ""
    # moving at 100 Hz (< 0.4 x 500): fault after one window
    faults = []
    for _ in range(60):
        t += 0.01
        f = m.after_cycle(t, V0, u, 0.001)
        if f:
            faults.append((t, f))
            break
    assert faults and "loop degraded: sensor readings at" in faults[0][1]


def test_answer_latency_latches() -> None:
    m = monitor(max_answer_latency_s=0.02)
    u = np.full(3, 0.2)
    out = ""
    for k in range(400):
        out = m.after_cycle(k * 0.002, V0, u, 0.03)
        if out:
            break
    assert "median latency reading -> valve command 30.0 ms" in out


@pytest.mark.parametrize("freq_hz, amp, trips", [(20.0, 2.0, True), (40.0, 0.3, False),
                                                 (1.0, 1.0, False)])
def test_oscillation_check(freq_hz: float, amp: float, trips: bool) -> None:
    """A joint swinging fast and wide trips; small chatter and a slow motion do not."""
    m = monitor()
    fault = ""
    u = np.full(3, 0.5)
    for k in range(1000):
        t = k * 0.002
        v = np.array([0.1, amp * math.sin(2 * math.pi * freq_hz * t), 0.0])
        fault = m.after_cycle(t, v, u, 0.001)
        if fault:
            break
    assert bool(fault) == trips, fault
    if trips:
        assert fault.startswith("loop oscillating: 'arm'")


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="overspeed_factor"):
        SafetyParams(overspeed_factor=0.5)
    with pytest.raises(ValueError, match="pressure_max_pa"):
        SafetyParams(pressure_max_pa=1e300)
    with pytest.raises(ValueError, match="stamp_tolerance_s"):
        SafetyParams(stamp_tolerance_s=1e9)


def test_readings_as_tuples_lists_and_arrays_judged_alike() -> None:
    """The node hands the monitor the raw wire's tuples (node_kit/wire.py), typed messages'
    arrays, or lists: the same verdicts and reasons for each."""
    pa, pb = [5e6, 5e6, 5e6], [1e5, 1e5, 1e5]
    bad_q = [Q[0], 2.0**31 / 572.96, Q[2]]
    for conv in (tuple, list, np.array):
        m = monitor()
        m.check_reading(conv(Q.tolist()), conv(pa), conv(pb))
        with pytest.raises(ValueError, match="implausible angle of 'arm'"):
            m.check_reading(conv(bad_q), conv(pa), conv(pb))
        with pytest.raises(ValueError, match="implausible pressure_a of 'arm': nan"):
            m.check_reading(conv(Q.tolist()), conv([5e6, math.nan, 1e5]), conv(pb))
        with pytest.raises(ValueError, match="implausible pressure_b of 'bucket'"):
            m.check_reading(conv(Q.tolist()), conv(pa), conv([1e5, 1e5, 3e7]))


def test_overspeed_bound_is_inclusive_and_a_nan_velocity_is_not_an_overspeed() -> None:
    m = monitor()
    vmax = m._vmax_l  # (limit x overspeed factor)
    assert m.after_cycle(0.0, [vmax[0], -vmax[1], 0.0], [0.5] * 3, 0.001) == ""
    assert m.after_cycle(0.002, (0.0, math.nan, 0.0), (0.5,) * 3, 0.001) == ""
    fault = m.after_cycle(0.004, (0.0, -vmax[1] * 1.001, 0.0), (0.5,) * 3, 0.001)
    assert fault.startswith("overspeed: 'arm'"), fault
