"""excavator_resimulate (tools/resimulate.py): open-loop prediction of recorded joint angles
by the simple model (paper Fig. 6). ROS-free."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from excavator_control.core.analysis import JointStates
from excavator_control.core.model import ModelSim, load_model_params
from excavator_control.core.paths import config_dir
from excavator_control.tools import resimulate as rs

REF_BAG = Path(__file__).resolve().parents[1] / "bags" / "reference" / "excavation_cached_4s"


@pytest.fixture(scope="module")
def ref_resim(tmp_path_factory):
    out = tmp_path_factory.mktemp("resim")
    assert rs.main([str(REF_BAG), "--out", str(out)]) == 0
    return out, json.loads((out / "resim.json").read_text())


def test_reference_bag_prediction_is_finite_and_stated(ref_resim, capsys):
    out, doc = ref_resim
    assert doc["torque"] == "measured" and doc["compliant"]
    e = doc["errors"]
    assert e["finite"]
    run, first = e["run"], e["first_2_s"]
    print(
        "reference bag, open loop, per joint RMS/max (deg):",
        {k: (round(run["rms_deg"][k], 2), round(run["max_abs_deg"][k], 2)) for k in run["rms_deg"]},
        "first 2 s:",
        {k: round(first["rms_deg"][k], 2) for k in first["rms_deg"]},
    )
    assert first["duration_s"] == pytest.approx(2.0, abs=0.01)
    assert run["duration_s"] == pytest.approx(4.0, abs=0.01)
    for k in ("boom", "arm", "bucket"):
        assert math.isfinite(run["rms_deg"][k]) and math.isfinite(run["max_abs_deg"][k])
        # the stated figures (docs/analysis.md): the first 2 s within 1 deg RMS; the whole 4 s
        # within 10 deg RMS (the unmodelled Coulomb friction makes the open-loop error grow)
        assert first["rms_deg"][k] < 1.0
        assert run["rms_deg"][k] < 10.0
        assert run["max_abs_deg"][k] >= first["max_abs_deg"][k]
    for f in ("resim_joints.png", "resim_error.png"):
        assert (out / f).stat().st_size > 5000


def test_errors_match_an_independent_computation(ref_resim, tmp_path):
    # recompute the figures from the arrays of a second, in-process run
    _out, doc = ref_resim
    mp, arm = load_model_params(config_dir() / "model.yaml")
    from excavator_control.core.analysis import load_topics, read_joint_states

    js = read_joint_states(load_topics(REF_BAG, [], required=["/joint_states"]), arm.joint_names)
    r = rs.resimulate(js, js.effort, mp, arm)
    e = np.degrees(r.q_sim - r.q_rec)
    for j, name in enumerate(arm.joint_names):
        assert doc["errors"]["run"]["rms_deg"][name] == pytest.approx(
            math.sqrt(np.mean(e[:, j] ** 2)), rel=1e-9
        )
        m2 = r.t <= 2.0 + 1e-9
        assert doc["errors"]["first_2_s"]["max_abs_deg"][name] == pytest.approx(
            np.abs(e[m2, j]).max(), rel=1e-9
        )


def test_exact_on_data_the_model_itself_made():
    # The model driven by a torque history makes the "recording"; resimulating it with the same
    # torques (zero-order hold, same stamps) must give the same angles.
    mp, arm = load_model_params(config_dir() / "model.yaml")
    sim = ModelSim(mp, arm)
    q0 = np.radians([16.4, -39.4, -67.0])
    s = sim.initial_state(q0)
    g0 = sim.arm.gravity(q0)
    dt, n = 0.004, 400
    t = np.arange(n) * dt
    tau = g0 + np.column_stack(
        [
            800 * np.sin(2 * np.pi * 0.5 * t),
            150 * np.sin(2 * np.pi * 0.7 * t),
            10 * np.sin(2 * np.pi * 0.9 * t),
        ]
    )
    q = [s.q.copy()]
    qd = [s.qd.copy()]
    for k in range(n - 1):
        s = sim.step(s, tau[k], dt)
        q.append(s.q.copy())
        qd.append(s.qd.copy())
    js = JointStates(
        (t * 1e9).astype(np.int64), t, np.array(q), np.array(qd), tau, list(arm.joint_names)
    )
    r = rs.resimulate(js, tau, mp, arm, hold="zoh")
    assert np.max(np.abs(r.q_sim - r.q_rec)) < 1e-9
    assert np.max(np.abs(np.degrees(np.array(q)[-1] - q0))) > 1.0  # it did move


def test_commanded_torque_and_window(tmp_path):
    out = tmp_path / "cmd"
    assert (
        rs.main(
            [
                str(REF_BAG),
                "--torque",
                "commanded",
                "--start-s",
                "0.5",
                "--duration-s",
                "2.0",
                "--out",
                str(out),
                "--no-plots",
            ]
        )
        == 0
    )
    doc = json.loads((out / "resim.json").read_text())
    assert doc["torque"] == "commanded" and doc["errors"]["finite"]
    assert doc["errors"]["run"]["duration_s"] == pytest.approx(2.0, abs=0.01)


def test_bad_input(tmp_path, capsys):
    assert rs.main([str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 1
    assert "no such bag" in capsys.readouterr().err
    assert rs.main([str(REF_BAG), "--start-s", "100", "--out", str(tmp_path / "o")]) == 1
    assert "fewer than 2" in capsys.readouterr().err
