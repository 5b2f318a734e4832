"""cache_trajectory (the compensation cacher's core) on the short hold_test trajectory."""

from __future__ import annotations

import numpy as np
import pytest

from excavator_control.core.arm import ArmModel
from excavator_control.core.cacher import CacheSpec, cache_trajectory, controller_description
from excavator_control.core.kinematics import PlanarArmKinematics
from excavator_control.core.model import load_model_params
from excavator_control.core.osc import TaskGains
from excavator_control.core.trajectory import load_trajectory

RATE_HZ = 250.0
SPEC = CacheSpec(TaskGains.uniform(3.0), rate_hz=RATE_HZ, settle_s=0.5, step_s=5e-4)


@pytest.fixture(scope="module")
def model(repo_root):
    return load_model_params(repo_root / "config" / "model.yaml")


@pytest.fixture(scope="module")
def trajectory(repo_root):
    return load_trajectory(repo_root / "config" / "trajectories" / "hold_test.yaml")


@pytest.fixture(scope="module")
def tables(model, trajectory):
    mp, arm = model
    return cache_trajectory(mp, arm, trajectory, SPEC), cache_trajectory(mp, arm, trajectory, SPEC)


def test_deterministic(tables):
    a, b = tables
    assert np.array_equal(a.effort_nm, b.effort_nm)
    assert np.array_equal(a.time_s, b.time_s)
    for k in a.extras:
        assert np.array_equal(a.extras[k], b.extras[k])
    assert a.model_hash == b.model_hash and a.controller_hash == b.controller_hash
    assert a.payload_sha256() == b.payload_sha256()


def test_time_grid_matches_rate(tables, trajectory):
    t = tables[0]
    assert t.rate_hz == RATE_HZ
    n = int(np.floor((trajectory.end_time_s + SPEC.settle_s) * RATE_HZ + 1e-9)) + 1
    assert t.n_samples == n
    np.testing.assert_allclose(t.time_s, np.arange(n) / RATE_HZ, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diff(t.time_s), 1.0 / RATE_HZ, rtol=1e-9)
    assert t.time_s[0] == 0.0
    assert t.end_time_s == pytest.approx(trajectory.end_time_s + SPEC.settle_s)


def test_effort_finite_and_within_limits(tables, model):
    t = tables[0]
    _, arm = model
    assert t.effort_nm.shape == (t.n_samples, 3)
    assert np.all(np.isfinite(t.effort_nm))
    assert np.all(np.abs(t.effort_nm) <= np.asarray(arm.joint_effort_limit_nm))
    assert list(t.joint_names) == list(arm.joint_names)


def test_effort_at_start_is_gravity(tables, model, trajectory):
    """At rest at the first pose (zero reference acceleration at t = 0) the simulated online
    controller needs exactly the model's gravity torque."""
    mp, arm = model
    t = tables[0]
    kin = PlanarArmKinematics(tuple(arm.link_length_m), tuple(arm.lower_rad), tuple(arm.upper_rad))
    q0 = kin.ik(trajectory.sample(0.0)[0], elbow=SPEC.elbow)
    np.testing.assert_allclose(t.extras["sim_joint_position_rad"][0], q0, rtol=0, atol=1e-12)
    g = ArmModel(arm).gravity(q0)
    np.testing.assert_allclose(t.effort_nm[0], g, rtol=1e-9, atol=1e-6)


def test_simulated_model_tracks_the_trajectory(tables, trajectory):
    """The cache is what a well-behaved controller needed: the simulated tip followed the
    reference (mm level on this 3 cm move) and ends at the final pose."""
    t = tables[0]
    ref = np.array([trajectory.sample(float(ti))[0] for ti in t.time_s])
    err = t.extras["sim_tip_pose"][:, :2] - ref[:, :2]
    assert np.abs(err).max() < 2e-3
    assert np.abs(err[-1]).max() < 5e-4


def test_table_records_model_and_controller(tables, model, trajectory):
    mp, arm = model
    t = tables[0]
    assert t.trajectory_hash == trajectory.content_hash
    assert t.trajectory_name == trajectory.name
    assert t.model == mp.identity(arm)
    assert t.controller == controller_description(SPEC, mp)


def test_friction_scale_changes_the_cache(model, trajectory):
    """A different model (E2's 1.1x friction): a different table and model hash."""
    mp, arm = model
    spec = CacheSpec(TaskGains.uniform(3.0), rate_hz=50.0, settle_s=0.0, step_s=5e-4)
    a = cache_trajectory(mp, arm, trajectory, spec)
    b = cache_trajectory(mp.with_(friction_scale=1.1), arm, trajectory, spec)
    assert a.model_hash != b.model_hash
    assert not np.array_equal(a.effort_nm, b.effort_nm)
    # at rest at the start both equal gravity: friction only matters once moving
    np.testing.assert_allclose(a.effort_nm[0], b.effort_nm[0], rtol=1e-12)


def test_progress_reported(model, trajectory):
    mp, arm = model
    seen = []
    cache_trajectory(
        mp,
        arm,
        trajectory,
        CacheSpec(TaskGains.uniform(3.0), rate_hz=20.0, settle_s=0.0),
        seen.append,
    )
    assert seen[-1] == 1.0
    assert all(0.0 <= f <= 1.0 for f in seen) and seen == sorted(seen)


def test_cache_spec_validation():
    g = TaskGains.uniform(3.0)
    with pytest.raises(ValueError, match="rate_hz"):
        CacheSpec(g, rate_hz=0.5)
    with pytest.raises(ValueError, match="settle_s"):
        CacheSpec(g, settle_s=-1.0)
    with pytest.raises(ValueError, match="step_s"):
        CacheSpec(g, rate_hz=1000.0, step_s=2e-3)
