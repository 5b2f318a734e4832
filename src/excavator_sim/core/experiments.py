"""The paper's experiments E1-E5 (docs/experiments_results.md), offline and deterministic.

Every case runs the full chain of the live graph in lockstep order
(:func:`excavator_sim.core.closed_loop.run_closed_loop`): the plant of ``config/plant.yaml``,
its sensors, the hardware-interface core, the controller core. Only the mode, the model's
friction scale, the cache and the gains change between cases.

- **E1** (Fig. 3) online compensation at 3 Hz with model friction 0.9/1.0/1.1 x the plant's,
  on the plant with its friction made purely viscous, as in the paper's Fig. 3 simulation
  ("purposely increasing and decreasing viscous friction in the model"): on the full plant
  the stiction stops the 1.1x oscillation while it is small, and whether the excavation path
  excites it past that depends on details (docs/model.md). The goal holds the path's end
  pose for :data:`E1_HOLD_S`, where the stable cases settle. :func:`online_margin` gives the
  small-signal growth rates behind the verdict.
- **E2** (Fig. 7) caches made with friction 0.9/1.0/1.1 x, replayed open loop (no feedback).
- **E3** (Fig. 9) the same caches plus 3 Hz feedback.
- **E4** (Fig. 10) excavation trajectory: cached compensation vs feedback alone; feedback alone
  at higher gains to find the gain limit on the compliant plant.
- **E5** (Fig. 11) 10 cm step in x with 3 Hz feedback: no compensation, a cache from a 3 Hz
  simulated controller, a cache from a 12 Hz controller on the stiff model. The verdict is the
  paper's wording: both caches rise faster than feedback alone, and the 12 Hz cache settles
  faster than the 3 Hz one ("faster settling time as if the controller had higher gains").

Tip errors are measured against the TRUE tip pose of the plant (the controller itself only
sees the quantised one).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from excavator_control.core.osc import TaskGains
from excavator_control.core.trajectory import StepTrajectory

from .experiments_cases import CaseResult, Setup, load_setup, make_cache, run_case, with_plant
from .experiments_margin import MARGIN_POSES, find_gain_limit, online_margin, small_signal_growth

__all__ = [
    "Setup",
    "CaseResult",
    "load_setup",
    "run_case",
    "make_cache",
    "step_metrics",
    "run_all",
    "find_gain_limit",
    "summarize",
    "FRICTION_SCALES",
    "EXPERIMENTS",
    "E1_HOLD_S",
    "E5_RISE_RATIO",
    "E5_SETTLE_RATIO",
    "step_settled",
    "MARGIN_POSES",
    "small_signal_growth",
    "online_margin",
    "with_plant",
]

FRICTION_SCALES = (0.9, 1.0, 1.1)
#: E5 verdict: the 3 Hz cache reaches 90 % of the step in under E5_RISE_RATIO of the time
#: feedback alone takes, and the 12 Hz stiff cache settles (1 cm) in under E5_SETTLE_RATIO of
#: the 3 Hz cache's settling time.
E5_RISE_RATIO = 0.85
E5_SETTLE_RATIO = 0.5
#: E1: seconds the goal holds the excavation path's end pose (online mode) after the path.
E1_HOLD_S = 5.0


def step_metrics(
    a: dict[str, np.ndarray], trajectory: StepTrajectory, settle_band_m: float = 0.01
) -> dict[str, Any]:
    """Rise time (10-90 % of the step in x), settling time (enter and stay within
    ``settle_band_m`` of the target, from the step), steady-state error (mean over the last
    second), all from the TRUE tip x; overshoot in m."""
    t = a["t"]
    x = a["x_true"][:, 0]
    x0 = float(trajectory.start[0])
    x1 = float(trajectory.end[0])
    ts = float(trajectory.t_step_s)
    span = x1 - x0
    after = t >= ts
    frac = (x - x0) / span

    def first(cond: np.ndarray) -> float:
        idx = np.nonzero(after & cond)[0]
        return float(t[idx[0]] - ts) if idx.size else float("nan")

    t10 = first(frac >= 0.1)
    t90 = first(frac >= 0.9)
    inside = np.abs(x - x1) <= settle_band_m
    settle = float("nan")
    idx_after = np.nonzero(after)[0]
    if idx_after.size:
        outside = idx_after[~inside[idx_after]]
        if outside.size == 0:
            settle = 0.0
        elif outside[-1] + 1 < len(t):
            settle = float(t[outside[-1] + 1] - ts)
    last = t >= t[-1] - 1.0
    sse = float(np.mean(x1 - x[last]))
    sse_norm = float(np.mean(np.hypot(*(a["x_d"][last, :2] - a["x_true"][last, :2]).T)))
    return {
        "rise_time_s": (t90 - t10) if math.isfinite(t10) and math.isfinite(t90) else float("nan"),
        "t90_s": t90,
        "settling_time_s": settle,
        "steady_state_error_x_m": sse,
        "steady_state_error_m": sse_norm,
        "overshoot_m": float(max(0.0, np.max(x[after] - x1))) if after.any() else 0.0,
    }


#: A step run "settled" (:func:`step_settled`): over the last STEP_WINDOW_S the true tip stays
#: within STEP_BAND_M of the target and moves at most STEP_MOTION_M peak to peak per axis.
STEP_WINDOW_S = 1.0
STEP_BAND_M = 0.03
STEP_MOTION_M = 0.015


def step_settled(r: CaseResult) -> bool:
    """A step run is stable when it did not diverge and, over the last :data:`STEP_WINDOW_S`,
    the true tip stays within :data:`STEP_BAND_M` of the target and moves at most
    :data:`STEP_MOTION_M` peak to peak in x and in y.

    A step starts with a 10 cm error by construction, so only the end is judged. 3 cm leaves
    room for the 2.8 cm gravity sag of mode ``none`` (pure PD, no gravity term: g / k_p at
    3 Hz); 1.5 cm of motion is three encoder counts at the tip (a limit cycle of the 5 mm
    quantisation is not instability), while a growing oscillation or a drift moves more."""
    a = r.arrays
    late = a["t"] >= a["t"][-1] - STEP_WINDOW_S
    xy = a["x_true"][late, :2]
    err = np.hypot(*(a["x_d"][late, :2] - xy).T)
    motion = float(np.ptp(xy, axis=0).max()) if len(xy) else float("inf")
    ok = err.max() <= STEP_BAND_M and motion <= STEP_MOTION_M
    r.metrics["late_max_error_m"] = float(err.max())
    r.metrics["late_motion_m"] = motion
    return bool(not r.metrics["diverged"] and ok)


EXPERIMENTS = ("E1", "E2", "E3", "E4", "E5")


def run_all(
    setup: Setup,
    progress: Callable[[str], object] | None = None,
    gain_limit: bool = True,
    margin: bool = True,
    only: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """Run E1-E5 (``only``: just these, e.g. ``("E1", "E4")``); return ``{"cases": {name:
    CaseResult}, "summary": {...}}``. ``margin`` adds the online loop's small-signal growth
    rates (:func:`online_margin`) to the E1 summary."""
    only = tuple(EXPERIMENTS) if only is None else tuple(only)
    bad = [e for e in only if e not in EXPERIMENTS]
    if bad or not only:
        raise ValueError(f"only: unknown experiment(s) {bad}; choose from {', '.join(EXPERIMENTS)}")
    say = progress or (lambda msg: None)
    cases: dict[str, CaseResult] = {}
    exc, stp = setup.excavation, setup.step
    if exc is None or stp is None:
        raise ValueError("run_all: the setup needs its excavation and step trajectories")

    def run(name: str, *args: Any, **kw: Any) -> CaseResult:
        say(name)
        cases[name] = run_case(setup, name, *args, **kw)
        return cases[name]

    # E1 on the viscous-friction plant (Fig. 3 is a simulation with viscous friction)
    viscous = with_plant(setup, friction=replace(setup.plant.friction, model="viscous"))
    for fs in FRICTION_SCALES if "E1" in only else ():
        name = f"E1_online_{fs:.1f}"
        say(name)
        cases[name] = run_case(viscous, name, exc, "online", friction_scale=fs, settle_s=E1_HOLD_S)
        cases[name].metrics["plant_friction"] = "viscous"
    caches = {}
    cache_scales = FRICTION_SCALES if {"E2", "E3"} & set(only) else (1.0,) if "E4" in only else ()
    for fs in cache_scales:
        say(f"cache excavation, friction {fs:.1f}")
        caches[fs] = make_cache(setup, exc, friction_scale=fs)
    for fs in FRICTION_SCALES if "E2" in only else ():
        r = run(f"E2_cached_open_loop_{fs:.1f}", exc, "cached", table=caches[fs], feedback=False)
        # open loop: the question is boundedness (drift is expected), not staying near the path
        r.metrics["stable"] = not r.metrics["diverged"]
    for fs in FRICTION_SCALES if "E3" in only else ():
        run(f"E3_cached_feedback_{fs:.1f}", exc, "cached", table=caches[fs])
    if "E4" in only:
        run("E4_feedback_only", exc, "none")
        run("E4_cached", exc, "cached", table=caches[1.0])
        for fn in (8.0, 12.0):
            run(
                f"E4_feedback_only_{fn:.0f}Hz",
                exc,
                "none",
                gains=TaskGains.uniform(fn, setup.live_gains.damping_ratio[0]),
            )
    if "E5" in only:
        say("cache step, 3 Hz compliant / 12 Hz stiff")
        c3 = make_cache(setup, stp, fn_hz=3.0, compliant=True)
        c12 = make_cache(setup, stp, fn_hz=12.0, compliant=False)
        for name, mode, tab in (
            ("E5_none", "none", None),
            ("E5_cache_3Hz", "cached", c3),
            ("E5_cache_12Hz_stiff", "cached", c12),
            # not in the paper's Fig. 11: the same step with online compensation, matched model
            # (issue 3: settles within 3 cm)
            ("E5_online", "online", None),
        ):
            r = run(name, stp, mode, table=tab, settle_s=0.0)
            r.metrics.update(step_metrics(r.arrays, stp))
            r.metrics["stable"] = step_settled(r)
    summary = summarize(cases)
    if margin and "E1" in only:
        say("online margin (small-signal growth rates)")
        summary["E1"]["online_margin"] = online_margin(setup)
    if gain_limit and "E4" in only:
        say("gain limit search (feedback only)")
        summary["E4"]["gain_limit_hz"] = find_gain_limit(setup, exc)
    return {"cases": cases, "summary": summary}


#: the two halves :func:`run_all_parallel` runs side by side (similar wall time each): E1 and
#: E5 (with E1's online margin and E4's gain-limit search, which needs no E4 case), and E2-E4
#: (they share the caches)
PARALLEL_GROUPS = (("E1", "E5"), ("E2", "E3", "E4"))


def _run_group(setup: Setup, group: tuple[str, ...], gain_limit: bool, margin: bool,
               t0: float) -> dict[str, Any]:
    """One worker of :func:`run_all_parallel`: :func:`run_all` on ``group`` (its margin if
    ``margin``), then the gain-limit search if ``gain_limit`` (``res["gain_limit_hz"]``);
    progress printed with the time since ``t0`` (the parent's time.perf_counter)."""
    import time

    def say(msg: str) -> None:
        print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True)

    res = run_all(setup, progress=say, gain_limit=False, margin=margin, only=group)
    if gain_limit:
        say("gain limit search (feedback only)")
        assert setup.excavation is not None  # run_all checked it
        res["gain_limit_hz"] = find_gain_limit(setup, setup.excavation)
    return res


def run_all_parallel(
    setup: Setup,
    gain_limit: bool = True,
    margin: bool = True,
    only: tuple[str, ...] | None = None,
    workers: int = 2,
    t0: float | None = None,
) -> dict[str, Any]:
    """:func:`run_all` with the experiments in :data:`PARALLEL_GROUPS` run in two processes
    (``workers`` >= 2; each case is deterministic and independent of the other group, so the
    results are those of :func:`run_all`, bit for bit). Progress goes to stdout, stamped with
    the time since ``t0``."""
    import multiprocessing
    import time
    from concurrent.futures import ProcessPoolExecutor

    only = tuple(EXPERIMENTS) if only is None else tuple(only)
    start = time.perf_counter() if t0 is None else t0
    groups = [tuple(e for e in g if e in only) for g in PARALLEL_GROUPS]
    if workers < 2 or not all(groups):
        def say(msg: str) -> None:
            print(f"[{time.perf_counter() - start:6.1f} s] {msg}", flush=True)

        return run_all(setup, progress=say, gain_limit=gain_limit, margin=margin, only=only)
    want_gain = gain_limit and "E4" in only
    ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads
    with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        futs = [pool.submit(_run_group, setup, groups[0], want_gain, margin and "E1" in only,
                            start),
                pool.submit(_run_group, setup, groups[1], False, False, start)]
        parts = [f.result() for f in futs]
    cases: dict[str, CaseResult] = {}
    for part in parts:
        cases.update(part["cases"])
    # the serial order (E1 .. E5, as run_all inserts them)
    order = {e: i for i, e in enumerate(EXPERIMENTS)}
    cases = dict(sorted(cases.items(), key=lambda kv: order.get(kv[0][:2], 99)))
    summary = summarize(cases)
    if "online_margin" in parts[0]["summary"].get("E1", {}) and "E1" in summary:
        summary["E1"]["online_margin"] = parts[0]["summary"]["E1"]["online_margin"]
    if want_gain and "E4" in summary:
        summary["E4"]["gain_limit_hz"] = parts[0]["gain_limit_hz"]
    return {"cases": cases, "summary": summary}


def summarize(cases: dict[str, CaseResult]) -> dict[str, Any]:
    """Verdicts of E1-E5 from the case metrics."""
    m = {k: v.metrics for k, v in cases.items()}
    out: dict[str, Any] = {}
    if "E1_online_1.0" in m:
        out["E1"] = {
            f"{fs:.1f}": {
                "stable": m[f"E1_online_{fs:.1f}"]["stable"],
                "max_tip_error_m": m[f"E1_online_{fs:.1f}"]["max_tip_error_m"],
            }
            for fs in FRICTION_SCALES
        }
        out["E1"]["holds"] = (
            m["E1_online_0.9"]["stable"]
            and m["E1_online_1.0"]["stable"]
            and not m["E1_online_1.1"]["stable"]
        )
    if "E2_cached_open_loop_1.0" in m:
        finals = [cases[f"E2_cached_open_loop_{fs:.1f}"].arrays["x_true"] for fs in FRICTION_SCALES]
        spread = _spread(finals)
        out["E2"] = {
            "max_tip_error_m": {
                f"{fs:.1f}": m[f"E2_cached_open_loop_{fs:.1f}"]["max_tip_error_m"]
                for fs in FRICTION_SCALES
            },
            "spread_m": spread,
            "bounded": all(
                not m[f"E2_cached_open_loop_{fs:.1f}"]["diverged"] for fs in FRICTION_SCALES
            ),
        }
    if "E3_cached_feedback_1.0" in m:
        e3 = [cases[f"E3_cached_feedback_{fs:.1f}"].arrays["x_true"] for fs in FRICTION_SCALES]
        out["E3"] = {
            "stable": {
                f"{fs:.1f}": m[f"E3_cached_feedback_{fs:.1f}"]["stable"] for fs in FRICTION_SCALES
            },
            "spread_m": _spread(e3),
        }
        if "E1_online_1.0" in m:
            out["E3"]["e1_spread_m"] = _spread(
                [cases[f"E1_online_{fs:.1f}"].arrays["x_true"] for fs in FRICTION_SCALES]
            )
    if "E4_cached" in m:
        fb, ca = m["E4_feedback_only"]["rms_tip_error_m"], m["E4_cached"]["rms_tip_error_m"]
        out["E4"] = {
            "feedback_only_rms_m": fb,
            "cached_rms_m": ca,
            "ratio": ca / fb if fb > 0 else float("nan"),
            "feedback_only_stable_at": {
                k.split("_")[-1]: m[k]["stable"] for k in m if k.startswith("E4_feedback_only_")
            },
        }
    if "E5_none" in m:
        out["E5"] = {
            k: {
                q: m[k][q]
                for q in (
                    "rise_time_s",
                    "t90_s",
                    "settling_time_s",
                    "steady_state_error_x_m",
                    "overshoot_m",
                    "late_max_error_m",
                    "late_motion_m",
                    "stable",
                )
                if q in m[k]
            }
            for k in ("E5_none", "E5_cache_3Hz", "E5_cache_12Hz_stiff", "E5_online")
            if k in m
        }
        t90 = {k: m[k]["t90_s"] for k in ("E5_cache_12Hz_stiff", "E5_cache_3Hz", "E5_none")}
        settle = {k: m[k]["settling_time_s"] for k in ("E5_cache_12Hz_stiff", "E5_cache_3Hz")}
        # the paper's Fig. 11: with the 3 Hz cache "the rise time improves considerably but
        # then the settling is slow"; the 12 Hz cache "shows a faster settling time"
        # (nan = never settled: compares False)
        out["E5"]["cache_3Hz_rises_faster"] = bool(
            t90["E5_cache_3Hz"] < E5_RISE_RATIO * t90["E5_none"]
        )
        out["E5"]["stiff_cache_settles_faster"] = bool(
            settle["E5_cache_12Hz_stiff"] < E5_SETTLE_RATIO * settle["E5_cache_3Hz"]
        )
        out["E5"]["holds"] = (
            out["E5"]["cache_3Hz_rises_faster"] and out["E5"]["stiff_cache_settles_faster"]
        )
    return out


def _spread(paths: list[np.ndarray]) -> float:
    """Max over time of the largest pairwise tip-position distance between runs, m."""
    n = min(len(p) for p in paths)
    ps = [p[:n, :2] for p in paths]
    best = 0.0
    for i in range(len(ps)):
        for j in range(i + 1, len(ps)):
            best = max(best, float(np.max(np.hypot(*(ps[i] - ps[j]).T))))
    return best
