"""The compliance of a hydraulic joint: damped springs between actuator and link (paper Fig. 4).

Shared physics: the plant (excavator_sim.core.plant) and the controller's simple model
(:mod:`.model`) both use it, so neither depends on the other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .arm import ArmModel
from .config import check_joint_vector as _v3
from .shapes import Vec3

__all__ = ["ComplianceParams", "compliance_gains"]



@dataclass(frozen=True)
class ComplianceParams:
    """Damped springs between actuator and link (paper Fig. 4).

    ``K = M_jj (2 pi f_n)^2``, ``D = 2 zeta sqrt(K M_jj)`` with ``M_jj`` the link-side diagonal
    of the mass matrix at ``reference_joint_deg`` (default: the Fig. 11 step pose).
    """

    enabled: bool
    natural_frequency_hz: Vec3 = (2.5, 5.0, 5.0)
    damping_ratio: Vec3 = (0.25, 0.70, 0.25)
    reference_joint_deg: Vec3 = (16.3, -52.3, -84.0)

    def __post_init__(self) -> None:
        _v3("natural_frequency_hz", self.natural_frequency_hz, positive=True)
        _v3("damping_ratio", self.damping_ratio, nonneg=True)
        _v3("reference_joint_deg", self.reference_joint_deg)


def compliance_gains(c: ComplianceParams, arm: ArmModel) -> tuple[np.ndarray, np.ndarray]:
    """Spring stiffness K (N m/rad) and damping D (N m s/rad), each (3,)."""
    Mref = np.diag(arm.mass_matrix(np.radians(c.reference_joint_deg)))
    w = 2.0 * math.pi * np.asarray(c.natural_frequency_hz)
    K = Mref * w**2
    D = 2.0 * np.asarray(c.damping_ratio) * np.sqrt(K * Mref)
    return K, D
