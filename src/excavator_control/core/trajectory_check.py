"""Feasibility of a task trajectory on the arm: IK along it, joint limits and joint speeds.

Feasibility: :func:`validate_trajectory` samples the trajectory densely, solves IK for a
given elbow and checks reachability, joint limits and joint speeds ``qd = J^-1 xd``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import KinematicsError, UnreachableError
from .kinematics import Elbow, PlanarArmKinematics
from .trajectory_motion import TaskTrajectory, TrajectoryInfeasibleError

__all__ = ["TrajectoryCheck", "joint_trajectory", "validate_trajectory"]

@dataclass(frozen=True)
class TrajectoryCheck:
    """Result of :func:`validate_trajectory` (all arrays read-only).

    Attributes:
        times_s: sample times, s, shape ``(N,)``, sorted.
        q_rad: IK solution at each sample, rad, ``(N, 3)``.
        qd_rad_s: joint velocities ``J^-1 xd``, rad/s, ``(N, 3)``.
        max_abs_qd_rad_s: peak ``|qd|`` per joint, rad/s, ``(3,)``.
        min_limit_margin_rad: smallest distance to either limit per joint, rad, ``(3,)``.
        max_tip_speed_m_s: peak tip translational speed, m/s.
        max_theta_rate_rad_s: peak ``|theta'|``, rad/s.
    """

    times_s: NDArray[np.float64]
    q_rad: NDArray[np.float64]
    qd_rad_s: NDArray[np.float64]
    max_abs_qd_rad_s: NDArray[np.float64]
    min_limit_margin_rad: NDArray[np.float64]
    max_tip_speed_m_s: float
    max_theta_rate_rad_s: float


def _check_times_for(traj: TaskTrajectory, rate_hz: float) -> NDArray[np.float64]:
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f"validate_trajectory: rate_hz must be finite and > 0, got {rate_hz}")
    end = traj.end_time_s
    n = int(math.floor(end * rate_hz + 1e-9)) + 1
    ts = np.arange(n) / rate_hz
    extra = [traj.knot_times_s, np.array([end])]
    # one sample just before each jump, so both sides of a step are checked
    for td in traj.discontinuity_times_s:
        if td > 0.0:
            extra.append(np.array([np.nextafter(td, -np.inf)]))
    return np.unique(np.concatenate([ts, *extra]))


def joint_trajectory(
    traj: TaskTrajectory,
    kinematics: PlanarArmKinematics,
    ts_s: ArrayLike,
    elbow: Elbow = "down",
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Joint-space reference of a task trajectory by IK.

    Args:
        traj: the trajectory.
        kinematics: arm kinematics.
        ts_s: sample times, s, shape ``(N,)``.
        elbow: IK branch.

    Returns:
        ``q`` (rad), ``qd`` (rad/s), ``qdd`` (rad/s^2), each ``(N, 3)``.

    Raises:
        UnreachableError: a sample is out of reach (the message names its index).
        KinematicsError: a sample is at a singularity.
    """
    pose, vel, acc = traj.sample_many(ts_s)
    q = kinematics.ik_many(pose, elbow)
    qd = kinematics.joint_velocity(q, vel)
    qdd = kinematics.joint_acceleration(q, qd, acc)
    return q, qd, qdd


def validate_trajectory(
    traj: TaskTrajectory,
    kinematics: PlanarArmKinematics,
    joint_speed_limits_rad_s: Sequence[float] | NDArray[np.float64],
    *,
    elbow: Elbow = "down",
    rate_hz: float = 100.0,
) -> TrajectoryCheck:
    """Check that the arm can follow ``traj``: reach, joint limits, joint speeds.

    Samples at ``rate_hz`` from 0 to the end time plus every knot time (and, for a step, just
    before the jump, so both poses are checked). The joint speed is ``J^-1 xd`` of the sampled
    task velocity, so the position jump of a step (zero velocity) is never counted as a speed.

    Args:
        traj: the trajectory.
        kinematics: arm kinematics with its joint limits.
        joint_speed_limits_rad_s: maximum ``|qd|`` per joint, rad/s, 3 values > 0.
        elbow: IK branch (``"down"`` for the normal excavator configuration).
        rate_hz: sampling rate of the check, Hz.

    Returns:
        A :class:`TrajectoryCheck` with the joint trajectory and its peaks.

    Raises:
        TrajectoryInfeasibleError: naming the trajectory's file (if any), the first failing time,
            the joint and the value.
    """
    limits = np.asarray([float(v) for v in joint_speed_limits_rad_s])
    if limits.shape != (3,) or not np.all(np.isfinite(limits)) or np.any(limits <= 0.0):
        raise ValueError(
            f"validate_trajectory: joint_speed_limits_rad_s must be 3 finite values > 0, "
            f"got {list(joint_speed_limits_rad_s)}"
        )
    src = traj.source
    label = f"trajectory '{traj.name}'"
    ts = _check_times_for(traj, rate_hz)
    pose, vel, _ = traj.sample_many(ts)

    try:
        q = kinematics.ik_many(pose, elbow)
    except UnreachableError:
        l1, l2, l3 = kinematics.lengths_m
        wx = pose[:, 0] - l3 * np.cos(pose[:, 2])
        wy = pose[:, 1] - l3 * np.sin(pose[:, 2])
        r = np.hypot(wx, wy)
        bad = (r > l1 + l2) | (r < abs(l1 - l2))
        i = int(np.argmax(bad)) if np.any(bad) else 0
        p = pose[i]
        raise TrajectoryInfeasibleError(
            f"{label} is unreachable at t = {ts[i]:.3f} s: pose (x={p[0]:.4f} m, "
            f"y={p[1]:.4f} m, theta={math.degrees(p[2]):.2f} deg), bucket pin {r[i]:.4f} m from "
            f"the boom foot (reach {abs(l1 - l2):.4f}..{l1 + l2:.4f} m)",
            file=src,
            time_s=float(ts[i]),
            kind="unreachable",
        ) from None

    v = kinematics.first_limit_violation(q)
    if v is not None:
        raise TrajectoryInfeasibleError(
            f"{label} violates the joint limits at t = {ts[v.index]:.3f} s: joint "
            f"'{v.joint_name}' at {math.degrees(v.value_rad):.2f} deg outside "
            f"[{math.degrees(v.lower_rad):.2f}, {math.degrees(v.upper_rad):.2f}] deg "
            f"(elbow {elbow})",
            file=src,
            time_s=float(ts[v.index]),
            kind="joint_limit",
            joint_name=v.joint_name,
            value=v.value_rad,
        )

    try:
        qd = kinematics.joint_velocity(q, vel)
    except KinematicsError as exc:  # unreachable within limits, kept for other kinematics
        raise TrajectoryInfeasibleError(f"{label}: {exc}", file=src, kind="singular") from exc
    over = np.abs(qd) > limits
    if np.any(over):
        i, j = (int(k) for k in np.argwhere(over)[0])
        name = kinematics.joint_names[j]
        raise TrajectoryInfeasibleError(
            f"{label} is too fast at t = {ts[i]:.3f} s: joint '{name}' speed "
            f"{qd[i, j]:.3f} rad/s ({math.degrees(qd[i, j]):.1f} deg/s) exceeds the limit "
            f"{limits[j]:.3f} rad/s",
            file=src,
            time_s=float(ts[i]),
            kind="joint_speed",
            joint_name=name,
            value=float(qd[i, j]),
        )

    margin = np.minimum(q - kinematics.lower, kinematics.upper - q).min(axis=0)
    out = TrajectoryCheck(
        times_s=ts,
        q_rad=q,
        qd_rad_s=qd,
        max_abs_qd_rad_s=np.abs(qd).max(axis=0),
        min_limit_margin_rad=margin,
        max_tip_speed_m_s=float(np.hypot(vel[:, 0], vel[:, 1]).max()),
        max_theta_rate_rad_s=float(np.abs(vel[:, 2]).max()),
    )
    for a in (out.times_s, out.q_rad, out.qd_rad_s, out.max_abs_qd_rad_s, out.min_limit_margin_rad):
        a.setflags(write=False)
    return out
