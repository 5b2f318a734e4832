"""The operational-space control law of the paper, three modes.

Task vector of the bucket tip ``x = (x, y, theta)``; error ``e = x_d - x`` (theta wrapped),
``ė = ẋ_d - ẋ`` with ``ẋ = J q̇``. Unit-mass PD per task axis (eqs. 3-4):
``k_p = (2 pi f_n)^2``, ``k_d = 2 zeta (2 pi f_n)``. With the model's inertia
``M̂ = M(q) + diag(I_a)`` and ``Λ = J^-T M̂ J^-1`` (eq. 5):

- ``none`` (feedback only, the paper's "without compensation"): ``tau = J^T Λ (k_p e + k_d ė)``,
  all control effort from the reactive feedback. ``gravity_compensation=True`` adds ``ĝ(q)``
  (a function of measured position only) for users who want a gravity-supported baseline.
- ``hold`` (idle, not an experiment): the same PD with ``ĝ(q)`` always added, so an idle arm
  does not sag.
- ``online`` (eq. 2): ``tau = M̂ J^-1 (ẍ_d + k_d ė + k_p e - J̇ q̇) + v̂ + ĝ + b̂ q̇``, i.e. the
  feedback above plus model compensation from the *measured* velocity, friction estimate
  included. This is the loop that goes unstable when ``b̂`` exceeds the plant's friction (E1).
- ``cached`` (Fig. 8, 2-DOF): ``tau = tau_ff(t) + J^T Λ (k_p e + k_d ė)``, ``tau_ff`` played
  back open loop from a table; nothing in it depends on measured velocity.

Every output is split into a feedforward part (model compensation or cached table) and a
feedback part (the task-space PD) for the tracking message.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .arm import ArmModel
from .kinematics import wrap_angle

if TYPE_CHECKING:
    from .fastdyn import LawParams

__all__ = ["TaskGains", "OscOutput", "OscLaw", "MODES", "LAW_MODES"]

MODES = ("none", "online", "cached")
_MODE_CODES = {"hold": 0, "none": 1, "online": 2, "cached": 3}
LAW_MODES = ("hold",) + MODES


@dataclass(frozen=True)
class TaskGains:
    """Task-space PD gains from natural frequency (Hz) and damping ratio per axis (x, y, theta)."""

    natural_frequency_hz: tuple[float, float, float] = (3.0, 3.0, 3.0)
    damping_ratio: tuple[float, float, float] = (0.7, 0.7, 0.7)

    def __post_init__(self) -> None:
        if len(self.natural_frequency_hz) != 3 or len(self.damping_ratio) != 3:
            raise ValueError("natural_frequency_hz and damping_ratio need 3 values (x, y, theta)")
        if any(f <= 0 for f in self.natural_frequency_hz):
            raise ValueError(
                f"natural_frequency_hz must be > 0, got {list(self.natural_frequency_hz)}"
            )
        if any(z < 0 for z in self.damping_ratio):
            raise ValueError(f"damping_ratio must be >= 0, got {list(self.damping_ratio)}")

    @classmethod
    def uniform(cls, fn_hz: float, zeta: float = 0.7) -> TaskGains:
        return cls((fn_hz,) * 3, (zeta,) * 3)

    @property
    def kp(self) -> np.ndarray:
        """(2 pi f_n)^2 per axis, 1/s^2 (eq. 3)."""
        w = 2.0 * math.pi * np.asarray(self.natural_frequency_hz)
        return w**2

    @property
    def kd(self) -> np.ndarray:
        """2 zeta (2 pi f_n) per axis, 1/s (eq. 4)."""
        kd: np.ndarray = (
            2.0
            * np.asarray(self.damping_ratio)
            * 2.0
            * math.pi
            * np.asarray(self.natural_frequency_hz)
        )
        return kd


@dataclass
class OscOutput:
    """One control step. Torques N m (3,); pose/velocity/error task-space (3,)."""

    effort: np.ndarray
    effort_ff: np.ndarray
    effort_fb: np.ndarray
    pose: np.ndarray
    velocity: np.ndarray
    error: np.ndarray


class OscLaw:
    """Stateless OSC law over an :class:`ArmModel` (see module docstring).

    Args:
        arm: the controller's rigid-body model.
        actuator_inertia_kgm2: model actuator inertia added to the diagonal of M, (3,).
        viscous_nm_s_rad: model viscous friction b̂ (already scaled), (3,).
        gains: task-space PD gains.
        effort_limit_nm: output saturation, (3,).
        gravity_compensation: add ĝ(q) in mode ``none`` too (mode ``hold`` always has it).
        feedback: False drops the task-space PD (open-loop replay of a cache, experiment E2).
    """

    def __init__(
        self,
        arm: ArmModel,
        actuator_inertia_kgm2: np.ndarray,
        viscous_nm_s_rad: np.ndarray,
        gains: TaskGains,
        effort_limit_nm: np.ndarray,
        gravity_compensation: bool = False,
        feedback: bool = True,
    ) -> None:
        self.arm = arm
        self.feedback = feedback
        self.I = np.diag(np.asarray(actuator_inertia_kgm2, dtype=float))
        self.b = np.asarray(viscous_nm_s_rad, dtype=float)
        self.gains = gains
        self.kp = gains.kp
        self.kd = gains.kd
        self.emax = np.asarray(effort_limit_nm, dtype=float)
        self.gravity_compensation = gravity_compensation
        self.saturations = 0
        from . import fastdyn

        self._fast = fastdyn if fastdyn.AVAILABLE else None
        #: compiled law (closed-form rigid body); False = :meth:`compute_reference` (pinocchio)
        self.use_kernel = fastdyn.AVAILABLE
        self._consts, self._inertia, self._g0 = fastdyn.arm_consts(arm.params)
        self._Ivec = np.asarray(actuator_inertia_kgm2, dtype=float).copy()
        self._zero3 = np.zeros(3)

    def compute(
        self,
        mode: str,
        q: np.ndarray,
        qd: np.ndarray,
        x_d: np.ndarray,
        xd_d: np.ndarray,
        xdd_d: np.ndarray,
        effort_ff: np.ndarray | None = None,
    ) -> OscOutput:
        """Joint torques for measured ``q`` (rad), ``qd`` (rad/s) and reference ``x_d``,
        ``ẋ_d``, ``ẍ_d``. ``effort_ff`` (N m) is required in mode ``cached``.

        Compiled (:func:`fastdyn.osc_law`) when numba is available; :meth:`compute_reference`
        is the same law on pinocchio's terms (they agree to rounding)."""
        fast = self._fast
        if not self.use_kernel or fast is None:
            return self.compute_reference(mode, q, qd, x_d, xd_d, xdd_d, effort_ff)
        code = _MODE_CODES.get(mode)
        if code is None:
            raise ValueError(
                f"unknown compensation mode '{mode}' (expected one of {', '.join(LAW_MODES)})"
            )
        if code == 3:
            if effort_ff is None:
                raise ValueError("mode 'cached' needs effort_ff")
            ff_in = fast.as_f64(effort_ff)
        else:
            ff_in = self._zero3
        f = fast.as_f64
        q = f(q)
        qd = f(qd)
        out = np.empty((6, 3))
        try:
            clipped = fast.osc_law(code, q, qd, f(x_d), f(xd_d), f(xdd_d), ff_in,
                                   *self.kernel_params(), out)
        except ZeroDivisionError:
            raise np.linalg.LinAlgError("Singular matrix") from None
        if clipped:
            self.saturations += 1
        return OscOutput(out[0], out[1], out[2], out[3], out[4], out[5])

    def kernel_params(self) -> LawParams:
        """The law's parameters in the order :func:`fastdyn.osc_law` takes them after the
        inputs: actuator inertia, viscous friction, kp, kd, effort limit, feedback, gravity
        compensation, the arm's constants, link inertias, gravity (the current gains: live
        updates included). :mod:`cacher`'s compiled loop takes the same tuple."""
        return (self._Ivec, self.b, self.kp, self.kd, self.emax, self.feedback,
                self.gravity_compensation, self._consts, self._inertia, self._g0)

    def compute_reference(
        self,
        mode: str,
        q: np.ndarray,
        qd: np.ndarray,
        x_d: np.ndarray,
        xd_d: np.ndarray,
        xdd_d: np.ndarray,
        effort_ff: np.ndarray | None = None,
    ) -> OscOutput:
        """:meth:`compute` on pinocchio's terms (``ArmModel.terms``): the reference."""
        t = self.arm.terms(q, qd)
        xdot = t.J @ qd
        e = x_d - t.pose
        e[2] = float(wrap_angle(e[2]))
        ed = xd_d - xdot
        Mhat = t.M + self.I
        Ji = t.J_inv
        if self.feedback:
            fb = Mhat @ (Ji @ (self.kp * e + self.kd * ed))  # = J^T Λ (kp e + kd ė)
        else:
            fb = np.zeros(3)
        if mode == "hold" or (mode == "none" and self.gravity_compensation):
            ff = t.g.copy()
        elif mode == "none":
            ff = np.zeros(3)
        elif mode == "online":
            ff = Mhat @ (Ji @ (xdd_d - t.jdot_qdot)) + t.v + t.g + self.b * qd
        elif mode == "cached":
            if effort_ff is None:
                raise ValueError("mode 'cached' needs effort_ff")
            ff = np.asarray(effort_ff, dtype=float)
        else:
            raise ValueError(
                f"unknown compensation mode '{mode}' (expected one of {', '.join(LAW_MODES)})"
            )
        tau = ff + fb
        clipped = np.clip(tau, -self.emax, self.emax)
        if np.any(clipped != tau):
            self.saturations += 1
        return OscOutput(clipped, ff, fb, t.pose, xdot, e)
