"""Stability map of the online loop (issue 10 item 3): the linearised growth rate
(:mod:`excavator_sim.core.linear_loop`) over model-friction scale x plant compliance x payload.

Axes (all changes to the plant AND the controller's model alike, except the friction scale,
which is the model's mismatch as in E1):

- ``friction_scale`` s_m: the model's viscous friction over the plant's (0.8-1.3);
- ``fn_scale``: the compliance natural frequencies x k (stiffness x k^2, damping ratio kept),
  plant and model (0.6-1.6);
- ``mass_scale`` ("payload"): link masses and inertias x m, plant and model (a re-identified
  model; 1.0-1.5). The springs are given by natural frequency, so they follow the masses
  (``K = M_jj (2 pi f_n)^2``): a heavier machine here has proportionally stiffer springs.

:func:`growth_grid` returns the rates; :func:`boundary` the friction scale where the rate
crosses 0 (the online stability boundary s*); :func:`write_map` writes the figure and the
markdown table (``excavator_experiments --map``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .linear_loop import linearise_loop
from .variants import _scale_fn

if TYPE_CHECKING:
    from .experiments import Setup

__all__ = [
    "FRICTION_SCALES",
    "FN_SCALES",
    "MASS_SCALES",
    "MAP_POSE",
    "variant",
    "growth_grid",
    "boundary",
    "write_map",
    "one_joint_growth",
    "write_one_joint_figure",
    "VARIANT_POINTS",
]

FRICTION_SCALES = tuple(round(0.8 + 0.05 * i, 2) for i in range(11))
FN_SCALES = tuple(round(0.6 + 0.1 * i, 2) for i in range(11))
MASS_SCALES = (1.0, 1.25, 1.5)
#: the excavation path's start pose (x m, y m, theta deg), where bench_variants probes
MAP_POSE = (2.20, -0.30, -90.0)


def variant(setup: Setup, fn_scale: float = 1.0, mass_scale: float = 1.0) -> Setup:
    """``setup`` with compliance frequencies x ``fn_scale`` and masses x ``mass_scale``
    (plant and model alike)."""
    s = setup
    if fn_scale != 1.0:
        s = replace(
            s,
            plant=replace(s.plant, compliance=_scale_fn(s.plant.compliance, fn_scale)),
            model=s.model.with_(compliance=_scale_fn(s.model.compliance, fn_scale)),
        )
    if mass_scale != 1.0:
        s = replace(
            s,
            plant_arm=s.plant_arm.scaled(mass_scale),
            model_arm=s.model_arm.scaled(mass_scale),
        )
    return s


def growth_grid(
    setup: Setup,
    friction_scales: Sequence[float] = FRICTION_SCALES,
    fn_scales: Sequence[float] = FN_SCALES,
    mass_scales: Sequence[float] = MASS_SCALES,
    pose: tuple[float, float, float] = MAP_POSE,
    **kw: str,
) -> np.ndarray:  # kw: linearise_loop's mode / friction_velocity
    """Growth rates (1/s), shape (len(mass_scales), len(fn_scales), len(friction_scales))."""
    out = np.zeros((len(mass_scales), len(fn_scales), len(friction_scales)))
    for i, m in enumerate(mass_scales):
        for j, f in enumerate(fn_scales):
            s = variant(setup, f, m)
            for k, fs in enumerate(friction_scales):
                out[i, j, k] = linearise_loop(s, pose, fs, **kw).growth_per_s
    return out


def boundary(
    friction_scales: Sequence[float] | np.ndarray, rates: Sequence[float] | np.ndarray
) -> float:
    """First friction scale where ``rates`` (1-D, over ``friction_scales``) crosses 0 from
    below, linearly interpolated; -inf if unstable everywhere, inf if stable everywhere."""
    r = np.asarray(rates, dtype=float)
    s = np.asarray(friction_scales, dtype=float)
    if r[0] >= 0:
        return -math.inf
    for i in range(1, len(r)):
        if r[i] >= 0:
            return float(s[i - 1] + (s[i] - s[i - 1]) * (-r[i - 1]) / (r[i] - r[i - 1]))
    return math.inf


_PARAGRAPH = (
    "Growth rate (1/s, > 0 grows) of the slowest mode of the closed loop in mode "
    "`online`, {label}, linearised at the excavation start pose {pose} "
    "(excavator_sim.core.linear_loop: exact sampled-data model of plant, hardware "
    "interface and 200 Hz controller). Rows: compliance natural frequencies x f_n scale "
    "(plant and model, damping ratios kept); columns: the model's viscous friction over "
    "the plant's (s_m); one table per mass scale (link masses and inertias of plant and "
    "model; the springs follow the masses). s*: the friction scale where the rate crosses"
    " 0 (the online stability boundary; E1 needs 1.0 < s* < 1.1, with the rate <= -0.2 at"
    " 1.0 and >= +0.2 at 1.1). Figure: `{stem}.png` (black: 0; dashed: -0.2 blue, +0.2 "
    "red)."
)


def _fmt_s(x: float) -> str:
    if x == math.inf:
        return "> 1.3"
    if x == -math.inf:
        return "< 0.8"
    return f"{x:.3f}"


def write_map(
    setup: Setup,
    out_dir: str | Path,
    label: str = "default machine",
    stem: str = "stability_map",
    grid: np.ndarray | None = None,
    extra_md: str = "",
    friction_scales: Sequence[float] = FRICTION_SCALES,
    fn_scales: Sequence[float] = FN_SCALES,
    mass_scales: Sequence[float] = MASS_SCALES,
    **kw: str,
) -> tuple[Path, Path]:
    """Compute (or take) the grid over the given axes, write ``<stem>.png`` and ``<stem>.md``
    in ``out_dir``; ``kw`` go to :func:`~excavator_sim.core.linear_loop.linearise_loop`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if grid is None:
        grid = growth_grid(setup, friction_scales, fn_scales, mass_scales, MAP_POSE, **kw)
    g = grid
    fs, fn, ms = np.array(friction_scales), np.array(fn_scales), tuple(mass_scales)
    fig, axes = plt.subplots(1, len(ms), figsize=(4.6 * len(ms), 4.2), sharey=True)
    lim = 2.0
    for ax, m, gi in zip(np.atleast_1d(axes), ms, g, strict=False):
        im = ax.pcolormesh(
            fs, fn, np.clip(gi, -lim, lim), cmap="RdBu_r", vmin=-lim, vmax=lim, shading="nearest"
        )
        cs = ax.contour(
            fs,
            fn,
            gi,
            levels=[-0.2, 0.0, 0.2],
            colors=["b", "k", "r"],
            linewidths=[1, 2, 1],
            linestyles=["--", "-", "--"],
        )
        ax.clabel(cs, fmt="%+.1f", fontsize=7)
        ax.axvline(1.0, color="0.4", lw=0.8)
        ax.axvline(1.1, color="0.4", lw=0.8, ls=":")
        ax.axhline(1.0, color="0.4", lw=0.8)
        ax.set_title(f"masses x{m:.2f} (plant and model)")
        ax.set_xlabel("model friction scale s_m")
    np.atleast_1d(axes)[0].set_ylabel("compliance f_n scale")
    fig.colorbar(im, ax=axes, label="growth rate of the online loop, 1/s (clipped at +-2)")
    fig.suptitle(f"Online loop, linearised at {MAP_POSE}: {label}", fontsize=10)
    if len(fs) < 2 or len(fn) < 2:
        raise ValueError("write_map: need at least 2 friction scales and 2 f_n scales")
    png = out / f"{stem}.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    lines = [
        "# Stability map of the online loop",
        "",
        "Generated by `excavator_sim.core.stability_map.write_map` (`excavator_experiments --map` "
        "for a configuration directory; do not edit by hand: the analysis is in docs/model.md, "
        '"The stability map and the design search").',
        "",
        _PARAGRAPH.format(label=label, pose=MAP_POSE, stem=stem),
        "",
        f"![stability map]({stem}.png)",
        "",
    ]
    for m, gi in zip(ms, g, strict=False):
        lines.append(f"**masses x{m:.2f}**")
        lines.append("")
        lines.append("| f_n \\ s_m | " + " | ".join(f"{x:.2f}" for x in fs) + " | s* |")
        lines.append("|---" * (len(fs) + 2) + "|")
        for f, row in zip(fn, gi, strict=False):
            lines.append(
                f"| {f:.1f} | "
                + " | ".join(f"{v:+.2f}" for v in row)
                + f" | {_fmt_s(boundary(fs, row))} |"
            )
        lines.append("")
    md = out / f"{stem}.md"
    md.write_text("\n".join(lines) + extra_md)
    return png, md


def one_joint_growth(
    b_over_m: float,
    fn_hz: float = 2.5,
    zeta: float = 0.25,
    ia_over_m: float = 0.2,
    friction_scale: float = 1.0,
    pd_hz: float = 3.0,
    pd_zeta: float = 0.7,
    friction_on: str = "link",
) -> float:
    """Growth rate (1/s) of the one-joint reduced model behind the map (docs/stability_map.md).

    One link of inertia M (= 1) on a spring ``K = M (2 pi f_n)^2``, ``D = 2 zeta sqrt(K M)`` to
    an actuator of inertia ``ia_over_m M`` with viscous friction ``b = b_over_m M``, driven by
    an IDEAL torque source (no valve, no inner loop, no sampling) with the online law
    ``tau = s_m b v + (M + I_a) (-k_p q - k_d q_dot)``, ``v`` the link velocity
    (``friction_on="link"``, the chain as it is) or the actuator's (``"actuator"``).
    """
    M, Ia, b = 1.0, ia_over_m, b_over_m
    w = 2 * math.pi * fn_hz
    K = M * w * w
    D = 2 * zeta * math.sqrt(K * M)
    kp, kd = (2 * math.pi * pd_hz) ** 2, 2 * pd_zeta * 2 * math.pi * pd_hz
    Mh = M + Ia
    e_om, e_q, e_qd = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]  # states theta_a, omega_a, q, qd
    vel = e_qd if friction_on == "link" else e_om
    tau = friction_scale * b * vel + Mh * (-kp * e_q - kd * e_qd)
    ts = np.array([K, D, -K, -D])
    A = np.zeros((4, 4))
    A[0, 1] = 1.0
    A[1] = (tau - b * e_om - ts) / Ia
    A[2, 3] = 1.0
    A[3] = ts / M
    return float(np.linalg.eigvals(A).real.max())


#: where the done-when machine variants of issue 10 sit in the one-joint model's plane,
#: relative to the default machine (b / M_jj, f_n): masses x1.5 divide b / M by 1.5 (the
#: springs follow the masses), friction x0.7 multiplies it by 0.7, f_n x0.8 / x1.2
VARIANT_POINTS = {
    "default": (1.0, 1.0),
    "masses x1.5": (1 / 1.5, 1.0),
    "masses x1.5, K, D kept": (1 / 1.5, 1 / math.sqrt(1.5)),
    "friction x0.7": (0.7, 1.0),
    "f_n x0.8": (1.0, 0.8),
    "f_n x1.2": (1.0, 1.2),
}


def write_one_joint_figure(
    out_dir: str | Path, b0: float = 34.0, fn0: float = 2.5, stem: str = "stability_one_joint"
) -> Path:
    """The one-joint model's E1 band (:func:`one_joint_growth`): where matched <= -0.2 1/s and
    1.1x >= +0.2 1/s over (b / M, f_n), with the variants of :data:`VARIANT_POINTS` placed
    around a default at (``b0``, ``fn0``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bs = np.linspace(10, 120, 111)
    fns = np.linspace(1.5, 4.0, 51)
    g10 = np.array([[one_joint_growth(b, f) for b in bs] for f in fns])
    g11 = np.array([[one_joint_growth(b, f, friction_scale=1.1) for b in bs] for f in fns])
    ga = np.array(
        [
            [one_joint_growth(b, f, friction_scale=1.1, friction_on="actuator") for b in bs]
            for f in fns
        ]
    )
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3))
    for ax, top, title in (
        (axes[0], g11, "friction term on the LINK velocity (the chain)"),
        (axes[1], ga, "friction term on the ACTUATOR velocity (not buildable here)"),
    ):
        base = (
            g10
            if ax is axes[0]
            else np.array(
                [[one_joint_growth(b, f, friction_on="actuator") for b in bs] for f in fns]
            )
        )
        band = (base <= -0.2) & (top >= 0.2)
        ax.contourf(bs, fns, band.astype(float), levels=[0.5, 1.5], colors=["#9ad19a"])
        c1 = ax.contour(bs, fns, base, levels=[-0.2, 0.0], colors="b", linestyles=["--", "-"])
        c2 = ax.contour(bs, fns, top, levels=[0.0, 0.2], colors="r", linestyles=["-", "--"])
        ax.clabel(c1, fmt={-0.2: "1.0x: -0.2", 0.0: "1.0x: 0"}, fontsize=7)
        ax.clabel(c2, fmt={0.2: "1.1x: +0.2", 0.0: "1.1x: 0"}, fontsize=7)
        offsets = {"default": (4, 2), "masses x1.5": (-10, 10), "friction x0.7": (-10, -12)}
        for name, (kb, kf) in VARIANT_POINTS.items():
            ax.plot(b0 * kb, fn0 * kf, "ko", ms=4)
            ax.annotate(
                name,
                (b0 * kb, fn0 * kf),
                fontsize=7,
                xytext=offsets.get(name, (4, 2)),
                textcoords="offset points",
            )
        ax.set_xlabel("actuator viscous friction b / M_jj, 1/s")
        ax.set_title(title, fontsize=9)
    axes[0].set_ylabel("compliance natural frequency f_n, Hz")
    fig.suptitle(
        "One joint, ideal torque source, 3 Hz PD (zeta 0.7), spring zeta 0.25, I_a = 0.2 M: "
        "green = E1 holds (1.0x <= -0.2 1/s and 1.1x >= +0.2 1/s)",
        fontsize=9,
    )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    png = out / f"{stem}.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png
