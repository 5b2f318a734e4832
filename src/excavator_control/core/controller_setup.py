"""The osc_controller's ROS-free parts, built from its parameters: the model, kinematics, the
control core, the table library, the goal planner, the joint-state gate and the cycle clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .arm import ArmParams
from .cacher import controller_description
from .controller import ControllerCore
from .controller_config import OscControllerParams
from .goals import CycleClock, GoalPlanner, StateGate
from .kinematics import PlanarArmKinematics
from .model import ModelParams, load_model_params
from .paths import resolve_config_path
from .paths import trajectory_dir as default_trajectory_dir
from .table import TableLibrary, dict_hash

__all__ = ["ControllerParts", "build_controller", "warm_up"]


@dataclass
class ControllerParts:
    """What :func:`build_controller` makes (the hashes index the table library)."""

    model_path: Path
    model: ModelParams
    arm: ArmParams
    kin: PlanarArmKinematics
    core: ControllerCore
    model_hash: str
    controller_hash: str
    trajectory_dir: Path
    library: TableLibrary
    planner: GoalPlanner
    gate: StateGate
    cycle: CycleClock

    @property
    def names(self) -> list[str]:
        return list(self.arm.joint_names)


def _new_core(p: OscControllerParams, model: ModelParams, arm: ArmParams) -> ControllerCore:
    return ControllerCore(arm, model, p.gains,
                          np.asarray(arm.joint_effort_limit_nm, dtype=float),
                          gravity_compensation=p.gravity_compensation, settle_s=p.settle_s)


def build_controller(p: OscControllerParams) -> ControllerParts:
    """Load the model file and build every part; ConfigError naming the file and key."""
    model_path = resolve_config_path(p.model_file, key="model_file")
    model, arm = load_model_params(model_path)
    kin = arm.kinematics()
    model_hash = dict_hash(model.identity(arm))
    controller_hash = dict_hash(controller_description(p.cache_spec, model))
    traj_dir = Path(p.trajectory_dir).expanduser() if p.trajectory_dir else default_trajectory_dir()
    library = TableLibrary(Path(p.table_dir).expanduser())
    names = list(arm.joint_names)
    planner = GoalPlanner(
        kin, np.asarray(arm.joint_velocity_limit_rad_s) * p.joint_speed_margin, p.elbow,
        traj_dir, library, names, model_hash, controller_hash, p.rate_hz, p.start_tolerance_m,
        p.start_tolerance_deg)  # fmt: skip
    gate = StateGate(arm.lower_rad, arm.upper_rad, math.radians(p.state_range_margin_deg),
                     p.stamp_tolerance_s, p.max_state_jump_s)
    return ControllerParts(model_path, model, arm, kin, _new_core(p, model, arm), model_hash,
                           controller_hash, traj_dir, library, planner, gate,
                           CycleClock(p.rate_hz))


def warm_up(parts: ControllerParts, p: OscControllerParams) -> None:
    """Run the control law (and a throwaway core through whole steps, which loads every
    compiled kernel a cycle uses) a few times, so the first real cycles carry no first-call
    costs."""
    arm, core = parts.arm, parts.core
    q = 0.5 * (np.asarray(arm.lower_rad) + np.asarray(arm.upper_rad))
    z = np.zeros(3)
    for _ in range(3):
        core.law.compute("hold", q, z, parts.kin.fk(q), z, z)
    core.law.saturations = 0
    spare = _new_core(p, parts.model, arm)
    for k in range(3):
        spare.step(k / p.rate_hz, q, z)
