"""The controller's simple model: rigid body + actuator inertia + viscous friction, optionally
with the compliance springs. Used for online compensation (paper eq. 2) and by the cacher,
whose forward simulation (:class:`ModelSim`) drives it with joint torques directly.

``config/model.yaml`` (top-level key ``model``). It may differ from the plant
(``config/plant.yaml``): that is how the friction-mismatch experiments (E1-E3) are set up
(``friction_scale``), and how a model refitted by ``identify`` is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .arm import ArmModel, ArmParams, load_with_machine, with_payload
from .compliance import ComplianceParams, compliance_gains
from .config import check_joint_vector as _v3
from .config import to_mapping
from .shapes import Vec3

if TYPE_CHECKING:
    from .fastdyn import ModelKernelParams

__all__ = [
    "ComplianceParams",
    "ModelParams",
    "load_model_params",
    "ModelSim",
    "ModelState",
    "compliance_gains",
]



@dataclass(frozen=True)
class ModelParams:
    """The controller's model (``config/model.yaml``).

    Attributes:
        machine_file: machine YAML (relative to this file's directory, or absolute).
        actuator_inertia_kgm2: actuator-side inertia added to the link diagonal, kg m^2.
        viscous_nm_s_rad: viscous friction b per joint, N m s/rad.
        friction_scale: multiplies ``viscous_nm_s_rad`` (E1-E3: 0.9, 1.0, 1.1).
        mass_scale: multiplies the machine's masses and inertias.
        compliance: the springs as the model knows them; the cacher's forward simulation uses
            them when ``enabled`` and the cache asks for a compliant model (Fig. 11's 12 Hz cache
            uses the stiff model). Online compensation never uses them.
        payload_mass_kg: a load in the bucket, as a point mass, kg (0 = none); fitted by
            ``excavator_identify --payload``. :func:`load_model_params` adds it to the bucket link
            (:func:`excavator_control.core.arm.with_payload`), so it is part of the rigid body
            everywhere the model is used (and of the tables' model hash).
        payload_com_m: where that point mass sits, (x, y) in the bucket link's frame, m.
    """

    machine_file: str
    actuator_inertia_kgm2: Vec3
    viscous_nm_s_rad: Vec3
    compliance: ComplianceParams
    friction_scale: float = 1.0
    mass_scale: float = 1.0
    payload_mass_kg: float = 0.0
    payload_com_m: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.payload_mass_kg) and self.payload_mass_kg >= 0):
            raise ValueError(f"payload_mass_kg must be >= 0 (kg), got {self.payload_mass_kg}")
        if len(self.payload_com_m) != 2 or not all(math.isfinite(v) for v in self.payload_com_m):
            raise ValueError(
                f"payload_com_m must be 2 finite numbers (x, y in the bucket frame, m), "
                f"got {list(self.payload_com_m)}"
            )
        _v3("actuator_inertia_kgm2", self.actuator_inertia_kgm2, nonneg=True)
        _v3("viscous_nm_s_rad", self.viscous_nm_s_rad, nonneg=True)
        if self.friction_scale < 0:
            raise ValueError(f"friction_scale must be >= 0, got {self.friction_scale}")
        if self.mass_scale <= 0:
            raise ValueError(f"mass_scale must be > 0, got {self.mass_scale}")

    @property
    def b(self) -> np.ndarray:
        """Effective viscous friction (scaled), N m s/rad, (3,)."""
        return np.asarray(self.viscous_nm_s_rad, dtype=float) * self.friction_scale

    def with_(self, **changes: Any) -> ModelParams:
        """Copy with fields replaced; ``compliance_enabled=`` toggles the springs."""
        if "compliance_enabled" in changes:
            changes["compliance"] = replace(
                self.compliance, enabled=changes.pop("compliance_enabled")
            )
        return replace(self, **changes)

    def identity(self, arm: ArmParams) -> dict[str, Any]:
        """JSON-able identity of the model for matching feedforward tables: rigid body,
        actuator inertia and (scaled) viscous friction. The springs are not part of it: whether
        a cache was simulated with them is a property of the cache (its controller record)."""
        return {
            "arm": to_mapping(arm),
            "actuator_inertia_kgm2": list(self.actuator_inertia_kgm2),
            "viscous_nm_s_rad": [float(b) for b in self.b],
        }


def load_model_params(path: str | Path) -> tuple[ModelParams, ArmParams]:
    """Load ``model.yaml`` (top-level key ``model``) and the machine file it names; the
    returned arm carries the model's payload (``payload_mass_kg`` at ``payload_com_m``)."""
    mp, arm = load_with_machine(ModelParams, path, "model")
    return mp, with_payload(arm, mp.payload_mass_kg, mp.payload_com_m)


@dataclass
class ModelState:
    """State of the model simulation: link q, qd; actuator theta_a, omega_a (rad, rad/s)."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    theta_a: np.ndarray
    omega_a: np.ndarray


class ModelSim:
    """Forward simulation of the simple model under joint torque ``tau`` (N m) applied at the
    actuator: rigid ``(M + I_a) qdd + v + g + b qd = tau``, or with springs
    ``I_a omega_a' = tau - b omega_a - tau_s``, ``M qdd + v + g = tau_s``. Fixed sub-step,
    semi-implicit, viscous terms implicit."""

    def __init__(
        self, mp: ModelParams, arm: ArmParams, step_s: float = 5e-4, compliant: bool | None = None
    ) -> None:
        self.mp = mp
        self.arm = ArmModel(arm)
        self.I = np.asarray(mp.actuator_inertia_kgm2, dtype=float)
        self.b = mp.b
        self.step_s = step_s
        self.compliant = mp.compliance.enabled if compliant is None else compliant
        self.K, self.D = compliance_gains(mp.compliance, self.arm)
        if self.compliant and np.any(self.I <= 0):
            raise ValueError("a compliant model needs actuator_inertia_kgm2 > 0 on every joint")
        from . import fastdyn

        self._fast = fastdyn if fastdyn.AVAILABLE else None
        self.use_kernel = fastdyn.AVAILABLE
        self._consts, self._inertia, self._g0 = fastdyn.arm_consts(arm)

    def initial_state(self, q0: np.ndarray) -> ModelState:
        q0 = np.asarray(q0, dtype=float)
        g = self.arm.gravity(q0)
        th = q0 + (g / self.K if self.compliant else 0.0)
        return ModelState(0.0, q0.copy(), np.zeros(3), th, np.zeros(3))

    def kernel_params(self) -> ModelKernelParams:
        """The model's parameters in the order :func:`fastdyn.model_substeps` takes them after
        the state, torque and sub-steps: actuator inertia, viscous friction, spring stiffness
        and damping, compliant, the arm's constants, link inertias, gravity (also
        :mod:`cacher`'s compiled loop)."""
        return (self.I, self.b, self.K, self.D, self.compliant, self._consts, self._inertia,
                self._g0)

    def substeps(self, dt: float) -> tuple[int, float]:
        """``(n, h)``: the sub-steps of one step of ``dt`` s (``n`` of ``h = dt / n`` s, the
        fewest with ``h <= step_s``)."""
        n = max(1, int(math.ceil(dt / self.step_s - 1e-9)))
        return n, dt / n

    def step(self, s: ModelState, tau: np.ndarray, dt: float) -> ModelState:
        """Advance ``dt`` s under joint torque ``tau`` (N m, (3,)) held; returns a new state.

        Compiled sub-steps (:func:`fastdyn.model_substeps`, closed-form rigid body) when numba
        is available and ``use_kernel``; otherwise :meth:`_step_reference` (pinocchio)."""
        fast = self._fast
        if not self.use_kernel or fast is None:
            return self._step_reference(s, tau, dt)
        n, h = self.substeps(dt)
        q, qd, th, om = s.q.copy(), s.qd.copy(), s.theta_a.copy(), s.omega_a.copy()
        fast.model_substeps(q, qd, th, om, fast.as_f64(tau), n, h, *self.kernel_params())
        return ModelState(s.t + dt, q, qd, th, om)

    def _step_reference(self, s: ModelState, tau: np.ndarray, dt: float) -> ModelState:
        """Python sub-step loop with pinocchio's rigid body (reference of :meth:`step`)."""
        n, h = self.substeps(dt)
        q, qd, th, om = s.q.copy(), s.qd.copy(), s.theta_a.copy(), s.omega_a.copy()
        I, b, K, D = self.I, self.b, self.K, self.D
        for _ in range(n):
            M, bias = self.arm.dynamics_terms(q, qd)
            if self.compliant:
                stretch = th - q  # both sides see the same stretch (energy-consistent order)
                tau_s = K * stretch + D * (om - qd)
                qd = qd + h * np.linalg.solve(M, tau_s - bias)
                q = q + h * qd
                om = (I * om + h * (tau - K * stretch + D * qd)) / (I + h * (b + D))
                th = th + h * om
            else:
                Mt = M + np.diag(I)
                qd = np.linalg.solve(Mt + np.diag(h * b), Mt @ qd + h * (tau - bias))
                q = q + h * qd
                th, om = q, qd
        return ModelState(s.t + dt, q, qd, th.copy(), om.copy())
