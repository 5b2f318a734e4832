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


class _Presampled:
    """A trajectory sampled once (vectorised) at the cacher's control times: :meth:`sample` at
    one of those times returns the stored sample (the same numbers ``trajectory.sample`` gives:
    ``sample`` is ``sample_many`` of one time, element-wise arithmetic), any other time asks the
    trajectory. Saves ~20 us of numpy overhead per control step."""

    def __init__(self, trajectory, times: np.ndarray) -> None:
        self._traj = trajectory
        self.end_time_s = trajectory.end_time_s
        self.name = trajectory.name
        self.content_hash = trajectory.content_hash
        pose, vel, acc = trajectory.sample_many(times)
        self._rows = {float(t): (pose[i], vel[i], acc[i]) for i, t in enumerate(times)}

    def sample(self, t_s: float):
        r = self._rows.get(t_s)
        return r if r is not None else self._traj.sample(t_s)

    def sample_many(self, ts_s):
        return self._traj.sample_many(ts_s)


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
    sim = ModelSim(
        model, arm, step_s=spec.step_s, compliant=spec.compliant and model.compliance.enabled
    )
    ctrl = ControllerCore(
        arm, model, spec.gains, np.asarray(arm.joint_effort_limit_nm), settle_s=spec.settle_s
    )
    s = sim.initial_state(q0)
    dt = 1.0 / spec.rate_hz
    duration = float(trajectory.end_time_s) + spec.settle_s
    n = int(np.floor(duration * spec.rate_hz + 1e-9)) + 1
    efforts = np.zeros((n, 3))
    qs = np.zeros((n, 3))
    poses = np.zeros((n, 3))
    times = np.array([k * dt for k in range(n)])
    ctrl.start_goal(_Presampled(trajectory, times), "online", 0.0)
    every = max(1, n // 100)
    for k in range(n):
        t = times[k]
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


# --------------------------------------------------------------------------- batch jobs
@dataclass(frozen=True)
class CacherParams:
    """Parameters of ``compensation_cacher`` (``config/compensation_cacher.yaml``).

    Attributes:
        model_file: the simple model (relative to the config directory, or absolute).
        trajectories: trajectory names (``<trajectory_dir>/<name>.yaml``) or file paths;
            empty = every ``*.yaml`` in ``trajectory_dir`` (the batch form).
        trajectory_dir: where names are looked up; "" = the package's config/trajectories.
        table_dir: the table library to write into (created if missing).
        natural_frequency_hz / damping_ratio: the simulated controller's task-space PD.
        rate_hz: simulated control rate = table rate, Hz.
        settle_s: simulated time after the trajectory's end, s.
        step_s: model integration step, s.
        compliant: simulate the model's springs (False = the stiff model of Fig. 11).
        elbow: IK branch of the start pose.
        friction_scale: multiplies the model's friction_scale (mismatch studies).
        joint_speed_margin: trajectories are validated against the machine's joint speed
            limits times this before caching.
    """

    model_file: str = "model.yaml"
    trajectories: tuple[str, ...] = ()
    trajectory_dir: str = ""
    table_dir: str = "tables"
    natural_frequency_hz: float = 3.0
    damping_ratio: float = 0.7
    rate_hz: float = 500.0
    settle_s: float = 1.0
    step_s: float = 5e-4
    compliant: bool = True
    elbow: str = "down"
    friction_scale: float = 1.0
    joint_speed_margin: float = 1.0

    def __post_init__(self) -> None:
        if self.elbow not in ("down", "up"):
            raise ValueError(f"elbow must be 'down' or 'up', got '{self.elbow}'")
        if self.friction_scale < 0:
            raise ValueError(f"friction_scale must be >= 0, got {self.friction_scale}")
        if self.joint_speed_margin <= 0:
            raise ValueError(f"joint_speed_margin must be > 0, got {self.joint_speed_margin}")
        self.spec()  # validates the rest

    def spec(self) -> CacheSpec:
        return CacheSpec(
            TaskGains.uniform(self.natural_frequency_hz, self.damping_ratio),
            rate_hz=self.rate_hz,
            settle_s=self.settle_s,
            step_s=self.step_s,
            elbow=self.elbow,
            compliant=self.compliant,
        )


def trajectory_files(params: CacherParams) -> list:
    """The trajectory files a job covers (names resolved, folder listed), sorted for a batch."""
    from pathlib import Path

    from .errors import ConfigError
    from .paths import trajectory_dir

    tdir = Path(params.trajectory_dir) if params.trajectory_dir else trajectory_dir()
    if not params.trajectories:
        files = sorted(tdir.glob("*.yaml"))
        if not files:
            raise ConfigError(
                f"trajectory_dir: no *.yaml trajectories in {tdir}", key="trajectory_dir"
            )
        return files
    out = []
    for i, t in enumerate(params.trajectories):
        p = Path(t)
        if p.suffix not in (".yaml", ".yml"):
            p = tdir / f"{t}.yaml"
        elif not p.is_absolute() and not p.exists():
            p = tdir / p
        if not p.is_file():
            avail = ", ".join(sorted(f.stem for f in tdir.glob("*.yaml")))
            raise ConfigError(
                f"trajectories[{i}]: no trajectory '{t}' ({p}); available: {avail}",
                key=f"trajectories[{i}]",
            )
        out.append(p)
    return out


def run_batch(params: CacherParams, progress=None, log=print) -> list:
    """Cache every trajectory of the job into the table library; returns the written paths.

    ``progress(name, fraction)`` is called during each forward simulation. Every trajectory
    is validated (reach, limits, joint speeds) before it is simulated; the first invalid one
    stops the job with its error (nothing half-written: each table is written atomically).
    """
    import time
    from pathlib import Path

    from .model import load_model_params
    from .paths import resolve_config_path
    from .table import TableLibrary
    from .trajectory import load_trajectory, validate_trajectory

    model, arm = load_model_params(resolve_config_path(params.model_file, key="model_file"))
    model = model.with_(friction_scale=model.friction_scale * params.friction_scale)
    kin = PlanarArmKinematics(tuple(arm.link_length_m), tuple(arm.lower_rad), tuple(arm.upper_rad))
    limits = [v * params.joint_speed_margin for v in arm.joint_velocity_limit_rad_s]
    spec = params.spec()
    lib = TableLibrary(Path(params.table_dir))
    written = []
    for f in trajectory_files(params):
        traj = load_trajectory(f)
        validate_trajectory(traj, kin, limits, elbow=params.elbow)
        t0 = time.perf_counter()
        table = cache_trajectory(
            model,
            arm,
            traj,
            spec,
            progress=(lambda x, n=traj.name: progress(n, x)) if progress else None,
        )
        wall = time.perf_counter() - t0
        path = lib.save(table)
        sim_s = table.end_time_s
        log(
            f"{traj.name}: {table.n_samples} samples at {spec.rate_hz:g} Hz ({sim_s:.1f} s simulated in {wall:.2f} s, "
            f"{sim_s / wall:.1f}x real time) -> {path}"
        )
        written.append(path)
    return written
