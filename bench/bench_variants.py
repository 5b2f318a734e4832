"""Variant study of the online-compensation contrast and the inner loop (issues 10, 13).

For each machine variant (the default; another dig path; masses x1.5 with the model x1.5;
plant and model friction x0.7; compliance natural frequency x0.8 / x1.2) and each valve variant
(excavator_sim.core.valves: first/second order, bandwidth, latency), offline and deterministic
(the full chain: plant, sensors, HardwareCore, ControllerCore), it prints:

- ``g1.0`` / ``g1.1``: small-signal growth rate (1/s) of the online loop at the excavation
  start pose, model friction 1.0x / 1.1x (experiments.small_signal_growth; < 0 decays);
- ``E1 1.0`` / ``E1 1.1``: max tip error (mm) of E1's run (online, viscous plant, path + 5 s
  hold), model friction 1.0x / 1.1x;
- ``cached``: RMS tip error (mm) of the cached run (cache 1.0x, 3 Hz feedback, full plant);
  ``c1.1``: max tip error (mm) with the 1.1x cache; ``fb``: RMS of feedback only (mode none);
- ``hf``: RMS (N m) of the boom's feedback torque above 20 Hz in the cached run;
- ``chat``: spool chatter while holding (RMS sample-to-sample change of the boom's valve
  command over the first second, before the path starts to move), cached run.

Usage (repo root, venv active):
``python bench/bench_variants.py [--machines default,deep,...] [--valves nominal,...]
[--flow-observer on|off] [--hw key=value ...] [--quick]``

``--quick`` skips the E1 runs and the 1.1x cache. A full row costs ~8 runs of 6-18 s
simulated time (~40 s each on a loaded 2-core machine before the plant is compiled).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace

import numpy as np

from excavator_control.core.paths import config_dir
from excavator_sim.core.experiments import (
    E1_HOLD_S,
    load_setup,
    make_cache,
    run_case,
    small_signal_growth,
)
from excavator_sim.core.valves import ValveVariant
from excavator_sim.core.variants import machine_variant, paper_class_candidate

EXCAVATION_POSE = (2.20, -0.30, -90.0)

VALVES = {
    "nominal": None,
    "1st30": ValveVariant("first_order", 30.0),
    "1st100": ValveVariant("first_order", 100.0),
    "2nd40z5": ValveVariant("second_order", 40.0, 0.5),
    "2nd60z7": ValveVariant("second_order", 60.0, 0.7),
    "2nd100z9": ValveVariant("second_order", 100.0, 0.9),
    "lat2": ValveVariant("first_order", 45.0, latency_s=0.002),
    "lat4": ValveVariant("first_order", 45.0, latency_s=0.004),
    "2nd40z5lat4": ValveVariant("second_order", 40.0, 0.5, latency_s=0.004),
}


def hf_rms(t: np.ndarray, x: np.ndarray, f_cut: float = 20.0) -> float:
    """RMS of ``x`` above ``f_cut`` Hz (FFT, mean removed)."""
    if len(x) < 8:
        return math.nan
    dt = float(np.median(np.diff(t)))
    X = np.fft.rfft(x - x.mean())
    f = np.fft.rfftfreq(len(x), dt)
    X[f < f_cut] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(X, len(x)) ** 2)))


def row(setup, quick: bool, growth_only: bool = False) -> dict:
    exc = setup.excavation
    out: dict = {}
    out["g1.0"] = small_signal_growth(setup, EXCAVATION_POSE, 1.0)
    out["g1.1"] = small_signal_growth(setup, EXCAVATION_POSE, 1.1)
    if growth_only:
        return out
    c10 = make_cache(setup, exc, friction_scale=1.0)
    r = run_case(setup, "cached", exc, "cached", table=c10)
    a = r.arrays
    out["cached"] = 1e3 * r.metrics["rms_tip_error_m"]
    out["hf"] = hf_rms(a["t"], a["effort_fb"][:, 0])
    spool = np.asarray(r.log.spool)
    hold = spool[: int(0.9 * setup.sensor_rate_hz)]
    out["chat"] = float(np.sqrt(np.mean(np.diff(hold[:, 0]) ** 2)))
    out["fb"] = 1e3 * run_case(setup, "fb", exc, "none").metrics["rms_tip_error_m"]
    if not quick:
        c11 = make_cache(setup, exc, friction_scale=1.1)
        out["c1.1"] = 1e3 * run_case(setup, "c11", exc, "cached", table=c11).metrics[
            "max_tip_error_m"
        ]
        visc = replace(setup, plant=replace(setup.plant, friction=replace(
            setup.plant.friction, model="viscous")))
        for fs in (1.0, 1.1):
            out[f"E1 {fs:.1f}"] = 1e3 * run_case(
                visc, "e1", exc, "online", friction_scale=fs, settle_s=E1_HOLD_S
            ).metrics["max_tip_error_m"]
    return out


def verdict(r: dict) -> str:
    ok = r["g1.0"] <= -0.2 and r["g1.1"] >= 0.2
    if "cached" in r:
        ok = ok and r["cached"] <= r["fb"] / 3
    if "E1 1.0" in r:
        ok = ok and r["E1 1.0"] < 20 and r["E1 1.1"] > 100 and r["c1.1"] < 100
    return "yes" if ok else "no"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--machines", default="default,deep,mass1.5,friction0.7,fn0.8,fn1.2")
    ap.add_argument("--valves", default="nominal")
    ap.add_argument("--flow-observer", choices=("on", "off"), default=None,
                    help="override HardwareParams.flow_observer")
    ap.add_argument("--hw", action="append", default=[], help="HardwareParams override k=v")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--growth-only", action="store_true", help="only g1.0 / g1.1")
    ap.add_argument("--candidate", action="store_true",
                    help="variants.paper_class_candidate: flow observers on, viscous friction x1.6")
    ap.add_argument("--plant-viscous-scale", type=float, default=1.0,
                    help="scale plant and model viscous friction (machine design)")
    args = ap.parse_args(argv)
    base = load_setup(config_dir())
    hw = base.hardware
    if args.flow_observer:
        hw = replace(hw, flow_observer=args.flow_observer == "on")
    for kv in args.hw:
        k, v = kv.split("=", 1)
        cur = getattr(hw, k)
        if isinstance(cur, tuple):
            val = tuple(float(x) for x in v.split(","))
        elif isinstance(cur, bool):
            val = v.lower() in ("1", "true", "on")
        else:
            val = type(cur)(v)
        hw = replace(hw, **{k: val})
    base = replace(base, hardware=hw)
    if args.candidate:
        base = paper_class_candidate(base)
        hw = base.hardware
    if args.plant_viscous_scale != 1.0:
        k = args.plant_viscous_scale
        f = base.plant.friction
        base = replace(
            base,
            plant=replace(base.plant, friction=replace(
                f, viscous_nm_s_rad=tuple(k * v for v in f.viscous_nm_s_rad))),
            model=base.model.with_(
                viscous_nm_s_rad=tuple(k * v for v in base.model.viscous_nm_s_rad)),
        )
    cols = ["g1.0", "g1.1", "E1 1.0", "E1 1.1", "cached", "c1.1", "fb", "hf", "chat"]
    print(f"flow_observer {hw.flow_observer}; overrides {args.hw}; valves {args.valves}")
    print(f"{'machine':12s} {'valve':14s} " + " ".join(f"{c:>7s}" for c in cols) + "  holds  (s)")
    for mname in args.machines.split(","):
        for vname in args.valves.split(","):
            t0 = time.perf_counter()
            s = replace(machine_variant(base, mname), valve=VALVES[vname])
            r = row(s, args.quick, args.growth_only)
            vals = " ".join(f"{r.get(c, math.nan):7.2f}" for c in cols)
            print(f"{mname:12s} {vname:14s} {vals}  {verdict(r):5s}  "
                  f"{time.perf_counter() - t0:.0f}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
