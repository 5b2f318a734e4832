"""Friction models, per joint, in joint-equivalent units (N m, rad/s).

All functions are vectorised over the three joints (arrays of shape (3,)); friction torque is
returned with the sign of the velocity (it is subtracted in the equations of motion).

- ``viscous``:  ``tau = b v``.
- ``stribeck``: Coulomb + Stribeck + viscous, smooth near zero,
  ``tau = (Fc + (Fs - Fc) exp(-(v/vs)^2)) tanh(v/v_eps) + b v``.
- ``lugre``: the LuGre model (paper eqs. 8-9) with bristle state ``z`` (rad),
  ``dz/dt = v - sigma0 |v| z / g(v)``, ``g(v) = Fc + (Fs - Fc) exp(-(v/vs)^2)`` (N m),
  ``tau = sigma0 z + sigma1 dz/dt + b v``. Its steady state (``dz/dt = 0``) is the Stribeck
  curve ``g(v) sign(v) + b v``.
- ``cylinder``: the pressure-dependent cylinder model (paper eq. 10), one parameter set per
  motion direction, evaluated on the cylinder (``v_cyl = r v``, ``F`` in N, ``tau = r F``):
  ``F_dir = s_dir (x1 exp(-x2 |v_cyl|) + x3 |p_a - p_b| + x4 p_b) + x5 v_cyl``, with
  ``s_dir = +1`` extending and ``-1`` retracting, blended smoothly across ``v = 0`` with
  ``tanh(v/v_eps)``. Pressure terms are taken as magnitudes so that friction always opposes
  motion (eq. 10 leaves signs to the identified parameters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import check_joint_vector as _check
from .shapes import Vec3, triple

__all__ = [
    "FrictionParams",
    "CylinderFrictionParams",
    "FRICTION_MODELS",
    "stribeck_curve",
    "friction_torque",
    "lugre_update",
]

FRICTION_MODELS = ("viscous", "stribeck", "lugre", "cylinder")



@dataclass(frozen=True)
class CylinderFrictionParams:
    """Eq. 10 parameters per joint and direction (extend = +, retract = -). Units: x1 N,
    x2 s/m, x3 and x4 m^2 (N per Pa), x5 N s/m; moment arm m."""

    moment_arm_m: Vec3
    x1_extend_n: Vec3
    x2_extend_s_m: Vec3
    x3_extend_m2: Vec3
    x4_extend_m2: Vec3
    x5_extend_n_s_m: Vec3
    x1_retract_n: Vec3
    x2_retract_s_m: Vec3
    x3_retract_m2: Vec3
    x4_retract_m2: Vec3
    x5_retract_n_s_m: Vec3

    def __post_init__(self) -> None:
        _check("moment_arm_m", self.moment_arm_m, positive=True)
        for name in (
            "x1_extend_n",
            "x2_extend_s_m",
            "x3_extend_m2",
            "x4_extend_m2",
            "x5_extend_n_s_m",
            "x1_retract_n",
            "x2_retract_s_m",
            "x3_retract_m2",
            "x4_retract_m2",
            "x5_retract_n_s_m",
        ):
            _check(name, getattr(self, name), nonneg=True)


@dataclass(frozen=True)
class FrictionParams:
    """Friction acting on one side of each joint, joint-equivalent units.

    Attributes:
        model: one of ``viscous``, ``stribeck``, ``lugre``, ``cylinder``.
        viscous_nm_s_rad: viscous coefficient b, N m s/rad (all models).
        coulomb_nm: Coulomb level Fc, N m.
        static_nm: break-away level Fs >= Fc, N m.
        stribeck_velocity_rad_s: Stribeck velocity vs, rad/s.
        smoothing_velocity_rad_s: tanh width v_eps near zero velocity (stribeck, cylinder), rad/s.
        lugre_sigma0_nm_rad: bristle stiffness, N m/rad.
        lugre_sigma1_nm_s_rad: bristle damping, N m s/rad.
        cylinder: eq. 10 parameters (model ``cylinder`` only).
    """

    model: str = "viscous"
    viscous_nm_s_rad: Vec3 = (0.0, 0.0, 0.0)
    coulomb_nm: Vec3 = (0.0, 0.0, 0.0)
    static_nm: Vec3 = (0.0, 0.0, 0.0)
    stribeck_velocity_rad_s: Vec3 = (0.01, 0.01, 0.01)
    smoothing_velocity_rad_s: Vec3 = (1e-3, 1e-3, 1e-3)
    lugre_sigma0_nm_rad: Vec3 = (1e5, 1e5, 1e5)
    lugre_sigma1_nm_s_rad: Vec3 = (0.0, 0.0, 0.0)
    cylinder: CylinderFrictionParams | None = None

    def __post_init__(self) -> None:
        if self.model not in FRICTION_MODELS:
            raise ValueError(
                f"model: unknown friction model '{self.model}' "
                f"(expected one of {', '.join(FRICTION_MODELS)})"
            )
        _check("viscous_nm_s_rad", self.viscous_nm_s_rad, nonneg=True)
        _check("coulomb_nm", self.coulomb_nm, nonneg=True)
        _check("static_nm", self.static_nm, nonneg=True)
        _check("stribeck_velocity_rad_s", self.stribeck_velocity_rad_s, positive=True)
        _check("smoothing_velocity_rad_s", self.smoothing_velocity_rad_s, positive=True)
        _check("lugre_sigma0_nm_rad", self.lugre_sigma0_nm_rad, positive=True)
        _check("lugre_sigma1_nm_s_rad", self.lugre_sigma1_nm_s_rad, nonneg=True)
        if self.model in ("stribeck", "lugre"):
            for fc, fs in zip(self.coulomb_nm, self.static_nm, strict=True):
                if fs < fc:
                    raise ValueError(
                        f"static_nm {list(self.static_nm)} must be >= "
                        f"coulomb_nm {list(self.coulomb_nm)}"
                    )
        if self.model == "lugre" and any(f <= 0 for f in self.coulomb_nm):
            raise ValueError(
                f"coulomb_nm: LuGre needs Fc > 0 on every joint, got {list(self.coulomb_nm)}"
            )
        if self.model == "cylinder" and self.cylinder is None:
            raise ValueError("cylinder: required when model is 'cylinder'")

    def scaled_viscous(self, factor: float) -> FrictionParams:
        """Copy with the viscous coefficients multiplied by ``factor`` (mismatch studies)."""
        from dataclasses import replace

        return replace(
            self, viscous_nm_s_rad=triple(float(b) * factor for b in self.viscous_nm_s_rad)
        )


def stribeck_curve(v: np.ndarray, p: FrictionParams) -> np.ndarray:
    """Steady-state friction magnitude ``g(v) = Fc + (Fs - Fc) exp(-(v/vs)^2)``, N m, (3,)."""
    fc = np.asarray(p.coulomb_nm)
    fs = np.asarray(p.static_nm)
    vs = np.asarray(p.stribeck_velocity_rad_s)
    g: np.ndarray = fc + (fs - fc) * np.exp(-((v / vs) ** 2))
    return g


def friction_torque(
    v: np.ndarray,
    p: FrictionParams,
    z: np.ndarray | None = None,
    zdot: np.ndarray | None = None,
    p_a: np.ndarray | None = None,
    p_b: np.ndarray | None = None,
    include_viscous: bool = True,
) -> np.ndarray:
    """Friction torque at joint velocity ``v`` (rad/s, (3,)), N m, same sign as ``v``.

    ``z``/``zdot`` (rad, rad/s) are the LuGre state and its rate (model ``lugre``);
    ``p_a``/``p_b`` (Pa) the chamber pressures (model ``cylinder``). ``include_viscous=False``
    leaves out ``b v`` (the integrator treats that part implicitly).
    """
    b = np.asarray(p.viscous_nm_s_rad)
    out = b * v if include_viscous else np.zeros_like(v)
    m = p.model
    if m == "viscous":
        return out
    if m == "stribeck":
        eps = np.asarray(p.smoothing_velocity_rad_s)
        tau: np.ndarray = out + stribeck_curve(v, p) * np.tanh(v / eps)
        return tau
    if m == "lugre":
        if z is None or zdot is None:
            raise ValueError("friction_torque: LuGre needs the bristle state z and its rate zdot")
        tau_lugre: np.ndarray = (
            out + np.asarray(p.lugre_sigma0_nm_rad) * z + np.asarray(p.lugre_sigma1_nm_s_rad) * zdot
        )
        return tau_lugre
    # cylinder (eq. 10)
    c = p.cylinder
    assert c is not None
    if p_a is None or p_b is None:
        raise ValueError("friction_torque: the cylinder model needs chamber pressures p_a, p_b")
    r = np.asarray(c.moment_arm_m)
    vc = r * v
    dp = np.abs(p_a - p_b)
    f_ext = (
        np.asarray(c.x1_extend_n) * np.exp(-np.asarray(c.x2_extend_s_m) * np.abs(vc))
        + np.asarray(c.x3_extend_m2) * dp
        + np.asarray(c.x4_extend_m2) * p_b
    )
    f_ret = (
        np.asarray(c.x1_retract_n) * np.exp(-np.asarray(c.x2_retract_s_m) * np.abs(vc))
        + np.asarray(c.x3_retract_m2) * dp
        + np.asarray(c.x4_retract_m2) * p_b
    )
    eps = np.asarray(p.smoothing_velocity_rad_s) * r
    s = 0.5 * (1.0 + np.tanh(vc / eps))
    visc = np.where(vc >= 0, np.asarray(c.x5_extend_n_s_m), np.asarray(c.x5_retract_n_s_m)) * vc
    # the direction's level, blended by s, times tanh: zero at v = 0 and always opposing motion
    force = np.tanh(vc / eps) * (s * f_ext + (1.0 - s) * f_ret) + visc
    tau_cyl: np.ndarray = out + r * force
    return tau_cyl


def lugre_update(
    z: np.ndarray, v: np.ndarray, p: FrictionParams, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Advance the LuGre bristle state over ``dt`` (s) with ``v`` held constant.

    Exact solution of the linear ODE ``dz/dt = v - a z`` with ``a = sigma0 |v| / g(v)``:
    ``z' = z_ss + (z - z_ss) exp(-a dt)``, ``z_ss = v / a``; unconditionally stable, however
    stiff. Returns ``(z_new, zdot)`` with ``zdot`` the mean rate over the step.
    """
    s0 = np.asarray(p.lugre_sigma0_nm_rad)
    g = stribeck_curve(v, p)
    a = s0 * np.abs(v) / g
    decay = np.exp(-a * dt)
    small = a * dt < 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        z_ss = np.where(small, 0.0, v / np.where(small, 1.0, a))
    z_new = np.where(small, z + v * dt, z_ss + (z - z_ss) * decay)
    return z_new, (z_new - z) / dt
