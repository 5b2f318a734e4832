"""Valve variants of the offline chain (excavator_sim.core.valves): spool dynamics, latency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from excavator_sim.core.valves import ValveStage, ValveVariant

H = 2e-4
DT = 2e-3


class _Recorder:
    """Stands in for the plant: records the spool position it is driven with."""

    def __init__(self) -> None:
        self.x: list[float] = []

    def step(self, s, x, h):
        assert h == pytest.approx(H)
        self.x.append(float(x[0]))
        return s


def _step_response(v: ValveVariant, n_periods: int = 100) -> np.ndarray:
    stage, rec = ValveStage(v, H), _Recorder()
    for k in range(n_periods):
        stage.advance(rec, None, k * DT, np.ones(3), DT)
    return np.array(rec.x)


def test_first_order_time_constant():
    x = _step_response(ValveVariant("first_order", 45.0))
    t = H * (np.arange(len(x)) + 1)
    np.testing.assert_allclose(x, 1 - np.exp(-t * 2 * math.pi * 45.0), atol=1e-9)


@pytest.mark.parametrize("zeta", [0.5, 0.7, 0.9])
def test_second_order_overshoot_and_final_value(zeta):
    x = _step_response(ValveVariant("second_order", 60.0, zeta))
    assert x[-1] == pytest.approx(1.0, abs=1e-3)
    overshoot = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert x.max() - 1.0 == pytest.approx(overshoot, abs=0.01)


def test_latency_delays_the_command():
    x0 = _step_response(ValveVariant("first_order", 45.0))
    x4 = _step_response(ValveVariant("first_order", 45.0, latency_s=0.004))
    shift = round(0.004 / H)
    np.testing.assert_array_equal(x4[:shift], 0.0)
    np.testing.assert_allclose(x4[shift:], x0[: len(x0) - shift], atol=1e-12)


@pytest.mark.parametrize(
    "kw, match",
    [({"model": "third"}, "valve model"), ({"bandwidth_hz": 0.0}, "bandwidth"),
     ({"latency_s": 0.2}, "latency")],
)
def test_variant_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        ValveVariant(**kw)
