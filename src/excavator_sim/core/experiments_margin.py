"""Stability probes of the experiments, ROS-free: the online loop's small-signal growth rate
(:func:`small_signal_growth`, :func:`online_margin`) and the feedback-only gain limit
(:func:`find_gain_limit`). ``experiments`` re-exports them.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from excavator_control.core.osc import TaskGains
from excavator_control.core.trajectory import StepTrajectory, TaskTrajectory

from .experiments_cases import Setup, run_case

__all__ = ["MARGIN_POSES", "find_gain_limit", "online_margin", "small_signal_growth"]


#: Poses (x m, y m, theta deg) where :func:`online_margin` probes the online loop: the step's
#: start (Fig. 11) and the excavation path's start.
MARGIN_POSES = ((1.90, -0.40, -120.0), (2.20, -0.30, -90.0))


def small_signal_growth(
    setup: Setup,
    pose: tuple[float, float, float],
    friction_scale: float = 1.0,
    mode: str = "online",
    step_m: float = 0.002,
    duration_s: float = 6.0,
) -> float:
    """Growth rate (1/s) of the closed loop's slowest oscillation around ``pose``.

    The stability margin of online compensation, without the nonlinearities that hide it:
    the plant's friction is made purely viscous (no Coulomb/stiction to stop a small
    oscillation) and the encoders are made fine (1e6 counts/rad, no pressure noise); a
    ``step_m`` step in x starts the motion and the envelope of the tip error (maxima over
    0.5 s windows from 1.5 s on, fitted in log) gives the rate: < 0 decays, > 0 grows. Windows
    where the error exceeds 3 cm are left out (saturation would flatten the fit). A run that
    diverges returns ``inf``.
    """

    fine = (1.0e6, 1.0e6, 1.0e6)
    p = setup.plant
    s = replace(
        setup,
        plant=replace(
            p,
            friction=replace(p.friction, model="viscous"),
            sensors=replace(p.sensors, encoder_counts_per_rad=fine, pressure_noise_std_pa=0.0),
        ),
        hardware=replace(setup.hardware, encoder_counts_per_rad=fine),
    )
    x, y, th = pose[0], pose[1], math.radians(pose[2])
    trj = StepTrajectory("margin_probe", (x, y, th), (x + step_m, y, th), 0.5, duration_s)
    r = run_case(s, "margin_probe", trj, mode, friction_scale=friction_scale, settle_s=0.0)
    a = r.arrays
    t = a["t"]
    if r.metrics["diverged"] or t[-1] < duration_s - 0.1:
        return float("inf")
    e = np.hypot(*(a["x_d"][:, :2] - a["x_true"][:, :2]).T)
    starts = np.arange(1.5, duration_s - 0.49, 0.5)
    peaks = np.array([e[(t >= w) & (t < w + 0.5)].max() for w in starts])
    use = peaks < 0.03
    if use.sum() < 3:
        use[:3] = True
    return float(np.polyfit(starts[use] + 0.25, np.log(np.maximum(peaks[use], 1e-12)), 1)[0])


def online_margin(setup: Setup, scales: tuple[float, ...] = (1.0, 1.1)) -> dict[str, Any]:
    """:func:`small_signal_growth` of mode ``online`` at :data:`MARGIN_POSES` for each
    friction scale: ``{"1.0": [rate per pose], ...}`` (1/s) and the poses."""
    return {
        "poses": [list(p) for p in MARGIN_POSES],
        "growth_per_s": {
            f"{fs:.1f}": [small_signal_growth(setup, p, fs) for p in MARGIN_POSES]
            for fs in scales
        },
    }


def find_gain_limit(
    setup: Setup, trajectory: TaskTrajectory, lo: float = 3.0, hi: float = 12.0, iters: int = 4
) -> dict[str, Any]:
    """Bisection on the feedback-only natural frequency between a stable ``lo`` and an
    unstable ``hi`` (both checked first). Returns the bracket found."""
    zeta = setup.live_gains.damping_ratio[0]

    def stable(fn: float) -> bool:
        return bool(
            run_case(
                setup, f"gain_{fn:.2f}", trajectory, "none", gains=TaskGains.uniform(fn, zeta)
            ).metrics["stable"]
        )

    lo_stable, hi_stable = stable(lo), stable(hi)  # (each a full run: once)
    if not lo_stable or hi_stable:
        return {
            "stable_hz": lo if lo_stable else None,
            "unstable_hz": hi if not hi_stable else None,
            "bracketed": False,
        }
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return {"stable_hz": lo, "unstable_hz": hi, "bracketed": True}
