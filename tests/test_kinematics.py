"""Planar arm kinematics: FK/IK round trips, Jacobians against finite differences, limits."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from excavator_control.core.errors import JointLimitError, KinematicsError, UnreachableError
from excavator_control.core.kinematics import (
    DEFAULT_LENGTHS_M,
    PlanarArmKinematics,
    angle_difference,
    task_error,
    wrap_angle,
)

KIN = PlanarArmKinematics.default()
DEG = math.pi / 180.0

# machine_parameters.md section 3: pose (x m, y m, theta deg) -> joints (deg), elbow down.
TABLE = [
    ((2.20, -0.30, -90.0), (16.4, -39.4, -67.0)),
    ((2.05, -0.75, -100.0), (6.8, -47.5, -59.3)),
    ((1.60, -0.85, -120.0), (9.3, -77.3, -52.0)),
    ((1.35, -0.60, -150.0), (13.8, -87.2, -76.6)),
    ((1.30, -0.20, -160.0), (25.7, -92.2, -93.5)),
]


def _pose(x: float, y: float, theta_deg: float) -> np.ndarray:
    return np.array([x, y, theta_deg * DEG])


def _joint_grid(lower: np.ndarray, upper: np.ndarray, n: int = 9) -> np.ndarray:
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(lower, upper, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def test_default_parameters() -> None:
    assert KIN.lengths_m == DEFAULT_LENGTHS_M
    assert KIN.joint_names == ("boom", "arm", "bucket")
    np.testing.assert_allclose(np.degrees(KIN.lower), [-27.1, -148.1, -164.2])
    np.testing.assert_allclose(np.degrees(KIN.upper), [62.6, -29.2, 44.9])


def test_fk_known_values() -> None:
    l1, l2, l3 = DEFAULT_LENGTHS_M
    np.testing.assert_allclose(KIN.fk([0.0, 0.0, 0.0]), [l1 + l2 + l3, 0.0, 0.0], atol=1e-15)
    # boom up, arm down, bucket down: (0, L1) + (L2, 0) + (0, -L3)
    q = [math.pi / 2, -math.pi / 2, -math.pi / 2]
    np.testing.assert_allclose(KIN.fk(q), [l2, l1 - l3, -math.pi / 2], atol=1e-15)


def test_fk_theta_is_unwrapped_sum() -> None:
    q = np.array([-0.4, -2.5, -2.8])
    assert KIN.fk(q)[2] == pytest.approx(q.sum())


def test_fk_vectorised_matches_single() -> None:
    qs = _joint_grid(KIN.lower, KIN.upper, 4)
    batch = KIN.fk(qs)
    assert batch.shape == qs.shape
    for q, x in zip(qs[::7], batch[::7], strict=True):
        np.testing.assert_allclose(KIN.fk(q), x)


def test_joint_positions_end_at_tip() -> None:
    q = np.array([0.3, -1.0, -0.7])
    pts = KIN.joint_positions(q)
    assert pts.shape == (4, 2)
    np.testing.assert_allclose(pts[0], [0.0, 0.0])
    np.testing.assert_allclose(pts[-1], KIN.fk(q)[:2])
    np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), DEFAULT_LENGTHS_M)


@pytest.mark.parametrize(("pose", "joints_deg"), TABLE)
def test_ik_reproduces_reference_table(pose, joints_deg) -> None:
    q = KIN.ik(_pose(*pose), elbow="down")
    np.testing.assert_allclose(np.degrees(q), joints_deg, atol=0.1)
    assert q[1] < 0.0
    assert KIN.within_limits(q)


def test_ik_fk_round_trip_over_workspace_elbow_down() -> None:
    qs = _joint_grid(KIN.lower, KIN.upper, 11)
    xs = KIN.fk(qs)
    q_back = KIN.ik_many(xs, elbow="down")
    np.testing.assert_allclose(q_back, qs, atol=1e-9)
    # and single-pose IK agrees with the batch
    for i in range(0, len(qs), 97):
        np.testing.assert_allclose(KIN.ik(xs[i], elbow="down"), q_back[i], atol=1e-12)


def test_ik_fk_round_trip_elbow_up() -> None:
    # beta > 0 is outside this machine's arm limits, so sample the mirrored branch directly
    lower = np.array([-1.2, 0.3, -2.5])
    upper = np.array([1.5, 2.8, 2.5])
    qs = _joint_grid(lower, upper, 9)
    xs = KIN.fk(qs)
    q_back = KIN.ik_many(xs, elbow="up")
    np.testing.assert_allclose(q_back, qs, atol=1e-9)
    assert np.all(q_back[:, 1] > 0)
    assert not KIN.within_limits(q_back[0])


def test_ik_both_elbows_reach_the_same_pose() -> None:
    x = _pose(1.9, -0.4, -120.0)
    q_down = KIN.ik(x, "down")
    q_up = KIN.ik(x, "up")
    assert q_down[1] < 0 < q_up[1]
    np.testing.assert_allclose(task_error(KIN.fk(q_down), x), 0.0, atol=1e-12)
    np.testing.assert_allclose(task_error(KIN.fk(q_up), x), 0.0, atol=1e-12)


def test_ik_wraps_angles_and_theta_modulo_two_pi() -> None:
    x = _pose(1.9, -0.4, -120.0)
    q = KIN.ik(x)
    q_shifted = KIN.ik(x + np.array([0.0, 0.0, 4 * math.pi]))
    np.testing.assert_allclose(q_shifted, q, atol=1e-12)
    assert np.all(q >= -math.pi) and np.all(q < math.pi)


def test_ik_on_workspace_boundary() -> None:
    # arm fully stretched: beta = 0 exactly reachable despite round-off
    q = np.array([0.2, 0.0, -0.5])
    np.testing.assert_allclose(KIN.ik(KIN.fk(q)), q, atol=1e-6)


@pytest.mark.parametrize(
    ("pose", "where"),
    [
        ((4.0, 0.0, 0.0), "beyond"),
        ((0.0, 0.0, 0.0), "inside"),
        ((0.4252, 0.1, 0.0), "inside"),
        ((0.0, 3.0, 1.0), "beyond"),
    ],
)
def test_ik_unreachable_raises_naming_the_pose(pose, where) -> None:
    with pytest.raises(UnreachableError) as info:
        KIN.ik(np.array(pose))
    msg = str(info.value)
    assert "unreachable" in msg and where in msg
    assert f"x={pose[0]:.4f} m" in msg
    assert isinstance(info.value, ValueError)


def test_ik_many_unreachable_names_index() -> None:
    xs = np.array([[1.9, -0.4, -2.0], [5.0, 0.0, 0.0]])
    with pytest.raises(UnreachableError, match="pose 1 "):
        KIN.ik_many(xs)


def test_ik_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="elbow"):
        KIN.ik(_pose(1.9, -0.4, -120.0), elbow="sideways")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="not finite"):
        KIN.ik(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        KIN.ik(np.zeros(2))


def test_jacobian_against_finite_differences() -> None:
    rng = np.random.default_rng(1)
    h = 1e-6
    for q in rng.uniform(KIN.lower, KIN.upper, size=(25, 3)):
        jac = KIN.jacobian(q)
        num = np.empty((3, 3))
        for j in range(3):
            dq = np.zeros(3)
            dq[j] = h
            num[:, j] = (KIN.fk(q + dq) - KIN.fk(q - dq)) / (2 * h)
        np.testing.assert_allclose(jac, num, atol=1e-8)


def test_jacobian_vectorised() -> None:
    qs = np.random.default_rng(2).uniform(KIN.lower, KIN.upper, size=(6, 3))
    jacs = KIN.jacobian(qs)
    assert jacs.shape == (6, 3, 3)
    for q, jac in zip(qs, jacs, strict=True):
        np.testing.assert_allclose(KIN.jacobian(q), jac)


def test_jacobian_dot_qdot_against_finite_differences() -> None:
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(25):
        q = rng.uniform(KIN.lower, KIN.upper)
        qd = rng.uniform(-1.0, 1.0, 3)
        # d/dt J(q(t)) qd along q(t) = q + t qd
        jdot = (KIN.jacobian(q + h * qd) - KIN.jacobian(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(KIN.jacobian_dot_qdot(q, qd), jdot @ qd, atol=1e-7)
        # second derivative of fk along the straight joint path equals J' qd when qdd = 0
        xdd = (KIN.fk(q + h * qd) - 2 * KIN.fk(q) + KIN.fk(q - h * qd)) / h**2
        np.testing.assert_allclose(KIN.jacobian_dot_qdot(q, qd), xdd, atol=2e-3)


def test_joint_velocity_and_acceleration_invert_the_task_maps() -> None:
    rng = np.random.default_rng(4)
    qs = rng.uniform(KIN.lower, KIN.upper, size=(10, 3))
    qds = rng.uniform(-0.5, 0.5, size=(10, 3))
    qdds = rng.uniform(-2.0, 2.0, size=(10, 3))
    jacs = KIN.jacobian(qs)
    xd = np.einsum("nij,nj->ni", jacs, qds)
    xdd = np.einsum("nij,nj->ni", jacs, qdds) + KIN.jacobian_dot_qdot(qs, qds)
    np.testing.assert_allclose(KIN.joint_velocity(qs, xd), qds, atol=1e-10)
    np.testing.assert_allclose(KIN.joint_acceleration(qs, qds, xdd), qdds, atol=1e-9)


def test_singular_jacobian_raises() -> None:
    with pytest.raises(KinematicsError, match="singular"):
        KIN.joint_velocity(np.array([0.2, 0.0, 0.1]), np.array([0.1, 0.0, 0.0]))


def test_within_limits_and_first_violation() -> None:
    inside = KIN.ik(_pose(2.2, -0.3, -90.0))
    assert KIN.within_limits(inside)
    qs = np.tile(inside, (5, 1))
    assert KIN.first_limit_violation(qs) is None
    qs[3, 2] = KIN.upper_rad[2] + 0.01  # bucket too far
    qs[4, 0] = KIN.lower_rad[0] - 0.01
    v = KIN.first_limit_violation(qs)
    assert v is not None
    assert (v.index, v.joint, v.joint_name) == (3, 2, "bucket")
    assert v.value_rad == pytest.approx(KIN.upper_rad[2] + 0.01)
    assert "sample 3" in v.describe() and "'bucket'" in v.describe()
    assert not KIN.within_limits(qs)
    assert KIN.within_limits(qs[3], tol_rad=0.02) is True
    # exactly on the limit is within
    assert KIN.within_limits(np.array(KIN.lower_rad))
    # NaN is a violation
    nan_q = inside.copy()
    nan_q[1] = np.nan
    v = KIN.first_limit_violation(nan_q)
    assert v is not None and v.joint_name == "arm"
    with pytest.raises(JointLimitError, match="'bucket'"):
        KIN.require_within_limits(qs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lengths_m": (1.0, 0.0, 0.5)}, r"lengths_m\[1\]"),
        ({"lengths_m": (1.0, 0.5)}, "expected 3 values"),
        ({"lower_rad": (1.5, -2.0, -2.0)}, "lower .* must be < upper"),
        ({"upper_rad": (1.0, -0.5, 3.5)}, r"within \[-pi, pi\]"),
        ({"lengths_m": (1.0, float("nan"), 0.5)}, "finite"),
        ({"joint_names": ("boom", "boom", "bucket")}, "distinct"),
    ],
)
def test_parameter_validation(kwargs, match) -> None:
    base = {
        "lengths_m": DEFAULT_LENGTHS_M,
        "lower_rad": (-0.4, -2.5, -2.8),
        "upper_rad": (1.0, -0.5, 0.7),
    }
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        PlanarArmKinematics(**base)


def test_kinematics_is_frozen_and_hashable() -> None:
    with pytest.raises(AttributeError):
        KIN.lengths_m = (1.0, 1.0, 1.0)  # type: ignore[misc]
    assert hash(KIN) == hash(PlanarArmKinematics.default())


def test_wrap_helpers() -> None:
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    np.testing.assert_allclose(wrap_angle(np.array([0.1, 2 * math.pi + 0.1])), [0.1, 0.1])
    assert angle_difference(math.radians(179), math.radians(-179)) == pytest.approx(
        math.radians(-2)
    )
    e = task_error([1.0, 2.0, math.radians(-170)], [0.5, 2.5, math.radians(170)])
    np.testing.assert_allclose(e, [0.5, -0.5, math.radians(20)], atol=1e-12)


def test_errors_pickle() -> None:
    err = pickle.loads(pickle.dumps(UnreachableError("pose unreachable")))
    assert str(err) == "pose unreachable"
