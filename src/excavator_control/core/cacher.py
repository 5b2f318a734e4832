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

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from . import fastdyn
from .arm import ArmParams
from .config import to_mapping
from .controller import ControllerCore
from .kinematics import as_elbow
from .model import ModelParams, ModelSim, ModelState
from .osc import TaskGains
from .table import FeedforwardTable
from .trajectory_motion import PoseSample, TaskTrajectory

__all__ = [
    "CACHER_VERSION",
    "DEFAULT_CACHE_SPEC",
    "CacheSpec",
    "CacherParams",
    "cache_trajectory",
    "controller_description",
]

CACHER_VERSION = "1"


@dataclass(frozen=True)
class CacheSpec:
    """The simulated controller of a cache: THE one definition (with its defaults) used by
    ``compensation_cacher`` (:class:`CacherParams`, keys as in :attr:`SETTINGS`),
    ``osc_controller`` (``cache_<key>`` parameters, elbow = its own ``elbow``), the main job
    and the table hash (:func:`controller_description`).

    Attributes:
        gains: task-space PD of the simulated controller (default: 3 Hz, zeta 0.7, all axes).
        rate_hz: simulated control rate = table rate, Hz, [1, 10000].
        settle_s: simulated time after the trajectory's end, s, [0, 3600].
        step_s: model integration step, s, (0, 1/rate_hz].
        elbow: IK branch for the start pose, ``down`` or ``up``.
        compliant: simulate the model with its springs (if the model has them enabled);
            False = the "stiff model" of Fig. 11.
    """

    gains: TaskGains = field(default_factory=lambda: TaskGains.uniform(3.0, 0.7))
    rate_hz: float = 500.0
    settle_s: float = 1.0
    step_s: float = 5e-4
    elbow: str = "down"
    compliant: bool = True

    #: The flat settings (YAML / ROS parameter keys, without prefix) that make a spec.
    SETTINGS: ClassVar[tuple[str, ...]] = (
        "natural_frequency_hz",
        "damping_ratio",
        "rate_hz",
        "settle_s",
        "step_s",
        "compliant",
        "elbow",
    )

    def __post_init__(self) -> None:
        if not isinstance(self.gains, TaskGains):
            raise ValueError(f"gains must be TaskGains, got {type(self.gains).__name__}")
        for name in ("rate_hz", "settle_s", "step_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        g = self.gains
        if not all(math.isfinite(v) for v in (*g.natural_frequency_hz, *g.damping_ratio)):
            raise ValueError(f"natural_frequency_hz and damping_ratio must be finite, got {g}")
        if not all(0 < z <= 10.0 for z in g.damping_ratio):
            raise ValueError(f"damping_ratio must be in (0, 10], got {list(g.damping_ratio)}")
        if not 1.0 <= self.rate_hz <= 10000.0:
            raise ValueError(f"rate_hz must be in [1, 10000], got {self.rate_hz}")
        if not max(g.natural_frequency_hz) < self.rate_hz / 2.0:
            raise ValueError(
                f"natural_frequency_hz must be below the Nyquist frequency rate_hz / 2 = "
                f"{self.rate_hz / 2.0:g} Hz, got {list(g.natural_frequency_hz)}"
            )
        if not 0 <= self.settle_s <= 3600.0:
            raise ValueError(f"settle_s must be in [0, 3600], got {self.settle_s}")
        if not 0 < self.step_s <= 1.0 / self.rate_hz:
            raise ValueError(f"step_s must be in (0, 1/rate_hz], got {self.step_s}")
        if self.elbow not in ("down", "up"):
            raise ValueError(f"elbow must be 'down' or 'up', got {self.elbow!r}")
        if not isinstance(self.compliant, bool):
            raise ValueError(f"compliant must be true or false, got {self.compliant!r}")

    @classmethod
    def from_settings(
        cls, values: Mapping[str, Any], prefix: str = "", *, elbow: str | None = None
    ) -> CacheSpec:
        """The spec from flat settings ``values[prefix + key]`` for every key of
        :attr:`SETTINGS` (uniform gains on all axes); ``elbow`` given here replaces
        ``values[prefix + "elbow"]`` (osc_controller: its own ``elbow`` parameter).

        Raises:
            ValueError: a setting is missing or invalid (the message starts with the key,
                without ``prefix``).
        """
        v: dict[str, Any] = {}
        for key in cls.SETTINGS:
            if key == "elbow" and elbow is not None:
                v[key] = elbow
                continue
            if prefix + key not in values:
                raise ValueError(f"{key}: missing (the simulated controller of the cache)")
            v[key] = values[prefix + key]
        try:
            return cls(
                TaskGains.uniform(v["natural_frequency_hz"], v["damping_ratio"]),
                rate_hz=v["rate_hz"],
                settle_s=v["settle_s"],
                step_s=v["step_s"],
                elbow=v["elbow"],
                compliant=v["compliant"],
            )
        except TypeError as exc:
            raise ValueError(str(exc)) from None

    def settings(self) -> dict[str, Any]:
        """Inverse of :meth:`from_settings` (``prefix`` not applied); uniform gains only."""
        fn, zeta = self.gains.natural_frequency_hz, self.gains.damping_ratio
        if len(set(fn)) != 1 or len(set(zeta)) != 1:
            raise ValueError("settings: only uniform gains have flat settings")
        return {
            "natural_frequency_hz": float(fn[0]),
            "damping_ratio": float(zeta[0]),
            "rate_hz": float(self.rate_hz),
            "settle_s": float(self.settle_s),
            "step_s": float(self.step_s),
            "compliant": bool(self.compliant),
            "elbow": self.elbow,
        }


#: The default simulated controller (the shipped config files select exactly this one).
DEFAULT_CACHE_SPEC = CacheSpec()
_DEFAULT = DEFAULT_CACHE_SPEC.settings()


def controller_description(spec: CacheSpec, model: ModelParams) -> dict[str, Any]:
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

    def __init__(self, trajectory: TaskTrajectory, times: np.ndarray) -> None:
        self._traj = trajectory
        self.end_time_s = trajectory.end_time_s
        self.name = trajectory.name
        self.content_hash = trajectory.content_hash
        pose, vel, acc = trajectory.sample_many(times)
        #: the samples at ``times`` as arrays (n, 3): pose, velocity, acceleration
        self.arrays = (pose, vel, acc)
        self._rows = {float(t): (pose[i], vel[i], acc[i]) for i, t in enumerate(times)}

    def sample(self, t_s: float) -> PoseSample:
        r = self._rows.get(t_s)
        return r if r is not None else self._traj.sample(t_s)

    def sample_many(self, ts_s: ArrayLike) -> PoseSample:
        return self._traj.sample_many(ts_s)


class _Fixed:
    """Reference samples given as arrays (the warm-up's)."""

    def __init__(self, arrays: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        self.arrays = arrays


def _model_and_law(model: ModelParams, arm: ArmParams,
                   spec: CacheSpec) -> tuple[ModelSim, ControllerCore]:
    """The simple model and the simulated controller of ``spec``."""
    sim = ModelSim(
        model, arm, step_s=spec.step_s, compliant=spec.compliant and model.compliance.enabled
    )
    ctrl = ControllerCore(
        arm, model, spec.gains, np.asarray(arm.joint_effort_limit_nm), settle_s=spec.settle_s
    )
    return sim, ctrl


def _kernels(sim: ModelSim, ctrl: ControllerCore) -> bool:
    """Whether the model and the law run compiled (then the whole-table kernel can too)."""
    return bool(fastdyn.AVAILABLE and ctrl.law.use_kernel and sim.use_kernel)


def warm_up(model: ModelParams, arm: ArmParams, spec: CacheSpec) -> None:
    """Load the compiled kernels (numba's on-disk cache: ~0.5-1 s once per process) with one
    step of the model and the law as :func:`cache_trajectory` builds them, so that a table's
    reported speed is the forward simulation's, not the process's start-up."""
    sim, ctrl = _model_and_law(model, arm, spec)
    q0 = 0.5 * (np.radians(arm.joint_lower_deg) + np.radians(arm.joint_upper_deg))
    s = sim.initial_state(q0)
    dt = 1.0 / spec.rate_hz
    sim.step(s, ctrl.step(0.0, s.q, s.qd).out.effort, dt)
    if _kernels(sim, ctrl):
        # the whole-table kernel too, on two samples holding the start pose
        x = np.tile(ctrl.arm_model.tip_pose(q0), (2, 1))
        ref = _Fixed((x, np.zeros((2, 3)), np.zeros((2, 3))))
        e, qs, poses = (np.zeros((2, 3)) for _ in range(3))
        _run_compiled(sim, ctrl, s, ref, np.array([0.0, dt]), dt, e, qs, poses, None)


def cache_trajectory(
    model: ModelParams,
    arm: ArmParams,
    trajectory: TaskTrajectory,
    spec: CacheSpec,
    progress: Callable[[float], object] | None = None,
) -> FeedforwardTable:
    """Forward-simulate and return the feedforward table (not yet saved).

    Args:
        model: the simple model (its ``friction_scale`` applies).
        arm: rigid-body parameters of the model (``mass_scale`` applied).
        trajectory: a core.trajectory object; the model starts at rest at its first pose.
        spec: the simulated controller.
        progress: optional callable ``progress(fraction)`` called about every 1 % of the run.
    """
    kin = arm.kinematics()
    x0 = np.asarray(trajectory.sample(0.0)[0], dtype=float)
    q0 = kin.ik(x0, elbow=as_elbow(spec.elbow))
    sim, ctrl = _model_and_law(model, arm, spec)
    s = sim.initial_state(q0)
    dt = 1.0 / spec.rate_hz
    duration = float(trajectory.end_time_s) + spec.settle_s
    n = int(np.floor(duration * spec.rate_hz + 1e-9)) + 1
    efforts = np.zeros((n, 3))
    qs = np.zeros((n, 3))
    poses = np.zeros((n, 3))
    times = np.array([k * dt for k in range(n)])
    ref = _Presampled(trajectory, times)
    ctrl.start_goal(ref, "online", 0.0)
    # the goal finishes (mode hold from the next step on) at the first time at or after the
    # trajectory's end plus settle_s: the last sample by construction of n, which the
    # compiled loop relies on (it runs mode online throughout)
    finish = np.flatnonzero(times >= trajectory.end_time_s + spec.settle_s)
    compiled = _kernels(sim, ctrl) and (finish.size == 0 or int(finish[0]) >= n - 1)
    run = _run_compiled if compiled else _run_stepwise
    run(sim, ctrl, s, ref, times, dt, efforts, qs, poses, progress)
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


def _non_finite(t: float) -> FloatingPointError:
    return FloatingPointError(f"cacher: non-finite effort at t = {t:.3f} s (model diverged)")


def _run_stepwise(sim: ModelSim, ctrl: ControllerCore, s: ModelState, ref: _Presampled,
                  times: np.ndarray, dt: float, efforts: np.ndarray, qs: np.ndarray,
                  poses: np.ndarray, progress: Callable[[float], object] | None) -> None:
    """The cacher's loop one sample at a time through ``ControllerCore.step`` and
    ``ModelSim.step`` (the reference path: no numba, or a goal that ends before the last
    sample)."""
    n = len(times)
    every = max(1, n // 100)
    for k in range(n):
        t = times[k]
        cs = ctrl.step(t, s.q, s.qd)
        efforts[k] = cs.out.effort
        qs[k] = s.q
        poses[k] = cs.out.pose
        if not all(map(math.isfinite, cs.out.effort.tolist())):
            raise _non_finite(t)
        s = sim.step(s, cs.out.effort, dt)
        if progress is not None and k % every == 0:
            progress(k / n)


def _run_compiled(sim: ModelSim, ctrl: ControllerCore, s: ModelState,
                  ref: _Presampled | _Fixed,
                  times: np.ndarray, dt: float, efforts: np.ndarray, qs: np.ndarray,
                  poses: np.ndarray, progress: Callable[[float], object] | None) -> None:
    """:func:`_run_stepwise` as :func:`fastdyn.cache_run` calls of ~1 % of the samples each
    (the same kernels in the same order: the same numbers, without ~20 us of Python per
    sample). The law's and the model's parameters are theirs (``kernel_params``: the tuples
    their own compiled steps pass)."""
    law = ctrl.law
    n = len(times)
    every = max(1, n // 100)
    n_sub, h = sim.substeps(dt)
    q, qd, th, om = (fastdyn.as_f64(x).copy() for x in (s.q, s.qd, s.theta_a, s.omega_a))
    pose_d, vel_d, acc_d = (fastdyn.as_f64(a) for a in ref.arrays)
    if len(pose_d) < n:
        raise ValueError(f"cacher: {len(pose_d)} reference samples for {n} times")
    law_params, sim_params = law.kernel_params(), sim.kernel_params()
    sat = np.zeros(1, dtype=np.int64)
    for k0 in range(0, n, every):
        if progress is not None:
            progress(k0 / n)
        bad = fastdyn.cache_run(k0, min(n, k0 + every), q, qd, th, om, pose_d, vel_d, acc_d,
                                *law_params, n_sub, h, *sim_params, efforts, qs, poses, sat)
        if bad >= 0:
            raise _non_finite(float(times[bad]))
    law.saturations += int(sat[0])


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
    natural_frequency_hz: float = _DEFAULT["natural_frequency_hz"]
    damping_ratio: float = _DEFAULT["damping_ratio"]
    rate_hz: float = _DEFAULT["rate_hz"]
    settle_s: float = _DEFAULT["settle_s"]
    step_s: float = _DEFAULT["step_s"]
    compliant: bool = _DEFAULT["compliant"]
    elbow: str = _DEFAULT["elbow"]
    friction_scale: float = 1.0
    joint_speed_margin: float = 1.0

    def __post_init__(self) -> None:
        if not 0 <= self.friction_scale <= 100.0:
            raise ValueError(f"friction_scale must be in [0, 100], got {self.friction_scale}")
        if not 0 < self.joint_speed_margin <= 1.0:
            raise ValueError(
                f"joint_speed_margin must be in (0, 1], got {self.joint_speed_margin}"
            )
        if not self.model_file:
            raise ValueError("model_file must not be empty")
        if not self.table_dir:
            raise ValueError("table_dir must not be empty")
        self.spec()  # validates the simulated controller (CacheSpec)

    def spec(self) -> CacheSpec:
        """The simulated controller (the one definition: :class:`CacheSpec`)."""
        return CacheSpec.from_settings(vars(self))


def trajectory_files(params: CacherParams) -> list[Path]:
    """The trajectory files a job covers (names resolved, folder listed), sorted for a batch."""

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


def run_batch(
    params: CacherParams,
    progress: Callable[[str, float], object] | None = None,
    log: Callable[[str], object] = print,
) -> list[Path]:
    """Cache every trajectory of the job into the table library; returns the written paths.

    ``progress(name, fraction)`` is called during each forward simulation. Every trajectory
    is validated (reach, limits, joint speeds) before it is simulated; the first invalid one
    stops the job with its error (nothing half-written: each table is written atomically).
    """
    import time

    from .model import load_model_params
    from .paths import resolve_config_path
    from .table import TableLibrary
    from .trajectory import load_trajectory, validate_trajectory

    model, arm = load_model_params(resolve_config_path(params.model_file, key="model_file"))
    model = model.with_(friction_scale=model.friction_scale * params.friction_scale)
    kin = arm.kinematics()
    limits = [v * params.joint_speed_margin for v in arm.joint_velocity_limit_rad_s]
    spec = params.spec()
    lib = TableLibrary(Path(params.table_dir))
    written = []
    files = trajectory_files(params)
    t0 = time.perf_counter()
    warm_up(model, arm, spec)
    log(f"compiled kernels loaded in {time.perf_counter() - t0:.2f} s")
    for f in files:
        traj = load_trajectory(f)
        validate_trajectory(traj, kin, limits, elbow=as_elbow(params.elbow))
        t0 = time.perf_counter()
        table = cache_trajectory(
            model,
            arm,
            traj,
            spec,
            progress=functools.partial(progress, traj.name) if progress else None,
        )
        wall = time.perf_counter() - t0
        path = lib.save(table)
        sim_s = table.end_time_s
        log(
            f"{traj.name}: {table.n_samples} samples at {spec.rate_hz:g} Hz "
            f"({sim_s:.1f} s simulated in {wall:.2f} s, "
            f"{sim_s / wall:.1f}x real time) -> {path}"
        )
        written.append(path)
    return written
