"""The one model of the excavator arm: parameters, URDF, and rigid-body terms via pinocchio.

Planar three-link arm (boom, arm, bucket) in the boom-foot frame: x forward, y up, gravity
along -y. Joint angles ``q = (alpha, beta, gamma)``: boom angle absolute from +x, arm angle
relative to the boom, bucket angle relative to the arm. The task vector of the bucket tip is
``x = (x_m, y_m, theta_rad)`` with ``theta = alpha + beta + gamma``.

One source of truth: ``config/machine.yaml`` -> :class:`ArmParams` -> :func:`urdf_from_params`
-> ``urdf/excavator_arm.urdf`` (generated; ``python -m excavator_control.core.arm`` rewrites it,
a test checks it is in sync). :class:`ArmModel` builds its pinocchio model from the same URDF
text, so the sim, the controller and the cacher all use identical rigid-body terms; the plant
and the controller's model may still differ in parameters (e.g. ``mass_scale``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .config import check_joint_vector as _vec3
from .config import load_dataclass
from .kinematics import PlanarArmKinematics
from .shapes import triple

__all__ = [
    "ArmParams",
    "ArmTerms",
    "ArmModel",
    "urdf_from_params",
    "load_arm_params",
    "load_with_machine",
    "with_payload",
]

N_JOINTS = 3


@dataclass(frozen=True)
class ArmParams:
    """Geometry and rigid-body parameters of the arm (``config/machine.yaml``).

    Attributes:
        joint_names: names of the three joints, base to tip.
        link_length_m: pin-to-pin lengths; the bucket's is pin to tip, m.
        link_mass_kg: link masses, kg.
        link_com_m: centre of mass of each link in its own frame (x along the link), m.
        link_inertia_com_kgm2: inertia about the z axis through the centre of mass, kg m^2.
        joint_lower_deg / joint_upper_deg: joint limits, degrees.
        joint_velocity_limit_rad_s: flow-limited joint speed (valve fully open, no load), rad/s.
        joint_effort_limit_nm: actuator torque limit (supply pressure x area x arm), N m.
        gravity_m_s2: gravitational acceleration, m/s^2, acting along -y.
        mass_scale: multiplies every mass and inertia (sensitivity studies, T6).
    """

    joint_names: tuple[str, str, str]
    link_length_m: tuple[float, float, float]
    link_mass_kg: tuple[float, float, float]
    link_com_m: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    link_inertia_com_kgm2: tuple[float, float, float]
    joint_lower_deg: tuple[float, float, float]
    joint_upper_deg: tuple[float, float, float]
    joint_velocity_limit_rad_s: tuple[float, float, float]
    joint_effort_limit_nm: tuple[float, float, float]
    gravity_m_s2: float = 9.81
    mass_scale: float = 1.0

    def __post_init__(self) -> None:
        if len(set(self.joint_names)) != N_JOINTS or not all(self.joint_names):
            raise ValueError(
                f"joint_names: need {N_JOINTS} distinct non-empty names, got {self.joint_names}"
            )
        _vec3("link_length_m", self.link_length_m, positive=True)
        _vec3("link_mass_kg", self.link_mass_kg, positive=True)
        _vec3("link_inertia_com_kgm2", self.link_inertia_com_kgm2, positive=True)
        _vec3("joint_velocity_limit_rad_s", self.joint_velocity_limit_rad_s, positive=True)
        _vec3("joint_effort_limit_nm", self.joint_effort_limit_nm, positive=True)
        limits = zip(self.joint_lower_deg, self.joint_upper_deg, self.joint_names, strict=True)
        for lo, hi, n in limits:
            if not lo < hi:
                raise ValueError(f"joint limits of '{n}': lower {lo} deg must be < upper {hi} deg")
        if self.gravity_m_s2 < 0:
            raise ValueError(f"gravity_m_s2 must be >= 0, got {self.gravity_m_s2}")
        if self.mass_scale <= 0:
            raise ValueError(f"mass_scale must be > 0, got {self.mass_scale}")

    @property
    def lower_rad(self) -> np.ndarray:
        """Lower joint limits, rad, shape (3,)."""
        return np.radians(self.joint_lower_deg)

    @property
    def upper_rad(self) -> np.ndarray:
        """Upper joint limits, rad, shape (3,)."""
        return np.radians(self.joint_upper_deg)

    def kinematics(self) -> PlanarArmKinematics:
        """The arm's closed-form kinematics: link lengths, joint limits (rad) and names."""
        return PlanarArmKinematics(
            self.link_length_m,
            triple(float(v) for v in self.lower_rad),
            triple(float(v) for v in self.upper_rad),
            joint_names=self.joint_names,
        )

    def scaled(self, mass_scale: float) -> ArmParams:
        """Copy with ``mass_scale`` multiplied (masses and inertias)."""
        return replace(self, mass_scale=self.mass_scale * mass_scale)


def with_payload(p: ArmParams, mass_kg: float, com_m: tuple[float, float]) -> ArmParams:
    """Copy of ``p`` with a point mass ``mass_kg`` (kg) at ``com_m`` (m, (x, y) in the bucket
    link's frame: x from the bucket pin towards the tip) added to the bucket (last) link.

    The link's mass, centre of mass and inertia about it (parallel-axis theorem) become those
    of the link plus the point mass, exactly. ``mass_kg`` is physical (not multiplied by
    ``p.mass_scale``: the stored link values are divided by it so that the URDF's scaling gives
    the right total); a later :meth:`ArmParams.scaled` scales the payload too. A negative
    ``mass_kg`` removes mass (an identification's correction step) and is refused if the link
    would be left with a mass or inertia <= 0. ``mass_kg == 0`` returns ``p`` itself.
    """
    m = float(mass_kg)
    cx, cy = (float(v) for v in com_m)
    if not all(math.isfinite(v) for v in (m, cx, cy)):
        raise ValueError(f"payload: mass {mass_kg} kg and com {com_m} m must be finite")
    if m == 0.0:
        return p
    s = p.mass_scale
    k = N_JOINTS - 1
    mb = p.link_mass_kg[k] * s
    bx, by = p.link_com_m[k]
    ib = p.link_inertia_com_kgm2[k] * s
    mt = mb + m
    if mt <= 0:
        raise ValueError(f"payload: mass {m:g} kg leaves the bucket link with {mt:g} kg (<= 0)")
    nx, ny = (mb * bx + m * cx) / mt, (mb * by + m * cy) / mt
    it = ib + mb * ((bx - nx) ** 2 + (by - ny) ** 2) + m * ((cx - nx) ** 2 + (cy - ny) ** 2)
    if it <= 0:
        raise ValueError(f"payload: mass {m:g} kg leaves the bucket link's inertia {it:g} (<= 0)")
    com = list(p.link_com_m)
    com[k] = (nx, ny)
    mass, inertia = list(p.link_mass_kg), list(p.link_inertia_com_kgm2)
    mass[k], inertia[k] = mt / s, it / s
    return replace(
        p, link_mass_kg=triple(mass), link_com_m=triple(com), link_inertia_com_kgm2=triple(inertia)
    )


def load_arm_params(path: str | Path) -> ArmParams:
    """Load ``config/machine.yaml`` (top-level key ``arm``)."""
    return load_dataclass(ArmParams, path, section="arm")


def load_with_machine(cls: type[Any], path: str | Path, section: str) -> tuple[Any, ArmParams]:
    """Load dataclass ``cls`` from the single top-level ``section`` of ``path``, and the
    machine file its ``machine_file`` names (relative to ``path``'s directory, or absolute)
    with its ``mass_scale`` applied: ``(params, ArmParams)``. Used by plant.yaml and model.yaml."""
    path = Path(path)
    params: Any = load_dataclass(cls, path, section=section)  # any class with machine_file
    mf = Path(params.machine_file)
    if not mf.is_absolute():
        mf = path.parent / mf
    return params, load_arm_params(mf).scaled(params.mass_scale)


def urdf_from_params(p: ArmParams, name: str = "excavator_arm") -> str:
    """URDF of the arm: revolute joints about z, links along their local x, a fixed tip frame.

    Gravity is not part of URDF; the model uses (0, -g, 0) (y up). Inertias about x and y are
    set equal to the z inertia (irrelevant in the plane, keeps the tensor physical).
    """
    s = p.mass_scale
    names = p.joint_names
    lines = [
        '<?xml version="1.0"?>',
        "<!-- GENERATED from config/machine.yaml by `python -m excavator_control.core.arm`;",
        "     do not edit by hand. Frame: x forward, y up (gravity along -y), joints about z. -->",
        f'<robot name="{name}">',
        '  <link name="base_link"/>',
    ]
    parent = "base_link"
    offset = 0.0
    for i, jn in enumerate(names):
        m = p.link_mass_kg[i] * s
        izz = p.link_inertia_com_kgm2[i] * s
        cx, cy = p.link_com_m[i]
        lines += [
            f'  <link name="{jn}_link">',
            "    <inertial>",
            f'      <origin xyz="{cx!r} {cy!r} 0" rpy="0 0 0"/>',
            f'      <mass value="{m!r}"/>',
            f'      <inertia ixx="{izz!r}" ixy="0" ixz="0" iyy="{izz!r}" iyz="0" izz="{izz!r}"/>',
            "    </inertial>",
            "  </link>",
            f'  <joint name="{jn}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="{jn}_link"/>',
            f'    <origin xyz="{offset!r} 0 0" rpy="0 0 0"/>',
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{math.radians(p.joint_lower_deg[i])!r}" '
            f'upper="{math.radians(p.joint_upper_deg[i])!r}" '
            f'effort="{p.joint_effort_limit_nm[i]!r}" '
            f'velocity="{p.joint_velocity_limit_rad_s[i]!r}"/>',
            "  </joint>",
        ]
        parent = f"{jn}_link"
        offset = p.link_length_m[i]
    lines += [
        '  <link name="tip"/>',
        '  <joint name="tip_fixed" type="fixed">',
        f'    <parent link="{parent}"/>',
        '    <child link="tip"/>',
        f'    <origin xyz="{offset!r} 0 0" rpy="0 0 0"/>',
        "  </joint>",
        "</robot>",
        "",
    ]
    return "\n".join(lines)


@dataclass
class ArmTerms:
    """Rigid-body terms at one state. Shapes: pose (3,), J (3,3), jdot_qdot (3,), M (3,3),
    v (3,), g (3,). Units: m, rad, N m, kg m^2."""

    pose: np.ndarray
    J: np.ndarray
    jdot_qdot: np.ndarray
    M: np.ndarray
    v: np.ndarray
    g: np.ndarray
    _Jinv: np.ndarray | None = field(default=None, repr=False)

    @property
    def J_inv(self) -> np.ndarray:
        """Inverse task Jacobian (3,3); raises ``numpy.linalg.LinAlgError`` when singular."""
        if self._Jinv is None:
            self._Jinv = np.linalg.inv(self.J)
        return self._Jinv

    def task_space(
        self, M_total: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Operational-space terms (paper eqs. 5-7): ``M_x``, ``v_x``, ``g_x``.

        ``M_x = J^-T M J^-1``, ``v_x = J^-T v - M_x J̇ q̇``, ``g_x = J^-T g``. ``M_total``
        replaces ``M`` (e.g. link plus actuator inertia) when given.
        """
        M = self.M if M_total is None else M_total
        Ji = self.J_inv
        JiT = Ji.T
        Mx = JiT @ M @ Ji
        vx = JiT @ self.v - Mx @ self.jdot_qdot
        gx = JiT @ self.g
        return Mx, vx, gx


class ArmModel:
    """Pinocchio model of the arm built from the generated URDF.

    Methods take joint arrays of shape (3,) in rad and rad/s. Not thread-safe (one pinocchio
    ``Data`` per instance).
    """

    def __init__(self, params: ArmParams) -> None:
        import pinocchio as pin  # local: keeps `import excavator_control.core` light

        self._pin = pin
        self.params = params
        self.urdf = urdf_from_params(params)
        self.model = pin.buildModelFromXML(self.urdf)
        self.model.gravity.linear = np.array([0.0, -params.gravity_m_s2, 0.0])
        self.data = self.model.createData()
        self.tip_frame = self.model.getFrameId("tip")
        self._rows = [0, 1, 5]  # vx, vy, wz
        self._zero = np.zeros(self.model.nv)
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def tip_pose(self, q: np.ndarray) -> np.ndarray:
        """Tip pose (x m, y m, theta rad), shape (3,)."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, q)
        t = self.data.oMf[self.tip_frame].translation
        return np.array([t[0], t[1], float(q[0] + q[1] + q[2])])

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space mass matrix M(q), kg m^2, (3,3), symmetric."""
        M = self._pin.crba(self.model, self.data, q)
        M_sym: np.ndarray = np.triu(M) + np.triu(M, 1).T
        return M_sym

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torques g(q), N m, (3,)."""
        g: np.ndarray = self._pin.computeGeneralizedGravity(self.model, self.data, q).copy()
        return g

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Coriolis/centrifugal plus gravity, v(q, qd) + g(q), N m, (3,)."""
        v: np.ndarray = self._pin.nonLinearEffects(self.model, self.data, q, qd).copy()
        return v

    def dynamics_terms(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(M, v + g)``: what the plant integrator needs each sub-step."""
        pin = self._pin
        M = pin.crba(self.model, self.data, q)
        M = np.triu(M) + np.triu(M, 1).T
        b = pin.nonLinearEffects(self.model, self.data, q, qd).copy()
        return M, b

    def terms(self, q: np.ndarray, qd: np.ndarray) -> ArmTerms:
        """All rigid-body and kinematic terms at (q, qd); see :class:`ArmTerms`."""
        pin = self._pin
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, qd, self._zero)
        pin.updateFramePlacements(model, data)
        t = data.oMf[self.tip_frame].translation
        pose = np.array([t[0], t[1], float(q[0] + q[1] + q[2])])
        pin.computeJointJacobians(model, data, q)
        J6 = pin.getFrameJacobian(model, data, self.tip_frame, self._lwa)
        J = J6[self._rows, :].copy()
        acc = pin.getFrameClassicalAcceleration(model, data, self.tip_frame, self._lwa)
        jdqd = np.array([acc.linear[0], acc.linear[1], acc.angular[2]])
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        nle = pin.nonLinearEffects(model, data, q, qd).copy()
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        return ArmTerms(pose=pose, J=J, jdot_qdot=jdqd, M=M, v=nle - g, g=g)


def _main() -> None:
    """Regenerate ``urdf/excavator_arm.urdf`` from ``config/machine.yaml`` (repo checkout)."""
    import argparse

    root = Path(__file__).resolve().parents[3]
    ap = argparse.ArgumentParser(description=_main.__doc__)
    ap.add_argument("--machine", default=str(root / "config" / "machine.yaml"))
    ap.add_argument("--out", default=str(root / "urdf" / "excavator_arm.urdf"))
    a = ap.parse_args()
    Path(a.out).write_text(urdf_from_params(load_arm_params(a.machine)), encoding="utf-8")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    _main()
