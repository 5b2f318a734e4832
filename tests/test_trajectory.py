"""Task-space trajectories: minimum-jerk sampling, steps, file format, hashing, feasibility."""

from __future__ import annotations

import math
import pickle
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from excavator_control.core.errors import ConfigError, TrajectoryError
from excavator_control.core.kinematics import PlanarArmKinematics
from excavator_control.core.trajectory import (
    MinimumJerkTrajectory,
    StepTrajectory,
    TaskTrajectory,
    TrajectoryInfeasibleError,
    Waypoint,
    from_waypoints,
    joint_trajectory,
    load_trajectory,
    parse_trajectory,
    validate_trajectory,
)

TRAJ_DIR = Path(__file__).resolve().parents[1] / "config" / "trajectories"
KIN = PlanarArmKinematics.default()
SPEED_LIMITS = (0.56, 0.74, 1.9)  # rad/s, boom/arm/bucket
DEG = math.pi / 180.0

EXCAVATION_TABLE = [  # machine_parameters.md section 3
    (0.0, 2.20, -0.30, -90.0),
    (1.0, 2.20, -0.30, -90.0),
    (3.5, 2.05, -0.75, -100.0),
    (6.0, 1.60, -0.85, -120.0),
    (8.0, 1.35, -0.60, -150.0),
    (10.0, 1.30, -0.20, -160.0),
    (12.0, 1.30, -0.20, -160.0),
]

SIMPLE = """\
name: simple
type: waypoints
theta_unit: deg
waypoints:
  - {t: 0.0, x: 1.90, y: -0.40, theta: -120.0}
  - {t: 1.0, x: 1.95, y: -0.45, theta: -125.0}
  - {t: 2.5, x: 2.00, y: -0.40, theta: -120.0}
"""


def _write(tmp_path: Path, text: str, name: str = "t.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def excavation() -> MinimumJerkTrajectory:
    traj = load_trajectory(TRAJ_DIR / "excavation.yaml")
    assert isinstance(traj, MinimumJerkTrajectory)
    return traj


# --------------------------------------------------------------------------- files
def test_excavation_file_matches_reference_table(excavation) -> None:
    assert excavation.name == "excavation"
    got = [(w.t_s, w.x_m, w.y_m, w.theta_rad) for w in excavation.waypoints]
    want = [(t, x, y, th * DEG) for t, x, y, th in EXCAVATION_TABLE]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    assert excavation.end_time_s == 12.0
    assert isinstance(excavation, TaskTrajectory)


def test_step_file() -> None:
    traj = load_trajectory(TRAJ_DIR / "step_x.yaml")
    assert isinstance(traj, StepTrajectory)
    np.testing.assert_allclose(traj.start, (1.90, -0.40, -120 * DEG))
    np.testing.assert_allclose(traj.end, (2.00, -0.40, -120 * DEG))
    assert (traj.t_step_s, traj.duration_s, traj.end_time_s) == (1.0, 6.0, 6.0)


def test_hold_test_file_is_short_and_small() -> None:
    traj = load_trajectory(TRAJ_DIR / "hold_test.yaml")
    assert traj.end_time_s <= 2.0
    move = np.linalg.norm(traj.final_pose[:2] - traj.initial_pose[:2])
    assert 0.01 <= move <= 0.05
    validate_trajectory(traj, KIN, SPEED_LIMITS)


# --------------------------------------------------------------------------- sampling
def test_waypoints_are_hit_exactly_with_zero_velocity_and_acceleration(excavation) -> None:
    for w in excavation.waypoints:
        pose, vel, acc = excavation.sample(w.t_s)
        np.testing.assert_array_equal(pose, w.pose)
        np.testing.assert_allclose(vel, 0.0, atol=1e-12)
        np.testing.assert_allclose(acc, 0.0, atol=1e-12)


def test_endpoints_exact_and_held_outside(excavation) -> None:
    first, last = excavation.waypoints[0].pose, excavation.waypoints[-1].pose
    for t in (-5.0, 0.0):
        pose, vel, acc = excavation.sample(t)
        np.testing.assert_array_equal(pose, first)
        np.testing.assert_array_equal(vel, 0.0)
        np.testing.assert_array_equal(acc, 0.0)
    for t in (12.0, 12.0 + 1e-9, 100.0):
        pose, vel, acc = excavation.sample(t)
        np.testing.assert_array_equal(pose, last)
        np.testing.assert_array_equal(vel, 0.0)
        np.testing.assert_array_equal(acc, 0.0)


def test_trajectory_starting_later_holds_first_pose() -> None:
    traj = from_waypoints([(0.5, 1.9, -0.4, -2.0), (1.5, 2.0, -0.4, -2.0)])
    np.testing.assert_array_equal(traj.sample(0.2)[0], [1.9, -0.4, -2.0])
    np.testing.assert_array_equal(traj.sample(0.2)[1], 0.0)


def test_continuity_at_waypoints(excavation) -> None:
    eps = 1e-7
    for w in excavation.waypoints[1:-1]:
        before = excavation.sample(w.t_s - eps)
        after = excavation.sample(w.t_s + eps)
        for b, a, tol in zip(before, after, (1e-9, 1e-6, 1e-5), strict=True):
            np.testing.assert_allclose(a, b, atol=tol)


def test_velocity_and_acceleration_are_derivatives(excavation) -> None:
    h = 1e-5
    for t in np.linspace(0.1, 11.9, 37):
        p_m, v_m, _ = excavation.sample(t - h)
        p_0, v_0, a_0 = excavation.sample(t)
        p_p, v_p, _ = excavation.sample(t + h)
        np.testing.assert_allclose((p_p - p_m) / (2 * h), v_0, atol=1e-7)
        # jerk jumps at waypoints: there the central difference is off by ~h * jump / 4
        np.testing.assert_allclose((v_p - v_m) / (2 * h), a_0, atol=5e-5)


def test_minimum_jerk_profile_values() -> None:
    traj = from_waypoints([(0.0, 1.9, -0.4, -2.0), (2.0, 2.1, -0.4, -2.0)])
    pose, vel, acc = traj.sample(1.0)
    assert pose[0] == pytest.approx(2.0)  # s(0.5) = 0.5
    assert vel[0] == pytest.approx(0.2 * 1.875 / 2.0)  # peak speed 15/8 * D / T
    assert acc[0] == pytest.approx(0.0, abs=1e-12)
    assert traj.sample(0.5)[0][0] == pytest.approx(1.9 + 0.2 * (10 / 64 - 15 / 256 + 6 / 1024))


def test_sample_many_matches_sample(excavation) -> None:
    ts = np.array([-1.0, 0.0, 0.3, 1.0, 2.2, 3.5, 7.77, 12.0, 15.0])
    poses, vels, accs = excavation.sample_many(ts)
    assert poses.shape == vels.shape == accs.shape == (len(ts), 3)
    for i, t in enumerate(ts):
        p, v, a = excavation.sample(t)
        np.testing.assert_array_equal(poses[i], p)
        np.testing.assert_array_equal(vels[i], v)
        np.testing.assert_array_equal(accs[i], a)


def test_sample_gives_the_values_of_sample_many_at_every_control_time(excavation) -> None:
    """sample (the controller's once-per-cycle call, scalar arithmetic) and sample_many
    (numpy) are the same operations: identical values at every 500 Hz and 113 Hz control
    time, at the knots and next to them, before the start and after the end."""
    knots = excavation.knot_times_s
    ts = np.concatenate([np.arange(-100, 7600) / 500.0, np.arange(0, 1700) / 113.0, knots,
                         np.nextafter(knots, -np.inf), np.nextafter(knots, np.inf)])
    many = excavation.sample_many(ts)
    for i, t in enumerate(ts):
        for got, want in zip(excavation.sample(float(t)), many, strict=True):
            np.testing.assert_array_equal(got, want[i])
    step = load_trajectory(TRAJ_DIR / "step_x.yaml")
    ts = np.array([-1.0, 0.0, np.nextafter(step.t_step_s, 0.0), step.t_step_s, 9.0])
    many = step.sample_many(ts)
    for i, t in enumerate(ts):
        for got, want in zip(step.sample(float(t)), many, strict=True):
            np.testing.assert_array_equal(got, want[i])


def test_sample_rejects_bad_times(excavation) -> None:
    with pytest.raises(ValueError, match="finite"):
        excavation.sample(float("nan"))
    with pytest.raises(ValueError, match="shape"):
        excavation.sample_many(np.zeros((2, 2)))


def test_step_sampling() -> None:
    traj = load_trajectory(TRAJ_DIR / "step_x.yaml")
    ts = np.array([-1.0, 0.0, 0.999999, 1.0, 3.0, 6.0, 9.0])
    poses, vels, accs = traj.sample_many(ts)
    np.testing.assert_array_equal(poses[:3], np.tile(traj.start, (3, 1)))
    np.testing.assert_array_equal(poses[3:], np.tile(traj.end, (4, 1)))
    np.testing.assert_array_equal(vels, 0.0)
    np.testing.assert_array_equal(accs, 0.0)
    np.testing.assert_array_equal(traj.discontinuity_times_s, [1.0])


# --------------------------------------------------------------------------- hashing
def test_hash_stable_under_formatting_changes(tmp_path) -> None:
    base = load_trajectory(_write(tmp_path, SIMPLE, "a.yaml")).content_hash
    reformatted = """\
# a comment
type: waypoints            # key order changed
theta_unit: deg
name: renamed              # the name is not part of the motion
description: other text
format_version: 1
waypoints:
  - t: 0
    x: 1.9
    y: -0.4
    theta: -120
  - {theta: -125.0, t: 1.0, y: -0.45, x: 1.95}
  - {t: 2.5, x: 2.0000, y: -4.0e-1, theta: -120.0}
"""
    assert load_trajectory(_write(tmp_path, reformatted, "b.yaml")).content_hash == base
    in_rad = SIMPLE.replace("theta_unit: deg", "theta_unit: rad")
    for deg in ("-120.0", "-125.0"):
        in_rad = in_rad.replace(f"theta: {deg}", f"theta: {float(deg) * DEG!r}")
    assert load_trajectory(_write(tmp_path, in_rad, "c.yaml")).content_hash == base


def test_hash_changes_with_values(tmp_path) -> None:
    base = load_trajectory(_write(tmp_path, SIMPLE, "a.yaml")).content_hash
    for old, new in (
        ("t: 2.5", "t: 2.6"),
        ("x: 1.95", "x: 1.951"),
        ("theta: -125.0", "theta: -124.0"),
    ):
        changed = SIMPLE.replace(old, new)
        assert changed != SIMPLE
        assert load_trajectory(_write(tmp_path, changed, "b.yaml")).content_hash != base


def test_hash_distinguishes_step_from_waypoints() -> None:
    step = load_trajectory(TRAJ_DIR / "step_x.yaml")
    smooth = from_waypoints([(0.0, *step.start), (6.0, *step.end)])
    assert step.content_hash != smooth.content_hash
    assert len(step.content_hash) == 64


def test_to_dict_round_trip_keeps_hash(excavation) -> None:
    step = load_trajectory(TRAJ_DIR / "step_x.yaml")
    for traj in (excavation, step):
        again = parse_trajectory(traj.to_dict())
        assert again == traj
        assert again.content_hash == traj.content_hash


def test_from_waypoints_matches_file(excavation) -> None:
    rows = [(t, x, y, th * DEG) for t, x, y, th in EXCAVATION_TABLE]
    assert from_waypoints(rows).content_hash == excavation.content_hash
    dicts = [{"t": t, "x": x, "y": y, "theta": th} for t, x, y, th in rows]
    assert from_waypoints(dicts).content_hash == excavation.content_hash
    msgs = [
        SimpleNamespace(time_from_start_s=t, x_m=x, y_m=y, theta_rad=th) for t, x, y, th in rows
    ]
    assert from_waypoints(msgs).content_hash == excavation.content_hash
    wps = [Waypoint(*r) for r in rows]
    assert from_waypoints(wps, name="goal").content_hash == excavation.content_hash


# --------------------------------------------------------------------------- format errors
def _error(tmp_path: Path, text: str) -> TrajectoryError:
    path = _write(tmp_path, text, "x.yaml")
    with pytest.raises(TrajectoryError) as info:
        load_trajectory(path)
    assert str(info.value).startswith(f"{path}: ")
    assert info.value.file == str(path)
    return info.value


def test_unknown_top_level_key(tmp_path) -> None:
    err = _error(tmp_path, SIMPLE.replace("waypoints:", "waypoint:"))
    assert err.message == (
        "unknown key 'waypoint' (expected one of: description, format_version, name, "
        "theta_unit, type, waypoints)"
    )
    assert err.key == "waypoint"
    assert isinstance(err, ConfigError) and isinstance(err, ValueError)


def test_unknown_waypoint_key(tmp_path) -> None:
    err = _error(tmp_path, SIMPLE.replace("{t: 1.0,", "{time: 1.0,"))
    assert "waypoints[1]: unknown key 'time' (expected one of: t, theta, x, y)" in str(err)


@pytest.mark.parametrize(
    ("old", "new", "match", "key"),
    [
        ("theta_unit: deg\n", "", "missing key 'theta_unit'", "theta_unit"),
        ("name: simple\n", "", "missing key 'name'", "name"),
        ("type: waypoints\n", "", "missing key 'type'", "type"),
        (", y: -0.45", "", r"waypoints\[1\]: missing key 'y'", "waypoints[1].y"),
        ("x: 1.95", "x: .nan", r"waypoints\[1\]\.x: must be a finite number, got nan", None),
        ("theta: -125.0", "theta: .inf", r"waypoints\[1\]\.theta: must be a finite", None),
        ("t: 2.5", "t: 1.0", r"waypoints\[2\]\.t: times must be strictly increasing", None),
        ("t: 2.5", "t: 0.5", r"waypoints\[2\]\.t: times must be strictly increasing", None),
        ("t: 0.0", "t: -0.5", r"waypoints\[0\]\.t: the first time must be >= 0", None),
        ("x: 1.95", "x: 1e3", r"waypoints\[1\]\.x: must be a number, got '1e3'.*1\.0e3", None),
        ("x: 1.95", "x: true", r"waypoints\[1\]\.x: must be a number, got True", None),
        ("theta_unit: deg", "theta_unit: degrees", "theta_unit: must be 'deg' or 'rad'", None),
        ("type: waypoints", "type: spline", "type: must be one of step, waypoints", None),
        ("name: simple", "name: 'a b'", "name: must be a non-empty string", None),
        ("name: simple", "name: simple\nname: again", "duplicate key 'name'", None),
        ("  - {t: 0.0", "  - {t: 0.0, t: 0.1", "duplicate key 't'", None),
        (
            SIMPLE[SIMPLE.index("waypoints:") :],
            "waypoints: 3\n",
            "waypoints: expected a list",
            None,
        ),
        (
            "  - {t: 0.0, x: 1.90, y: -0.40, theta: -120.0}",
            "  - 7",
            r"waypoints\[0\]: expected a mapping",
            None,
        ),
        ("theta_unit: deg", "theta_unit: deg\nformat_version: 2", "format_version: only 1", None),
        ("- {t: 1.0", "- [t: 1.0", "invalid YAML", None),
    ],
)
def test_format_errors(tmp_path, old, new, match, key) -> None:
    text = SIMPLE.replace(old, new)
    assert text != SIMPLE
    err = _error(tmp_path, text)
    assert err.file is not None
    assert re.search(match, str(err)), str(err)
    if key is not None:
        assert err.key == key


def test_too_few_waypoints(tmp_path) -> None:
    text = SIMPLE.split("  - {t: 1.0")[0]
    err = _error(tmp_path, text)
    assert "need at least 2 waypoints, got 1" in str(err)


def test_top_level_not_a_mapping(tmp_path) -> None:
    err = _error(tmp_path, "- 1\n- 2\n")
    assert "expected a mapping at the top level" in str(err)


def test_missing_file(tmp_path) -> None:
    path = tmp_path / "nope.yaml"
    with pytest.raises(TrajectoryError, match="cannot read trajectory file") as info:
        load_trajectory(path)
    assert str(info.value).startswith(str(path))


STEP = """\
name: s
type: step
theta_unit: deg
start: {x: 1.90, y: -0.40, theta: -120.0}
end: {x: 2.00, y: -0.40, theta: -120.0}
t_step: 1.0
duration: 6.0
"""


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("t_step: 1.0", "t_step: 6.0", "t_step: must satisfy 0 <= t_step < duration"),
        ("t_step: 1.0", "t_step: -1.0", "t_step: must satisfy"),
        ("duration: 6.0\n", "", "missing key 'duration'"),
        ("end: {x: 2.00,", "end: {z: 2.00,", "end: unknown key 'z' .expected one of: theta, x, y"),
        ("start: {x: 1.90, ", "start: {", "start: missing key 'x'"),
        ("duration: 6.0", "duration: 6.0\nwaypoints: []", "unknown key 'waypoints'"),
        ("t_step: 1.0", "t_step: .nan", "t_step: must be a finite number"),
    ],
)
def test_step_format_errors(tmp_path, old, new, match) -> None:
    text = STEP.replace(old, new)
    assert text != STEP
    err = _error(tmp_path, text)
    assert re.search(match, str(err)), str(err)


def test_inline_waypoint_errors_name_the_index() -> None:
    with pytest.raises(TrajectoryError, match=r"waypoints\[1\]\.t: times must be strictly"):
        from_waypoints([(0.0, 1.9, -0.4, -2.0), (0.0, 2.0, -0.4, -2.0)])
    with pytest.raises(TrajectoryError, match=r"waypoints\[0\]\.y: must be a finite number"):
        from_waypoints([(0.0, 1.9, float("nan"), -2.0), (1.0, 2.0, -0.4, -2.0)])
    with pytest.raises(TrajectoryError, match=r"waypoints\[1\]: expected \(t, x, y, theta_rad\)"):
        from_waypoints([(0.0, 1.9, -0.4, -2.0), (1.0, 2.0, -0.4)])
    with pytest.raises(TrajectoryError, match=r"waypoints\[1\]: unknown key 'th'"):
        from_waypoints([(0.0, 1.9, -0.4, -2.0), {"t": 1.0, "x": 2.0, "y": -0.4, "th": -2.0}])
    with pytest.raises(TrajectoryError, match="need at least 2 waypoints, got 0"):
        from_waypoints([])
    with pytest.raises(TrajectoryError) as info:
        from_waypoints([(0.0, 1.9, -0.4, -2.0)])
    assert info.value.file is None


def test_errors_pickle(tmp_path) -> None:
    err = _error(tmp_path, SIMPLE.replace("waypoints:", "waypoint:"))
    again = pickle.loads(pickle.dumps(err))
    assert type(again) is TrajectoryError
    assert (str(again), again.file, again.key) == (str(err), err.file, err.key)


# --------------------------------------------------------------------------- feasibility
def test_excavation_is_feasible(excavation) -> None:
    check = validate_trajectory(excavation, KIN, SPEED_LIMITS, elbow="down")
    # machine_parameters.md section 3: joint rates 11/22/23 deg/s, tip 0.38 m/s, theta 28 deg/s
    np.testing.assert_allclose(np.degrees(check.max_abs_qd_rad_s), [11, 22, 23], atol=1.0)
    assert check.max_tip_speed_m_s == pytest.approx(0.38, abs=0.01)
    assert math.degrees(check.max_theta_rate_rad_s) == pytest.approx(28, abs=1.0)
    assert np.all(check.min_limit_margin_rad > 0)
    assert check.q_rad.shape == (len(check.times_s), 3)
    for w in excavation.waypoints:
        assert w.t_s in check.times_s
    assert np.all(np.diff(check.times_s) > 0)


def test_step_is_feasible_and_checks_both_poses() -> None:
    traj = load_trajectory(TRAJ_DIR / "step_x.yaml")
    check = validate_trajectory(traj, KIN, SPEED_LIMITS)
    np.testing.assert_array_equal(check.qd_rad_s, 0.0)
    q_start, q_end = KIN.ik(np.array(traj.start)), KIN.ik(np.array(traj.end))
    assert any(np.allclose(q, q_start) for q in check.q_rad)
    assert any(np.allclose(q, q_end) for q in check.q_rad)


def test_step_to_pose_outside_limits_fails_at_the_step() -> None:
    # x = 2.10 at theta -120 deg (reachable) needs the arm beyond its -29.2 deg limit
    traj = StepTrajectory("far", (1.90, -0.40, -120 * DEG), (2.10, -0.40, -120 * DEG), 1.0, 3.0)
    with pytest.raises(TrajectoryInfeasibleError) as info:
        validate_trajectory(traj, KIN, SPEED_LIMITS)
    err = info.value
    assert (err.kind, err.joint_name, err.time_s) == ("joint_limit", "arm", 1.0)
    assert "t = 1.000 s" in str(err) and "joint 'arm'" in str(err)


def test_too_fast_fails_naming_time_joint_and_value(tmp_path) -> None:
    rows = [(t / 4.0, x, y, th * DEG) for t, x, y, th in EXCAVATION_TABLE]
    fast = from_waypoints(rows, name="fast")
    with pytest.raises(TrajectoryInfeasibleError) as info:
        validate_trajectory(fast, KIN, SPEED_LIMITS)
    err = info.value
    assert err.kind == "joint_speed"
    assert err.joint_name in KIN.joint_names
    j = KIN.joint_names.index(err.joint_name)
    assert abs(err.value) > SPEED_LIMITS[j]
    assert 0.0 < err.time_s < 3.0
    msg = str(err)
    assert f"joint '{err.joint_name}'" in msg and f"t = {err.time_s:.3f} s" in msg
    assert "exceeds the limit" in msg and "trajectory 'fast'" in msg
    # loaded from a file, the error also names the file
    path = tmp_path / "fast.yaml"
    path.write_text(
        "name: fast\ntype: waypoints\ntheta_unit: rad\nwaypoints:\n"
        + "".join(f"  - {{t: {t}, x: {x}, y: {y}, theta: {th}}}\n" for t, x, y, th in rows)
    )
    with pytest.raises(TrajectoryInfeasibleError) as info:
        validate_trajectory(load_trajectory(path), KIN, SPEED_LIMITS)
    assert str(info.value).startswith(str(path))


def test_unreachable_fails_naming_the_time() -> None:
    traj = from_waypoints([(0.0, 1.9, -0.4, -2.0), (2.0, 3.5, -0.4, -2.0)], name="reach")
    with pytest.raises(TrajectoryInfeasibleError) as info:
        validate_trajectory(traj, KIN, SPEED_LIMITS)
    err = info.value
    assert err.kind == "unreachable"
    assert 0.0 < err.time_s < 2.0
    assert "unreachable at t = " in str(err)


def test_elbow_up_fails_joint_limits(excavation) -> None:
    with pytest.raises(TrajectoryInfeasibleError, match="joint 'arm'") as info:
        validate_trajectory(excavation, KIN, SPEED_LIMITS, elbow="up")
    assert info.value.time_s == 0.0


def test_validate_rejects_bad_limits(excavation) -> None:
    with pytest.raises(ValueError, match="joint_speed_limits_rad_s"):
        validate_trajectory(excavation, KIN, (0.5, 0.5))
    with pytest.raises(ValueError, match="joint_speed_limits_rad_s"):
        validate_trajectory(excavation, KIN, (0.5, 0.0, 1.0))


def test_joint_trajectory_consistent_with_kinematics(excavation) -> None:
    ts = np.linspace(0.0, 12.0, 241)
    q, qd, qdd = joint_trajectory(excavation, KIN, ts)
    pose, vel, acc = excavation.sample_many(ts)
    np.testing.assert_allclose(KIN.fk(q), pose, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", KIN.jacobian(q), qd), vel, atol=1e-12)
    # qd is the time derivative of q
    h = 1e-5
    q_p, _, _ = joint_trajectory(excavation, KIN, ts[1:-1] + h)
    q_m, _, _ = joint_trajectory(excavation, KIN, ts[1:-1] - h)
    np.testing.assert_allclose((q_p - q_m) / (2 * h), qd[1:-1], atol=1e-6)
    assert qdd.shape == (241, 3)
