"""OscLaw: gains (eqs. 3-4), the three compensation modes, the feedback part J^T Λ (kp e + kd ė),
theta wrapping, saturation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from excavator_control.core.arm import ArmModel, load_arm_params
from excavator_control.core.osc import OscLaw, TaskGains

I_A = np.array([46.2, 4.0, 0.27])  # actuator inertia, kg m^2 (order of the default model)
B_HAT = np.array([11540.0, 1000.0, 67.5])  # viscous friction, N m s/rad
BIG = np.full(3, 1e9)  # effort limit that never clips


@pytest.fixture(scope="module")
def arm(repo_root):
    return ArmModel(load_arm_params(repo_root / "config" / "machine.yaml"))


def _law(arm, gains=None, **kw) -> OscLaw:
    return OscLaw(
        arm,
        I_A,
        B_HAT,
        gains or TaskGains((3.0, 4.0, 2.0), (0.7, 0.5, 1.0)),
        kw.pop("emax", BIG),
        **kw,
    )


def _states(arm, n=10, seed=11):
    rng = np.random.default_rng(seed)
    lo, hi = arm.params.lower_rad + 0.05, arm.params.upper_rad - 0.05
    for _ in range(n):
        yield rng.uniform(lo, hi), rng.uniform(-0.5, 0.5, 3), rng


# ----------------------------------------------------------------------------- gains
def test_gains_eqs_3_and_4():
    g = TaskGains((3.0, 12.0, 0.5), (0.7, 0.25, 1.0))
    w = 2 * math.pi * np.array([3.0, 12.0, 0.5])
    np.testing.assert_allclose(g.kp, w**2, rtol=1e-15)
    np.testing.assert_allclose(g.kd, 2 * np.array([0.7, 0.25, 1.0]) * w, rtol=1e-15)
    u = TaskGains.uniform(3.0)
    assert u.natural_frequency_hz == (3.0, 3.0, 3.0) and u.damping_ratio == (0.7, 0.7, 0.7)
    assert u.kp[0] == pytest.approx((6 * math.pi) ** 2)
    assert u.kd[0] == pytest.approx(1.4 * 6 * math.pi)


@pytest.mark.parametrize(
    "kw",
    [
        {"natural_frequency_hz": (3.0, 0.0, 3.0)},
        {"damping_ratio": (0.7, -0.1, 0.7)},
        {"natural_frequency_hz": (3.0, 3.0)},
    ],
)
def test_gains_validation(kw):
    with pytest.raises(ValueError):
        TaskGains(**kw)


def test_unit_mass_closed_loop_has_the_design_frequency():
    """kp, kd make x'' + kd x' + kp x = 0 have natural frequency fn and damping zeta."""
    g = TaskGains.uniform(3.0, 0.7)
    wn = np.sqrt(g.kp)
    np.testing.assert_allclose(wn / (2 * math.pi), 3.0)
    np.testing.assert_allclose(g.kd / (2 * wn), 0.7)


# ----------------------------------------------------------------------------- modes
def test_online_with_zero_error_is_inverse_dynamics(arm):
    law = _law(arm)
    for q, qd, rng in _states(arm):
        t = arm.terms(q, qd)
        xdd_d = rng.normal(0.0, 0.5, 3)
        out = law.compute("online", q, qd, t.pose.copy(), t.J @ qd, xdd_d)
        qdd = np.linalg.solve(t.J, xdd_d - t.jdot_qdot)
        expected = (t.M + np.diag(I_A)) @ qdd + t.v + t.g + B_HAT * qd
        np.testing.assert_allclose(out.effort, expected, rtol=1e-10, atol=1e-6)
        np.testing.assert_allclose(out.effort_fb, 0.0, atol=1e-6)
        np.testing.assert_allclose(out.effort_ff, expected, rtol=1e-10, atol=1e-6)
        np.testing.assert_allclose(out.error, 0.0, atol=1e-12)
        # on the model itself, that torque produces exactly the desired task acceleration
        qdd_model = np.linalg.solve(t.M + np.diag(I_A), out.effort - t.v - t.g - B_HAT * qd)
        np.testing.assert_allclose(t.J @ qdd_model + t.jdot_qdot, xdd_d, rtol=1e-8, atol=1e-8)


def test_online_with_error_makes_the_model_a_unit_mass_pd(arm):
    """With tracking error, the perfect-model closed loop gives ë + kd ė + kp e = 0 per axis."""
    law = _law(arm)
    for q, qd, rng in _states(arm):
        t = arm.terms(q, qd)
        x_d = t.pose + rng.normal(0.0, 0.02, 3)
        xd_d = rng.normal(0.0, 0.1, 3)
        xdd_d = rng.normal(0.0, 0.5, 3)
        out = law.compute("online", q, qd, x_d, xd_d, xdd_d)
        qdd = np.linalg.solve(t.M + np.diag(I_A), out.effort - t.v - t.g - B_HAT * qd)
        xdd = t.J @ qdd + t.jdot_qdot
        e, ed = x_d - t.pose, xd_d - t.J @ qd
        np.testing.assert_allclose(xdd_d - xdd + law.kd * ed + law.kp * e, 0.0, atol=1e-7)


def test_none_at_the_reference_is_gravity_when_enabled(arm):
    law = _law(arm, gravity_compensation=True)
    for q, qd, _ in _states(arm):
        t = arm.terms(q, qd)
        out = law.compute("none", q, qd, t.pose.copy(), t.J @ qd, np.array([5.0, -3.0, 1.0]))
        np.testing.assert_allclose(out.effort, t.g, rtol=1e-12, atol=1e-7)
        # the law runs the compiled closed form; pinocchio's terms agree to rounding
        np.testing.assert_allclose(out.effort_ff, t.g, rtol=1e-12)


def test_none_without_gravity_compensation_is_feedback_only(arm):
    law = _law(arm, gravity_compensation=False)
    for q, qd, rng in _states(arm, n=3):
        t = arm.terms(q, qd)
        out = law.compute("none", q, qd, t.pose, t.J @ qd, np.ones(3))
        np.testing.assert_allclose(out.effort, 0.0, atol=1e-7)
        x_d = t.pose + rng.normal(0.0, 0.01, 3)
        out = law.compute("none", q, qd, x_d, np.zeros(3), np.zeros(3))
        np.testing.assert_array_equal(out.effort_ff, np.zeros(3))
        np.testing.assert_array_equal(out.effort, out.effort_fb)


@pytest.mark.parametrize("gravity_compensation", [False, True])
def test_hold_always_compensates_gravity(arm, gravity_compensation):
    law = _law(arm, gravity_compensation=gravity_compensation)
    for q, qd, _ in _states(arm, n=3):
        t = arm.terms(q, qd)
        out = law.compute("hold", q, qd, t.pose, t.J @ qd, np.zeros(3))
        np.testing.assert_allclose(out.effort, t.g, rtol=1e-12, atol=1e-7)
        fb = law.compute("none", q, qd, t.pose + 0.01, np.zeros(3), np.zeros(3)).effort_fb
        held = law.compute("hold", q, qd, t.pose + 0.01, np.zeros(3), np.zeros(3))
        np.testing.assert_allclose(held.effort, t.g + fb, rtol=1e-12, atol=1e-7)


def test_none_feedforward_depends_on_position_only(arm):
    law = _law(arm, gravity_compensation=True)
    q = np.radians([10.0, -60.0, -70.0])
    a = law.compute("none", q, np.zeros(3), arm.tip_pose(q), np.zeros(3), np.zeros(3))
    b = law.compute(
        "none", q, np.array([0.5, -0.5, 1.0]), arm.tip_pose(q), np.zeros(3), np.zeros(3)
    )
    np.testing.assert_array_equal(a.effort_ff, b.effort_ff)


def test_cached_adds_the_given_feedforward(arm):
    law = _law(arm)
    for q, qd, rng in _states(arm):
        t = arm.terms(q, qd)
        x_d = t.pose + rng.normal(0.0, 0.01, 3)
        xd_d = rng.normal(0.0, 0.05, 3)
        ff = rng.normal(0.0, 1000.0, 3)
        cached = law.compute("cached", q, qd, x_d, xd_d, np.zeros(3), effort_ff=ff)
        fb_only = law.compute("none", q, qd, x_d, xd_d, np.zeros(3))
        assert not np.array_equal(fb_only.effort_fb, np.zeros(3))
        np.testing.assert_allclose(cached.effort_ff, ff, rtol=0)
        np.testing.assert_allclose(cached.effort_fb, fb_only.effort_fb, rtol=1e-15)
        np.testing.assert_allclose(cached.effort, ff + fb_only.effort_fb, rtol=1e-12)
    # no model compensation sneaks in: zero error, zero ff -> zero torque
    q = np.radians([10.0, -60.0, -70.0])
    qd = np.array([0.3, -0.2, 0.4])
    t = arm.terms(q, qd)
    out = law.compute("cached", q, qd, t.pose, t.J @ qd, np.ones(3), effort_ff=np.zeros(3))
    np.testing.assert_allclose(out.effort, 0.0, atol=1e-7)
    with pytest.raises(ValueError, match="effort_ff"):
        law.compute("cached", q, qd, t.pose, np.zeros(3), np.zeros(3))


def test_feedback_part_is_JT_lambda_pd(arm):
    law = _law(arm)
    for q, qd, rng in _states(arm):
        t = arm.terms(q, qd)
        x_d = t.pose + rng.normal(0.0, 0.02, 3)
        xd_d = rng.normal(0.0, 0.1, 3)
        out = law.compute("none", q, qd, x_d, xd_d, np.zeros(3))
        Ji = np.linalg.inv(t.J)
        Lam = Ji.T @ (t.M + np.diag(I_A)) @ Ji
        e = x_d - t.pose
        ed = xd_d - t.J @ qd
        expected = t.J.T @ Lam @ (law.kp * e + law.kd * ed)
        np.testing.assert_allclose(out.effort_fb, expected, rtol=1e-9, atol=1e-7)
        # compiled closed form vs pinocchio's terms: equal to rounding (tests/test_fast_paths.py)
        np.testing.assert_allclose(out.error, e, atol=1e-12)
        np.testing.assert_allclose(out.velocity, t.J @ qd, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(out.pose, t.pose, rtol=1e-14, atol=1e-14)
        # same feedback in every mode
        on = law.compute("online", q, qd, x_d, xd_d, np.zeros(3))
        np.testing.assert_allclose(on.effort_fb, expected, rtol=1e-9, atol=1e-7)


def test_feedback_can_be_switched_off(arm):
    law = _law(arm, feedback=False)
    q = np.radians([10.0, -60.0, -70.0])
    out = law.compute(
        "cached",
        q,
        np.zeros(3),
        arm.tip_pose(q) + 0.1,
        np.ones(3),
        np.zeros(3),
        effort_ff=np.array([1.0, 2.0, 3.0]),
    )
    np.testing.assert_array_equal(out.effort_fb, np.zeros(3))
    np.testing.assert_allclose(out.effort, [1.0, 2.0, 3.0])


def test_theta_error_wraps(arm):
    law = _law(arm)
    q = np.radians([10.0, -60.0, -170.0])
    pose = arm.tip_pose(q)
    for k in (-2, -1, 1, 3):
        x_d = pose + np.array([0.0, 0.0, 0.01 + 2 * math.pi * k])
        out = law.compute("none", q, np.zeros(3), x_d, np.zeros(3), np.zeros(3))
        assert out.error[2] == pytest.approx(0.01, abs=1e-9)
        ref = law.compute(
            "none", q, np.zeros(3), pose + np.array([0.0, 0.0, 0.01]), np.zeros(3), np.zeros(3)
        )
        np.testing.assert_allclose(out.effort, ref.effort, rtol=1e-8, atol=1e-6)
    # across +-pi: desired +179 deg, actual -179 deg -> error -2 deg, not +358 deg
    q2 = np.radians([0.0, -90.0, 0.0])
    q2[2] = math.radians(-179.0) - q2[0] - q2[1]
    x_d = arm.tip_pose(q2)
    x_d[2] = math.radians(179.0)
    out = law.compute("none", q2, np.zeros(3), x_d, np.zeros(3), np.zeros(3))
    assert out.error[2] == pytest.approx(math.radians(-2.0), abs=1e-9)


def test_output_saturates_and_counts(arm):
    emax = np.array([100.0, 50.0, 10.0])
    law = _law(arm, emax=emax)
    q = np.radians([10.0, -60.0, -70.0])
    out = law.compute(
        "none",
        q,
        np.zeros(3),
        arm.tip_pose(q) + np.array([0.5, 0.5, 0.5]),
        np.zeros(3),
        np.zeros(3),
    )
    assert np.all(np.abs(out.effort) <= emax)
    assert law.saturations == 1
    # the unsaturated parts are reported as computed
    assert np.any(np.abs(out.effort_ff + out.effort_fb) > emax)


def test_unknown_mode_rejected(arm):
    law = _law(arm)
    q = np.radians([10.0, -60.0, -70.0])
    with pytest.raises(ValueError, match="unknown compensation mode"):
        law.compute("bogus", q, np.zeros(3), arm.tip_pose(q), np.zeros(3), np.zeros(3))


def test_compute_does_not_modify_its_inputs(arm):
    law = _law(arm)
    q = np.radians([10.0, -60.0, -70.0])
    qd = np.array([0.1, 0.2, 0.3])
    x_d = arm.tip_pose(q) + np.array([0.0, 0.0, 7.0])
    xd_d, xdd_d = np.zeros(3), np.zeros(3)
    copies = [a.copy() for a in (q, qd, x_d, xd_d, xdd_d)]
    law.compute("online", q, qd, x_d, xd_d, xdd_d)
    for a, c in zip((q, qd, x_d, xd_d, xdd_d), copies, strict=True):
        np.testing.assert_array_equal(a, c)
