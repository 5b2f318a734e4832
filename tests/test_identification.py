"""excavator_identify (core/identification.py, tools/identify.py). ROS-free.

The main check: a bag of the whole excavation trajectory, recorded from the OFFLINE closed loop
(the simulator's plant with LuGre friction, compliance springs, quantised encoders and noisy
pressures), gives back the plant's TRUE actuator-side viscous friction within 10 % per joint,
from /joint_states only, and the friction the plant actually applied at the fit's bandwidth
(its own friction torque, observed while the bag is made) within a few %: that is where the
Coulomb levels are checked, because the spool chatter of the default machine averages the
boom's Coulomb friction over a 46 Hz oscillation of the actuator velocity, so its
low-frequency friction is not 60 N m sign(w) (docs/analysis.md, "Limits").
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from excavator_control.core.analysis import JointStates
from excavator_control.core.arm import ArmModel
from excavator_control.core.cacher import CacherParams, CacheSpec, cache_trajectory, run_batch
from excavator_control.core.identification import (
    IdentConfig,
    fit_joint,
    fitted_model_yaml,
    identify,
    segments,
)
from excavator_control.core.model import load_model_params
from excavator_control.core.osc import TaskGains
from excavator_control.core.paths import config_dir
from excavator_control.core.trajectory import load_trajectory
from excavator_control.tools import identify as identify_tool
from excavator_sim.tools.make_reference_bag import SessionSpec, record_offline_session


def plant_truth() -> np.ndarray:
    data = yaml.safe_load((config_dir() / "plant.yaml").read_text())
    return np.asarray(data["plant"]["friction"]["viscous_nm_s_rad"], dtype=float)


EXCAVATION = SessionSpec(mode="none", hold_s=0.5, duration_s=13.5, topics=("/joint_states",))


@pytest.fixture(scope="module")
def excavation_run(tmp_path_factory) -> tuple[Path, np.ndarray]:
    """The whole excavation trajectory (feedback only, 0.5 s hold, 12 s goal, 1 s settle),
    /joint_states at 500 Hz: ~5 s to make. Also returns what the plant's friction did: per
    integration sub-step the actuator velocity and the non-viscous friction torque (3 + 3
    columns), observed by wrapping the plant's call of ``friction_torque`` (same results)."""
    import excavator_sim.core.plant as plant_module

    path = tmp_path_factory.mktemp("ident") / "excavation_none_13s"
    real = plant_module.friction_torque
    log: list[np.ndarray] = []

    def observed(vel, fp, **kw):
        tau = real(vel, fp, **kw)
        log.append(np.concatenate([vel, tau]))
        return tau

    from excavator_control.core import fastdyn

    with pytest.MonkeyPatch.context() as mpatch:
        mpatch.setattr(plant_module, "friction_torque", observed)
        # the oracle observes the reference plant loop (Plant._step_reference): the compiled
        # sub-steps do not call friction_torque (same results to rounding, test_fast_paths.py)
        mpatch.setattr(fastdyn, "AVAILABLE", False)
        record_offline_session(path, EXCAVATION)
    assert log, "the plant no longer calls friction_torque: the friction oracle needs updating"
    return path, np.array(log)


@pytest.fixture(scope="module")
def excavation_bag(excavation_run) -> Path:
    return excavation_run[0]


def effective_friction(log: np.ndarray, cfg: IdentConfig, dt: float = 0.002) -> np.ndarray:
    """The plant's TRUE friction as a fit at ``cfg``'s bandwidth sees it, (3, 2): per joint
    ``(b_eff, Fc_eff)`` from OLS of the plant's own friction torque (non-viscous part + the
    plant's b w_a), averaged per sensor period and smoothed like the identification's torque,
    on the TRUE actuator velocity smoothed the same way (same threshold, same smoothed
    Coulomb regressor). Without chatter and above the Stribeck regime this is the plant's
    (b, Fc); with chatter it is the dithered friction that any fit from these data finds."""
    from excavator_control.core.identification_data import _savgol, _window

    n_steps = int(round(EXCAVATION.duration_s / dt))
    sub = log.shape[0] // n_steps
    assert sub * n_steps == log.shape[0], (log.shape, n_steps)
    v = log[:, :3].reshape(n_steps, sub, 3).mean(axis=1)
    f = log[:, 3:].reshape(n_steps, sub, 3).mean(axis=1) + plant_truth() * v
    n = _window(dt, cfg.window_s, cfg.polyorder)
    vs, fs = _savgol(v, n, cfg.polyorder), _savgol(f, n, cfg.polyorder)
    cs = _savgol(np.sign(vs), n, cfg.polyorder)
    sl = slice(n // 2 + 1, n_steps - n // 2 - 1)
    vs, fs, cs = vs[sl], fs[sl], cs[sl]
    out = np.empty((3, 2))
    for j, thr in enumerate(cfg.thresholds(3)):
        m = np.abs(vs[:, j]) > thr
        X = np.column_stack([vs[m, j], cs[m, j]])
        out[j] = np.linalg.lstsq(X, fs[m, j], rcond=None)[0]
    return out


@pytest.fixture(scope="module")
def coulomb_fit(excavation_bag, tmp_path_factory):
    out = tmp_path_factory.mktemp("fit") / "fitted_model.yaml"
    doc = identify_tool.run(
        [str(excavation_bag)], "model.yaml", str(out), IdentConfig(coulomb=True), "plant.yaml"
    )
    return doc, out


def test_recovers_the_plants_viscous_friction_within_10_percent(coulomb_fit):
    doc, _ = coulomb_fit
    truth = plant_truth()
    for j, b in zip(doc["joints"], truth, strict=True):
        assert j["fitted"], j
        err = j["viscous_nm_s_rad"] / b - 1.0
        print(
            f"{j['name']}: b = {j['viscous_nm_s_rad']:.1f} (true {b:g}, {100 * err:+.2f} %), "
            f"Fc = {j['coulomb_nm']:.1f} N m, R2 {j['r2']:.4f}, n {j['samples']}"
        )
        assert abs(err) < 0.10
        # the fit figures are there and consistent
        assert j["ci95"][0] < j["viscous_nm_s_rad"] < j["ci95"][1]
        assert j["se_window"] > j["se"] > 0
        assert 0.9 < j["r2"] <= 1.0
        assert j["samples"] > 1000
    assert doc["plant"]["error_pct"] == pytest.approx(
        [100 * (j["viscous_nm_s_rad"] / b - 1) for j, b in zip(doc["joints"], truth, strict=True)]
    )


def test_fit_matches_the_friction_the_plant_applied(coulomb_fit, excavation_run):
    # The Coulomb levels of plant.yaml (60/20/6 N m) are not what the data hold: the spool
    # chatter (~46 Hz on the boom, larger than the boom's speed over most of the path) averages
    # sign(w_a) so that the boom's low-frequency friction is a smooth curve (measured: Fc_eff
    # ~18 N m, b_eff +3 %). The fit must find that curve: b within 3 % and Fc within 15 % of
    # the plant's nominal level of the friction the plant really applied (a fit without the
    # springs misses the boom's Fc by 33 N m and b by 8 %, a 0.2 s window by 41 N m and 4 %).
    doc, _ = coulomb_fit
    eff = effective_friction(excavation_run[1], IdentConfig(coulomb=True))
    fc_nominal = np.array([60.0, 20.0, 6.0])
    rows = zip(doc["joints"], eff, plant_truth(), fc_nominal, strict=True)
    for j, (b_eff, fc_eff), b, fc in rows:
        print(
            f"{j['name']}: b {j['viscous_nm_s_rad']:.1f} vs effective {b_eff:.1f} "
            f"({100 * (b_eff / b - 1):+.2f} % off plant.yaml); Fc {j['coulomb_nm']:.1f} vs "
            f"effective {fc_eff:.1f} (plant.yaml {fc:g}) N m"
        )
        assert j["viscous_nm_s_rad"] == pytest.approx(b_eff, rel=0.03)
        assert abs(j["coulomb_nm"] - fc_eff) < 0.15 * fc


def test_viscous_only_absorbs_coulomb_and_says_so(excavation_bag, tmp_path, capsys):
    rc = identify_tool.main(
        [
            str(excavation_bag),
            "--viscous-only",
            "--out",
            str(tmp_path / "v.yaml"),
            "--plant",
            "plant.yaml",
            "--json",
            str(tmp_path / "v.json"),
        ]
    )
    assert rc == 0
    doc = json.loads((tmp_path / "v.json").read_text())
    truth = plant_truth()
    for j, b in zip(doc["joints"], truth, strict=True):
        # biased high (b E[w^2] + Fc E|w| fitted by b' E[w^2]), the check fit is not
        assert j["viscous_nm_s_rad"] > b
        assert abs(j["viscous_with_coulomb_nm_s_rad"] / b - 1.0) < 0.10
    err = capsys.readouterr().err
    assert "Coulomb friction is absorbed into b" in err


def test_fitted_yaml_loads_and_the_cacher_accepts_it(coulomb_fit, tmp_path):
    doc, out = coulomb_fit
    text = out.read_text()
    assert text.startswith("# Fitted by excavator_identify")
    assert "95 % CI" in text and "R^2" in text
    mp, arm = load_model_params(out)
    base, base_arm = load_model_params(config_dir() / "model.yaml")
    assert mp.friction_scale == 1.0
    assert list(mp.viscous_nm_s_rad) == pytest.approx(
        [j["viscous_nm_s_rad"] for j in doc["joints"]], rel=1e-5
    )
    assert mp.actuator_inertia_kgm2 == base.actuator_inertia_kgm2
    assert mp.compliance == base.compliance
    assert arm == base_arm
    # cacher core, directly
    traj = load_trajectory(config_dir() / "trajectories" / "step_x.yaml")
    table = cache_trajectory(mp, arm, traj, CacheSpec(TaskGains.uniform(3.0, 0.7), rate_hz=200.0))
    assert np.all(np.isfinite(table.effort_nm))
    assert table.model["viscous_nm_s_rad"] == pytest.approx(list(mp.viscous_nm_s_rad))
    # and as compensation_cacher runs it (-p model_file:=<abs path>)
    written = run_batch(
        CacherParams(
            model_file=str(out.resolve()),
            trajectories=("step_x",),
            table_dir=str(tmp_path / "tables"),
            rate_hz=200.0,
        ),
        log=lambda s: None,
    )
    assert len(written) == 1 and Path(written[0]).is_file()


def test_yaml_next_to_the_machine_file_names_it_relatively(coulomb_fit, tmp_path):
    # A fitted model written into the config directory must not carry an absolute path.
    doc, _ = coulomb_fit
    from excavator_control.core.identification import IdentResult, JointFit

    mp, _arm = load_model_params(config_dir() / "model.yaml")
    res = IdentResult(
        [JointFit("boom", True, 10, 1.0, viscous_nm_s_rad=2.0)] * 3,
        IdentConfig(),
        True,
        ["x"],
        1,
        10,
        0.002,
        [],
    )
    text = fitted_model_yaml(
        res, mp, config_dir() / "model.yaml", config_dir() / "fitted_model.yaml"
    )
    assert "machine_file: machine.yaml" in text
    text = fitted_model_yaml(res, mp, config_dir() / "model.yaml", tmp_path / "f.yaml")
    assert f"machine_file: {(config_dir() / 'machine.yaml').resolve()}" in text


# -- a bucket payload the model does not know ---------------------------------------------------

PAYLOAD_KG, PAYLOAD_COM_M = 20.0, (0.25, 0.08)


def payload_config(dst: Path, mass_kg: float, com_m: tuple[float, float]) -> Path:
    """A copy of the package's config directory whose PLANT carries a point mass in the bucket
    (its own machine file, ``plant_machine.yaml``); ``model.yaml`` is untouched (nominal)."""
    import shutil

    from excavator_control.core.arm import load_arm_params, with_payload
    from excavator_control.core.config import to_mapping

    shutil.copytree(config_dir(), dst)
    arm = with_payload(load_arm_params(dst / "machine.yaml"), mass_kg, com_m)
    (dst / "plant_machine.yaml").write_text(yaml.safe_dump({"arm": to_mapping(arm)}))
    text = (dst / "plant.yaml").read_text()
    assert "machine_file: machine.yaml" in text
    (dst / "plant.yaml").write_text(
        text.replace("machine_file: machine.yaml", "machine_file: plant_machine.yaml")
    )
    return dst


@pytest.fixture(scope="module")
def payload_run(tmp_path_factory):
    """Feedback-only excavation on a plant with a 20 kg load in the bucket, as a bag, and what
    the plant's friction did (as :func:`excavation_run`)."""
    import excavator_sim.core.plant as plant_module

    root = tmp_path_factory.mktemp("payload")
    cdir = payload_config(root / "config", PAYLOAD_KG, PAYLOAD_COM_M)
    path = root / "excavation_payload"
    real = plant_module.friction_torque
    log: list[np.ndarray] = []

    def observed(vel, fp, **kw):
        tau = real(vel, fp, **kw)
        log.append(np.concatenate([vel, tau]))
        return tau

    spec = SessionSpec(
        mode="none", hold_s=0.5, duration_s=13.5, topics=("/joint_states",), config_dir=str(cdir)
    )
    from excavator_control.core import fastdyn

    with pytest.MonkeyPatch.context() as mpatch:
        mpatch.setattr(plant_module, "friction_torque", observed)
        # the oracle observes the reference plant loop (as excavation_run)
        mpatch.setattr(fastdyn, "AVAILABLE", False)
        record_offline_session(path, spec)
    assert log, "the plant no longer calls friction_torque: the friction oracle needs updating"
    return path, np.array(log), cdir


@pytest.fixture(scope="module")
def payload_fit(payload_run, tmp_path_factory):
    bag, _, cdir = payload_run
    out = tmp_path_factory.mktemp("payload_fit") / "fitted_model.yaml"
    doc = identify_tool.run(
        [str(bag)], str(cdir / "model.yaml"), str(out), IdentConfig(coulomb=True, payload=True)
    )
    return doc, out


def test_payload_recovered_from_a_bag(payload_fit):
    doc, out = payload_fit
    pl = doc["payload"]
    print(
        f"payload {pl['mass_kg']:.2f} kg (true {PAYLOAD_KG:g}) at {pl['com_m']} (true "
        f"{PAYLOAD_COM_M}), SE {pl['se_mass_kg']:.3f} / per-window {pl['se_mass_kg_window']:.3f}"
        f" kg, {pl['iterations']} passes"
    )
    assert pl["fitted"], pl
    assert pl["mass_kg"] == pytest.approx(PAYLOAD_KG, rel=0.10)
    err = np.hypot(*(np.asarray(pl["com_m"]) - PAYLOAD_COM_M))
    assert err < 0.10 * np.hypot(*PAYLOAD_COM_M), pl["com_m"]
    # the written model carries it, and loads with it on the bucket link
    mp, arm = load_model_params(out)
    assert mp.payload_mass_kg == pytest.approx(pl["mass_kg"], rel=1e-5)
    assert list(mp.payload_com_m) == pytest.approx(list(pl["com_m"]), rel=1e-5)
    _, nominal = load_model_params(config_dir() / "model.yaml")
    assert arm.link_mass_kg[2] == pytest.approx(nominal.link_mass_kg[2] + pl["mass_kg"], rel=1e-5)
    assert "payload:" in out.read_text()


def test_payload_fit_keeps_the_friction(payload_fit, payload_run):
    # viscous within 5 % of plant.yaml on every joint; Coulomb within 15 % of the nominal
    # level of what the plant applied at the fit's bandwidth (the boom's 60 N m is dithered
    # by the spool chatter: see test_fit_matches_the_friction_the_plant_applied)
    doc, _ = payload_fit
    eff = effective_friction(payload_run[1], IdentConfig(coulomb=True))
    fc_nominal = np.array([60.0, 20.0, 6.0])
    rows = zip(doc["joints"], eff, plant_truth(), fc_nominal, strict=True)
    for j, (b_eff, fc_eff), b, fc in rows:
        print(
            f"{j['name']}: b {j['viscous_nm_s_rad']:.1f} "
            f"({100 * (j['viscous_nm_s_rad'] / b - 1):+.2f}"
            f" % off plant.yaml, effective {b_eff:.1f}); Fc {j['coulomb_nm']:.1f} (effective "
            f"{fc_eff:.1f}, plant.yaml {fc:g}) N m"
        )
        assert j["fitted"], j
        assert j["viscous_nm_s_rad"] == pytest.approx(b, rel=0.05)
        assert abs(j["coulomb_nm"] - fc_eff) < 0.15 * fc


def test_payload_option_on_the_command_line(payload_run, tmp_path, capsys):
    bag, _, cdir = payload_run
    out = tmp_path / "m.yaml"
    rc = identify_tool.main(
        [
            str(bag),
            "--model",
            str(cdir / "model.yaml"),
            "--out",
            str(out),
            "--payload",
            "--json",
            str(tmp_path / "f.json"),
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0
    assert "payload:" in text and "bucket frame" in text
    doc = json.loads((tmp_path / "f.json").read_text())
    assert doc["payload"]["fitted"]
    assert load_model_params(out)[0].payload_mass_kg == pytest.approx(
        doc["payload"]["mass_kg"], rel=1e-5
    )


# -- the core on synthetic data with a known answer ----------------------------------------------


def synthetic(
    b, fc, *, springs=False, noise_nm=0.0, seed=0, dt=0.002, T=12.0, payload=None, scale=1.0
):
    """Joint states of the rigid model (no springs) moving on a smooth path, with the exact
    torque (M + I_a) qdd + v + g + b qd + Fc sign(qd) (+ noise); ``payload`` = ``(kg, (x, y))``
    in the bucket and ``scale`` x every mass for the torque (the returned model has neither)."""
    import pinocchio as pin

    from excavator_control.core.arm import with_payload

    mp, arm = load_model_params(config_dir() / "model.yaml")
    true_arm = arm.scaled(scale)
    am = ArmModel(with_payload(true_arm, *payload) if payload else true_arm)
    t = np.arange(0.0, T, dt)
    q0 = np.radians([16.0, -60.0, -70.0])
    amp = np.radians([8.0, 20.0, 25.0])
    w = 2 * np.pi * np.array([0.11, 0.17, 0.23])
    q = q0 + amp * np.sin(w * t[:, None])
    qd = amp * w * np.cos(w * t[:, None])
    qdd = -amp * w**2 * np.sin(w * t[:, None])
    I_a = np.asarray(mp.actuator_inertia_kgm2)
    tau = np.array([pin.rnea(am.model, am.data, q[i], qd[i], qdd[i]) for i in range(t.size)])
    tau += I_a * qdd + np.asarray(b) * qd + np.asarray(fc) * np.sign(qd)
    rng = np.random.default_rng(seed)
    tau += rng.normal(0.0, noise_nm, tau.shape) if noise_nm else 0.0
    st = (t * 1e9).astype(np.int64)
    return JointStates(st, t, q, qd, tau, list(arm.joint_names)), mp, arm


def test_synthetic_rigid_data_exact():
    b, fc = [5000.0, 700.0, 30.0], [50.0, 15.0, 4.0]
    js, mp, arm = synthetic(b, fc, noise_nm=1.0)
    for src in ("position", "recorded"):
        res = identify([js], mp, arm, IdentConfig(coulomb=True, springs=False, velocity_source=src))
        for j, bt, ft in zip(res.joints, b, fc, strict=True):
            assert j.viscous_nm_s_rad == pytest.approx(bt, rel=5e-3), (src, j)
            assert j.coulomb_nm == pytest.approx(ft, rel=0.05, abs=0.3), (src, j)
            assert j.r2 > 0.99
    assert res.delays_s == [pytest.approx(0.0, abs=0.001)]


def test_synthetic_payload_exact():
    # A 20 kg point load in the bucket, unknown to the model: the joint fit finds it and the
    # friction; the friction-only fit of the same data is biased by it.
    b, fc = [5000.0, 700.0, 30.0], [50.0, 15.0, 4.0]
    js, mp, arm = synthetic(b, fc, payload=(20.0, (0.25, 0.08)), noise_nm=1.0)
    cfg = IdentConfig(coulomb=True, springs=False, payload=True)
    res = identify([js], mp, arm, cfg)
    pl = res.payload
    assert pl is not None and pl.fitted, pl
    assert pl.mass_kg == pytest.approx(20.0, rel=2e-3)
    assert pl.com_m == pytest.approx((0.25, 0.08), abs=1e-3)
    assert 0 < pl.se_mass_kg < pl.se_mass_kg_window < 1.0
    for j, bt, ft in zip(res.joints, b, fc, strict=True):
        assert j.viscous_nm_s_rad == pytest.approx(bt, rel=5e-3), j
        assert j.coulomb_nm == pytest.approx(ft, rel=0.05, abs=0.3), j
    plain = identify([js], mp, arm, IdentConfig(coulomb=True, springs=False))
    assert plain.payload is None
    errs = [j.viscous_nm_s_rad / bt - 1 for j, bt in zip(plain.joints, b, strict=True)]
    assert max(abs(e) for e in errs) > 0.02


def test_synthetic_mass_scale_exact():
    # every mass x1.5 (a heavier machine): --mass-scale finds 1.5; with a payload as well,
    # both are found together
    b, fc = [5000.0, 700.0, 30.0], [50.0, 15.0, 4.0]
    js, mp, arm = synthetic(b, fc, scale=1.5, noise_nm=1.0)
    res = identify([js], mp, arm, IdentConfig(coulomb=True, springs=False, mass_scale=True))
    assert res.payload.fitted and not res.payload.payload_fitted
    assert res.payload.mass_scale == pytest.approx(1.5, rel=1e-3)
    assert res.payload.mass_kg == 0.0
    for j, bt in zip(res.joints, b, strict=True):
        assert j.viscous_nm_s_rad == pytest.approx(bt, rel=5e-3), j
    js, mp, arm = synthetic(b, fc, scale=1.2, payload=(20.0, (0.25, 0.08)), noise_nm=1.0)
    cfg = IdentConfig(coulomb=True, springs=False, mass_scale=True, payload=True)
    res = identify([js], mp, arm, cfg)
    assert res.payload.mass_scale == pytest.approx(1.2, rel=2e-3)
    assert res.payload.mass_kg == pytest.approx(20.0, rel=0.01)
    assert res.payload.com_m == pytest.approx((0.25, 0.08), abs=3e-3)


def test_synthetic_no_payload_fits_zero_and_a_prior_is_a_starting_point():
    b, fc = [5000.0, 700.0, 30.0], [50.0, 15.0, 4.0]
    js, mp, arm = synthetic(b, fc, noise_nm=1.0)
    res = identify([js], mp, arm, IdentConfig(coulomb=True, springs=False, payload=True))
    assert res.payload.fitted or "non-physical" in res.payload.reason
    if res.payload.fitted:
        assert res.payload.mass_kg < 0.2
    # a base model that already carries a (wrong) payload: the fit is the total
    from excavator_control.core.arm import with_payload

    js, mp, arm = synthetic(b, fc, payload=(20.0, (0.25, 0.08)))
    mp5 = mp.with_(payload_mass_kg=5.0, payload_com_m=(0.1, 0.0))
    res = identify(
        [js],
        mp5,
        with_payload(arm, 5.0, (0.1, 0.0)),
        IdentConfig(coulomb=True, springs=False, payload=True),
    )
    assert res.payload.prior_mass_kg == 5.0
    assert res.payload.mass_kg == pytest.approx(20.0, rel=2e-3)
    assert res.payload.com_m == pytest.approx((0.25, 0.08), abs=1e-3)


def test_with_payload_is_the_rigid_body_of_link_plus_point_mass():
    import pinocchio as pin

    from excavator_control.core.arm import with_payload

    _, arm = load_model_params(config_dir() / "model.yaml")
    for a in (arm, arm.scaled(1.5)):
        loaded = with_payload(a, 12.0, (0.3, -0.05))
        assert loaded.mass_scale == a.mass_scale
        assert loaded.link_mass_kg[2] * a.mass_scale == pytest.approx(
            a.link_mass_kg[2] * a.mass_scale + 12.0
        )
        am, al = ArmModel(a), ArmModel(loaded)
        # oracle: pinocchio's own sum of the link's inertia and a point mass's
        bucket = am.model.njoints - 1
        am.model.inertias[bucket] = am.model.inertias[bucket] + pin.Inertia(
            12.0, np.array([0.3, -0.05, 0.0]), np.zeros((3, 3))
        )
        data = am.model.createData()
        q, qd = np.radians([20.0, -50.0, -80.0]), np.array([0.2, -0.3, 0.5])
        qdd = np.array([0.5, 1.0, -2.0])
        want = pin.rnea(am.model, data, q, qd, qdd)
        got = pin.rnea(al.model, al.data, q, qd, qdd)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9)
        assert al.mass_matrix(q)[2, 2] == pytest.approx(pin.crba(am.model, data, q)[2, 2])
    assert with_payload(arm, 0.0, (1.0, 1.0)) is arm
    with pytest.raises(ValueError, match="payload"):
        with_payload(arm, -100.0, (0.0, 0.0))
    with pytest.raises(ValueError, match="payload_mass_kg"):
        load_model_params(config_dir() / "model.yaml")[0].with_(payload_mass_kg=-1.0)


@pytest.mark.parametrize("threshold", [0.0, 0.03, 0.1, (0.03, 0.03, 0.1), 0.2])
def test_synthetic_exact_at_any_threshold(threshold):
    # Noise-free: the threshold only chooses samples, it must not bias the fit. With a bare
    # sign(w) regressor the samples within half a smoothing window of a velocity reversal
    # (smoothed Coulomb torque partly of the other sign) biased the bucket by -0.8 % at 0.1
    # and +0.6 % at 0.03 rad/s, and by +3.5 % with every sample (threshold 0).
    b, fc = [5000.0, 700.0, 30.0], [50.0, 15.0, 4.0]
    js, mp, arm = synthetic(b, fc)
    cfg = IdentConfig(coulomb=True, springs=False, velocity_threshold_rad_s=threshold)
    res = identify([js], mp, arm, cfg)
    for j, bt, ft, thr in zip(res.joints, b, fc, cfg.thresholds(3), strict=True):
        if not j.fitted:  # the boom peaks at 0.13 rad/s: too few samples above 0.1
            assert thr >= 0.1 and "samples" in j.reason, j
            continue
        assert j.viscous_nm_s_rad == pytest.approx(bt, rel=1e-4), (threshold, j)
        assert j.coulomb_nm == pytest.approx(ft, rel=1e-3), (threshold, j)


def test_threshold_per_joint_and_bad_thresholds():
    assert list(IdentConfig(velocity_threshold_rad_s=0.05).thresholds(3)) == [0.05] * 3
    assert list(IdentConfig().thresholds(3)) == [0.03, 0.03, 0.1]
    for bad in (-0.01, (0.03, -1.0, 0.1), (), float("nan"), ((0.1,),)):
        with pytest.raises(ValueError, match="velocity_threshold_rad_s"):
            IdentConfig(velocity_threshold_rad_s=bad)
    js, mp, arm = synthetic([1, 1, 1], [0, 0, 0], T=1.0)
    with pytest.raises(ValueError, match="2 values for 3 joints"):
        identify([js], mp, arm, IdentConfig(velocity_threshold_rad_s=(0.03, 0.1)))
    # the other settings are still checked
    with pytest.raises(ValueError, match="velocity_source"):
        IdentConfig(velocity_source="encoder")
    with pytest.raises(ValueError, match="min_samples"):
        IdentConfig(min_samples=1)


def test_threshold_option(excavation_bag, tmp_path, capsys):
    js = tmp_path / "f.json"
    argv = [str(excavation_bag), "--out", "", "--json", str(js)]
    assert identify_tool.main([*argv, "--threshold", "0.03,0.05,0.12"]) == 0
    doc = json.loads(js.read_text())
    assert doc["config"]["velocity_threshold_rad_s"] == [0.03, 0.05, 0.12]
    assert "|w| > 0.03/0.05/0.12 rad/s" in capsys.readouterr().out
    assert identify_tool.main([*argv, "--threshold", "0.04"]) == 0
    assert json.loads(js.read_text())["config"]["velocity_threshold_rad_s"] == 0.04
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        identify_tool.main([*argv, "--threshold", "0.03,fast"])
    assert exc.value.code == 2
    assert "expected a number or comma-separated numbers" in capsys.readouterr().err
    assert identify_tool.main([*argv, "--threshold", "0.03,0.03"]) == 1
    assert "2 values for 3 joints" in capsys.readouterr().err
    assert identify_tool.main([*argv, "--threshold", "0.03,-0.1,0.1"]) == 1
    assert "each a finite number >= 0" in capsys.readouterr().err
    assert identify_tool.main([*argv, "--threshold", "inf"]) == 1
    assert "each a finite number >= 0" in capsys.readouterr().err


def test_recorded_velocity_delay_is_estimated_and_removed():
    b = [5000.0, 700.0, 30.0]
    js, mp, arm = synthetic(b, [0.0, 0.0, 0.0])
    lag = 0.0085
    delayed = np.column_stack(
        [np.interp(js.t_s - lag, js.t_s, js.velocity[:, j]) for j in range(3)]
    )
    js2 = JointStates(js.stamp_ns, js.t_s, js.position, delayed, js.effort, js.names)
    res = identify([js2], mp, arm, IdentConfig(springs=False, velocity_source="recorded"))
    assert res.delays_s[0] == pytest.approx(lag, abs=0.0005)
    for j, bt in zip(res.joints, b, strict=True):
        assert j.viscous_nm_s_rad == pytest.approx(bt, rel=0.01)


def test_ols_figures_match_the_textbook_formulas():
    rng = np.random.default_rng(3)
    w = rng.uniform(0.05, 0.5, 500) * rng.choice([-1, 1], 500)
    y = 120.0 * w + 7.0 * np.sign(w) + rng.normal(0, 2.0, 500)
    f = fit_joint("j", w, y, 100.0, coulomb=True, dt=0.002, window_s=0.3, min_samples=10)
    X = np.column_stack([w, np.sign(w)])
    beta, rss, *_ = np.linalg.lstsq(X, y, rcond=None)
    s2 = float(rss[0]) / (500 - 2)
    se = np.sqrt(np.diag(np.linalg.inv(X.T @ X)) * s2)
    from scipy.stats import t as student_t

    t975 = student_t.ppf(0.975, 498)
    assert f.viscous_nm_s_rad == pytest.approx(beta[0])
    assert f.coulomb_nm == pytest.approx(beta[1])
    assert f.se == pytest.approx(se[0])
    assert f.coulomb_se == pytest.approx(se[1])
    assert f.ci95 == pytest.approx((beta[0] - t975 * se[0], beta[0] + t975 * se[0]))
    assert f.r2 == pytest.approx(1 - float(rss[0]) / np.sum((y - y.mean()) ** 2))
    assert f.residual_rms_nm == pytest.approx(math.sqrt(float(rss[0]) / 500))
    assert f.se_window == pytest.approx(se[0] * math.sqrt(0.3 / 0.002))
    assert f.samples == 500


def test_too_few_moving_samples_keeps_the_prior():
    js, mp, arm = synthetic([5000.0, 700.0, 30.0], [0, 0, 0], T=1.5)
    # joint 0 barely moves at this threshold: refuse it, keep the prior
    res = identify(
        [js], mp, arm, IdentConfig(springs=False, velocity_threshold_rad_s=0.2, min_samples=200)
    )
    boom = res.joints[0]
    assert not boom.fitted and "samples" in boom.reason
    assert boom.value == pytest.approx(mp.b[0])


def test_segments_split_at_gaps_and_resample():
    js, _mp, _arm = synthetic([1, 1, 1], [0, 0, 0], T=2.0)
    keep = np.ones(js.t_s.size, bool)
    keep[400:450] = False  # a 0.1 s hole
    keep[100] = False  # one lost sample: interpolated
    cut = JointStates(
        js.stamp_ns[keep],
        js.t_s[keep],
        js.position[keep],
        js.velocity[keep],
        js.effort[keep],
        js.names,
    )
    segs = segments(cut, max_gap_s=0.05)
    assert len(segs) == 2
    assert segs[0].t.size == 400 and segs[0].dt == pytest.approx(0.002)
    assert segs[0].q[100] == pytest.approx(0.5 * (js.position[99] + js.position[101]))


def test_bag_without_joint_states(tmp_path, capsys):
    bag = tmp_path / "tracking_only"
    record_offline_session(
        bag, SessionSpec(mode="none", hold_s=0.1, duration_s=0.2, topics=("/osc/tracking",))
    )
    assert identify_tool.main([str(bag), "--out", str(tmp_path / "f.yaml")]) == 1
    err = capsys.readouterr().err
    assert str(bag) in err and "/joint_states" in err
    assert not (tmp_path / "f.yaml").exists()


def test_too_short_bag_is_a_clear_error(tmp_path, capsys):
    bag = tmp_path / "short"
    record_offline_session(
        bag, SessionSpec(mode="none", hold_s=0.1, duration_s=0.3, topics=("/joint_states",))
    )
    assert identify_tool.main([str(bag), "--out", ""]) == 1
    assert "no segment long enough" in capsys.readouterr().err


def test_a_session_without_motion_is_refused(tmp_path, capsys):
    bag = tmp_path / "hold_only"
    record_offline_session(
        bag, SessionSpec(mode="none", hold_s=2.0, duration_s=1.5, topics=("/joint_states",))
    )
    out = tmp_path / "f.yaml"
    assert identify_tool.main([str(bag), "--out", str(out)]) == 1
    assert "did the arm move" in capsys.readouterr().err
    assert not out.exists()


def test_reference_bag_boom_and_arm(repo_root):
    # 3.5 s of the goal at 250 Hz is enough for boom and arm within 10 % (measured +2.6 / +8.0
    # %; the arm's friction the plant applied over these 3.5 s, one-directional and slow,
    # reads +9 % the same way, see docs/analysis.md); the bucket moves too little in it (one
    # direction, mostly below its 0.1 rad/s threshold) and is refused.
    bag = repo_root / "bags" / "reference" / "excavation_cached_4s"
    doc = identify_tool.run([str(bag)], "model.yaml", None, IdentConfig(coulomb=True), "plant.yaml")
    err = doc["plant"]["error_pct"]
    assert abs(err[0]) < 10 and abs(err[1]) < 10, err
    bucket = doc["joints"][2]
    assert not bucket["fitted"] and "samples" in bucket["reason"], bucket
    for j, b in zip(doc["joints"][:2], plant_truth(), strict=False):
        assert j["ci95_window"][0] < b < j["ci95_window"][1], j
