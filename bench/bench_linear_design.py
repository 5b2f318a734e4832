"""Design studies on the linearised loop (excavator_sim.core.linear_loop; ~1-100 ms per point,
single process, deterministic). Two tables for docs/stability_map.md:

- ``--search``: machine/inner-loop designs (velocity estimator, torque-loop gain k_t scale,
  plant+model viscous friction scale, actuator inertia scale) x the done-when machine variants
  of issue 10 (default, masses x1.5 with the model x1.5, the same with the springs kept
  (stiffness and damping fixed: f_n / sqrt(1.5), zeta / sqrt(1.5)), friction x0.7, f_n x0.8,
  f_n x1.2): online growth at model friction 1.0x / 1.1x, and how many of the 10 E1 growth
  conditions (1.0x <= -0.2, 1.1x >= +0.2 on the five variants) hold; plus the hold loop's
  growth over the valve class.
- ``--valves``: inner loop (estimator x k_t scale) x the valve class of issue 13 (first order
  30-100 Hz, second order 40-100 Hz zeta 0.5-0.9, 0-4 ms latency): the largest growth rate of
  the hold loop (PD + gravity, the arm standing still) and of the cached loop (PD alone), and
  of the matched online loop.

Usage (repo root, venv active): ``python bench/bench_linear_design.py --search|--valves
[--png docs/stability_valves.png]``
("another dig path" is the excavation start pose again: the linearisation is at the pose).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from dataclasses import replace

import numpy as np

from excavator_control.core.paths import config_dir
from excavator_sim.core.experiments import load_setup
from excavator_sim.core.linear_loop import linearise_loop
from excavator_sim.core.stability_map import MAP_POSE, variant
from excavator_sim.core.valves import ValveVariant
from excavator_sim.core.variants import machine_variant

P = MAP_POSE
VALVES_SHORT = [
    ValveVariant("first_order", 30.0),
    ValveVariant("first_order", 100.0),
    ValveVariant("second_order", 40.0, 0.5),
    ValveVariant("second_order", 60.0, 0.7),
    ValveVariant("second_order", 100.0, 0.9),
    ValveVariant("first_order", 45.0, latency_s=0.002),
    ValveVariant("first_order", 45.0, latency_s=0.004),
    ValveVariant("second_order", 40.0, 0.5, latency_s=0.004),
]


def valve_class():
    """The valve class of issue 13 item 1, corners and middle."""
    out = []
    for lat in (0.0, 0.002, 0.004):
        for f in (30.0, 45.0, 100.0):
            out.append(ValveVariant("first_order", f, latency_s=lat))
        for f, z in itertools.product((40.0, 60.0, 100.0), (0.5, 0.9)):
            out.append(ValveVariant("second_order", f, z, latency_s=lat))
    return out


def design(base, bscale=1.0, iascale=1.0, obs=False, kts=1.0, ffbw=2.0, pubbw=10.0):
    """``base`` with an inner-loop / machine design (plant and model friction and inertia)."""
    s, p, m = base, base.plant, base.model
    f = p.friction
    hw = replace(
        s.hardware,
        flow_observer=obs,
        feedforward_observer_bandwidth_hz=(ffbw,) * 3,
        observer_bandwidth_hz=(pubbw,) * 3,
        torque_loop_gain_rad_s_per_nm=tuple(
            kts * k for k in s.hardware.torque_loop_gain_rad_s_per_nm
        ),
    )
    Ia = tuple(iascale * x for x in p.actuator_inertia_kgm2)
    return replace(
        s,
        hardware=hw,
        plant=replace(
            p,
            actuator_inertia_kgm2=Ia,
            friction=replace(f, viscous_nm_s_rad=tuple(bscale * v for v in f.viscous_nm_s_rad)),
        ),
        model=m.with_(
            actuator_inertia_kgm2=Ia, viscous_nm_s_rad=tuple(bscale * v for v in m.viscous_nm_s_rad)
        ),
    )


def mass_fixed_springs(s, k: float = 1.5):
    """Masses x k (plant and model) with the springs' stiffness and damping kept."""
    v = variant(s, 1.0 / math.sqrt(k), k)

    def damp(c):
        return replace(c, damping_ratio=tuple(z / math.sqrt(k) for z in c.damping_ratio))

    return replace(
        v,
        plant=replace(v.plant, compliance=damp(v.plant.compliance)),
        model=v.model.with_(compliance=damp(v.model.compliance)),
    )


MACHINES = {
    "default": lambda s: s,
    "mass1.5": lambda s: machine_variant(s, "mass1.5"),
    "mass1.5 K,D kept": mass_fixed_springs,
    "friction0.7": lambda s: machine_variant(s, "friction0.7"),
    "fn0.8": lambda s: machine_variant(s, "fn0.8"),
    "fn1.2": lambda s: machine_variant(s, "fn1.2"),
}
DONE_WHEN = ("default", "mass1.5", "friction0.7", "fn0.8", "fn1.2")


def search(base) -> None:
    grid = []
    for obs, kts, bscale, iascale in itertools.product(
        (False, True), (1.0, 0.5, 0.25), (0.7, 1.0, 1.3, 1.6, 2.0), (0.5, 1.0, 2.0)
    ):
        grid.append(dict(obs=obs, kts=kts, bscale=bscale, iascale=iascale))
    print(
        "| estimator | k_t x | b x | I_a x | "
        + " | ".join(MACHINES)
        + " | E1 conditions | hold over 8 valves (max) |"
    )
    print("|---" * (6 + len(MACHINES)) + "|")
    for d in grid:
        s = design(base, **d)
        g = {}
        for name, fv in MACHINES.items():
            v = fv(s)
            g[name] = (
                linearise_loop(v, P, 1.0).growth_per_s,
                linearise_loop(v, P, 1.1).growth_per_s,
            )
        ok = sum((g[k][0] <= -0.2) + (g[k][1] >= 0.2) for k in DONE_WHEN)
        hold = [
            linearise_loop(replace(s, valve=vv), P, 1.0, mode="hold").growth_per_s
            for vv in VALVES_SHORT
        ]
        nh = sum(h <= -0.2 for h in hold)
        est = "observers" if d["obs"] else "filter 80 Hz"
        cells = " | ".join(f"{a:+.2f} / {b:+.2f}" for a, b in g.values())
        print(
            f"| {est} | {d['kts']} | {d['bscale']} | {d['iascale']} | {cells} | {ok}/10 "
            f"| {nh}/8 ({max(hold):+.1f}) |",
            flush=True,
        )


def valves(base, png: str | None = None) -> None:
    vc = valve_class()
    rows = []
    print(f"valve class: {len(vc)} valves ({', '.join(v.label() for v in vc)})")
    print(
        "| estimator | k_t x | torque-loop f_t (boom) | hold: max growth (worst valve) "
        "| cached: max growth | online 1.0x: max | valves with hold <= -0.2 |"
    )
    print("|---|---|---|---|---|---|---|")
    kh = np.asarray(base.hardware.oil_stiffness_nm_rad)
    for obs in (False, True):
        for kts in (1.0, 0.5, 0.35, 0.25, 0.18, 0.125):
            s = design(base, obs=obs, kts=kts)
            ft = kh[0] * s.hardware.torque_loop_gain_rad_s_per_nm[0] / (2 * math.pi)
            hold, none, onl = [], [], []
            for v in vc:
                sv = replace(s, valve=v)
                hold.append(linearise_loop(sv, P, 1.0, mode="hold").growth_per_s)
                none.append(linearise_loop(sv, P, 1.0, mode="none").growth_per_s)
                onl.append(linearise_loop(sv, P, 1.0).growth_per_s)
            i = int(np.argmax(hold))
            est = "observers" if obs else "filter 80 Hz"
            rows.append((f"{est}, k_t x{kts} ({ft:.0f} Hz)", hold))
            print(
                f"| {est} | {kts} | {ft:.0f} Hz | {max(hold):+.2f} ({vc[i].label()}) "
                f"| {max(none):+.2f} | {max(onl):+.2f} | "
                f"{sum(h <= -0.2 for h in hold)}/{len(vc)} |",
                flush=True,
            )
    if png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        g = np.array([r[1] for r in rows])
        fig, ax = plt.subplots(figsize=(12, 4.8))
        im = ax.imshow(np.clip(g, -2, 2), cmap="RdBu_r", vmin=-2, vmax=2, aspect="auto")
        for (r, c), val in np.ndenumerate(g):
            ax.text(
                c,
                r,
                f"{val:+.0f}" if abs(val) >= 10 else f"{val:+.1f}",
                ha="center",
                va="center",
                fontsize=5.5,
            )
        ax.set_yticks(range(len(rows)), [r[0] for r in rows], fontsize=7)
        ax.set_xticks(range(len(vc)), [v.label() for v in vc], rotation=70, fontsize=6)
        fig.colorbar(im, ax=ax, label="growth rate of the hold loop, 1/s (colour clipped at +-2)")
        ax.set_title(
            "Hold loop (PD + gravity) linearised at the excavation start pose: inner loop x valve",
            fontsize=9,
        )
        fig.tight_layout()
        fig.savefig(png, dpi=110)
        plt.close(fig)
        print(f"wrote {png}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--search", action="store_true")
    ap.add_argument("--valves", action="store_true")
    ap.add_argument("--png", default=None, help="--valves: also write this heat map (PNG)")
    a = ap.parse_args(argv)
    base = load_setup(config_dir())
    t0 = time.perf_counter()
    if a.valves:
        valves(base, a.png)
    if a.search:
        search(base)
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
