"""The compensation cacher (the paper's contribution, Fig. 8), ROS-free.

Forward-simulate the controller's simple model (rigid body + actuator inertia + viscous
friction, with or without the compliance springs) along a known reference trajectory, under a
*simulated* operational-space controller with model compensation (mode ``online`` on the model
itself: in simulation the model is exact, so this loop is well behaved). The joint torques that
simulated controller commanded are cached as a :class:`FeedforwardTable` and later played back
open loop beside the live task-space PD (mode ``cached``).

The simulated controller's gains may differ from the live one's: Fig. 11 caches a 12 Hz
controller on a stiff model (springs removed) and replays it under 3 Hz feedback.

Deterministic: same inputs, same table contents (only ``created_utc`` differs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arm import ArmParams
from .config import to_mapping
from .controller import ControllerCore
from .kinematics import PlanarArmKinematics
from .model import ModelParams, ModelSim
from .osc import TaskGains
from .table import FeedforwardTable

__all__ = ["CacheSpec", "cache_trajectory", "controller_description", "CACHER_VERSION"]

CACHER_VERSION = "1"


@dataclass(frozen=True)
class CacheSpec:
    """The simulated controller of a cache.

    Attributes:
        gains: task-space PD of the simulated controller.
        rate_hz: simulated control rate = table rate, Hz.
        settle_s: simulated time after the trajectory's end, s.
        step_s: model integration step, s.
        elbow: IK branch for the start pose.
        compliant: simulate the model with its springs (if the model has them enabled);
            False = the "stiff model" of Fig. 11.
    """

    gains: TaskGains
    rate_hz: float = 500.0
    settle_s: float = 1.0
    step_s: float = 5e-4
    elbow: str = "down"
    compliant: bool = True

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 10000.0:
            raise ValueError(f"rate_hz must be in [1, 10000], got {self.rate_hz}")
        if self.settle_s < 0:
            raise ValueError(f"settle_s must be >= 0, got {self.settle_s}")
        if not 0 < self.step_s <= 1.0 / self.rate_hz:
            raise ValueError(f"step_s must be in (0, 1/rate_hz], got {self.step_s}")


def controller_description(spec: CacheSpec, model: ModelParams) -> dict:
    """JSON-able description of the simulated controller and of how the model was simulated
    (hashed into the table): gains, rate, and the springs actually used."""
    springs = spec.compliant and model.compliance.enabled
    return {
        "compliance": to_mapping(model.compliance) if springs else None,
        "natural_frequency_hz": list(spec.gains.natural_frequency_hz),
        "damping_ratio": list(spec.gains.damping_ratio),
        "rate_hz": spec.rate_hz,
        "settle_s": spec.settle_s,
        "step_s": spec.step_s,
        "elbow": spec.elbow,
        "law": "osc-online-on-model",
    }


def cache_trajectory(
    model: ModelParams,
    arm: ArmParams,
    trajectory,
    spec: CacheSpec,
    progress=None,
) -> FeedforwardTable:
    """Forward-simulate and return the feedforward table (not yet saved).

    Args:
        model: the simple model (its ``friction_scale`` applies).
        arm: rigid-body parameters of the model (``mass_scale`` applied).
        trajectory: a core.trajectory object; the model starts at rest at its first pose.
        spec: the simulated controller.
        progress: optional callable ``progress(fraction)`` called about every 1 % of the run.
    """
    kin = PlanarArmKinematics(tuple(arm.link_length_m), tuple(arm.lower_rad), tuple(arm.upper_rad))
    x0 = np.asarray(trajectory.sample(0.0)[0], dtype=float)
    q0 = kin.ik(x0, elbow=spec.elbow)
    sim = ModelSim(model, arm, step_s=spec.step_s, compliant=spec.compliant and model.compliance.enabled)
    ctrl = ControllerCore(arm, model, spec.gains, np.asarray(arm.joint_effort_limit_nm), settle_s=spec.settle_s)
    s = sim.initial_state(q0)
    dt = 1.0 / spec.rate_hz
    duration = float(trajectory.end_time_s) + spec.settle_s
    n = int(np.floor(duration * spec.rate_hz + 1e-9)) + 1
    efforts = np.zeros((n, 3))
    qs = np.zeros((n, 3))
    poses = np.zeros((n, 3))
    ctrl.start_goal(trajectory, "online", 0.0)
    every = max(1, n // 100)
    for k in range(n):
        t = k * dt
        cs = ctrl.step(t, s.q, s.qd)
        efforts[k] = cs.out.effort
        qs[k] = s.q
        poses[k] = cs.out.pose
        if not np.all(np.isfinite(cs.out.effort)):
            raise FloatingPointError(f"cacher: non-finite effort at t = {t:.3f} s (model diverged)")
        s = sim.step(s, cs.out.effort, dt)
        if progress is not None and k % every == 0:
            progress(k / n)
    if progress is not None:
        progress(1.0)
    return FeedforwardTable.create(
        efforts,
        rate_hz=spec.rate_hz,
        joint_names=list(arm.joint_names),
        trajectory_name=trajectory.name,
        trajectory_hash=trajectory.content_hash,
        model=model.identity(arm),
        controller=controller_description(spec, model),
        creator_tool="compensation_cacher",
        creator_version=CACHER_VERSION,
        extras={"sim_joint_position_rad": qs, "sim_tip_pose": poses},
        extra_units={"sim_joint_position_rad": "rad", "sim_tip_pose": "m, m, rad"},
        info={"friction_scale": model.friction_scale},
    )
