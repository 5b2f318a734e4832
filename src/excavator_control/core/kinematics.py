"""Planar kinematics of the excavator arm (boom, arm/stick, bucket).

Conventions (fixed project-wide):

- Planar frame with the origin at the boom-foot pin, ``x`` forward, ``y`` up; metres.
- Joint vector ``q = (alpha, beta, gamma)`` in rad: ``alpha`` boom angle absolute from ``+x``,
  ``beta`` arm (stick) angle relative to the boom, ``gamma`` bucket angle relative to the arm.
- Task vector ``x = (x_m, y_m, theta_rad)`` of the bucket tip, ``theta = alpha + beta + gamma``.
- Tip position ``L1 (cos a, sin a) + L2 (cos(a+b), sin(a+b)) + L3 (cos th, sin th)``.
- The excavator's normal configuration has ``beta < 0``: ``elbow="down"`` in these angles.

Angle wrapping:

- :meth:`PlanarArmKinematics.fk` returns ``theta = alpha + beta + gamma`` **unwrapped** (the
  plain sum), so it is smooth in ``q`` and consistent with the Jacobian. Compare orientations
  with :func:`angle_difference` (or :func:`task_error`), never by plain subtraction of poses
  that came from different sources.
- :meth:`PlanarArmKinematics.ik` returns every joint angle wrapped into ``[-pi, pi)``; the
  requested ``theta`` is only meaningful modulo ``2 pi``. Joint limits must lie inside
  ``[-pi, pi]`` (checked), so the wrapped solution is the only candidate that can be within
  limits: there is no ambiguity of ``2 pi`` in ``gamma``.

All functions accept a single vector of shape ``(3,)`` or a stack of shape ``(N, 3)`` unless
documented otherwise, and return arrays with matching leading dimensions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import JointLimitError, KinematicsError, UnreachableError

__all__ = [
    "DEFAULT_JOINT_NAMES",
    "DEFAULT_LENGTHS_M",
    "DEFAULT_LOWER_DEG",
    "DEFAULT_UPPER_DEG",
    "Elbow",
    "JointLimitError",
    "KinematicsError",
    "LimitViolation",
    "PlanarArmKinematics",
    "UnreachableError",
    "angle_difference",
    "as_elbow",
    "task_error",
    "wrap_angle",
]

Elbow = Literal["down", "up"]


def as_elbow(value: str) -> Elbow:
    """``value`` as an IK branch (configuration fields hold it as a plain ``str``).

    Raises:
        ValueError: ``value`` is neither ``"down"`` nor ``"up"``.
    """
    if value == "down":
        return "down"
    if value == "up":
        return "up"
    raise ValueError(f"elbow must be 'down' or 'up', got {value!r}")

#: Link lengths (boom pin -> arm pin, arm pin -> bucket pin, bucket pin -> tip), m.
DEFAULT_LENGTHS_M: tuple[float, float, float] = (1.5375, 0.7875, 0.4252)
#: Joint limits, deg (machine_parameters.md section 2).
DEFAULT_LOWER_DEG: tuple[float, float, float] = (-27.1, -148.1, -164.2)
DEFAULT_UPPER_DEG: tuple[float, float, float] = (62.6, -29.2, 44.9)
DEFAULT_JOINT_NAMES: tuple[str, str, str] = ("boom", "arm", "bucket")

#: Relative tolerance on ``|cos(beta)| <= 1`` before a pose counts as unreachable; absorbs
#: round-off for poses exactly on the workspace boundary.
_REACH_TOL = 1e-12
#: ``|sin(beta)|`` below this counts as a kinematic singularity (arm stretched or folded).
_SINGULAR_SIN = 1e-9


def wrap_angle(angle_rad: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap angles into ``[-pi, pi)``.

    Args:
        angle_rad: angle(s), rad, any shape.

    Returns:
        Wrapped angle(s), rad, same shape (a Python float for scalar input).
    """
    a = np.asarray(angle_rad, dtype=float)
    w = np.mod(a + math.pi, 2.0 * math.pi) - math.pi
    return float(w) if w.ndim == 0 else w


def angle_difference(a_rad: ArrayLike, b_rad: ArrayLike) -> NDArray[np.float64] | float:
    """Shortest signed difference ``a - b`` wrapped into ``[-pi, pi)``, rad."""
    return wrap_angle(np.asarray(a_rad, dtype=float) - np.asarray(b_rad, dtype=float))


def task_error(x_des: ArrayLike, x: ArrayLike) -> NDArray[np.float64]:
    """Task-space error ``x_des - x`` with the orientation component wrapped.

    Args:
        x_des: desired pose(s) ``(x_m, y_m, theta_rad)``, shape ``(3,)`` or ``(N, 3)``.
        x: actual pose(s), same shape.

    Returns:
        Error, same shape; position in m, orientation in rad within ``[-pi, pi)``.
    """
    xd = np.asarray(x_des, dtype=float)
    xa = np.asarray(x, dtype=float)
    e: NDArray[np.float64] = xd - xa
    e[..., 2] = angle_difference(xd[..., 2], xa[..., 2])
    return e


@dataclass(frozen=True)
class LimitViolation:
    """First joint-limit violation found in a joint trajectory.

    Attributes:
        index: sample index in the checked ``(N, 3)`` array.
        joint: joint index (0 boom, 1 arm, 2 bucket).
        joint_name: joint name.
        value_rad: offending joint value, rad.
        lower_rad: lower limit, rad.
        upper_rad: upper limit, rad.
    """

    index: int
    joint: int
    joint_name: str
    value_rad: float
    lower_rad: float
    upper_rad: float

    def describe(self) -> str:
        """Human-readable one-line description (values in deg)."""
        return (
            f"sample {self.index}: joint '{self.joint_name}' at "
            f"{math.degrees(self.value_rad):.2f} deg outside "
            f"[{math.degrees(self.lower_rad):.2f}, {math.degrees(self.upper_rad):.2f}] deg"
        )


def _as_triple(name: str, values: Sequence[float]) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"PlanarArmKinematics.{name}: expected 3 numbers, got {values!r}") from exc
    if len(vals) != 3:
        raise ValueError(f"PlanarArmKinematics.{name}: expected 3 values, got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"PlanarArmKinematics.{name}: values must be finite, got {vals}")
    return vals[0], vals[1], vals[2]


@dataclass(frozen=True)
class PlanarArmKinematics:
    """Closed-form kinematics of the 3-link planar arm.

    Attributes:
        lengths_m: link lengths ``(L1, L2, L3)``, m: boom pin -> arm pin, arm pin -> bucket pin,
            bucket pin -> tip. All > 0.
        lower_rad: lower joint limits ``(alpha, beta, gamma)``, rad, within ``[-pi, pi]``.
        upper_rad: upper joint limits, rad, each > the lower one and within ``[-pi, pi]``.
        joint_names: names used in error messages and tables.
    """

    lengths_m: tuple[float, float, float]
    lower_rad: tuple[float, float, float]
    upper_rad: tuple[float, float, float]
    joint_names: tuple[str, str, str] = field(default=DEFAULT_JOINT_NAMES)

    def __post_init__(self) -> None:
        lengths = _as_triple("lengths_m", self.lengths_m)
        lower = _as_triple("lower_rad", self.lower_rad)
        upper = _as_triple("upper_rad", self.upper_rad)
        names = tuple(str(n) for n in self.joint_names)
        if len(names) != 3 or len(set(names)) != 3 or not all(names):
            raise ValueError(
                f"PlanarArmKinematics.joint_names: expected 3 distinct non-empty names, "
                f"got {self.joint_names!r}"
            )
        for i, length in enumerate(lengths):
            if length <= 0.0:
                raise ValueError(
                    f"PlanarArmKinematics.lengths_m[{i}] ({names[i]}): must be > 0, got {length}"
                )
        for i in range(3):
            lo, hi = lower[i], upper[i]
            if not lo < hi:
                raise ValueError(
                    f"PlanarArmKinematics limits for '{names[i]}': lower ({lo}) must be < "
                    f"upper ({hi}) rad"
                )
            if lo < -math.pi or hi > math.pi:
                raise ValueError(
                    f"PlanarArmKinematics limits for '{names[i]}': [{lo}, {hi}] rad must lie "
                    "within [-pi, pi] (joint angles are wrapped into [-pi, pi))"
                )
        object.__setattr__(self, "lengths_m", lengths)
        object.__setattr__(self, "lower_rad", lower)
        object.__setattr__(self, "upper_rad", upper)
        object.__setattr__(self, "joint_names", names)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_degrees(
        cls,
        lengths_m: Sequence[float],
        lower_deg: Sequence[float],
        upper_deg: Sequence[float],
        joint_names: Sequence[str] = DEFAULT_JOINT_NAMES,
    ) -> PlanarArmKinematics:
        """Build from joint limits given in degrees."""
        return cls(
            lengths_m=tuple(lengths_m),  # type: ignore[arg-type]
            lower_rad=tuple(math.radians(float(v)) for v in lower_deg),  # type: ignore[arg-type]
            upper_rad=tuple(math.radians(float(v)) for v in upper_deg),  # type: ignore[arg-type]
            joint_names=tuple(joint_names),  # type: ignore[arg-type]
        )

    @classmethod
    def default(cls) -> PlanarArmKinematics:
        """The reference machine of ``machine_parameters.md`` section 2."""
        return cls.from_degrees(DEFAULT_LENGTHS_M, DEFAULT_LOWER_DEG, DEFAULT_UPPER_DEG)

    # ----------------------------------------------------------------- properties
    @property
    def lower(self) -> NDArray[np.float64]:
        """Lower joint limits, rad, shape ``(3,)``."""
        return np.array(self.lower_rad)

    @property
    def upper(self) -> NDArray[np.float64]:
        """Upper joint limits, rad, shape ``(3,)``."""
        return np.array(self.upper_rad)

    @property
    def reach_m(self) -> float:
        """Maximum distance of the bucket pin from the boom-foot pin, m (``L1 + L2``)."""
        return self.lengths_m[0] + self.lengths_m[1]

    # ----------------------------------------------------------------- forward
    def fk(self, q: ArrayLike) -> NDArray[np.float64]:
        """Forward kinematics.

        Args:
            q: joint angles ``(alpha, beta, gamma)``, rad, shape ``(3,)`` or ``(N, 3)``.

        Returns:
            Tip pose ``(x_m, y_m, theta_rad)``, same shape; ``theta`` is the unwrapped sum
            ``alpha + beta + gamma``.
        """
        qa = _as_q(q, "q")
        l1, l2, l3 = self.lengths_m
        a1 = qa[..., 0]
        a12 = a1 + qa[..., 1]
        a123 = a12 + qa[..., 2]
        out = np.empty_like(qa)
        out[..., 0] = l1 * np.cos(a1) + l2 * np.cos(a12) + l3 * np.cos(a123)
        out[..., 1] = l1 * np.sin(a1) + l2 * np.sin(a12) + l3 * np.sin(a123)
        out[..., 2] = a123
        return out

    def joint_positions(self, q: ArrayLike) -> NDArray[np.float64]:
        """Positions of the boom foot, arm pin, bucket pin and tip, m.

        Args:
            q: joint angles, rad, shape ``(3,)`` or ``(N, 3)``.

        Returns:
            Shape ``(4, 2)`` or ``(N, 4, 2)``: rows foot, arm pin, bucket pin, tip as ``(x, y)``.
        """
        qa = _as_q(q, "q")
        l1, l2, l3 = self.lengths_m
        angles = np.cumsum(qa, axis=-1)
        steps = (
            np.stack([np.cos(angles), np.sin(angles)], axis=-1) * np.array([l1, l2, l3])[:, None]
        )
        pts = np.cumsum(steps, axis=-2)
        zero = np.zeros(qa.shape[:-1] + (1, 2))
        return np.concatenate([zero, pts], axis=-2)

    def jacobian(self, q: ArrayLike) -> NDArray[np.float64]:
        """Task Jacobian ``d x / d q``.

        Args:
            q: joint angles, rad, shape ``(3,)`` or ``(N, 3)``.

        Returns:
            Shape ``(3, 3)`` or ``(N, 3, 3)``; rows ``(x, y, theta)``, columns joints; units m/rad
            (position rows) and rad/rad (orientation row).
        """
        qa = _as_q(q, "q")
        l1, l2, l3 = self.lengths_m
        a1 = qa[..., 0]
        a12 = a1 + qa[..., 1]
        a123 = a12 + qa[..., 2]
        s3, c3 = l3 * np.sin(a123), l3 * np.cos(a123)
        s2, c2 = l2 * np.sin(a12) + s3, l2 * np.cos(a12) + c3
        s1, c1 = l1 * np.sin(a1) + s2, l1 * np.cos(a1) + c2
        jac = np.empty(qa.shape[:-1] + (3, 3))
        jac[..., 0, 0], jac[..., 0, 1], jac[..., 0, 2] = -s1, -s2, -s3
        jac[..., 1, 0], jac[..., 1, 1], jac[..., 1, 2] = c1, c2, c3
        jac[..., 2, :] = 1.0
        return jac

    def jacobian_dot_qdot(self, q: ArrayLike, qd: ArrayLike) -> NDArray[np.float64]:
        """Velocity-product term ``J'(q, qd) qd`` of the task acceleration.

        ``xdd = J(q) qdd + J'(q, qd) qd``.

        Args:
            q: joint angles, rad, shape ``(3,)`` or ``(N, 3)``.
            qd: joint velocities, rad/s, same shape.

        Returns:
            ``J' qd``, same shape: m/s^2 (position) and rad/s^2 (orientation, always 0).
        """
        qa = _as_q(q, "q")
        qda = _as_q(qd, "qd")
        if qa.shape != qda.shape:
            raise ValueError(f"jacobian_dot_qdot: q {qa.shape} and qd {qda.shape} differ in shape")
        l1, l2, l3 = self.lengths_m
        a1 = qa[..., 0]
        a12 = a1 + qa[..., 1]
        a123 = a12 + qa[..., 2]
        w1 = qda[..., 0]
        w12 = w1 + qda[..., 1]
        w123 = w12 + qda[..., 2]
        out = np.zeros_like(qa)
        out[..., 0] = -(
            l1 * np.cos(a1) * w1**2 + l2 * np.cos(a12) * w12**2 + l3 * np.cos(a123) * w123**2
        )
        out[..., 1] = -(
            l1 * np.sin(a1) * w1**2 + l2 * np.sin(a12) * w12**2 + l3 * np.sin(a123) * w123**2
        )
        return out

    # ----------------------------------------------------------------- inverse
    def ik(self, x: ArrayLike, elbow: Elbow = "down") -> NDArray[np.float64]:
        """Closed-form inverse kinematics of one pose.

        Args:
            x: tip pose ``(x_m, y_m, theta_rad)``, shape ``(3,)``.
            elbow: ``"down"`` (``beta <= 0``, the excavator's normal configuration) or ``"up"``.

        Returns:
            ``q`` shape ``(3,)``, rad, each wrapped into ``[-pi, pi)``. Joint limits are not
            checked (use :meth:`within_limits`).

        Raises:
            UnreachableError: the bucket pin would be farther than ``L1 + L2`` or nearer than
                ``|L1 - L2|`` from the boom foot; the message names the pose.
            ValueError: bad shape, non-finite input or unknown ``elbow``.
        """
        xa = np.asarray(x, dtype=float)
        if xa.shape != (3,):
            raise ValueError(f"ik: expected a pose of shape (3,), got {xa.shape}")
        q: NDArray[np.float64] = self.ik_many(xa[None, :], elbow)[0]
        return q

    def ik_many(self, xs: ArrayLike, elbow: Elbow = "down") -> NDArray[np.float64]:
        """Vectorised :meth:`ik` for poses of shape ``(N, 3)``; returns ``(N, 3)``.

        Raises:
            UnreachableError: naming the first unreachable pose and its index.
        """
        xa = np.asarray(xs, dtype=float)
        if xa.ndim != 2 or xa.shape[1] != 3:
            raise ValueError(f"ik_many: expected poses of shape (N, 3), got {xa.shape}")
        if elbow not in ("down", "up"):
            raise ValueError(f"ik: elbow must be 'down' or 'up', got {elbow!r}")
        if not np.all(np.isfinite(xa)):
            bad = int(np.argwhere(~np.all(np.isfinite(xa), axis=1))[0, 0])
            raise ValueError(f"ik: pose {bad} is not finite: {_fmt_pose(xa[bad])}")
        l1, l2, l3 = self.lengths_m
        th = xa[:, 2]
        wx = xa[:, 0] - l3 * np.cos(th)
        wy = xa[:, 1] - l3 * np.sin(th)
        r2 = wx * wx + wy * wy
        cb = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        out_of_reach = np.abs(cb) > 1.0 + _REACH_TOL
        if np.any(out_of_reach):
            i = int(np.argmax(out_of_reach))
            r = math.sqrt(float(r2[i]))
            where = "beyond" if cb[i] > 0 else "inside"
            bound = l1 + l2 if cb[i] > 0 else abs(l1 - l2)
            prefix = f"pose {i} " if xa.shape[0] > 1 else "pose "
            raise UnreachableError(
                f"ik: {prefix}{_fmt_pose(xa[i])} is unreachable: bucket pin at distance "
                f"{r:.4f} m from the boom foot, {where} the reach limit {bound:.4f} m"
            )
        cb = np.clip(cb, -1.0, 1.0)
        beta = np.arccos(cb)
        if elbow == "down":
            beta = -beta
        alpha = np.arctan2(wy, wx) - np.arctan2(l2 * np.sin(beta), l1 + l2 * np.cos(beta))
        gamma = th - alpha - beta
        q = np.stack([alpha, beta, gamma], axis=1)
        return np.asarray(wrap_angle(q))

    def joint_velocity(self, q: ArrayLike, xd: ArrayLike) -> NDArray[np.float64]:
        """Joint velocity ``qd = J(q)^-1 xd``.

        Args:
            q: joint angles, rad, shape ``(3,)`` or ``(N, 3)``.
            xd: task velocity ``(m/s, m/s, rad/s)``, same shape.

        Returns:
            ``qd``, rad/s, same shape.

        Raises:
            KinematicsError: ``J`` is singular (arm fully stretched or folded, ``sin(beta) ~ 0``).
        """
        jac = self._checked_jacobian(q)
        xda = _as_q(xd, "xd")
        return np.asarray(np.linalg.solve(jac, xda[..., None])[..., 0], dtype=np.float64)

    def joint_acceleration(
        self, q: ArrayLike, qd: ArrayLike, xdd: ArrayLike
    ) -> NDArray[np.float64]:
        """Joint acceleration ``qdd = J^-1 (xdd - J' qd)``.

        Args:
            q: joint angles, rad, shape ``(3,)`` or ``(N, 3)``.
            qd: joint velocities, rad/s, same shape.
            xdd: task acceleration ``(m/s^2, m/s^2, rad/s^2)``, same shape.

        Returns:
            ``qdd``, rad/s^2, same shape.

        Raises:
            KinematicsError: ``J`` is singular.
        """
        jac = self._checked_jacobian(q)
        rhs = _as_q(xdd, "xdd") - self.jacobian_dot_qdot(q, qd)
        return np.asarray(np.linalg.solve(jac, rhs[..., None])[..., 0], dtype=np.float64)

    def _checked_jacobian(self, q: ArrayLike) -> NDArray[np.float64]:
        qa = _as_q(q, "q")
        sb = np.abs(np.sin(qa[..., 1]))
        if np.any(sb < _SINGULAR_SIN):
            i = int(np.argmax(np.atleast_1d(sb < _SINGULAR_SIN)))
            qi = qa.reshape(-1, 3)[i]
            raise KinematicsError(
                f"Jacobian singular at q = {np.degrees(qi).round(3).tolist()} deg "
                "(arm fully stretched or folded, sin(beta) ~ 0)"
            )
        return self.jacobian(qa)

    # ----------------------------------------------------------------- limits
    def within_limits(self, q: ArrayLike, tol_rad: float = 0.0) -> bool:
        """True if every joint of ``q`` (shape ``(3,)`` or ``(N, 3)``) is within its limits.

        Args:
            q: joint angles, rad.
            tol_rad: allowed excursion beyond each limit, rad (>= 0).
        """
        return self.first_limit_violation(q, tol_rad) is None

    def first_limit_violation(self, q: ArrayLike, tol_rad: float = 0.0) -> LimitViolation | None:
        """Find the first sample (then lowest joint index) outside the joint limits.

        Non-finite values count as violations.

        Args:
            q: joint angles, rad, shape ``(3,)`` or ``(N, 3)``.
            tol_rad: allowed excursion beyond each limit, rad (>= 0).

        Returns:
            The first violation, or ``None`` if all samples are within limits.
        """
        if not (math.isfinite(tol_rad) and tol_rad >= 0.0):
            raise ValueError(
                f"first_limit_violation: tol_rad must be finite and >= 0, got {tol_rad}"
            )
        qa = _as_q(q, "q").reshape(-1, 3)
        lo = self.lower - tol_rad
        hi = self.upper + tol_rad
        bad = ~((qa >= lo) & (qa <= hi))  # NaN compares False -> bad
        if not np.any(bad):
            return None
        idx, joint = (int(v) for v in np.argwhere(bad)[0])
        return LimitViolation(
            index=idx,
            joint=joint,
            joint_name=self.joint_names[joint],
            value_rad=float(qa[idx, joint]),
            lower_rad=self.lower_rad[joint],
            upper_rad=self.upper_rad[joint],
        )

    def require_within_limits(self, q: ArrayLike, tol_rad: float = 0.0) -> None:
        """Raise :class:`JointLimitError` describing the first violation, if any."""
        v = self.first_limit_violation(q, tol_rad)
        if v is not None:
            raise JointLimitError(f"joint limits violated: {v.describe()}")


def _as_q(q: ArrayLike, name: str) -> NDArray[np.float64]:
    qa = np.asarray(q, dtype=float)
    if qa.ndim not in (1, 2) or qa.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (3,) or (N, 3), got {qa.shape}")
    return qa


def _fmt_pose(x: NDArray[np.float64]) -> str:
    return f"(x={x[0]:.4f} m, y={x[1]:.4f} m, theta={math.degrees(x[2]):.2f} deg)"
