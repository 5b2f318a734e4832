"""The paper's experiments E1-E5 as tests (offline, deterministic; docs/experiments_results.md).

One run of all cases per session (about 1-2 minutes on 2 cores); each test asserts one
experiment's behaviour with margins. Figures of the same runs: `excavator_experiments`.
"""

from __future__ import annotations

import numpy as np
import pytest

from excavator_control.core.paths import config_dir
from excavator_sim.core.experiments import load_setup, run_all

# The module fixture runs every case once (~75 s on a quiet 2-core machine, 270 s measured
# under heavy load): more than the suite's per-test 300 s on an overloaded machine.
pytestmark = pytest.mark.timeout(1200)


@pytest.fixture(scope="module")
def exp():
    setup = load_setup(config_dir())
    return run_all(setup, gain_limit=False)


def m(exp, name):
    return exp["cases"][name].metrics


def test_e1_online_compensation_unstable_with_10_percent_excess_friction(exp):
    # 0.9x and 1.0x track well and settle at the end pose; 1.1x leaves the 10 cm region (a
    # growing oscillation that ends in a saturated limit cycle), as in the paper's Fig. 3
    # (a simulation with viscous friction: the E1 runs use the plant with viscous friction).
    for fs in ("0.9", "1.0"):
        r = exp["cases"][f"E1_online_{fs}"]
        assert r.metrics["stable"]
        assert r.metrics["plant_friction"] == "viscous"
        assert r.metrics["max_tip_error_m"] < 0.05
        a = r.arrays
        last = a["t"] >= a["t"][-1] - 1.0
        assert np.hypot(*(a["x_d"][last, :2] - a["x_true"][last, :2]).T).max() < 0.01
    bad = m(exp, "E1_online_1.1")
    assert not bad["stable"]
    assert bad["max_tip_error_m"] > 0.10
    good_max = max(m(exp, f"E1_online_{fs}")["max_tip_error_m"] for fs in ("0.9", "1.0"))
    assert bad["max_tip_error_m"] > 2 * good_max
    assert exp["summary"]["E1"]["holds"]


def test_online_margin_matched_decays_excess_grows(exp):
    # The small-signal growth rate behind E1 (viscous plant, fine encoders): the matched
    # model's slowest oscillation decays at the step and the excavation start poses, 10 %
    # excess friction compensation makes it grow. Margins: at least 0.1 1/s on either side.
    g = exp["summary"]["E1"]["online_margin"]["growth_per_s"]
    assert len(g["1.0"]) == len(g["1.1"]) == 2
    assert max(g["1.0"]) < -0.1, g
    assert min(g["1.1"]) > 0.1, g


def test_e2_cached_open_loop_bounded_and_alike(exp):
    # Open loop the unmodelled stiction and the springs make the tip drift, but the input is
    # bounded, so is the motion: no run diverges, and the three caches give similar paths
    # (spread below 10 % of the 1.7 m path length).
    for fs in ("0.9", "1.0", "1.1"):
        r = m(exp, f"E2_cached_open_loop_{fs}")
        assert not r["diverged"]
        assert r["max_tip_error_m"] < 0.3
    assert exp["summary"]["E2"]["spread_m"] < 0.17


def test_e3_cached_with_feedback_stable_and_close(exp):
    for fs in ("0.9", "1.0", "1.1"):
        r = m(exp, f"E3_cached_feedback_{fs}")
        assert r["stable"]
        assert r["max_tip_error_m"] < 0.05
    e3 = exp["summary"]["E3"]
    # the same friction errors that split the online runs apart barely matter here
    assert e3["spread_m"] < 0.2 * e3["e1_spread_m"]
    assert e3["spread_m"] < 0.02


def test_e4_cached_beats_feedback_only_and_feedback_gain_is_capped(exp):
    e4 = exp["summary"]["E4"]
    assert m(exp, "E4_feedback_only")["stable"]
    assert e4["ratio"] <= 1.0 / 3.0
    # raising the feedback gains instead is not possible: 12 Hz (the gains of E5's cache) is
    # unstable on the compliant plant, so the limit lies between 3 and 12 Hz
    assert not m(exp, "E4_feedback_only_12Hz")["stable"]


def test_e5_step_rise_and_settling_as_in_fig_11(exp):
    # Paper, Fig. 11: with the 3 Hz cache "the rise time improves considerably but then the
    # settling is slow"; the 12 Hz stiff cache "shows a faster settling time".
    e5 = exp["summary"]["E5"]
    t90 = {k: e5[k]["t90_s"] for k in ("E5_none", "E5_cache_3Hz", "E5_cache_12Hz_stiff")}
    settle = {k: e5[k]["settling_time_s"] for k in t90}
    assert t90["E5_cache_3Hz"] < 0.85 * t90["E5_none"], t90
    assert settle["E5_cache_3Hz"] > settle["E5_none"], settle  # slow settle
    assert settle["E5_cache_12Hz_stiff"] < 0.5 * settle["E5_cache_3Hz"], settle
    assert e5["holds"]
    for k in t90:
        assert e5[k]["stable"], k


def test_e5_online_step_with_matched_model_settles(exp):
    # Issue 3: the same 10 cm step in mode online with the matched model settles within 3 cm
    # (offline; tests/test_graph.py checks it through the live graph). It rings down slowly
    # (the loop's growth rate is only a few tenths of 1/s below zero), so the bound is on the
    # last second: within 3 cm, and moving less than 1.5 cm peak to peak.
    on = exp["summary"]["E5"]["E5_online"]
    assert on["stable"], on
    assert on["late_max_error_m"] < 0.03, on
    assert abs(on["steady_state_error_x_m"]) < 0.03, on


def test_e5_stiction_leaves_a_steady_state_error(exp):
    # After the step the arm comes to rest within about one encoder count (5 mm at the tip;
    # the quantised loop dithers below that) with an error left that no integral action
    # removes; the feedback-only case has the largest (its PD also carries gravity, which the
    # caches contain).
    res = {}
    for k in ("E5_none", "E5_cache_3Hz", "E5_cache_12Hz_stiff"):
        a = exp["cases"][k].arrays
        last = a["t"] >= a["t"][-1] - 1.0
        err = np.hypot(*(a["x_d"][last, :2] - a["x_true"][last, :2]).T)
        motion = np.ptp(a["x_true"][last, :2], axis=0).max()
        assert motion < 0.006, f"{k} still moving: {motion * 1e3:.1f} mm in the last second"
        assert err.mean() > 1e-4, k
        res[k] = err.mean()
    assert res["E5_none"] == max(res.values())
    assert res["E5_none"] < 0.03  # the step settles within 3 cm (issue 3)


def test_parallel_run_gives_the_serial_results(exp):
    """excavator_experiments' default on 2+ CPUs (E1+E5 beside E2-E4 in two processes): the
    same cases, bit for bit, as the serial run (here E4 and E5, one in each process)."""
    import numpy as np

    from excavator_sim.core.experiments import run_all_parallel

    setup = load_setup(config_dir())
    par = run_all_parallel(setup, gain_limit=False, margin=False, only=("E4", "E5"), workers=2)
    names = [k for k in exp["cases"] if k.startswith(("E4", "E5"))]
    assert list(par["cases"]) == names
    for k in names:
        assert par["cases"][k].metrics == exp["cases"][k].metrics, k
        for a, arr in exp["cases"][k].arrays.items():
            assert np.array_equal(par["cases"][k].arrays[a], arr), (k, a)
    for e in ("E4", "E5"):
        assert par["summary"][e] == {kk: v for kk, v in exp["summary"][e].items()
                                     if kk != "gain_limit_hz"}, e
