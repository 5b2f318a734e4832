"""The reference plant of ``valve_sim``: servo valves, oil column, actuators, compliance, links.

Per joint, joint-space equivalent (docs/model.md "The plant, per joint"); all arrays have
shape (3,) = boom, arm, bucket:

- spool, first order with saturation:   ``dx_s/dt = (sat(u) - x_s) / T_v``
- load torque from flow (oil column):   ``dtau_h/dt = k_h (k_q x_s - omega_a)``, bounded by the
  torques supply pressure can make (relief valve);
- actuator side (piston, oil, rod):     ``I_a domega_a/dt = tau_h - tau_f(omega_a) - tau_s``
- compliance (hoses, trapped air):      ``tau_s = K (theta_a - q) + D (omega_a - qd)``
- links (rigid body, pinocchio):        ``M(q) qdd + v(q, qd) + g(q) = tau_s``

With compliance disabled the actuator and the link move as one body:
``(M + I_a) qdd + v + g = tau_h - tau_f``.

Integration: fixed sub-step ``h`` (``step_s``), deterministic. Spool and LuGre state are
advanced with their exact exponential solutions; the link is semi-implicit (symplectic) Euler;
the actuator velocity is implicit in the viscous friction and the spring damping (both stiff at
the default friction levels); the oil column is advanced with the new actuator velocity. Stable
for the default machine at ``h = 2e-4`` s (tests check energy drift and dissipation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from excavator_control.core import fastdyn
from excavator_control.core.arm import ArmModel, ArmParams, load_with_machine
from excavator_control.core.compliance import ComplianceParams, compliance_gains
from excavator_control.core.config import check_joint_vector as _v3
from excavator_control.core.fastdyn import arm_consts
from excavator_control.core.friction import FrictionParams, friction_torque, lugre_update

from .plant_kernel import FRICTION_CODES, pack_params
from .plant_kernel import plant_substeps as _plant_substeps

__all__ = [
    "ValveParams",
    "HydraulicParams",
    "ComplianceParams",
    "SensorParams",
    "PlantParams",
    "PlantState",
    "Plant",
    "load_plant_params",
    "step",
]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ValveParams:
    """Servo valves. ``bandwidth_hz``: first-order spool bandwidth (``T_v = 1/(2 pi f)``);
    ``flow_gain_rad_s``: actuator speed at full spool with no load, rad/s."""

    bandwidth_hz: Vec3
    flow_gain_rad_s: Vec3

    def __post_init__(self) -> None:
        _v3("bandwidth_hz", self.bandwidth_hz, positive=True)
        _v3("flow_gain_rad_s", self.flow_gain_rad_s, positive=True)


@dataclass(frozen=True)
class HydraulicParams:
    """Cylinders in joint-equivalent form: ``tau_h = (p_a A_cap - p_b A_rod) r``.

    ``oil_stiffness_nm_rad`` is ``k_h`` of the oil column (torque per rad of unmatched flow).
    """

    supply_pressure_pa: float
    return_pressure_pa: float
    cap_area_m2: Vec3
    rod_area_m2: Vec3
    moment_arm_m: Vec3
    oil_stiffness_nm_rad: Vec3

    def __post_init__(self) -> None:
        if not self.supply_pressure_pa > self.return_pressure_pa >= 0:
            raise ValueError(
                "need supply_pressure_pa > return_pressure_pa >= 0, got "
                f"{self.supply_pressure_pa}, {self.return_pressure_pa}"
            )
        _v3("cap_area_m2", self.cap_area_m2, positive=True)
        _v3("rod_area_m2", self.rod_area_m2, positive=True)
        _v3("moment_arm_m", self.moment_arm_m, positive=True)
        _v3("oil_stiffness_nm_rad", self.oil_stiffness_nm_rad, positive=True)
        for a, b in zip(self.cap_area_m2, self.rod_area_m2, strict=True):
            if b >= a:
                raise ValueError(
                    f"rod_area_m2 {list(self.rod_area_m2)} must be < cap_area_m2 "
                    f"{list(self.cap_area_m2)}"
                )

    def torque_limits_nm(self) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) hydraulic torque, N m: full supply on one side, return on the other."""
        ps, pr = self.supply_pressure_pa, self.return_pressure_pa
        A, B, r = (np.asarray(x) for x in (self.cap_area_m2, self.rod_area_m2, self.moment_arm_m))
        return (pr * A - ps * B) * r, (ps * A - pr * B) * r


@dataclass(frozen=True)
class SensorParams:
    """Link encoders and chamber pressure transducers.

    Encoder counts: ``round(sign * q * counts_per_rad) + offset_counts``.
    """

    encoder_counts_per_rad: Vec3
    encoder_offset_counts: tuple[int, int, int] = (0, 0, 0)
    encoder_sign: tuple[int, int, int] = (1, 1, 1)
    pressure_noise_std_pa: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        _v3("encoder_counts_per_rad", self.encoder_counts_per_rad, positive=True)
        if any(s not in (-1, 1) for s in self.encoder_sign):
            raise ValueError(f"encoder_sign: each must be 1 or -1, got {list(self.encoder_sign)}")
        if self.pressure_noise_std_pa < 0:
            raise ValueError(
                f"pressure_noise_std_pa must be >= 0, got {self.pressure_noise_std_pa}"
            )


@dataclass(frozen=True)
class PlantParams:
    """Everything ``valve_sim`` simulates (``config/plant.yaml``).

    ``machine_file`` is relative to the plant file's directory (or absolute).
    """

    machine_file: str
    actuator_inertia_kgm2: Vec3
    valve: ValveParams
    hydraulics: HydraulicParams
    friction: FrictionParams
    compliance: ComplianceParams
    sensors: SensorParams
    initial_joint_deg: Vec3
    step_s: float = 2e-4
    mass_scale: float = 1.0

    def __post_init__(self) -> None:
        _v3("actuator_inertia_kgm2", self.actuator_inertia_kgm2, positive=True)
        _v3("initial_joint_deg", self.initial_joint_deg)
        if not 0 < self.step_s <= 1e-3:
            raise ValueError(f"step_s must be in (0, 1e-3] s, got {self.step_s}")
        if self.mass_scale <= 0:
            raise ValueError(f"mass_scale must be > 0, got {self.mass_scale}")


def load_plant_params(path: str | Path) -> tuple[PlantParams, ArmParams]:
    """Load ``plant.yaml`` (top-level key ``plant``) and the machine file it names."""
    return load_with_machine(PlantParams, path, "plant")


@dataclass
class PlantState:
    """Plant state at time ``t`` (s). Arrays (3,): link ``q`` rad, ``qd`` rad/s; actuator
    ``theta_a`` rad, ``omega_a`` rad/s; hydraulic torque ``tau_h`` N m; spool position
    ``spool`` (normalised); LuGre bristle state ``z`` (rad-equivalent)."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    theta_a: np.ndarray
    omega_a: np.ndarray
    tau_h: np.ndarray
    spool: np.ndarray
    z: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def copy(self) -> PlantState:
        return PlantState(
            self.t,
            self.q.copy(),
            self.qd.copy(),
            self.theta_a.copy(),
            self.omega_a.copy(),
            self.tau_h.copy(),
            self.spool.copy(),
            self.z.copy(),
        )


class Plant:
    """Compiled plant: parameters plus the derived constants the integrator needs."""

    def __init__(self, params: PlantParams, arm: ArmParams) -> None:
        self.params = params
        self.arm_params = arm
        self.arm = ArmModel(arm)
        self.n_sub_min = 1
        self.I_a = np.asarray(params.actuator_inertia_kgm2, dtype=float)
        self.T_v = 1.0 / (2.0 * math.pi * np.asarray(params.valve.bandwidth_hz))
        self.k_q = np.asarray(params.valve.flow_gain_rad_s, dtype=float)
        self.k_h = np.asarray(params.hydraulics.oil_stiffness_nm_rad, dtype=float)
        self.tau_min, self.tau_max = params.hydraulics.torque_limits_nm()
        self.b = np.asarray(params.friction.viscous_nm_s_rad, dtype=float)
        c = params.compliance
        self.compliant = c.enabled
        self.K, self.D = compliance_gains(c, self.arm)
        self._A = np.asarray(params.hydraulics.cap_area_m2)
        self._B = np.asarray(params.hydraulics.rod_area_m2)
        self._r = np.asarray(params.hydraulics.moment_arm_m)
        self._lugre = params.friction.model == "lugre"
        self._nonviscous = params.friction.model != "viscous"
        # compiled path (plant_kernel): packed parameters, closed-form rigid body constants
        self.use_kernel = fastdyn.AVAILABLE
        self._P = pack_params(self)
        self._friction_code = FRICTION_CODES[params.friction.model]
        self._consts, self._inertia, self._g0 = arm_consts(arm)
        self._sub_cache: dict[float, tuple[int, float, np.ndarray]] = {}

    # -- state helpers -------------------------------------------------------------------
    def initial_state(self, q0: np.ndarray | None = None) -> PlantState:
        """At rest at ``q0`` (default: ``initial_joint_deg``), springs pre-loaded and the oil
        column holding gravity, so the arm starts in equilibrium."""
        q = (
            np.radians(self.params.initial_joint_deg)
            if q0 is None
            else np.asarray(q0, dtype=float).copy()
        )
        g = self.arm.gravity(q)
        theta_a = q + (g / self.K if self.compliant else 0.0)
        tau_h = np.clip(g, self.tau_min, self.tau_max)
        return PlantState(
            0.0, q, np.zeros(3), theta_a, np.zeros(3), tau_h, np.zeros(3), np.zeros(3)
        )

    def chamber_pressures(self, tau_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Chamber pressures (Pa) that make ``tau_h``: the low side at return pressure."""
        pr = self.params.hydraulics.return_pressure_pa
        F = tau_h / self._r
        pa_hi = (F + pr * self._B) / self._A
        pb_hi = (pr * self._A - F) / self._B
        p_a = np.where(F >= pr * (self._A - self._B), pa_hi, pr)
        p_b = np.where(F >= pr * (self._A - self._B), pr, pb_hi)
        return p_a, p_b

    def torque_from_pressures(self, p_a: np.ndarray, p_b: np.ndarray) -> np.ndarray:
        """Hydraulic torque (N m) from chamber pressures (Pa)."""
        tau_h: np.ndarray = (p_a * self._A - p_b * self._B) * self._r
        return tau_h

    def spring_torque(self, s: PlantState) -> np.ndarray:
        """Torque through the compliance springs, N m (``tau_h`` minus friction when rigid)."""
        if self.compliant:
            tau_s: np.ndarray = self.K * (s.theta_a - s.q) + self.D * (s.omega_a - s.qd)
            return tau_s
        return s.tau_h.copy()

    def energy(self, s: PlantState) -> float:
        """Stored energy, J: link kinetic + gravity potential + actuator kinetic + springs + oil."""
        pin = self.arm._pin
        ke = pin.computeKineticEnergy(self.arm.model, self.arm.data, s.q, s.qd)
        pe = pin.computePotentialEnergy(self.arm.model, self.arm.data, s.q)
        e = ke + pe + float(np.sum(s.tau_h**2 / (2.0 * self.k_h)))
        if self.compliant:
            e += 0.5 * float(np.sum(self.I_a * s.omega_a**2)) + 0.5 * float(
                np.sum(self.K * (s.theta_a - s.q) ** 2)
            )
        else:
            e += 0.5 * float(np.sum(self.I_a * s.qd**2))
        return float(e)

    # -- integration ---------------------------------------------------------------------
    def step(self, s: PlantState, u: np.ndarray, dt: float) -> PlantState:
        """Advance ``dt`` seconds with spool command ``u`` (normalised, (3,)) held.

        Sub-steps of at most ``step_s``; ``dt`` is split into equal sub-steps. Returns a new
        state; ``s`` is not modified. ``u`` outside [-1, 1] is saturated (the valve's stop).

        Runs the compiled sub-step loop (:mod:`.plant_kernel`, closed-form rigid body); without
        numba, or with ``use_kernel=False``, the Python reference :meth:`_step_reference`
        (pinocchio rigid body). Both agree to rounding (tests/test_plant_fast.py).
        """
        if not self.use_kernel:
            return self._step_reference(s, u, dt)
        u = np.asarray(u, dtype=float)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"plant.step: non-finite spool command {u}")
        key = dt
        sub = self._sub_cache.get(key)
        if sub is None:
            n = max(1, int(math.ceil(dt / self.params.step_s - 1e-9)))
            h = dt / n
            sub = (n, h, 1.0 - np.exp(-h / self.T_v))
            if len(self._sub_cache) < 64:
                self._sub_cache[key] = sub
        n, h, a_valve = sub
        X = np.empty((7, 3))
        X[0] = s.q
        X[1] = s.qd
        X[2] = s.theta_a
        X[3] = s.omega_a
        X[4] = s.tau_h
        X[5] = s.spool
        X[6] = s.z
        _plant_substeps(
            X,
            np.clip(u, -1.0, 1.0),
            a_valve,
            n,
            h,
            self.compliant,
            self._friction_code,
            self._P,
            self._consts,
            self._inertia,
            self._g0,
        )
        return PlantState(s.t + dt, X[0], X[1], X[2], X[3], X[4], X[5], X[6])

    def _step_reference(self, s: PlantState, u: np.ndarray, dt: float) -> PlantState:
        """The Python sub-step loop with pinocchio's rigid body: the reference the compiled
        :meth:`step` is tested against (and the path without numba)."""
        if not np.all(np.isfinite(u)):
            raise ValueError(f"plant.step: non-finite spool command {u}")
        n = max(1, int(math.ceil(dt / self.params.step_s - 1e-9)))
        h = dt / n
        u_sat = np.clip(u, -1.0, 1.0)
        q, qd = s.q.copy(), s.qd.copy()
        th, om = s.theta_a.copy(), s.omega_a.copy()
        tau_h, xs, z = s.tau_h.copy(), s.spool.copy(), s.z.copy()
        a_valve = 1.0 - np.exp(-h / self.T_v)
        I, b, K, D = self.I_a, self.b, self.K, self.D
        fp = self.params.friction
        arm = self.arm
        for _ in range(n):
            xs = xs + a_valve * (u_sat - xs)
            # non-viscous friction, explicit in the old actuator velocity
            vel = om if self.compliant else qd
            if self._nonviscous:
                if self._lugre:
                    z, zdot = lugre_update(z, vel, fp, h)
                    tau_nl = friction_torque(vel, fp, z=z, zdot=zdot, include_viscous=False)
                elif fp.model == "cylinder":
                    pa, pb = self.chamber_pressures(tau_h)
                    tau_nl = friction_torque(vel, fp, p_a=pa, p_b=pb, include_viscous=False)
                else:
                    tau_nl = friction_torque(vel, fp, include_viscous=False)
            else:
                tau_nl = np.zeros(3)  # (x - 0 is x, bit for bit: the same results)
            M, bias = arm.dynamics_terms(q, qd)
            if self.compliant:
                # both sides feel the spring stretch of the start of the sub-step (symplectic
                # Euler; the stretch after the link's drift would grow energy without damping)
                stretch = th - q
                tau_s = K * stretch + D * (om - qd)
                qdd = np.linalg.solve(M, tau_s - bias)
                qd = qd + h * qdd
                q = q + h * qd
                om = (I * om + h * (tau_h - K * stretch + D * qd - tau_nl)) / (I + h * (b + D))
                th = th + h * om
                act_vel = om
            else:
                Mt = M + np.diag(I)
                # implicit viscous: (Mt + h b) qd' = Mt qd + h (tau_h - tau_nl - bias)
                qd = np.linalg.solve(Mt + np.diag(h * b), Mt @ qd + h * (tau_h - tau_nl - bias))
                q = q + h * qd
                th, om = q, qd
                act_vel = qd
            tau_h = np.clip(
                tau_h + h * self.k_h * (self.k_q * xs - act_vel), self.tau_min, self.tau_max
            )
        if not self.compliant:
            th, om = q.copy(), qd.copy()
        return PlantState(s.t + dt, q, qd, th, om, tau_h, xs, z)

    def with_params(self, **changes: Any) -> Plant:
        """A new plant with some PlantParams fields replaced."""
        return Plant(replace(self.params, **changes), self.arm_params)


def step(state: PlantState, command: np.ndarray, plant: Plant, dt: float) -> PlantState:
    """Pure functional form: ``step(state, command, params, dt) -> state``."""
    return plant.step(state, command, dt)
