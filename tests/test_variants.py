"""The paper-class candidate machine (excavator_sim.core.variants.paper_class_candidate): the
hardware interface's flow observers and viscous friction ~54 M_jj. Its online loop's growth
rates (bench/bench_variants.py measures the other variants)."""

from __future__ import annotations

import pytest

from excavator_control.core.paths import config_dir
from excavator_sim.core.experiments import load_setup, small_signal_growth
from excavator_sim.core.variants import paper_class_candidate

pytestmark = pytest.mark.timeout(1200)

EXCAVATION_POSE = (2.20, -0.30, -90.0)


def test_candidate_online_loop_matched_decays_excess_friction_grows():
    # matched model: the slowest oscillation decays; 10 % excess friction compensation fed
    # back on the measured link velocity makes it grow (the paper's mechanism). Measured
    # -0.43 / +0.26 1/s; the project's target is <= -0.2 / >= +0.2.
    s = paper_class_candidate(load_setup(config_dir()))
    g10 = small_signal_growth(s, EXCAVATION_POSE, 1.0)
    g11 = small_signal_growth(s, EXCAVATION_POSE, 1.1)
    assert g10 <= -0.2, (g10, g11)
    assert g11 >= 0.2, (g10, g11)
