"""The linearised online loop (excavator_sim.core.linear_loop) and the stability map
(excavator_sim.core.stability_map, excavator_experiments --map): the eigenvalue growth rate
against the nonlinear probe (experiments.small_signal_growth) within a stated tolerance."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from excavator_control.core.paths import config_dir
from excavator_sim.core.experiments import load_setup, small_signal_growth
from excavator_sim.core.linear_loop import linearise_loop
from excavator_sim.core.stability_map import boundary, growth_grid, write_map
from excavator_sim.core.valves import ValveVariant
from excavator_sim.core.variants import paper_class_candidate

POSE = (2.20, -0.30, -90.0)
#: |linear - nonlinear| allowed, 1/s. The nonlinear probe fits the tip error's envelope over
#: 1.5-6 s, where a decaying slowest mode is still mixed with faster ones (its fit is biased
#: low: -0.28 over 6 s, -0.17 over 12 s, -0.15 over 20 s against the linear -0.14 on the
#: default chain at 1.0x); where the slowest mode grows, or decays alone, they agree closer.
TOL = 0.08


@pytest.fixture(scope="module")
def setup():
    return load_setup(config_dir())


def test_linear_matches_nonlinear_growing_default_chain(setup):
    lin = linearise_loop(setup, POSE, 1.1)
    non = small_signal_growth(setup, POSE, 1.1)
    assert lin.growth_per_s > 0 and non > 0
    assert abs(lin.growth_per_s - non) <= TOL, (lin.growth_per_s, non)
    assert 1.5 < lin.frequency_hz < 3.5  # the boom on its 2.5 Hz compliance


def test_linear_matches_nonlinear_flow_observer_chain(setup):
    cand = paper_class_candidate(setup)
    lin = linearise_loop(cand, POSE, 1.0).growth_per_s
    non = small_signal_growth(cand, POSE, 1.0)
    assert abs(lin - non) <= TOL, (lin, non)


def test_growth_rises_with_model_friction(setup):
    g = [linearise_loop(setup, POSE, s).growth_per_s for s in (0.9, 1.0, 1.1, 1.2)]
    assert all(b > a for a, b in zip(g, g[1:], strict=False)), g
    s_star = boundary((0.9, 1.0, 1.1, 1.2), g)
    assert 1.0 < s_star < 1.1


def test_valve_variants_and_latency_are_linearised(setup):
    base = linearise_loop(setup, POSE, 1.0).growth_per_s
    for v in (
        ValveVariant("first_order", 45.0),
        ValveVariant("second_order", 60.0, 0.7),
        ValveVariant("first_order", 45.0, latency_s=0.003),
    ):
        r = linearise_loop(replace(setup, valve=v), POSE, 1.0)
        assert math.isfinite(r.growth_per_s)
    # the stage's first-order 45 Hz valve is the plant's own valve
    same = linearise_loop(replace(setup, valve=ValveVariant("first_order", 45.0)), POSE, 1.0)
    assert same.growth_per_s == pytest.approx(base, abs=1e-6)
    # the shipped 100 Hz torque loop does not survive 4 ms of latency (issue 13)
    lat = linearise_loop(
        replace(setup, valve=ValveVariant("first_order", 45.0, latency_s=0.004)), POSE, 1.0
    )
    assert lat.growth_per_s > 0


def test_bad_arguments(setup):
    with pytest.raises(ValueError, match="mode"):
        linearise_loop(setup, POSE, 1.0, mode="bogus")
    with pytest.raises(ValueError, match="flow_observer"):
        linearise_loop(setup, POSE, 1.0, friction_velocity="actuator")


def test_write_map_small_grid(setup, tmp_path):
    kw = dict(friction_scales=(1.0, 1.1), fn_scales=(0.8, 1.2), mass_scales=(1.0,))
    g = growth_grid(setup, **kw)
    assert g.shape == (1, 2, 2)
    png, md = write_map(setup, tmp_path, grid=g, **kw)
    assert png.stat().st_size > 1000
    text = md.read_text()
    assert "| 0.8 |" in text and "s*" in text
    assert np.all(np.isfinite(g))


def test_one_joint_model_band():
    """The one-joint model of docs/model.md: the E1 band on the link velocity is a thin strip
    (39-41 M_jj at 2.5 Hz), the friction term on the actuator velocity cancels the plant's
    friction (matched rate independent of b)."""
    from excavator_sim.core.stability_map import one_joint_growth as g

    assert g(40.0, 2.5) <= -0.2 and g(40.0, 2.5, friction_scale=1.1) >= 0.2
    for b in (34.0, 45.0):  # a few per cent off and the band is left
        assert not (g(b, 2.5) <= -0.2 and g(b, 2.5, friction_scale=1.1) >= 0.2)
    a = [g(b, 2.5, friction_on="actuator") for b in (20.0, 50.0, 100.0)]
    assert max(a) - min(a) < 1e-6 and a[0] < -1.0
    assert g(100.0, 2.5, friction_scale=1.1, friction_on="actuator") > 0.2


def test_measured_actuator_velocity_option(setup):
    r = linearise_loop(setup, POSE, 1.0, friction_velocity="actuator_measured")
    assert r.growth_per_s < -0.5  # the matched friction term cancels the plant's


def test_map_command_missing_config_dir(tmp_path, capsys):
    from excavator_sim.tools import experiments as tool

    rc = tool.main(["--map", "--config-dir", str(tmp_path / "absent"), "--out", str(tmp_path)])
    assert rc == 1
    assert "not a directory" in capsys.readouterr().err
