"""The experiments' single cases, ROS-free: the setup (plant, model, trajectories loaded once),
one closed-loop run with its tip metrics (:func:`run_case`), a cache (:func:`make_cache`).

E1-E5 (``experiments.py``) and the stability probes (``experiments_margin.py``) are built from
these; ``experiments`` re-exports them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from excavator_control.core.arm import ArmParams
from excavator_control.core.cacher import CacheSpec, cache_trajectory
from excavator_control.core.controller import ControllerCore
from excavator_control.core.errors import TrajectoryError
from excavator_control.core.hardware import HardwareParams
from excavator_control.core.kinematics import PlanarArmKinematics
from excavator_control.core.model import ModelParams, load_model_params
from excavator_control.core.osc import TaskGains
from excavator_control.core.table import FeedforwardTable
from excavator_control.core.trajectory import StepTrajectory, TaskTrajectory, load_trajectory

from .closed_loop import RunLog, run_closed_loop
from .plant import Plant, PlantParams, load_plant_params

if TYPE_CHECKING:
    from .valves import ValveVariant

__all__ = ["CaseResult", "Setup", "load_setup", "make_cache", "run_case", "with_plant"]


@dataclass
class Setup:
    """Everything an experiment needs (loaded once)."""

    plant: PlantParams
    plant_arm: ArmParams
    model: ModelParams
    model_arm: ArmParams
    hardware: HardwareParams
    live_gains: TaskGains = field(default_factory=lambda: TaskGains.uniform(3.0, 0.7))
    control_rate_hz: float = 200.0
    sensor_rate_hz: float = 500.0
    cache_rate_hz: float = 500.0
    excavation: TaskTrajectory | None = None  # load_setup: config/trajectories/excavation.yaml
    step: StepTrajectory | None = None  # load_setup: step_x.yaml
    stability_bound_m: float = 0.10
    #: a valve variant in front of the plant (excavator_sim.core.valves); None = plant.yaml's
    valve: ValveVariant | None = None

    def kinematics(self) -> PlanarArmKinematics:
        a = self.plant_arm
        return a.kinematics()


def load_setup(config_dir: str | Path, hardware: HardwareParams | None = None) -> Setup:
    """Load plant, model and trajectories from a config directory."""
    c = Path(config_dir)
    pp, parm = load_plant_params(c / "plant.yaml")
    mp, marm = load_model_params(c / "model.yaml")
    step_path = c / "trajectories" / "step_x.yaml"
    step = load_trajectory(step_path)
    if not isinstance(step, StepTrajectory):
        raise TrajectoryError("E5 needs a step trajectory (type: step)", file=step_path)
    return Setup(
        plant=pp,
        plant_arm=parm,
        model=mp,
        model_arm=marm,
        hardware=hardware or HardwareParams(),
        excavation=load_trajectory(c / "trajectories" / "excavation.yaml"),
        step=step,
    )


@dataclass
class CaseResult:
    """One run: its name, metrics (JSON-able) and logged arrays."""

    name: str
    metrics: dict[str, Any]
    arrays: dict[str, np.ndarray]
    log: RunLog


def _tip_metrics(a: dict[str, np.ndarray], bound_m: float, log: RunLog) -> dict[str, Any]:
    e = a["x_d"] - a["x_true"]
    e[:, 2] = (e[:, 2] + math.pi) % (2 * math.pi) - math.pi
    n = np.hypot(e[:, 0], e[:, 1])
    max_err = float(n.max()) if n.size else float("nan")
    # oscillation: RMS of the error's change between control periods, scaled to m/s
    dt = float(np.median(np.diff(a["t"]))) if len(a["t"]) > 2 else 1.0
    osc = float(np.sqrt(np.mean(np.diff(n) ** 2)) / dt) if n.size > 2 else 0.0
    stable = (not log.diverged) and max_err <= bound_m
    return {
        "rms_tip_error_m": float(np.sqrt(np.mean(n**2))),
        "max_tip_error_m": max_err,
        "rms_error": [float(v) for v in np.sqrt(np.mean(e**2, axis=0))],
        "max_abs_error": [float(v) for v in np.abs(e).max(axis=0)],
        "final_error": [float(v) for v in e[-1]],
        "error_rate_rms_m_s": osc,
        "stable": bool(stable),
        "diverged": bool(log.diverged),
        "diverged_reason": log.diverged_reason,
        "duration_s": float(a["t"][-1]) if len(a["t"]) else 0.0,
    }


def run_case(
    setup: Setup,
    name: str,
    trajectory: TaskTrajectory,
    mode: str,
    *,
    friction_scale: float = 1.0,
    table: FeedforwardTable | None = None,
    gains: TaskGains | None = None,
    feedback: bool = True,
    settle_s: float = 1.0,
) -> CaseResult:
    """Run one case on the plant; the model's friction scaled by ``friction_scale``."""
    from excavator_control.core.hardware import HardwareCore

    stage = None
    if setup.valve is not None:
        from .valves import ValveStage, transparent_valve

        plant = Plant(transparent_valve(setup.plant), setup.plant_arm)
        stage = ValveStage(setup.valve, setup.plant.step_s)
    else:
        plant = Plant(setup.plant, setup.plant_arm)
    hw = HardwareCore(setup.hardware)
    model = setup.model.with_(friction_scale=setup.model.friction_scale * friction_scale)
    ctrl = ControllerCore(
        setup.model_arm,
        model,
        gains or setup.live_gains,
        np.asarray(setup.model_arm.joint_effort_limit_nm),
        settle_s=settle_s,
        feedback=feedback,
    )
    q0 = setup.kinematics().ik(np.asarray(trajectory.sample(0.0)[0]))
    duration = float(trajectory.end_time_s) + settle_s
    log = run_closed_loop(
        plant,
        hw,
        ctrl,
        duration,
        trajectory=trajectory,
        mode=mode,
        table=table,
        q0=q0,
        sensor_rate_hz=setup.sensor_rate_hz,
        control_rate_hz=setup.control_rate_hz,
        divergence_m=max(0.5, 3 * setup.stability_bound_m),
        valve=stage,
    )
    a = log.arrays()
    m = _tip_metrics(a, setup.stability_bound_m, log)
    m.update(
        {
            "mode": mode,
            "friction_scale": friction_scale,
            "feedback": feedback,
            "gains_hz": list((gains or setup.live_gains).natural_frequency_hz),
        }
    )
    return CaseResult(name, m, a, log)


def make_cache(
    setup: Setup,
    trajectory: TaskTrajectory,
    *,
    fn_hz: float = 3.0,
    zeta: float = 0.7,
    compliant: bool = True,
    friction_scale: float = 1.0,
) -> FeedforwardTable:
    """Cache ``trajectory`` on the model (friction scaled) under a ``fn_hz`` simulated OSC."""
    spec = CacheSpec(
        TaskGains.uniform(fn_hz, zeta), rate_hz=setup.cache_rate_hz, compliant=compliant
    )
    model = setup.model.with_(friction_scale=setup.model.friction_scale * friction_scale)
    return cache_trajectory(model, setup.model_arm, trajectory, spec)


def with_plant(setup: Setup, **changes: Any) -> Setup:
    """Copy of ``setup`` with PlantParams fields replaced (sensitivity studies)."""
    return replace(setup, plant=replace(setup.plant, **changes))
