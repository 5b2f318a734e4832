"""The compiled paths (numba: excavator_control.core.fastdyn, excavator_sim.core.plant_kernel)
against the references they replace in the hot loops:

- the closed-form rigid body against pinocchio (M, C qd, g, pose, J, J̇ q̇) to ~1e-12;
- ``Plant.step`` against ``Plant._step_reference`` over seconds of varied spool commands, every
  friction model, compliant and rigid, to 1e-9;
- ``ModelSim.step`` against ``ModelSim._step_reference``; ``OscLaw.compute`` against
  ``OscLaw.compute_reference`` in every mode;
- a whole cache made on the compiled paths against one made on the reference paths.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from excavator_control.core import fastdyn
from excavator_control.core.arm import ArmModel
from excavator_control.core.friction import CylinderFrictionParams
from excavator_control.core.model import ModelSim, load_model_params
from excavator_control.core.osc import LAW_MODES, OscLaw, TaskGains
from excavator_sim.core.plant import Plant, load_plant_params

pytestmark = pytest.mark.skipif(not fastdyn.AVAILABLE, reason="numba not importable")

DT = 2e-3


@pytest.fixture(scope="module")
def loaded(repo_root):
    return load_plant_params(repo_root / "config" / "plant.yaml")


@pytest.fixture(scope="module")
def model_loaded(repo_root):
    return load_model_params(repo_root / "config" / "model.yaml")


def _close(a, b, rel, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(1.0, float(np.max(np.abs(b))))
    err = float(np.max(np.abs(a - b)))
    assert err <= rel * scale, f"{what}: max |diff| {err:.3g} > {rel:g} x {scale:.3g}"


def _random_states(arm, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = arm.lower_rad, arm.upper_rad
    for _ in range(n):
        yield rng.uniform(lo, hi), rng.normal(0.0, 1.5, 3)


@pytest.mark.parametrize("mass_scale", [1.0, 1.5])
def test_closed_form_rigid_body_equals_pinocchio(loaded, mass_scale):
    arm = loaded[1].scaled(mass_scale)
    model = ArmModel(arm)
    consts, inertia, g0 = fastdyn.arm_consts(arm)
    M, b, g = np.empty((3, 3)), np.empty(3), np.empty(3)
    kin = np.empty((6, 3))
    for q, qd in _random_states(arm, 200):
        t = model.terms(q, qd)
        fastdyn.rigid_body(q, qd, consts, inertia, g0, M, b, g, False)
        _close(M, t.M, 1e-12, "M")
        _close(b, t.v + t.g, 1e-12, "C qd + g")
        _close(g, t.g, 1e-12, "g")
        fastdyn.rigid_body(q, qd, consts, inertia, g0, M, b, g, True)
        _close(b, t.v, 1e-12, "C qd")
        fastdyn.terms_all(q, qd, consts, inertia, g0, kin)
        _close(kin[0], t.pose, 1e-12, "pose")
        _close(kin[1:4], t.J, 1e-12, "J")
        _close(kin[4], t.jdot_qdot, 1e-12, "Jdot qdot")
        Mp, bp = model.dynamics_terms(q, qd)
        _close(M, Mp, 1e-12, "dynamics_terms M")


def test_solve3_matches_numpy():
    rng = np.random.default_rng(3)
    x = np.empty(3)
    for _ in range(200):
        A = rng.normal(size=(3, 3)) + 3 * np.eye(3) * rng.choice([-1, 1])
        b = rng.normal(size=3)
        fastdyn.solve3(A, b, x)
        _close(x, np.linalg.solve(A, b), 1e-12, "solve3")


def _cylinder():
    return CylinderFrictionParams(
        moment_arm_m=(0.21, 0.19, 0.09),
        x1_extend_n=(500.0, 400.0, 300.0),
        x2_extend_s_m=(20.0, 20.0, 30.0),
        x3_extend_m2=(2e-5, 1e-5, 1e-5),
        x4_extend_m2=(1e-5, 1e-5, 5e-6),
        x5_extend_n_s_m=(2e4, 1.5e4, 1e4),
        x1_retract_n=(1500.0, 1200.0, 900.0),
        x2_retract_s_m=(20.0, 25.0, 30.0),
        x3_retract_m2=(6e-5, 3e-5, 3e-5),
        x4_retract_m2=(3e-5, 1e-5, 1.5e-5),
        x5_retract_n_s_m=(3e4, 4.5e4, 1e4),
    )


def _commands(n: int, hold: bool = False) -> np.ndarray:
    """Varied spool commands: sinusoids of several frequencies, steps, reversals, saturation
    (|u| up to 1.3); ``hold``: also a hold at zero and a creep (stiction)."""
    t = np.arange(n) * DT
    u = np.stack(
        [
            0.6 * np.sin(2 * np.pi * 0.7 * t) + 0.3 * np.sign(np.sin(2 * np.pi * 0.31 * t)),
            0.8 * np.sin(2 * np.pi * 1.3 * t + 1.0),
            1.3 * np.sin(2 * np.pi * 2.1 * t + 0.3),
        ],
        axis=1,
    )
    if hold:
        u[int(0.4 * n) : int(0.55 * n)] = 0.0
        u[int(0.8 * n) : int(0.85 * n)] *= 0.02
    return u


@pytest.mark.parametrize("compliant", [True, False], ids=["compliant", "rigid"])
@pytest.mark.parametrize("friction", ["viscous", "stribeck", "lugre", "cylinder"])
def test_plant_step_equals_reference(loaded, friction, compliant):
    pp, arm = loaded
    f = replace(
        pp.friction, model=friction, cylinder=_cylinder() if friction == "cylinder" else None
    )
    pp = replace(pp, friction=f, compliance=replace(pp.compliance, enabled=compliant))
    plant = Plant(pp, arm)
    assert plant.use_kernel
    n = int(round(4.0 / DT))
    cmds = _commands(n)
    a = plant.initial_state()
    b = a.copy()
    moved = 0.0
    for k in range(n):
        a = plant.step(a, cmds[k], DT)
        b = plant._step_reference(b, cmds[k], DT)
        moved = max(moved, float(np.max(np.abs(b.q - plant.initial_state().q))))
    for name in ("q", "qd", "theta_a", "omega_a", "tau_h", "spool", "z"):
        _close(getattr(a, name), getattr(b, name), 1e-9, f"{friction}/{name}")
    assert a.t == pytest.approx(b.t)
    assert moved > 0.05, "the commands should move the arm"


@pytest.mark.parametrize("friction", ["stribeck", "lugre"])
def test_plant_step_through_stiction_within_reference_rounding_sensitivity(loaded, friction):
    """Holding the spool at zero makes the arm stick: the stiff friction (tanh width 1e-3
    rad/s, LuGre bristles) amplifies rounding by ~1e8 there, so no implementation that is not
    bit-identical can stay within 1e-9 of the reference. What must hold instead: the compiled
    step is no further from the reference than the reference is from itself started 1 ulp away
    (times a safety factor), and both are tiny in absolute terms."""
    pp, arm = loaded
    pp = replace(pp, friction=replace(pp.friction, model=friction))
    plant = Plant(pp, arm)
    n = int(round(2.5 / DT))
    cmds = _commands(n, hold=True)
    a = plant.initial_state()
    b = a.copy()
    c = a.copy()
    c.q = c.q * (1.0 + 1e-15)
    dev_fast = np.zeros(3)
    dev_ulp = np.zeros(3)
    for k in range(n):
        a = plant.step(a, cmds[k], DT)
        b = plant._step_reference(b, cmds[k], DT)
        c = plant._step_reference(c, cmds[k], DT)
        dev_fast = np.maximum(dev_fast, np.abs(a.q - b.q))
        dev_ulp = np.maximum(dev_ulp, np.abs(c.q - b.q))
    assert np.all(dev_fast <= 10.0 * dev_ulp + 1e-12), (dev_fast, dev_ulp)
    assert np.all(dev_fast < 1e-5), dev_fast  # rad: far below an encoder count (1.7e-3)


def test_plant_step_odd_dt_and_input_checks(loaded):
    plant = Plant(*loaded)
    s = plant.initial_state()
    u = np.array([0.5, -0.4, 0.3])
    for dt in (1e-3, 2e-3, 7.3e-4, 5e-3):
        a, b = plant.step(s, u, dt), plant._step_reference(s, u, dt)
        _close(a.q, b.q, 1e-12, f"q after {dt}")
        _close(a.tau_h, b.tau_h, 1e-12, f"tau_h after {dt}")
    with pytest.raises(ValueError, match="non-finite"):
        plant.step(s, np.array([0.0, np.nan, 0.0]), DT)
    # the input state is not modified
    q0 = s.q.copy()
    plant.step(s, u, DT)
    assert np.array_equal(s.q, q0)


@pytest.mark.parametrize("compliant", [True, False], ids=["compliant", "rigid"])
def test_model_sim_equals_reference(model_loaded, compliant):
    mp, arm = model_loaded
    sim = ModelSim(mp, arm, compliant=compliant)
    assert sim.use_kernel
    a = sim.initial_state(np.radians([16.4, -39.4, -67.0]))
    b = a
    rng = np.random.default_rng(1)
    taus = sim.arm.gravity(a.q) + rng.normal(0.0, 1.0, (1500, 3)) * np.array([800, 300, 60])
    for tau in taus:
        a = sim.step(a, tau, DT)
        b = sim._step_reference(b, tau, DT)
    for name in ("q", "qd", "theta_a", "omega_a"):
        _close(getattr(a, name), getattr(b, name), 1e-9, name)


@pytest.mark.parametrize("mode", LAW_MODES)
@pytest.mark.parametrize("options", [(False, True), (True, True), (False, False)])
def test_osc_law_equals_reference(model_loaded, mode, options):
    mp, arm = model_loaded
    grav, feedback = options
    law = OscLaw(
        ArmModel(arm),
        np.asarray(mp.actuator_inertia_kgm2),
        mp.b,
        TaskGains.uniform(3.0),
        np.asarray(arm.joint_effort_limit_nm),
        gravity_compensation=grav,
        feedback=feedback,
    )
    assert law.use_kernel
    rng = np.random.default_rng(2)
    for q, qd in _random_states(arm, 100, seed=5):
        x_d = law.arm.tip_pose(q) + rng.normal(0, [0.05, 0.05, 4.0])  # theta wraps
        xd_d, xdd_d = rng.normal(0, 0.3, 3), rng.normal(0, 1.0, 3)
        ff = rng.normal(0, 500, 3) if mode == "cached" else None
        a = law.compute(mode, q, qd, x_d, xd_d, xdd_d, ff)
        sat = law.saturations
        b = law.compute_reference(mode, q, qd, x_d, xd_d, xdd_d, ff)
        clipped = bool(np.any(b.effort != b.effort_ff + b.effort_fb))
        assert law.saturations - sat == int(clipped), "saturation counts differ"
        for name in ("effort", "effort_ff", "effort_fb", "pose", "velocity", "error"):
            _close(getattr(a, name), getattr(b, name), 1e-10, f"{mode}/{name}")
    with pytest.raises(ValueError, match="unknown compensation mode"):
        law.compute("bogus", q, qd, x_d, xd_d, xdd_d)
    with pytest.raises(ValueError, match="needs effort_ff"):
        law.compute("cached", q, qd, x_d, xd_d, xdd_d)


def test_osc_law_counts_saturations_like_reference(model_loaded):
    mp, arm = model_loaded
    law = OscLaw(
        ArmModel(arm),
        np.asarray(mp.actuator_inertia_kgm2),
        mp.b,
        TaskGains.uniform(3.0),
        np.full(3, 50.0),
    )
    q, qd = np.radians([16.4, -39.4, -67.0]), np.zeros(3)
    x = law.arm.tip_pose(q)
    law.compute("hold", q, qd, x, np.zeros(3), np.zeros(3))
    n_fast = law.saturations
    law.compute_reference("hold", q, qd, x, np.zeros(3), np.zeros(3))
    assert n_fast == 1 and law.saturations == 2


def test_cache_equals_reference_paths(repo_root, model_loaded, monkeypatch):
    from excavator_control.core.cacher import CacheSpec, cache_trajectory
    from excavator_control.core.trajectory import load_trajectory

    mp, arm = model_loaded
    traj = load_trajectory(repo_root / "config" / "trajectories" / "step_x.yaml")
    for spec in (
        CacheSpec(TaskGains.uniform(3.0), settle_s=0.5),
        CacheSpec(TaskGains.uniform(12.0), settle_s=0.5, compliant=False),
    ):
        fast = cache_trajectory(mp, arm, traj, spec)
        with monkeypatch.context() as m:
            m.setattr(fastdyn, "AVAILABLE", False)
            ref = cache_trajectory(mp, arm, traj, spec)
        assert fast.model_hash == ref.model_hash
        assert fast.controller_hash == ref.controller_hash
        _close(fast.effort_nm, ref.effort_nm, 1e-9, "cached effort")


def _forced(monkeypatch, use: str):
    """cache_trajectory with its loop forced to ``use`` (``_run_compiled`` / ``_run_stepwise``);
    returns the names of the loops that ran."""
    from excavator_control.core import cacher

    ran: list[str] = []
    target = getattr(cacher, use)

    def run(*args, **kwargs):
        ran.append(use)
        return target(*args, **kwargs)

    monkeypatch.setattr(cacher, "_run_compiled", run)
    monkeypatch.setattr(cacher, "_run_stepwise", run)
    return ran


@pytest.mark.skipif(not fastdyn.AVAILABLE, reason="numba not available")
def test_compiled_cache_loop_gives_the_stepwise_loops_numbers_bit_for_bit(
        repo_root, model_loaded, monkeypatch):
    """The whole-table kernel (fastdyn.cache_run) runs the same kernels in the same order as the
    per-sample loop through ControllerCore.step / ModelSim.step: every array of the table is
    identical, and progress is reported at the same fractions."""
    from excavator_control.core.cacher import CacheSpec, cache_trajectory
    from excavator_control.core.trajectory import load_trajectory

    mp, arm = model_loaded
    for name in ("step_x", "excavation"):
        traj = load_trajectory(repo_root / "config" / "trajectories" / f"{name}.yaml")
        for spec in (CacheSpec(TaskGains.uniform(3.0), settle_s=0.5),
                     CacheSpec(TaskGains.uniform(12.0), settle_s=0.3, compliant=False,
                               rate_hz=400.0, step_s=1e-3)):
            runs = {}
            for use in ("_run_compiled", "_run_stepwise"):
                with monkeypatch.context() as m:
                    ran = _forced(m, use)
                    fractions: list[float] = []
                    runs[use] = (cache_trajectory(mp, arm, traj, spec,
                                                  progress=fractions.append), fractions)
                    assert ran == [use]
            (a, fa), (b, fb) = runs["_run_compiled"], runs["_run_stepwise"]
            for key, arr in b.arrays().items():
                assert np.array_equal(a.arrays()[key], arr), (name, key)
            assert fa == fb and fa[-1] == 1.0
            assert a.payload_sha256() == b.payload_sha256()


@pytest.mark.skipif(not fastdyn.AVAILABLE, reason="numba not available")
def test_both_cache_loops_stop_at_the_first_non_finite_effort(model_loaded):
    from excavator_control.core import cacher
    from excavator_control.core.cacher import CacheSpec

    mp, arm = model_loaded
    spec = CacheSpec(TaskGains.uniform(3.0))
    n, dt = 5, 1.0 / spec.rate_hz
    times = np.arange(n) * dt
    pose = np.tile([1.5, -0.5, -1.0], (n, 1))
    for run in (cacher._run_compiled, cacher._run_stepwise):
        sim, ctrl = cacher._model_and_law(mp, arm, spec)
        s = sim.initial_state(np.radians([20.0, -60.0, -80.0]))
        s.qd[1] = np.nan  # the effort at the first sample is already NaN
        ref = cacher._Fixed((pose, np.zeros((n, 3)), np.zeros((n, 3))))
        ctrl.start_goal(_PoseRows(pose), "online", 0.0)
        out = [np.zeros((n, 3)) for _ in range(3)]
        with pytest.raises(FloatingPointError, match=r"non-finite effort at t = 0\.000 s"):
            run(sim, ctrl, s, ref, times, dt, *out, None)
        assert not np.isfinite(out[0][0]).all() and not out[0][1:].any()


class _PoseRows:
    """A reference holding ``pose[0]`` (the stepwise loop samples it through the core)."""

    def __init__(self, pose):
        self.pose, self.end_time_s, self.name, self.content_hash = pose, 1.0, "rows", "0" * 64

    def sample(self, t):
        return self.pose[0], np.zeros(3), np.zeros(3)
