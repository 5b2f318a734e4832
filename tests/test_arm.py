"""ArmModel (pinocchio from the generated URDF) against finite differences and an independent
closed-form derivation of the planar 3-link arm's rigid-body terms.

The closed form below is written from scratch here (it does not use the project's kinematics
or pinocchio): link ``i`` has absolute angle ``phi_i = q_1 + ... + q_i``, its frame origin at
the previous pin, its centre of mass at ``(cx_i, cy_i)`` in the link frame (``cx`` along the
link, ``cy`` perpendicular to it), mass ``m_i`` and inertia ``I_i`` about the z axis through the
centre of mass. Then ``M = sum_i m_i Jc_i^T Jc_i + I_i w_i^T w_i``, ``g = dV/dq`` with
``V = sum_i m_i g0 y_ci``, and ``v = C(q, qd) qd`` from the Christoffel symbols of ``M``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from excavator_control.core.arm import ArmModel, ArmParams, load_arm_params, urdf_from_params
from excavator_control.core.kinematics import PlanarArmKinematics

N_STATES = 25


@pytest.fixture(scope="module")
def params(repo_root) -> ArmParams:
    return load_arm_params(repo_root / "config" / "machine.yaml")


@pytest.fixture(scope="module")
def model(params) -> ArmModel:
    return ArmModel(params)


def _states(params: ArmParams, n: int = N_STATES, seed: int = 7):
    """Random (q, qd) inside the joint limits (1 deg margin), |qd| up to 1.5 rad/s."""
    rng = np.random.default_rng(seed)
    margin = math.radians(1.0)
    lo, hi = params.lower_rad + margin, params.upper_rad - margin
    for _ in range(n):
        yield rng.uniform(lo, hi), rng.uniform(-1.5, 1.5, 3)


# ----------------------------------------------------------------------------- closed form
def _com_jacobian(p: ArmParams, q: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
    """(position of the centre of mass of link i (2,), its Jacobian d p / d q (2, 3))."""
    phi = np.cumsum(q)
    L = p.link_length_m
    cx, cy = p.link_com_m[i]
    pos = np.zeros(2)
    jac = np.zeros((2, 3))
    for j in range(i):  # the pins before link i
        pos += L[j] * np.array([math.cos(phi[j]), math.sin(phi[j])])
        d = L[j] * np.array([-math.sin(phi[j]), math.cos(phi[j])])
        jac[:, : j + 1] += d[:, None]
    c, sn = math.cos(phi[i]), math.sin(phi[i])
    rc = np.array([c * cx - sn * cy, sn * cx + c * cy])  # R(phi_i) (cx, cy)
    pos += rc
    jac[:, : i + 1] += np.array([-rc[1], rc[0]])[:, None]  # d R(phi) c / d phi
    return pos, jac


def closed_form_M(p: ArmParams, q: np.ndarray) -> np.ndarray:
    M = np.zeros((3, 3))
    for i in range(3):
        m = p.link_mass_kg[i] * p.mass_scale
        izz = p.link_inertia_com_kgm2[i] * p.mass_scale
        _, jc = _com_jacobian(p, q, i)
        w = np.zeros(3)
        w[: i + 1] = 1.0  # link i turns with q_1 + ... + q_i
        M += m * jc.T @ jc + izz * np.outer(w, w)
    return M


def closed_form_g(p: ArmParams, q: np.ndarray) -> np.ndarray:
    g = np.zeros(3)
    for i in range(3):
        m = p.link_mass_kg[i] * p.mass_scale
        _, jc = _com_jacobian(p, q, i)
        g += m * p.gravity_m_s2 * jc[1]  # d(m g0 y_c)/dq
    return g


def closed_form_potential(p: ArmParams, q: np.ndarray) -> float:
    return sum(
        p.link_mass_kg[i] * p.mass_scale * p.gravity_m_s2 * _com_jacobian(p, q, i)[0][1]
        for i in range(3)
    )


def closed_form_v(p: ArmParams, q: np.ndarray, qd: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """C(q, qd) qd via Christoffel symbols of closed_form_M (central differences of M)."""
    dM = np.zeros((3, 3, 3))  # dM[k] = dM/dq_k
    for k in range(3):
        e = np.zeros(3)
        e[k] = eps
        dM[k] = (closed_form_M(p, q + e) - closed_form_M(p, q - e)) / (2 * eps)
    v = np.zeros(3)
    for i in range(3):
        for j in range(3):
            for k in range(3):
                c_ijk = 0.5 * (dM[k][i, j] + dM[j][i, k] - dM[i][j, k])
                v[i] += c_ijk * qd[j] * qd[k]
    return v


# ----------------------------------------------------------------------------- kinematics
def test_tip_pose_and_jacobian_equal_closed_form_kinematics(params, model):
    kin = PlanarArmKinematics(
        tuple(params.link_length_m), tuple(params.lower_rad), tuple(params.upper_rad)
    )
    for q, qd in _states(params):
        t = model.terms(q, qd)
        np.testing.assert_allclose(model.tip_pose(q), kin.fk(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(t.pose, kin.fk(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(t.J, kin.jacobian(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(t.jdot_qdot, kin.jacobian_dot_qdot(q, qd), rtol=0, atol=1e-11)


def test_jacobian_matches_finite_differences_of_tip_pose(params, model):
    eps = 1e-6
    for q, qd in _states(params):
        J_fd = np.zeros((3, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = eps
            J_fd[:, k] = (model.tip_pose(q + e) - model.tip_pose(q - e)) / (2 * eps)
        J = model.terms(q, qd).J
        np.testing.assert_allclose(J, J_fd, rtol=0, atol=1e-8)


def test_jdot_qdot_matches_finite_differences(params, model):
    """J̇q̇ = d/dt (J(q(t)) q̇) at q̇ fixed = d²/ds² x(q + s q̇) at s = 0 (q̈ = 0)."""
    eps = 1e-4
    for q, qd in _states(params):
        jdqd = model.terms(q, qd).jdot_qdot
        # 1) central difference of J along q̇
        Jp = model.terms(q + eps * qd, qd).J
        Jm = model.terms(q - eps * qd, qd).J
        np.testing.assert_allclose(jdqd, (Jp - Jm) @ qd / (2 * eps), rtol=0, atol=1e-6)
        # 2) second difference of the tip pose along q̇
        x0, xp, xm = (model.tip_pose(q + s * qd) for s in (0.0, eps, -eps))
        np.testing.assert_allclose(jdqd, (xp - 2 * x0 + xm) / eps**2, rtol=0, atol=1e-5)


def test_tip_velocity_is_jacobian_times_qdot(params, model):
    h = 1e-6
    for q, qd in _states(params, n=5):
        xdot_fd = (model.tip_pose(q + h * qd) - model.tip_pose(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(model.terms(q, qd).J @ qd, xdot_fd, rtol=0, atol=1e-8)


# ----------------------------------------------------------------------------- dynamics
def test_mass_matrix_symmetric_positive_definite(params, model):
    for q, qd in _states(params, n=50):
        M = model.terms(q, qd).M
        assert np.array_equal(M, M.T)
        eig = np.linalg.eigvalsh(M)
        assert eig.min() > 0.0, f"M not positive definite at q = {q}: eigenvalues {eig}"
        np.testing.assert_array_equal(model.mass_matrix(q), M)


def test_mass_matrix_equals_closed_form(params, model):
    for q, qd in _states(params):
        M_cf = closed_form_M(params, q)
        np.testing.assert_allclose(model.terms(q, qd).M, M_cf, rtol=1e-12, atol=1e-9)


def test_perpendicular_com_offset_matters(params):
    """The closed form is sensitive to cy, so the comparison above really checks it."""
    q = np.radians([10.0, -60.0, -80.0])
    flat = ArmParams(
        **{**params.__dict__, "link_com_m": tuple((cx, 0.0) for cx, _ in params.link_com_m)}
    )
    assert np.abs(closed_form_M(flat, q) - closed_form_M(params, q)).max() > 1.0
    np.testing.assert_allclose(
        ArmModel(flat).mass_matrix(q), closed_form_M(flat, q), rtol=1e-12, atol=1e-9
    )


def test_gravity_equals_closed_form(params, model):
    for q, qd in _states(params):
        g_cf = closed_form_g(params, q)
        t = model.terms(q, qd)
        np.testing.assert_allclose(t.g, g_cf, rtol=1e-12, atol=1e-8)
        np.testing.assert_allclose(model.gravity(q), g_cf, rtol=1e-12, atol=1e-8)


def test_gravity_is_gradient_of_potential(params, model):
    eps = 1e-6
    for q, _ in _states(params, n=5):
        g_fd = np.array(
            [
                (closed_form_potential(params, q + e) - closed_form_potential(params, q - e))
                / (2 * eps)
                for e in np.eye(3) * eps
            ]
        )
        np.testing.assert_allclose(model.gravity(q), g_fd, rtol=1e-7, atol=1e-5)


def test_coriolis_equals_christoffel_closed_form(params, model):
    for q, qd in _states(params):
        t = model.terms(q, qd)
        v_cf = closed_form_v(params, q, qd)
        np.testing.assert_allclose(t.v, v_cf, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(model.bias(q, qd), v_cf + t.g, rtol=1e-6, atol=1e-6)
        M, b = model.dynamics_terms(q, qd)
        np.testing.assert_array_equal(M, t.M)
        np.testing.assert_allclose(b, t.v + t.g, rtol=1e-12, atol=1e-9)


def test_coriolis_quadratic_in_velocity_and_zero_at_rest(params, model):
    q = np.radians([20.0, -70.0, -40.0])
    qd = np.array([0.3, -0.4, 0.8])
    np.testing.assert_allclose(model.terms(q, np.zeros(3)).v, 0.0, atol=1e-9)
    np.testing.assert_allclose(
        model.terms(q, 2 * qd).v, 4 * model.terms(q, qd).v, rtol=1e-10, atol=1e-9
    )


def test_power_identity_qdot_Mdot_minus_2C(params, model):
    """Skew symmetry of Ṁ - 2C implies q̇ᵀ Ṁ q̇ = 2 q̇ᵀ v(q, q̇)."""
    h = 1e-6
    for q, qd in _states(params, n=10):
        Mdot = (model.mass_matrix(q + h * qd) - model.mass_matrix(q - h * qd)) / (2 * h)
        v = model.terms(q, qd).v
        assert qd @ Mdot @ qd == pytest.approx(2 * qd @ v, rel=1e-6, abs=1e-6)


def test_mass_scale_scales_every_term(params):
    q = np.radians([5.0, -50.0, -90.0])
    qd = np.array([0.2, 0.1, -0.3])
    a = ArmModel(params).terms(q, qd)
    b = ArmModel(params.scaled(1.5)).terms(q, qd)
    np.testing.assert_allclose(b.M, 1.5 * a.M, rtol=1e-12)
    np.testing.assert_allclose(b.g, 1.5 * a.g, rtol=1e-12)
    np.testing.assert_allclose(b.v, 1.5 * a.v, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(b.J, a.J)


# ----------------------------------------------------------------------------- task space
def test_task_space_terms_eqs_5_to_7(params, model):
    I_a = np.diag([40.0, 4.0, 0.3])
    for q, qd in _states(params):
        t = model.terms(q, qd)
        Ji = np.linalg.inv(t.J)
        np.testing.assert_allclose(t.J_inv, Ji, rtol=1e-12, atol=1e-12)
        Mx, vx, gx = t.task_space()
        np.testing.assert_allclose(Mx, Ji.T @ t.M @ Ji, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(Mx, Mx.T, rtol=1e-10, atol=1e-8)
        assert np.linalg.eigvalsh(0.5 * (Mx + Mx.T)).min() > 0
        np.testing.assert_allclose(vx, Ji.T @ t.v - Mx @ t.jdot_qdot, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(gx, Ji.T @ t.g, rtol=1e-10, atol=1e-8)
        # inverse relations: J^T M_x J = M, J^T g_x = g, J^T (v_x + M_x J̇q̇) = v
        np.testing.assert_allclose(t.J.T @ Mx @ t.J, t.M, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(t.J.T @ gx, t.g, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(t.J.T @ (vx + Mx @ t.jdot_qdot), t.v, rtol=1e-9, atol=1e-7)
        Mx2, _, _ = t.task_space(t.M + I_a)
        np.testing.assert_allclose(Mx2, Ji.T @ (t.M + I_a) @ Ji, rtol=1e-10, atol=1e-9)


def test_task_space_dynamics_reproduce_joint_dynamics(params, model):
    """For any joint torque τ = Jᵀ F: M_x ẍ + v_x + g_x = F, with ẍ = J q̈ + J̇q̇ and q̈ from
    M q̈ + v + g = τ."""
    rng = np.random.default_rng(3)
    for q, qd in _states(params, n=10):
        t = model.terms(q, qd)
        tau = rng.normal(0.0, 500.0, 3)
        qdd = np.linalg.solve(t.M, tau - t.v - t.g)
        xdd = t.J @ qdd + t.jdot_qdot
        Mx, vx, gx = t.task_space()
        F = np.linalg.solve(t.J.T, tau)
        np.testing.assert_allclose(Mx @ xdd + vx + gx, F, rtol=1e-8, atol=1e-6)


def test_kinetic_energy_is_half_qdMqd(params, model):
    import pinocchio as pin

    for q, qd in _states(params, n=5):
        ke = pin.computeKineticEnergy(model.model, model.data, q, qd)
        assert ke == pytest.approx(0.5 * qd @ closed_form_M(params, q) @ qd, rel=1e-12)


def test_urdf_text_is_parsed_with_the_configured_inertial_parameters(params, model):
    urdf = urdf_from_params(params)
    assert urdf == model.urdf
    for i, name in enumerate(params.joint_names):
        assert f'<joint name="{name}" type="revolute">' in urdf
        inert = model.model.inertias[i + 1]
        assert inert.mass == pytest.approx(params.link_mass_kg[i])
        np.testing.assert_allclose(inert.lever[:2], params.link_com_m[i], rtol=0, atol=1e-15)
        assert inert.inertia[2, 2] == pytest.approx(params.link_inertia_com_kgm2[i])
    lim_lo = model.model.lowerPositionLimit
    np.testing.assert_allclose(lim_lo, params.lower_rad, atol=1e-15)
    np.testing.assert_allclose(model.model.upperPositionLimit, params.upper_rad, atol=1e-15)
