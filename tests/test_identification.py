"""excavator_identify (core/identification.py, tools/identify.py). ROS-free.

The main check: a bag of the whole excavation trajectory, recorded from the OFFLINE closed loop
(the simulator's plant with LuGre friction, compliance springs, quantised encoders and noisy
pressures), gives back the plant's TRUE actuator-side viscous friction within 10 % per joint,
from /joint_states only.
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


@pytest.fixture(scope="module")
def excavation_bag(tmp_path_factory) -> Path:
    """The whole excavation trajectory (feedback only, 0.5 s hold, 12 s goal, 1 s settle),
    /joint_states at 500 Hz: ~5 s to make."""
    path = tmp_path_factory.mktemp("ident") / "excavation_none_13s"
    record_offline_session(
        path, SessionSpec(mode="none", hold_s=0.5, duration_s=13.5, topics=("/joint_states",))
    )
    return path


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
    # Coulomb levels of the plant (60/20/6 N m) come out too
    coul = np.array([j["coulomb_nm"] for j in doc["joints"]])
    assert np.all(np.abs(coul / np.array([60.0, 20.0, 6.0]) - 1.0) < 0.25)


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


# -- the core on synthetic data with a known answer ----------------------------------------------


def synthetic(b, fc, *, springs=False, noise_nm=0.0, seed=0, dt=0.002, T=12.0):
    """Joint states of the rigid model (no springs) moving on a smooth path, with the exact
    torque (M + I_a) qdd + v + g + b qd + Fc sign(qd) (+ noise)."""
    import pinocchio as pin

    mp, arm = load_model_params(config_dir() / "model.yaml")
    am = ArmModel(arm)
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
    # 3.5 s of the goal at 250 Hz is enough for boom and arm; the bucket moves too little in it
    # (about 10 deg, one direction) to separate viscous from Coulomb friction.
    bag = repo_root / "bags" / "reference" / "excavation_cached_4s"
    doc = identify_tool.run([str(bag)], "model.yaml", None, IdentConfig(coulomb=True), "plant.yaml")
    err = doc["plant"]["error_pct"]
    assert abs(err[0]) < 10 and abs(err[1]) < 10, err
