"""Friction models: LuGre steady state = Stribeck curve, smoothness at zero velocity, the
cylinder model (eq. 10) opposes motion in both directions, viscous is linear."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from excavator_control.core.friction import (
    CylinderFrictionParams,
    FrictionParams,
    friction_torque,
    lugre_update,
    stribeck_curve,
)

# Levels of the order of the default plant's (joint-equivalent, N m); not read from the YAML so
# that retuning the plant does not change what these tests check.
BASE = FrictionParams(
    model="lugre",
    viscous_nm_s_rad=(1000.0, 300.0, 60.0),
    coulomb_nm=(120.0, 90.0, 25.0),
    static_nm=(170.0, 130.0, 35.0),
    stribeck_velocity_rad_s=(0.02, 0.03, 0.05),
    smoothing_velocity_rad_s=(1e-3, 2e-3, 1e-3),
    lugre_sigma0_nm_rad=(5e5, 3e5, 5e4),
    lugre_sigma1_nm_s_rad=(400.0, 300.0, 80.0),
)

VELOCITIES = np.concatenate([-np.logspace(-4, 0.5, 25), np.logspace(-4, 0.5, 25)])


def _converge_lugre(p: FrictionParams, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = np.zeros(3)
    zdot = np.zeros(3)
    for _ in range(400):  # dt = 5 s: the exact update is stable for any step and stiffness
        z_new, zdot = lugre_update(z, v, p, 5.0)
        if np.array_equal(z_new, z):
            break
        z = z_new
    return z, zdot


def test_lugre_steady_state_equals_stribeck_curve():
    p = BASE
    b = np.asarray(p.viscous_nm_s_rad)
    for vel in VELOCITIES:
        v = np.full(3, vel)
        z, zdot = _converge_lugre(p, v)
        np.testing.assert_allclose(zdot, 0.0, atol=1e-12)
        tau = friction_torque(v, p, z=z, zdot=zdot)
        expected = stribeck_curve(v, p) * np.sign(v) + b * v
        np.testing.assert_allclose(tau, expected, rtol=1e-9, atol=1e-9)
        # the bristle deflection itself: z_ss = g(v) sign(v) / sigma0
        np.testing.assert_allclose(
            z, stribeck_curve(v, p) * np.sign(v) / np.asarray(p.lugre_sigma0_nm_rad), rtol=1e-9
        )


def test_lugre_steady_state_by_many_small_steps():
    """Iterating with a small step reaches the same steady state (no dependence on dt)."""
    p = BASE
    v = np.array([0.05, -0.01, 0.3])
    z = np.zeros(3)
    for _ in range(20000):
        z, zdot = lugre_update(z, v, p, 1e-4)
    tau = friction_torque(v, p, z=z, zdot=zdot)
    np.testing.assert_allclose(
        tau, stribeck_curve(v, p) * np.sign(v) + np.asarray(p.viscous_nm_s_rad) * v, rtol=1e-6
    )


def test_lugre_update_is_the_exact_solution_of_its_ode():
    """Compare one large step with a fine RK4 integration of dz/dt = v - sigma0 |v| z / g(v)."""
    p = BASE
    v = np.array([0.002, -0.004, 0.01])
    z0 = np.array([1e-4, 2e-4, -3e-4])
    dt = 5e-3
    z1, zdot = lugre_update(z0, v, p, dt)
    s0, g = np.asarray(p.lugre_sigma0_nm_rad), stribeck_curve(v, p)

    def f(z):
        return v - s0 * np.abs(v) * z / g

    z, n = z0.copy(), 20000
    h = dt / n
    for _ in range(n):
        k1 = f(z)
        k2 = f(z + 0.5 * h * k1)
        k3 = f(z + 0.5 * h * k2)
        k4 = f(z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(z1, z, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(zdot, (z1 - z0) / dt, rtol=1e-12)


def test_lugre_at_zero_velocity_keeps_the_bristles():
    z0 = np.array([1e-4, -2e-4, 3e-5])
    z1, zdot = lugre_update(z0, np.zeros(3), BASE, 1e-3)
    np.testing.assert_array_equal(z1, z0)
    np.testing.assert_array_equal(zdot, np.zeros(3))
    # presliding: the held deflection gives a static torque sigma0 z (below break-away)
    tau = friction_torque(np.zeros(3), BASE, z=z1, zdot=zdot)
    np.testing.assert_allclose(tau, np.asarray(BASE.lugre_sigma0_nm_rad) * z0)


def test_lugre_needs_its_state():
    with pytest.raises(ValueError, match="bristle"):
        friction_torque(np.zeros(3), BASE)


def test_stribeck_curve_levels():
    p = BASE
    np.testing.assert_allclose(stribeck_curve(np.zeros(3), p), p.static_nm)
    np.testing.assert_allclose(stribeck_curve(np.full(3, 10.0), p), p.coulomb_nm, rtol=1e-12)
    # even in v, decreasing from Fs to Fc
    v = np.linspace(0.0, 0.5, 200)
    for j in range(3):
        gj = np.array([stribeck_curve(np.full(3, x), p)[j] for x in v])
        assert np.all(np.diff(gj) <= 1e-12)
        np.testing.assert_allclose(gj, [stribeck_curve(np.full(3, -x), p)[j] for x in v])


def test_stribeck_model_is_smooth_through_zero():
    p = replace(BASE, model="stribeck")
    eps = np.asarray(p.smoothing_velocity_rad_s)
    b = np.asarray(p.viscous_nm_s_rad)
    fs = np.asarray(p.static_nm)
    np.testing.assert_array_equal(friction_torque(np.zeros(3), p), np.zeros(3))
    # continuous: tiny velocities give tiny torques (no Coulomb jump)
    for dv in (1e-9, 1e-7):
        tp = friction_torque(np.full(3, dv), p)
        tm = friction_torque(np.full(3, -dv), p)
        np.testing.assert_allclose(tp, -tm, rtol=1e-12)
        assert np.all(np.abs(tp - tm) < 2 * (fs / eps + b) * dv * 1.001)
    # finite slope at 0: d tau / dv = Fs / v_eps + b
    h = 1e-8
    slope = (friction_torque(np.full(3, h), p) - friction_torque(np.full(3, -h), p)) / (2 * h)
    np.testing.assert_allclose(slope, fs / eps + b, rtol=1e-6)
    # no jump anywhere on a fine grid: increments bounded by max slope x grid step
    v = np.linspace(-0.02, 0.02, 40001)
    tau = np.array([friction_torque(np.full(3, x), p) for x in v])
    dv = v[1] - v[0]
    assert np.all(np.abs(np.diff(tau, axis=0)) <= (fs / eps + b) * dv * 1.01)
    # odd, and opposing motion (same sign as v)
    np.testing.assert_allclose(tau, -tau[::-1], rtol=1e-12, atol=1e-12)
    assert np.all(np.sign(tau[v != 0]) == np.sign(v[v != 0])[:, None])


def test_stribeck_model_far_from_zero_is_coulomb_plus_viscous():
    p = replace(BASE, model="stribeck")
    v = np.array([1.0, -2.0, 3.0])
    np.testing.assert_allclose(
        friction_torque(v, p),
        np.sign(v) * np.asarray(p.coulomb_nm) + np.asarray(p.viscous_nm_s_rad) * v,
        rtol=1e-12,
    )


def test_viscous_is_linear():
    p = FrictionParams(model="viscous", viscous_nm_s_rad=(11540.0, 1000.0, 67.5))
    rng = np.random.default_rng(0)
    for _ in range(10):
        v1, v2 = rng.normal(size=3), rng.normal(size=3)
        a, c = rng.normal(size=2)
        np.testing.assert_allclose(
            friction_torque(a * v1 + c * v2, p),
            a * friction_torque(v1, p) + c * friction_torque(v2, p),
            rtol=1e-12,
            atol=1e-9,
        )
    np.testing.assert_array_equal(friction_torque(np.ones(3), p), np.asarray(p.viscous_nm_s_rad))
    np.testing.assert_array_equal(
        friction_torque(np.ones(3), p, include_viscous=False), np.zeros(3)
    )


def test_include_viscous_false_leaves_out_only_b_v():
    v = np.array([0.1, -0.05, 0.5])
    b = np.asarray(BASE.viscous_nm_s_rad)
    for m in ("stribeck", "lugre"):
        p = replace(BASE, model=m)
        kw = {"z": np.full(3, 1e-5), "zdot": np.full(3, 1e-3)} if m == "lugre" else {}
        np.testing.assert_allclose(
            friction_torque(v, p, **kw) - friction_torque(v, p, include_viscous=False, **kw),
            b * v,
            rtol=1e-12,
        )


# ----------------------------------------------------------------------------- cylinder
def _cylinder(asymmetric: bool = True) -> FrictionParams:
    k = 3.0 if asymmetric else 1.0
    c = CylinderFrictionParams(
        moment_arm_m=(0.21, 0.19, 0.09),
        x1_extend_n=(500.0, 400.0, 300.0),
        x2_extend_s_m=(20.0, 20.0, 30.0),
        x3_extend_m2=(2e-5, 1e-5, 1e-5),
        x4_extend_m2=(1e-5, 1e-5, 5e-6),
        x5_extend_n_s_m=(2e4, 1.5e4, 1e4),
        x1_retract_n=(500.0 * k, 400.0 * k, 300.0 * k),
        x2_retract_s_m=(20.0, 25.0, 30.0),
        x3_retract_m2=(2e-5 * k, 1e-5 * k, 1e-5 * k),
        x4_retract_m2=(1e-5 * k, 1e-5, 5e-6 * k),
        x5_retract_n_s_m=(3e4, 1.5e4 * k, 1e4),
    )
    return FrictionParams(model="cylinder", smoothing_velocity_rad_s=(1e-3, 1e-3, 1e-3), cylinder=c)


@pytest.mark.parametrize("asymmetric", [False, True])
def test_cylinder_model_opposes_motion_in_both_directions(asymmetric):
    """tau has the sign of v (it is subtracted in the equations of motion) for every velocity,
    including those inside the smoothing band, and is zero at rest: friction never drives."""
    p = _cylinder(asymmetric)
    rng = np.random.default_rng(1)
    vs = np.concatenate([-np.logspace(-6, 0, 40), np.logspace(-6, 0, 40)])
    for _ in range(20):
        p_a = rng.uniform(0.5e6, 18e6, 3)
        p_b = rng.uniform(0.5e6, 18e6, 3)
        np.testing.assert_allclose(
            friction_torque(np.zeros(3), p, p_a=p_a, p_b=p_b), 0.0, atol=1e-12
        )
        for v in vs:
            tau = friction_torque(np.full(3, v), p, p_a=p_a, p_b=p_b)
            assert np.all(tau * v > 0), f"v = {v}: tau = {tau} does not oppose motion"


def test_cylinder_model_levels_per_direction_far_from_zero():
    """|v| >> v_eps: eq. 10 with the direction's own parameters, tau = r F."""
    p = _cylinder(True)
    c = p.cylinder
    r = np.asarray(c.moment_arm_m)
    p_a, p_b = np.array([9e6, 5e6, 2e6]), np.array([1e6, 4e6, 6e6])
    dp = np.abs(p_a - p_b)
    for v, d in ((0.5, "extend"), (-0.5, "retract")):
        vc = r * v
        x = [
            np.asarray(getattr(c, f"x{i}_{d}_" + u))
            for i, u in ((1, "n"), (2, "s_m"), (3, "m2"), (4, "m2"), (5, "n_s_m"))
        ]
        level = x[0] * np.exp(-x[1] * np.abs(vc)) + x[2] * dp + x[3] * p_b
        expected = r * (np.sign(v) * level + x[4] * vc)
        tau = friction_torque(np.full(3, v), p, p_a=p_a, p_b=p_b)
        np.testing.assert_allclose(tau, expected, rtol=1e-9)


def test_cylinder_model_is_continuous_through_zero():
    p = _cylinder(True)
    p_a, p_b = np.full(3, 8e6), np.full(3, 3e6)
    v = np.linspace(-5e-3, 5e-3, 20001)
    tau = np.array([friction_torque(np.full(3, x), p, p_a=p_a, p_b=p_b) for x in v])
    jumps = np.abs(np.diff(tau, axis=0)).max(axis=0)
    scale = np.abs(tau).max(axis=0)
    assert np.all(jumps < 0.01 * scale)


def test_cylinder_needs_pressures_and_params():
    p = _cylinder()
    with pytest.raises(ValueError, match="pressures"):
        friction_torque(np.zeros(3), p)
    with pytest.raises(ValueError, match="cylinder"):
        FrictionParams(model="cylinder")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"model": "coulomb"}, "unknown friction model"),
        ({"viscous_nm_s_rad": (1.0, -1.0, 0.0)}, "viscous_nm_s_rad"),
        ({"viscous_nm_s_rad": (1.0, 1.0)}, "expected 3"),
        ({"model": "lugre", "coulomb_nm": (0.0, 1.0, 1.0), "static_nm": (1.0, 1.0, 1.0)}, "Fc > 0"),
        (
            {"model": "stribeck", "coulomb_nm": (2.0, 1.0, 1.0), "static_nm": (1.0, 1.0, 1.0)},
            "static_nm",
        ),
        ({"stribeck_velocity_rad_s": (0.0, 1.0, 1.0)}, "stribeck_velocity_rad_s"),
    ],
)
def test_friction_params_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FrictionParams(**kwargs)


def test_scaled_viscous():
    p = BASE.scaled_viscous(1.1)
    np.testing.assert_allclose(p.viscous_nm_s_rad, np.asarray(BASE.viscous_nm_s_rad) * 1.1)
    assert p.coulomb_nm == BASE.coulomb_nm
