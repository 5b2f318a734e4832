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
from dataclasses import replace
from pathlib import Path

import numpy as np

from .linear_loop import linearise_loop
from .variants import _scale_fn

__all__ = [
    "FRICTION_SCALES",
    "FN_SCALES",
    "MASS_SCALES",
    "MAP_POSE",
    "variant",
    "growth_grid",
    "boundary",
    "write_map",
]

FRICTION_SCALES = tuple(round(0.8 + 0.05 * i, 2) for i in range(11))
FN_SCALES = tuple(round(0.6 + 0.1 * i, 2) for i in range(11))
MASS_SCALES = (1.0, 1.25, 1.5)
#: the excavation path's start pose (x m, y m, theta deg), where bench_variants probes
MAP_POSE = (2.20, -0.30, -90.0)


def variant(setup, fn_scale: float = 1.0, mass_scale: float = 1.0):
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
    setup,
    friction_scales=FRICTION_SCALES,
    fn_scales=FN_SCALES,
    mass_scales=MASS_SCALES,
    pose=MAP_POSE,
    **kw,
) -> np.ndarray:
    """Growth rates (1/s), shape (len(mass_scales), len(fn_scales), len(friction_scales))."""
    out = np.zeros((len(mass_scales), len(fn_scales), len(friction_scales)))
    for i, m in enumerate(mass_scales):
        for j, f in enumerate(fn_scales):
            s = variant(setup, f, m)
            for k, fs in enumerate(friction_scales):
                out[i, j, k] = linearise_loop(s, pose, fs, **kw).growth_per_s
    return out


def boundary(friction_scales, rates) -> float:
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


def _fmt_s(x: float) -> str:
    if x == math.inf:
        return "> 1.3"
    if x == -math.inf:
        return "< 0.8"
    return f"{x:.3f}"


def write_map(
    setup,
    out_dir: str | Path,
    label: str = "default machine",
    stem: str = "stability_map",
    grid: np.ndarray | None = None,
    extra_md: str = "",
    friction_scales=FRICTION_SCALES,
    fn_scales=FN_SCALES,
    mass_scales=MASS_SCALES,
    **kw,
) -> tuple[Path, Path]:
    """Compute (or take) the grid over the given axes, write ``<stem>.png`` and ``<stem>.md``
    in ``out_dir``; ``kw`` go to :func:`~excavator_sim.core.linear_loop.linearise_loop`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if grid is None:
        grid = growth_grid(setup, friction_scales, fn_scales, mass_scales, **kw)
    g = grid
    fs, fn, ms = np.array(friction_scales), np.array(fn_scales), tuple(mass_scales)
    fig, axes = plt.subplots(1, len(ms), figsize=(4.6 * len(ms), 4.2), sharey=True)
    lim = 2.0
    for ax, m, gi in zip(np.atleast_1d(axes), ms, g):
        im = ax.pcolormesh(fs, fn, np.clip(gi, -lim, lim), cmap="RdBu_r", vmin=-lim, vmax=lim,
                           shading="nearest")
        cs = ax.contour(fs, fn, gi, levels=[-0.2, 0.0, 0.2], colors=["b", "k", "r"],
                        linewidths=[1, 2, 1], linestyles=["--", "-", "--"])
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
        f"### Growth rate (1/s) of the online loop, {label}",
        "",
        "Rows: compliance f_n scale; columns: model friction scale s_m; one table per mass scale. "
        "s*: the friction scale where the rate crosses 0 (the online stability boundary).",
        "",
    ]
    for m, gi in zip(ms, g):
        lines.append(f"**masses x{m:.2f}**")
        lines.append("")
        lines.append("| f_n \\ s_m | " + " | ".join(f"{x:.2f}" for x in fs) + " | s* |")
        lines.append("|---" * (len(fs) + 2) + "|")
        for f, row in zip(fn, gi):
            lines.append(
                f"| {f:.1f} | " + " | ".join(f"{v:+.2f}" for v in row) + f" | {_fmt_s(boundary(fs, row))} |"
            )
        lines.append("")
    md = out / f"{stem}.md"
    md.write_text("\n".join(lines) + extra_md)
    return png, md
