"""HardwareCore (hardware_interface without ROS): decoding, velocity estimate, the inner torque
loop, watchdog and fault latch, command validation, soft limits, spool rate limit."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from excavator_control.core.hardware import (
    CommandRejected,
    FlowObserver,
    HardwareCore,
    HardwareParams,
)

DT = 2e-3
NAMES = ["boom", "arm", "bucket"]


def _params(**kw) -> HardwareParams:
    return replace(HardwareParams(), **kw)


def _tf(**kw) -> HardwareParams:
    """Params with the encoder-only tracking filter as the velocity estimator."""
    return _params(flow_observer=False, **kw)


def _pressures_for(hw: HardwareCore, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chamber pressures that decode to ``tau`` (rod side at 1 MPa)."""
    p = hw.p
    A, B, r = (np.asarray(x) for x in (p.cap_area_m2, p.rod_area_m2, p.moment_arm_m))
    p_b = np.full(3, 1e6)
    p_a = (np.asarray(tau) / r + p_b * B) / A
    return p_a, p_b


def _counts_for(hw: HardwareCore, q: np.ndarray) -> np.ndarray:
    p = hw.p
    return (
        np.round(np.asarray(p.encoder_sign) * np.asarray(q) * np.asarray(p.encoder_counts_per_rad))
        + np.asarray(p.encoder_offset_counts)
    ).astype(np.int32)


def _sense(hw: HardwareCore, t: float, q=None, tau=None):
    q = np.zeros(3) if q is None else q
    p_a, p_b = _pressures_for(hw, np.zeros(3) if tau is None else tau)
    return hw.update_sensors(t, _counts_for(hw, q), p_a, p_b)


def _inside(hw: HardwareCore) -> np.ndarray:
    """A pose well inside the joint limits."""
    return np.radians(0.5 * (np.asarray(hw.p.joint_lower_deg) + np.asarray(hw.p.joint_upper_deg)))


# ----------------------------------------------------------------------------- sensors
def test_decode_with_offsets_and_signs():
    p = _params(
        encoder_counts_per_rad=(1000.0, 2000.0, 500.0),
        encoder_offset_counts=(100, -50, 0),
        encoder_sign=(1, -1, -1),
    )
    hw = HardwareCore(p)
    counts = np.array([1100, -50 - 2000, 250])
    q, tau = hw.decode(counts, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(q, [1.0, 1.0, -0.5], rtol=1e-15)
    np.testing.assert_array_equal(tau, np.zeros(3))
    # pressures -> torque (p_a A_cap - p_b A_rod) r
    p_a, p_b = np.array([10e6, 2e6, 5e6]), np.array([1e6, 8e6, 5e6])
    _, tau = hw.decode(counts, p_a, p_b)
    expected = (p_a * np.asarray(p.cap_area_m2) - p_b * np.asarray(p.rod_area_m2)) * np.asarray(
        p.moment_arm_m
    )
    np.testing.assert_allclose(tau, expected, rtol=1e-15)
    # round trip with the encoder formula of the plant's sensors
    for q_true in (np.array([0.3, -1.2, 0.7]), np.array([-0.1, -0.5, -2.0])):
        q_dec, _ = hw.decode(_counts_for(hw, q_true), p_a, p_b)
        assert np.all(np.abs(q_dec - q_true) <= 0.5 / np.asarray(p.encoder_counts_per_rad) + 1e-15)


@pytest.mark.parametrize("filter_hz", [15.0, 30.0, 60.0, 100.0])
def test_velocity_filter_converges_to_a_ramp_slope(filter_hz):
    """A tracking filter has no steady-state velocity error on a ramp, whatever its bandwidth
    relative to the 500 Hz sample rate (above ~19 Hz it takes several sub-steps per sample)."""
    hw = HardwareCore(_tf(encoder_counts_per_rad=(1e9, 1e9, 1e9), velocity_filter_hz=filter_hz))
    slope = np.array([0.2, -0.35, 1.1])
    q0 = np.array([0.1, -1.0, -0.5])
    for k in range(1000):  # 2 s at 500 Hz
        est = _sense(hw, k * DT, q0 + slope * k * DT)
    np.testing.assert_allclose(est.velocity, slope, rtol=1e-5)
    np.testing.assert_allclose(est.position, q0 + slope * 999 * DT, atol=1e-8)


def test_velocity_filter_bandwidth():
    """Sine well below the filter bandwidth: tracked; well above: attenuated."""

    def gain(f_sig: float) -> float:
        hw = HardwareCore(_tf(encoder_counts_per_rad=(1e9, 1e9, 1e9), velocity_filter_hz=30.0))
        w = 2 * np.pi * f_sig
        v = []
        for k in range(2000):
            t = k * DT
            v.append(_sense(hw, t, np.full(3, 0.01 * np.sin(w * t))).velocity[0])
        return float(np.abs(v[1000:]).max() / (0.01 * w))

    assert gain(1.0) == pytest.approx(1.0, abs=0.02)
    assert gain(150.0) < 0.1


@pytest.mark.parametrize("flow", [False, True])
def test_velocity_filter_at_rest_and_first_sample(flow):
    hw = HardwareCore(_params(flow_observer=flow))
    q = np.array([0.2, -1.0, -0.4])
    est = _sense(hw, 0.0, q)
    np.testing.assert_array_equal(est.velocity, np.zeros(3))
    for k in range(1, 100):
        est = _sense(hw, k * DT, q)
    np.testing.assert_allclose(est.velocity, 0.0, atol=1e-12)


# ----------------------------------------------------------------------------- flow observer
def _joint_sim(p: HardwareParams, u_of_t, q0, n: int, kq_true=None, tau0=None, extra_v=None):
    """A joint-equivalent valve + oil column + actuator moving with the flow (no load change):
    first-order spool at the declared bandwidth, velocity k_q x_s (+ ``extra_v(t)``, motion the
    flow does not explain), constant pressure torque. Yields (t, q_true, v_true, counts, tau)."""
    kq = np.asarray(p.flow_gain_rad_s if kq_true is None else kq_true)
    Tv = 1.0 / (2 * np.pi * np.asarray(p.valve_bandwidth_hz))
    xs = np.zeros(3)
    q = np.asarray(q0, dtype=float).copy()
    tau = np.array([2000.0, 500.0, 100.0]) if tau0 is None else tau0
    h = DT / 20
    for k in range(n):
        t = k * DT
        u = u_of_t(t)
        v = kq * xs + (0.0 if extra_v is None else extra_v(t))
        counts = np.round(np.asarray(p.encoder_sign) * q * np.asarray(p.encoder_counts_per_rad))
        yield t, q.copy(), v, counts.astype(np.int64) + np.asarray(p.encoder_offset_counts), tau, u
        for _ in range(20):
            xs = xs + (1 - np.exp(-h / Tv)) * (u - xs)
            q = q + h * (kq * xs + (0.0 if extra_v is None else extra_v(t + _ * h)))


def _run_observer(p, u_of_t, n, **kw):
    obs = FlowObserver(p)
    err, vt = [], []
    for t, _q, v, counts, tau, u in _joint_sim(p, u_of_t, _inside(HardwareCore(p)), n, **kw):
        pa, pb = _pressures_for(HardwareCore(p), tau)
        qm, taum = HardwareCore(p).decode(counts, pa, pb)
        est = obs.update(t, qm, taum)
        obs.note_command(t, u)
        err.append(est - v)
        vt.append(v)
    return np.array(err), np.array(vt)


@pytest.mark.parametrize("bw_hz, ratio", [(10.0, 0.35), (2.0, 0.1)])
def test_flow_observer_tracks_a_slow_motion_far_better_than_the_tracking_filter(bw_hz, ratio):
    """At 0.02 rad/s (a count every 87 ms at 0.1 deg) the encoders alone give a staircase; the
    observer's velocity follows the flow and its error is a fraction of the 80 Hz filter's
    (the staircase is not white noise: each count still nudges the drift state, the more the
    higher the observer's bandwidth)."""
    p = _params(observer_bandwidth_hz=(bw_hz,) * 3)
    kq = np.asarray(p.flow_gain_rad_s)
    u_const = 0.02 / kq
    err, _ = _run_observer(p, lambda t: u_const, 1500)
    obs_rms = np.sqrt(np.mean(err[500:] ** 2, axis=0))
    hw = HardwareCore(_tf())
    errs = []
    for t, _q, v, counts, tau, _u in _joint_sim(p, lambda t: u_const, _inside(hw), 1500):
        pa, pb = _pressures_for(hw, tau)
        errs.append(hw.update_sensors(t, counts, pa, pb).velocity - v)
    tf_rms = np.sqrt(np.mean(np.array(errs)[500:] ** 2, axis=0))
    assert np.all(obs_rms < ratio * tf_rms), (obs_rms, tf_rms)


def test_flow_observer_follows_the_encoders_when_the_flow_model_is_wrong():
    """A valve 20 % stronger than declared: the drift state takes up the difference, no
    steady-state velocity error on a ramp (within the quantisation's noise)."""
    p = _params()
    kq = np.asarray(p.flow_gain_rad_s)
    u_const = 0.1 / kq
    err, vt = _run_observer(p, lambda t: u_const, 2500, kq_true=1.2 * kq)
    assert np.all(np.abs(err[1500:].mean(axis=0)) < 0.01 * np.abs(vt[-1])), err[1500:].mean(axis=0)


def test_flow_observer_bandwidth_for_motion_the_flow_does_not_explain():
    """Motion the valve model does not know (u = 0: e.g. the link swinging on its spring) is
    seen through the encoders only: followed well below ``observer_bandwidth_hz``, attenuated
    well above it."""

    def gain(f_sig: float) -> float:
        p = _params(encoder_counts_per_rad=(1e7, 1e7, 1e7), observer_bandwidth_hz=(5.0, 5.0, 5.0))
        w = 2 * np.pi * f_sig
        amp = 0.01 * w
        err, vt = _run_observer(
            p, lambda t: np.zeros(3), 3000, extra_v=lambda t: np.full(3, amp * np.cos(w * t))
        )
        est = err + vt
        return float(np.abs(est[1500:, 0]).max() / amp)

    assert gain(0.3) == pytest.approx(1.0, abs=0.03)
    assert gain(60.0) < 0.1


def test_flow_observer_process_noise_sets_its_bandwidth():
    p = _params(observer_bandwidth_hz=(2.0, 10.0, 30.0))
    obs = FlowObserver(p)
    R = (1 / np.asarray(p.encoder_counts_per_rad)) ** 2 / 12
    assert np.all(obs.R >= R) and np.all(obs.R < 1.1 * R)  # quantisation dominates
    wn = (obs.q / (obs.R * 2e-3)) ** 0.25 / (2 * np.pi)
    np.testing.assert_allclose(wn, [2.0, 10.0, 30.0], rtol=1e-12)


def test_flow_feedforward_is_the_observers_velocity():
    """u = (v_ff + k_t (tau_d - tau_h)) / k_q with the feedforward observer's velocity."""
    hw = HardwareCore(_params(spool_rate_limit_per_s=1e9, watchdog_arm_s=0.0, flow_observer=True))
    q = _inside(hw)
    tau = np.array([800.0, 100.0, 20.0])
    for k in range(50):
        _sense(hw, k * DT, q, tau)
        hw.set_command(k * DT, NAMES, tau + 100.0)
        u = hw.compute_spool(k * DT)
    kt, kq = np.asarray(hw.p.torque_loop_gain_rad_s_per_nm), np.asarray(hw.p.flow_gain_rad_s)
    np.testing.assert_allclose(u, (hw.feedforward_velocity + kt * 100.0) / kq, rtol=1e-9)


def test_sensor_input_validation():
    hw = HardwareCore(HardwareParams())
    with pytest.raises(ValueError, match="expected 3"):
        hw.update_sensors(0.0, np.zeros(2, dtype=np.int32), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        hw.update_sensors(0.0, np.zeros(3, dtype=np.int32), np.array([np.nan, 0, 0]), np.zeros(3))
    _sense(hw, 1.0)
    with pytest.raises(ValueError, match="backwards|repeated"):
        _sense(hw, 1.0)
    with pytest.raises(ValueError, match="backwards|repeated"):
        _sense(hw, 0.5)


# ----------------------------------------------------------------------------- torque loop
def test_torque_loop_sign_at_rest():
    hw = HardwareCore(_params(spool_rate_limit_per_s=1e9))
    q = _inside(hw)
    tau_h = np.array([1000.0, 200.0, 50.0])
    _sense(hw, 0.0, q, tau_h)
    hw.set_command(0.0, NAMES, tau_h + np.array([500.0, 300.0, 100.0]))
    u = hw.compute_spool(0.0)
    assert np.all(u > 0)
    kt, kq = np.asarray(hw.p.torque_loop_gain_rad_s_per_nm), np.asarray(hw.p.flow_gain_rad_s)
    np.testing.assert_allclose(
        u, np.clip(kt * np.array([500.0, 300.0, 100.0]) / kq, -1, 1), rtol=1e-6
    )
    hw.set_command(0.0 + 1e-4, NAMES, tau_h - np.array([500.0, 300.0, 100.0]))
    assert np.all(hw.compute_spool(1e-4) < 0)
    hw.set_command(2e-4, NAMES, tau_h)
    np.testing.assert_allclose(hw.compute_spool(2e-4), 0.0, atol=1e-9)  # at rest, tau matched


def test_torque_loop_feeds_forward_the_measured_velocity():
    """u = (qd + k_t (tau_d - tau_h)) / k_q: with the torque matched, the valve supplies the flow
    the joint is already moving with."""
    hw = HardwareCore(_tf(spool_rate_limit_per_s=1e9, encoder_counts_per_rad=(1e6, 1e6, 1e6)))
    slope = np.array([0.1, -0.2, 0.3])
    q0 = _inside(hw)
    tau = np.array([800.0, 100.0, 20.0])
    for k in range(1000):
        est = _sense(hw, k * DT, q0 + slope * k * DT, tau)
    t = 999 * DT
    hw.set_command(t, NAMES, tau)
    np.testing.assert_allclose(
        hw.compute_spool(t), est.velocity / np.asarray(hw.p.flow_gain_rad_s), rtol=1e-9
    )


# ----------------------------------------------------------------------------- watchdog
def test_watchdog_latches_and_needs_reset():
    p = _params(spool_rate_limit_per_s=1e9)
    hw = HardwareCore(p)
    q = _inside(hw)
    push = np.array([2000.0, 1000.0, 300.0])
    t = 0.0
    # no command yet: neutral, no fault
    _sense(hw, t, q)
    np.testing.assert_array_equal(hw.compute_spool(t), np.zeros(3))
    assert hw.fault == ""
    # fresh commands every sample: moving
    for _ in range(10):
        t += DT
        _sense(hw, t, q)
        hw.set_command(t, NAMES, push)
        u = hw.compute_spool(t)
        assert np.all(u != 0)
    t_last = t
    # commands stop; sensors keep coming. Within the timeout: still moving.
    t = t_last + 0.5 * p.watchdog_timeout_s
    _sense(hw, t, q)
    assert np.all(hw.compute_spool(t) != 0)
    # past the timeout: neutral at once (no rate limit), a hold, not latched
    t = t_last + p.watchdog_timeout_s + 1e-4
    _sense(hw, t, q)
    np.testing.assert_array_equal(hw.compute_spool(t), np.zeros(3))
    assert hw.fault == "" and hw.holding and hw.counters["watchdog_holds"] == 1
    assert hw.hold_after_command_s == pytest.approx(p.watchdog_timeout_s + 1e-4)
    # neutral throughout the hold; past the latch: latched, the fault names both figures
    while t < t_last + p.watchdog_latch_s - DT:
        t += DT
        _sense(hw, t, q)
        np.testing.assert_array_equal(hw.compute_spool(t), np.zeros(3))
        assert hw.fault == ""
    t = t_last + p.watchdog_latch_s + 1e-4
    _sense(hw, t, q)
    np.testing.assert_array_equal(hw.compute_spool(t), np.zeros(3))
    assert "watchdog" in hw.fault and f"neutral after {p.watchdog_timeout_s + 1e-4:.3f} s" \
        in hw.fault, hw.fault
    assert hw.counters["watchdog_trips"] == 1 and hw.counters["watchdog_holds"] == 1
    # new commands do not clear the fault
    for _ in range(20):
        t += DT
        _sense(hw, t, q)
        hw.set_command(t, NAMES, push)
        np.testing.assert_array_equal(hw.compute_spool(t), np.zeros(3))
    assert hw.fault and hw.counters["watchdog_trips"] == 1
    # reset: returns the fault, still neutral until a fresh command arrives
    old = hw.reset()
    assert "watchdog" in old and hw.fault == ""
    t += DT
    _sense(hw, t, q)
    np.testing.assert_array_equal(hw.compute_spool(t), np.zeros(3))
    hw.set_command(t, NAMES, push)
    t += DT
    _sense(hw, t, q)
    assert np.all(hw.compute_spool(t) != 0)
    assert hw.fault == ""


def test_a_late_command_holds_neutral_and_a_fresh_one_resumes():
    """A gap between watchdog_timeout_s and watchdog_latch_s (a late controller, not a dead
    one): neutral from the timeout on, then the next fresh command moves the spools again,
    ramping from neutral at the rate limit; no fault, each hold counted once."""
    p = _params(watchdog_arm_s=0.0)
    hw = HardwareCore(p)
    q = _inside(hw)
    push = np.array([2000.0, 1000.0, 300.0])
    t = 0.0
    for _ in range(200):  # 0.4 s of commands: the spool at its (rate-limited) target
        t += DT
        _sense(hw, t, q)
        hw.set_command(t, NAMES, push)
        u_run = hw.compute_spool(t)
    assert np.all(u_run != 0)
    for k in range(2):
        t_last = t
        gap = 0.5 * (p.watchdog_timeout_s + p.watchdog_latch_s)
        while t < t_last + gap:
            t += DT
            _sense(hw, t, q)
            u = hw.compute_spool(t)
            if t - t_last > p.watchdog_timeout_s:
                np.testing.assert_array_equal(u, np.zeros(3))
        assert hw.holding and hw.fault == "" and hw.counters["watchdog_holds"] == k + 1
        t += DT
        _sense(hw, t, q)
        hw.set_command(t, NAMES, push)
        u = hw.compute_spool(t)
        assert not hw.holding and hw.fault == ""
        # resumed from neutral at the rate limit, not a jump back to the old spool
        assert np.all(np.abs(u) <= p.spool_rate_limit_per_s * DT + 1e-12), u
        assert np.all(u * u_run > 0)
        for _ in range(200):
            t += DT
            _sense(hw, t, q)
            hw.set_command(t, NAMES, push)
            u = hw.compute_spool(t)
        np.testing.assert_allclose(u, u_run, rtol=1e-6)
    assert hw.counters["watchdog_trips"] == 0


def test_watchdog_latch_must_not_precede_the_timeout():
    with pytest.raises(ValueError, match="watchdog_latch_s.*>= watchdog_timeout_s"):
        HardwareParams(watchdog_timeout_s=0.05, watchdog_latch_s=0.02)
    HardwareParams(watchdog_timeout_s=0.05, watchdog_latch_s=0.05)  # equal: latch at once


def test_watchdog_arms_only_after_a_steady_command_stream():
    # watchdog_arm_s: start-up stalls (a gap before the stream is established) keep the spools
    # neutral without latching; once armed, a gap latches as usual
    p = _params(spool_rate_limit_per_s=1e9, watchdog_arm_s=0.1)
    hw = HardwareCore(p)
    q = _inside(hw)
    push = np.array([2000.0, 1000.0, 300.0])
    t = 0.0
    for _ in range(10):  # 20 ms of commands: not armed yet, neutral
        t += DT
        _sense(hw, t, q)
        hw.set_command(t, NAMES, push)
        np.testing.assert_array_equal(hw.compute_spool(t), np.zeros(3))
    assert not hw.armed
    t += 3 * p.watchdog_latch_s  # a start-up stall: no fault, the stream restarts
    _sense(hw, t, q)
    hw.compute_spool(t)
    assert hw.fault == "" and hw.counters["watchdog_trips"] == 0
    t_start = t
    while t - t_start < p.watchdog_arm_s + DT:
        t += DT
        hw.set_command(t, NAMES, push)
        _sense(hw, t, q)
        u = hw.compute_spool(t)
    assert hw.armed and np.all(u != 0)
    t += p.watchdog_latch_s + 1e-3  # armed: a gap this long latches
    _sense(hw, t, q)
    np.testing.assert_array_equal(hw.compute_spool(t), np.zeros(3))
    assert "watchdog" in hw.fault
    hw.reset()
    assert not hw.armed  # after a reset the stream must be established again


def test_watchdog_is_checked_by_check_timeouts_alone():
    p = HardwareParams()
    hw = HardwareCore(p)
    _sense(hw, 0.0, _inside(hw))
    hw.set_command(0.0, NAMES, np.zeros(3))
    assert not hw.check_timeouts(p.watchdog_timeout_s * 0.9)
    assert hw.fault == "" and not hw.holding
    assert hw.command_age(p.watchdog_timeout_s * 0.9) == pytest.approx(p.watchdog_timeout_s * 0.9)
    assert hw.check_timeouts(p.watchdog_timeout_s * 1.1)  # the hold begins here
    assert hw.holding and hw.fault == ""
    assert not hw.check_timeouts(p.watchdog_timeout_s * 1.2)  # (once)
    hw.check_timeouts(p.watchdog_latch_s * 1.1)
    assert hw.fault and hw.counters["watchdog_holds"] == 1


def test_rejected_commands_do_not_feed_the_watchdog():
    p = _params(spool_rate_limit_per_s=1e9)
    hw = HardwareCore(p)
    q = _inside(hw)
    _sense(hw, 0.0, q)
    hw.set_command(0.0, NAMES, np.full(3, 100.0))
    t = 0.0
    while t < 1.2 * p.watchdog_latch_s:
        t += DT
        _sense(hw, t, q)
        with pytest.raises(CommandRejected):
            hw.set_command(t, NAMES, np.array([np.nan, 0.0, 0.0]))
        hw.compute_spool(t)
    assert "watchdog" in hw.fault


def test_sensor_timeout_gives_neutral():
    p = _params(spool_rate_limit_per_s=1e9, watchdog_timeout_s=10.0, watchdog_latch_s=10.0)
    hw = HardwareCore(p)
    q = _inside(hw)
    _sense(hw, 0.0, q)
    hw.set_command(0.0, NAMES, np.full(3, 500.0))
    assert np.all(hw.compute_spool(0.0) != 0)
    t = p.sensor_timeout_s * 0.9
    hw.set_command(t, NAMES, np.full(3, 500.0))
    assert np.all(hw.compute_spool(t) != 0)
    assert not hw.sensors_stale(t)
    t = p.sensor_timeout_s * 1.1
    hw.set_command(t, NAMES, np.full(3, 500.0))
    assert hw.sensors_stale(t)
    np.testing.assert_array_equal(hw.compute_spool(t), np.zeros(3))
    # sensors back: moving again (a sensor gap is not latched)
    _sense(hw, t + DT, q)
    hw.set_command(t + DT, NAMES, np.full(3, 500.0))
    assert np.all(hw.compute_spool(t + DT) != 0)


def test_no_sensors_yet_gives_neutral():
    hw = HardwareCore(HardwareParams())
    hw.set_command(0.0, NAMES, np.full(3, 500.0))
    np.testing.assert_array_equal(hw.compute_spool(0.0), np.zeros(3))
    np.testing.assert_array_equal(hw.neutral(), np.zeros(3))


# ----------------------------------------------------------------------------- commands
@pytest.mark.parametrize(
    "names, effort, match",
    [
        (NAMES, [np.nan, 0.0, 0.0], "non-finite"),
        (NAMES, [0.0, np.inf, 0.0], "non-finite"),
        (NAMES, [0.0, 0.0, -np.inf], "non-finite"),
        (NAMES, [0.0, 0.0], "2 values for 3"),
        (NAMES, [0.0, 0.0, 0.0, 0.0], "4 values for 3"),
        (["boom", "arm"], [0.0, 0.0], "do not match"),
        (["boom", "arm", "bucket", "swing"], [0.0] * 4, "do not match"),
        (["boom", "stick", "bucket"], [0.0, 0.0, 0.0], "unknown: \\['stick'\\]"),
        (["boom", "boom", "bucket"], [0.0, 0.0, 0.0], "do not match"),
        (NAMES, [0.0, 2e5, 0.0], "sanity bound"),
    ],
)
def test_bad_commands_rejected_with_reason(names, effort, match):
    hw = HardwareCore(HardwareParams())
    with pytest.raises(CommandRejected, match=match):
        hw.set_command(0.0, names, np.asarray(effort, dtype=float))
    assert hw.counters["rejected"] == 1
    assert hw.last_reject_reason
    assert hw.command_age(0.0) is None  # nothing was accepted
    assert isinstance(CommandRejected("x"), ValueError)


def test_reordered_joint_names_accepted_and_reordered():
    p = _params(
        spool_rate_limit_per_s=1e9,
        torque_loop_gain_rad_s_per_nm=(1e-4, 1e-4, 1e-4),
        flow_gain_rad_s=(1.0, 1.0, 1.0),
    )
    a, b = HardwareCore(p), HardwareCore(p)
    q = _inside(a)
    for hw in (a, b):
        _sense(hw, 0.0, q)
    a.set_command(0.0, ["boom", "arm", "bucket"], np.array([1000.0, 2000.0, 3000.0]))
    b.set_command(0.0, ["bucket", "boom", "arm"], np.array([3000.0, 1000.0, 2000.0]))
    ua, ub = a.compute_spool(0.0), b.compute_spool(0.0)
    np.testing.assert_array_equal(ua, ub)
    np.testing.assert_allclose(ua, [0.1, 0.2, 0.3], rtol=1e-9)
    assert b.counters["rejected"] == 0


def test_effort_beyond_limit_is_saturated_and_counted():
    p = _params(
        spool_rate_limit_per_s=1e9,
        flow_gain_rad_s=(1.0, 1.0, 1.0),
        torque_loop_gain_rad_s_per_nm=(1e-6,) * 3,
    )
    hw = HardwareCore(p)
    _sense(hw, 0.0, _inside(hw))
    emax = np.asarray(p.effort_limit_nm)
    hw.set_command(0.0, NAMES, -emax * 3)
    assert hw.counters["saturated"] == 1
    np.testing.assert_allclose(hw.compute_spool(0.0), -1e-6 * emax, rtol=1e-9)


# ----------------------------------------------------------------------------- limits
def test_soft_limits_never_push_further_past_a_limit():
    p = _params(spool_rate_limit_per_s=1e9)
    hw = HardwareCore(p)
    lo = np.radians(p.joint_lower_deg) + math.radians(p.soft_limit_margin_deg)
    hi = np.radians(p.joint_upper_deg) - math.radians(p.soft_limit_margin_deg)
    big = np.array([3000.0, 3000.0, 1000.0])
    t = 0.0
    one = 1.0 / np.asarray(p.encoder_counts_per_rad)  # one count past the soft limit
    for q, label in (
        (hi + 0.01, "above"),
        (hi + one, "at upper"),
        (lo - 0.01, "below"),
        (lo - one, "at lower"),
    ):
        for direction in (+1.0, -1.0):
            t += DT
            hw_ = HardwareCore(p)
            _sense(hw_, t, q)
            hw_.set_command(t, NAMES, direction * big)
            u = hw_.compute_spool(t)
            outward = (direction > 0) if "above" in label or "upper" in label else (direction < 0)
            if outward:
                np.testing.assert_array_equal(u, np.zeros(3), err_msg=label)
                assert hw_.counters["soft_limited"] == 1
            else:
                assert np.all(np.sign(u) == direction), label  # moving back in is allowed
    del hw
    # mixed: only the joint past its limit is stopped
    hw = HardwareCore(p)
    q = _inside(hw)
    q[1] = hi[1] + 0.02
    _sense(hw, 0.0, q)
    hw.set_command(0.0, NAMES, big)
    u = hw.compute_spool(0.0)
    assert u[1] == 0.0 and u[0] > 0 and u[2] > 0


def test_speed_governor_fades_the_spool_that_drives_a_joint_faster():
    """From speed_governor_fraction x the limit, the spool pushing the joint faster is scaled
    down linearly, neutral at the limit; the spool that slows the joint is untouched; 1 = off."""
    from excavator_control.core.hardware import JointEstimate
    from excavator_control.core.safety import SafetyParams

    p = _params(spool_rate_limit_per_s=1e9)
    lim = np.asarray(SafetyParams().joint_velocity_limit_rad_s)

    def spool(fraction: float, speed_frac: float, push: float) -> tuple[np.ndarray, int]:
        hw = HardwareCore(p, SafetyParams(speed_governor_fraction=fraction))
        q = _inside(hw)
        _sense(hw, 0.0, q)
        v = speed_frac * lim
        hw.estimate = JointEstimate(0.0, q, v, np.zeros(3))
        # a torque error that asks for flow of sign ``push`` on every joint
        hw.set_command(0.0, NAMES, push * np.array([300.0, 300.0, 100.0]))
        return hw.compute_spool(0.0), hw.counters["speed_governed"]

    for sf, scale in ((0.5, 1.0), (0.9, 1.0), (0.95, 0.5), (1.0, 0.0), (1.3, 0.0)):
        free, n_free = spool(1.0, sf, +1.0)
        gov, n_gov = spool(0.9, sf, +1.0)
        assert n_free == 0
        np.testing.assert_allclose(gov, np.clip(free, -1, 1) * scale, rtol=1e-9, atol=1e-12,
                                   err_msg=f"speed {sf} x limit")
        assert n_gov == (1 if scale < 1.0 else 0)
    # moving at 1.3x the limit, a spool that brakes the joint (against its motion) is free
    hw = HardwareCore(p)
    q = _inside(hw)
    _sense(hw, 0.0, q)
    hw.estimate = JointEstimate(0.0, q, 1.3 * lim, np.zeros(3))
    hw.set_command(0.0, NAMES, -1e4 * np.ones(3))
    u = hw.compute_spool(0.0)
    assert np.all(u < 0) and hw.counters["speed_governed"] == 0
    with pytest.raises(ValueError, match="speed_governor_fraction"):
        SafetyParams(speed_governor_fraction=0.2)


def test_offline_step_keeps_every_joint_under_its_speed_limit():
    """The online step (the fastest goal shipped: a 10 cm step, the arm at full spool) on the
    simulated machine: the governor keeps the true joint speeds below the limits, so the
    hardware interface's overspeed check (1.1x) is not reached by a valid goal."""
    from pathlib import Path

    from excavator_control.core.safety import SafetyParams
    from excavator_sim.core.experiments import load_setup, run_case

    setup = load_setup(Path(__file__).resolve().parents[1] / "config")
    r = run_case(setup, "E5_online", setup.step, "online", settle_s=0.5)
    a = r.arrays
    qd = np.abs(np.gradient(a["q_true"], a["t"], axis=0)).max(axis=0)
    lim = np.asarray(SafetyParams().joint_velocity_limit_rad_s)
    assert np.all(qd < lim), f"peak joint speeds {qd} rad/s, limits {lim}"
    assert qd[1] > 0.7 * lim[1]  # a real full-speed move of the arm, not a slow one


def test_spool_rate_limit_and_saturation():
    p = _params(spool_rate_limit_per_s=50.0, spool_limit=0.8)
    hw = HardwareCore(p)
    q = _inside(hw)
    t = 0.0
    prev = np.zeros(3)
    history = []
    for k in range(200):
        t = k * DT
        _sense(hw, t, q)
        sign = 1.0 if (k // 50) % 2 == 0 else -1.0  # square wave of full demand
        hw.set_command(t, NAMES, sign * np.asarray(p.effort_limit_nm))
        u = hw.compute_spool(t)
        if k > 0:
            assert np.all(np.abs(u - prev) <= p.spool_rate_limit_per_s * DT * (1 + 1e-12))
        assert np.all(np.abs(u) <= p.spool_limit)
        prev = u
        history.append(u)
    h = np.array(history)
    assert h.max() == pytest.approx(p.spool_limit) and h.min() == pytest.approx(-p.spool_limit)
    # going to neutral on a fault is immediate, not rate limited
    hw.check_timeouts(t + 1.0)
    _sense(hw, t + 1.0, q)
    np.testing.assert_array_equal(hw.compute_spool(t + 1.0), np.zeros(3))


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"joint_names": ("a", "a", "b")}, "joint_names"),
        ({"encoder_sign": (1, 2, 1)}, "encoder_sign"),
        ({"spool_limit": 1.5}, "spool_limit"),
        ({"watchdog_timeout_s": 0.0}, "watchdog_timeout_s"),
        (
            {"joint_lower_deg": (10.0, -148.1, -164.2), "joint_upper_deg": (0.0, -29.2, 44.9)},
            "joint limits",
        ),
        ({"flow_gain_rad_s": (1.0, 0.0, 1.0)}, "flow_gain_rad_s"),
    ],
)
def test_hardware_params_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        _params(**kw)


def test_torque_commands_as_tuples_lists_and_arrays_are_the_same_command():
    """The raw wire hands over tuples (node_kit/wire.py), typed messages array.array: the
    same efforts, the same mapping of another joint order, the same rejections."""
    import array

    want = [1200.0, -300.0, 40.0]
    for conv in (tuple, list, np.array, lambda v: array.array("d", v)):
        hw = HardwareCore(HardwareParams())
        hw.set_command(0.0, tuple(NAMES) if conv is tuple else NAMES, conv(want))
        assert hw._tau_d == want and all(type(v) is float for v in hw._tau_d)
        hw.set_command(0.002, ("bucket", "boom", "arm"), conv([40.0, 1200.0, -300.0]))
        assert hw._tau_d == want
        with pytest.raises(CommandRejected, match="non-finite effort"):
            hw.set_command(0.004, tuple(NAMES), conv([1.0, math.inf, 0.0]))
        with pytest.raises(CommandRejected, match="non-finite effort"):
            hw.set_command(0.004, tuple(NAMES), conv([math.nan, 0.0, 0.0]))
        with pytest.raises(CommandRejected, match="beyond the sanity bound"):
            hw.set_command(0.004, tuple(NAMES), conv([0.0, -2e5, 0.0]))
        with pytest.raises(CommandRejected, match="do not match"):
            hw.set_command(0.004, ("boom", "arm", "stick"), conv(want))
        assert hw.counters["rejected"] == 4
        hw.set_command(0.006, tuple(NAMES), conv([0.0, 0.0, 1e4]))  # saturated, not refused
        assert hw._tau_d[2] == pytest.approx(HardwareParams().effort_limit_nm[2])
        assert hw.counters["saturated"] == 1
