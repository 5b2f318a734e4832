"""excavator_experiments: reproduce the paper's experiments E1-E5 offline (no ROS needed).

    excavator_experiments [--out out/experiments] [--config-dir DIR] [--no-gain-limit]
                          [--mass-scale 1.5] [--only E1,E4] [--trajectory NAME]
    excavator_experiments --map [--out docs] [--config-dir DIR]

``--config-dir`` (default: the package's config directory) supplies everything the offline
chain runs with: ``plant.yaml`` (the simulated machine), ``model.yaml`` (the controller's
model), ``hardware_interface.yaml`` (calibration, inner torque loop, velocity filter, limits:
the ``HardwareParams`` keys of its ``/**: ros__parameters``), ``osc_controller.yaml`` (the live
PD's ``natural_frequency_hz`` / ``damping_ratio`` and ``rate_hz``) and ``trajectories/``; the
files used are printed. A directory without ``hardware_interface.yaml`` or
``osc_controller.yaml`` runs with the built-in defaults and says so. The file's
``watchdog_arm_s`` is not applied (said when it is > 0): the offline cases command from t = 0,
live the arming passes while the controller holds before a goal. ``--only E1,E4`` runs just
those experiments; ``--trajectory NAME`` replaces the excavation path of E1-E4 by
``trajectories/NAME.yaml`` of the config directory (or a YAML path); E5 always runs the step
``step_x``.

Writes into ``--out``: ``results.json`` and ``results.md`` (RMS and max tip error, stable
verdict per case, rise/settling times and steady-state error of the steps, the E1-E5 verdicts)
and the figures ``e1_online.png`` (Fig. 3), ``e2_open_loop.png`` (Fig. 7),
``e3_cached_feedback.png`` (Fig. 9), ``e4_excavation.png`` (Fig. 10a/b), ``e5_step.png``
(Fig. 11). Deterministic: the same configs give the same numbers.

``--map`` runs no experiment: it writes ``stability_map.md`` and ``stability_map.png`` (default
into ``docs/``), the growth rate of the online loop linearised at the excavation start pose
(``excavator_sim.core.linear_loop``, ~1 ms per point) over model friction scale 0.8-1.3 x
compliance f_n scale 0.6-1.6 x masses 1.0/1.25/1.5 (plant and model), with the stability
boundary s* per row (docs/stability_map.md explains it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from excavator_control.core.config import ConfigError, from_mapping, load_yaml
from excavator_control.core.hardware import HardwareParams
from excavator_control.core.osc import TaskGains
from excavator_control.core.paths import config_dir
from excavator_control.core.shapes import triple
from excavator_control.core.trajectory import load_trajectory
from excavator_sim.core.experiments import (
    E5_RISE_RATIO,
    E5_SETTLE_RATIO,
    EXPERIMENTS,
    FRICTION_SCALES,
    load_setup,
    run_all_parallel,
)

#: osc_controller.yaml keys the offline chain uses (the rest are the node's).
OSC_KEYS = ("natural_frequency_hz", "damping_ratio", "rate_hz")


def ros_parameters(path: Path) -> dict:
    """The ``/**: ros__parameters`` mapping of a ROS 2 params file (ROS-free)."""
    data = load_yaml(path)
    if list(data) != ["/**"] or not isinstance(data["/**"], dict) or "ros__parameters" not in (
        data["/**"]
    ):
        raise ConfigError(
            "expected a ROS 2 params file with the single top-level key '/**' holding "
            "'ros__parameters'",
            file=str(path),
        )
    params = data["/**"]["ros__parameters"]
    if not isinstance(params, dict):
        raise ConfigError("'/**.ros__parameters' must be a mapping", file=str(path))
    return params


def load_hardware_params(path: Path) -> HardwareParams:
    """:class:`HardwareParams` from ``hardware_interface.yaml`` (its HardwareParams keys; the
    node's own keys, e.g. ``lockstep``, are ignored)."""
    import dataclasses

    params = ros_parameters(path)
    names = {f.name for f in dataclasses.fields(HardwareParams)}
    return from_mapping(
        HardwareParams,
        {k: v for k, v in params.items() if k in names},
        file=str(path),
        key="/**.ros__parameters",
    )


def load_osc_settings(path: Path) -> tuple[TaskGains, float]:
    """The live PD gains and the control rate (Hz) from ``osc_controller.yaml``."""
    params = ros_parameters(path)
    missing = [k for k in OSC_KEYS if k not in params]
    if missing:
        raise ConfigError(f"key '/**.ros__parameters.{missing[0]}' missing", file=str(path))
    try:
        gains = TaskGains(
            triple(float(v) for v in params["natural_frequency_hz"]),
            triple(float(v) for v in params["damping_ratio"]),
        )
        rate = float(params["rate_hz"])
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            f"natural_frequency_hz / damping_ratio / rate_hz: {exc}", file=str(path)
        ) from exc
    if not (math.isfinite(rate) and rate > 0):
        raise ConfigError(f"'/**.ros__parameters.rate_hz' must be > 0, got {rate}", file=str(path))
    return gains, rate


def _only(text: str) -> tuple[str, ...]:
    """``--only``: ``E1,E4`` (case-insensitive)."""
    names = tuple(dict.fromkeys(v.strip().upper() for v in text.split(",") if v.strip()))
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated subset of {','.join(EXPERIMENTS)}, got {text!r}"
        )
    return names


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _path_plot(ax, cases, names, labels, title):
    ref = cases[names[0]].arrays["x_d"]
    ax.plot(ref[:, 0], ref[:, 1], color="0.6", lw=4, alpha=0.6, label="reference")
    for n, lab in zip(names, labels, strict=True):
        a = cases[n].arrays["x_true"]
        ax.plot(a[:, 0], a[:, 1], lw=1.2, label=lab)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend(fontsize=8)


def _err_plot(ax, cases, names, labels):
    for n, lab in zip(names, labels, strict=True):
        a = cases[n].arrays
        e = np.hypot(*(a["x_d"][:, :2] - a["x_true"][:, :2]).T)
        ax.plot(a["t"], e * 1000, lw=1, label=lab)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tip error [mm]")
    ax.legend(fontsize=8)


def figures(cases: dict, out: Path) -> list[Path]:
    """Write the PNG figures; returns their paths."""
    plt = _plt()
    written = []

    def pair(prefix, title, fname):
        names = [f"{prefix}_{fs:.1f}" for fs in FRICTION_SCALES]
        if not all(n in cases for n in names):
            return
        labels = [f"model friction {fs:.1f}x" for fs in FRICTION_SCALES]
        fig, ax = plt.subplots(1, 2, figsize=(12, 4.8))
        _path_plot(ax[0], cases, names, labels, title)
        _err_plot(ax[1], cases, names, labels)
        fig.tight_layout()
        p = out / fname
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)

    pair(
        "E1_online",
        "E1 (Fig. 3): online compensation, 3 Hz (plant friction viscous)",
        "e1_online.png",
    )
    pair("E2_cached_open_loop", "E2 (Fig. 7): cached compensation, open loop", "e2_open_loop.png")
    pair(
        "E3_cached_feedback",
        "E3 (Fig. 9): cached compensation + 3 Hz feedback",
        "e3_cached_feedback.png",
    )
    if "E4_cached" in cases and "E4_feedback_only" in cases:
        fig, ax = plt.subplots(1, 2, figsize=(13, 5))
        _path_plot(
            ax[0],
            cases,
            ["E4_cached", "E4_feedback_only"],
            ["cached compensation + feedback", "feedback only"],
            "E4 (Fig. 10a): excavation trajectory",
        )
        for n, ls in (("E4_cached", "-"), ("E4_feedback_only", "--")):
            a = cases[n].arrays
            for j, jn in enumerate(("boom", "arm", "bucket")):
                ax[1].plot(
                    a["t"],
                    a["effort"][:, j] / 1000,
                    ls,
                    lw=1,
                    color=f"C{j}",
                    label=f"{jn} ({n.split('_', 1)[1]})",
                )
        ax[1].set_xlabel("t [s]")
        ax[1].set_ylabel("torque command [kN m]")
        ax[1].set_title("E4 (Fig. 10b): torque commands")
        ax[1].legend(fontsize=7, ncol=2)
        fig.tight_layout()
        p = out / "e4_excavation.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    e5 = [
        ("E5_none", "no compensation"),
        ("E5_cache_3Hz", "cache: 3 Hz controller"),
        ("E5_cache_12Hz_stiff", "cache: 12 Hz controller, stiff model"),
    ]
    if all(n in cases for n, _ in e5):
        fig, ax = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
        for i, (n, lab) in enumerate(e5):
            a = cases[n].arrays
            ax[0].plot(a["t"], a["x_true"][:, 0], color=f"C{i}", lw=1.4, label=lab)
            ax[0].plot(
                a["t"], a["x_meas"][:, 0], color=f"C{i}", lw=0.6, drawstyle="steps-post", alpha=0.6
            )
            ax[1].plot(a["t"], a["effort"][:, 1] / 1000, color=f"C{i}", lw=1, label=lab)
        if "E5_online" in cases:
            a = cases["E5_online"].arrays
            ax[0].plot(
                a["t"], a["x_true"][:, 0], color="0.45", ls="--", lw=1.0,
                label="online compensation, matched model (not in Fig. 11)",
            )
        a = cases["E5_none"].arrays
        ax[0].plot(a["t"], a["x_d"][:, 0], "k:", lw=1, label="reference")
        ax[0].set_ylabel("tip x [m] (thin: measured, 5 mm steps)")
        ax[0].set_title("E5 (Fig. 11): 10 cm step in x, 3 Hz feedback")
        ax[0].legend(fontsize=8)
        ax[1].set_ylabel("arm torque command [kN m]")
        ax[1].set_xlabel("t [s]")
        fig.tight_layout()
        p = out / "e5_step.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    return written


def _fmt(v, scale=1.0, unit="", nd=1):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v * scale:.{nd}f}{unit}"


def markdown(res: dict, meta: dict) -> str:
    """The results table as Markdown."""
    cases, summ = res["cases"], res["summary"]
    lines = [
        "# Experiments E1-E5 (offline, deterministic)",
        "",
        f"Configs: `{meta['config_dir']}`; mass scale {meta['mass_scale']}; "
        f"wall time {meta['wall_s']:.0f} s.",
        "",
        "| case | mode | RMS tip error | max tip error | stable |",
        "|---|---|---|---|---|",
    ]
    for n, c in cases.items():
        m = c.metrics
        lines.append(
            f"| {n} | {m['mode']}{'' if m['feedback'] else ' (no feedback)'} | "
            f"{_fmt(m['rms_tip_error_m'], 1000, ' mm')} | "
            f"{_fmt(m['max_tip_error_m'], 1000, ' mm')} | {'yes' if m['stable'] else 'NO'} |"
        )
    if "E5" in summ:
        lines += [
            "",
            "| step case | rise time 10-90 % | time to 90 % | settling (1 cm) | overshoot "
            "| steady-state error x |",
            "|---|---|---|---|---|---|",
        ]
        for k in ("E5_none", "E5_cache_3Hz", "E5_cache_12Hz_stiff", "E5_online"):
            if k not in summ["E5"]:
                continue
            m = summ["E5"][k]
            lines.append(
                f"| {k} | {_fmt(m['rise_time_s'], 1000, ' ms', 0)} | "
                f"{_fmt(m['t90_s'], 1000, ' ms', 0)} | "
                f"{_fmt(m['settling_time_s'], 1, ' s', 2)} | "
                f"{_fmt(m['overshoot_m'], 1000, ' mm')} | "
                f"{_fmt(m['steady_state_error_x_m'], 1000, ' mm')} |"
            )
    lines += ["", "## Verdicts", ""]
    if "E1" in summ:
        lines.append(
            "- **E1** online 0.9x/1.0x stable, 1.1x unstable: "
            f"**{'holds' if summ['E1']['holds'] else 'DOES NOT HOLD'}**"
        )
        om = summ["E1"].get("online_margin")
        if om:
            poses = ", ".join(f"({x:.2f}, {y:.2f}, {th:.0f} deg)" for x, y, th in om["poses"])
            rates = "; ".join(
                f"{fs}x: " + " / ".join(f"{g:+.2f}" for g in gs)
                for fs, gs in om["growth_per_s"].items()
            )
            lines.append(
                f"- online loop small-signal growth rate (1/s, < 0 decays) at {poses}: {rates}"
            )
    if "E2" in summ:
        lines.append(
            f"- **E2** open-loop caches bounded: {summ['E2']['bounded']}; "
            "spread between the three runs "
            f"{_fmt(summ['E2']['spread_m'], 1000, ' mm')}"
        )
    if "E3" in summ:
        st = all(summ["E3"]["stable"].values())
        lines.append(
            f"- **E3** cached + feedback all stable: {st}; "
            f"spread {_fmt(summ['E3']['spread_m'], 1000, ' mm')} "
            f"(E1's online runs: {_fmt(summ['E3'].get('e1_spread_m'), 1000, ' mm')})"
        )
    if "E4" in summ:
        e4 = summ["E4"]
        gl = e4.get("gain_limit_hz")
        gl_txt = (
            f"; feedback-only gain limit between {gl['stable_hz']:.2f} and "
            f"{gl['unstable_hz']:.2f} Hz"
            if gl and gl.get("bracketed")
            else ""
        )
        lines.append(
            f"- **E4** cached RMS {_fmt(e4['cached_rms_m'], 1000, ' mm')} vs feedback only "
            f"{_fmt(e4['feedback_only_rms_m'], 1000, ' mm')} (ratio {e4['ratio']:.2f}); "
            "feedback only stable at "
            f"{', '.join(f'{k}: {v}' for k, v in e4['feedback_only_stable_at'].items())}{gl_txt}"
        )
    if "E5" in summ:
        e5 = summ["E5"]
        lines.append(
            f"- **E5** the 3 Hz cache reaches 90 % in < {E5_RISE_RATIO:g} x "
            "the time of feedback alone: "
            f"{e5['cache_3Hz_rises_faster']}; "
            f"the 12 Hz stiff cache settles in < {E5_SETTLE_RATIO:g} x "
            f"the 3 Hz cache's time: {e5['stiff_cache_settles_faster']}: "
            f"**{'holds' if e5['holds'] else 'DOES NOT HOLD'}**"
        )
        if "E5_online" in e5:
            on = e5["E5_online"]
            lines.append(
                f"- step in mode online (matched model, not in the paper): settled {on['stable']}, "
                f"steady-state error x {_fmt(on['steady_state_error_x_m'], 1000, ' mm')}, "
                f"settling (1 cm) {_fmt(on['settling_time_s'], 1, ' s', 2)}, "
                f"over the last second: max error {_fmt(on.get('late_max_error_m'), 1000, ' mm')}, "
                f"motion {_fmt(on.get('late_motion_m'), 1000, ' mm')} peak to peak"
            )
    return "\n".join(lines) + "\n"


def _jsonable(res: dict, meta: dict) -> dict:
    return {
        "meta": meta,
        "summary": res["summary"],
        "cases": {n: c.metrics for n, c in res["cases"].items()},
    }


def configured_setup(cdir: Path, trajectory: str | None = None, say=print):
    """The experiments' :class:`~excavator_sim.core.experiments.Setup` from config directory
    ``cdir`` (see the module docstring); ``say`` gets one line per file used."""
    hw_file, osc_file = cdir / "hardware_interface.yaml", cdir / "osc_controller.yaml"
    if hw_file.is_file():
        hw = load_hardware_params(hw_file)
        say(f"hardware interface: {hw_file}")
        if hw.watchdog_arm_s > 0:
            # live, the arming time passes while the controller holds, before any goal; the
            # offline cases start their path at t = 0, where it would leave the spools neutral
            say(
                f"  watchdog_arm_s {hw.watchdog_arm_s:g} s of that file not applied offline "
                "(0: the offline cases command from t = 0; live, the arming passes before a goal)"
            )
            hw = replace(hw, watchdog_arm_s=0.0)
    else:
        hw = HardwareParams()
        say(f"hardware interface: built-in defaults (no {hw_file})")
    setup = load_setup(cdir, hardware=hw)
    say(f"plant: {cdir / 'plant.yaml'}; model: {cdir / 'model.yaml'}")
    if osc_file.is_file():
        gains, rate = load_osc_settings(osc_file)
        setup = replace(setup, live_gains=gains, control_rate_hz=rate)
        say(
            f"controller: {osc_file} (natural_frequency_hz "
            f"{list(gains.natural_frequency_hz)}, damping_ratio {list(gains.damping_ratio)}, "
            f"rate_hz {rate:g})"
        )
    else:
        say(
            f"controller: built-in defaults (no {osc_file}): "
            f"{list(setup.live_gains.natural_frequency_hz)} Hz, rate {setup.control_rate_hz:g} Hz"
        )
    if trajectory:
        tp = Path(trajectory)
        if tp.suffix not in (".yaml", ".yml"):
            tp = cdir / "trajectories" / f"{trajectory}.yaml"
        if not tp.is_file():
            names = sorted(p.stem for p in (cdir / "trajectories").glob("*.yaml"))
            raise ConfigError(
                f"--trajectory {trajectory!r}: no such trajectory (in {cdir / 'trajectories'}: "
                f"{', '.join(names) or 'none'})",
                file=str(tp),
            )
        setup = replace(setup, excavation=load_trajectory(tp))
        say(f"trajectory of E1-E4: {tp}")
    else:
        say(f"trajectory of E1-E4: {cdir / 'trajectories' / 'excavation.yaml'}")
    return setup


def _setup_of(cdir: Path, a):
    """The experiments' setup from ``--config-dir`` / ``--trajectory`` / ``--mass-scale``, or
    None after printing why it cannot be loaded."""
    try:
        if not cdir.is_dir():
            raise ConfigError("--config-dir: not a directory", file=str(cdir))
        setup = configured_setup(cdir, a.trajectory)
        if a.mass_scale != 1.0:
            setup = replace(setup, plant_arm=setup.plant_arm.scaled(a.mass_scale))
    except (ValueError, OSError) as exc:
        print(f"excavator_experiments: {exc}", file=sys.stderr)
        return None
    return setup


def _map(cdir: Path, a, out: Path) -> int:
    """``--map``: write the stability map of the configured machine (core/stability_map.py)."""
    from excavator_sim.core.stability_map import write_map, write_one_joint_figure

    setup = _setup_of(cdir, a)
    if setup is None:
        return 1
    t0 = time.perf_counter()
    label = "the shipped configuration" if cdir == config_dir() else f"configuration {cdir}"
    png, md = write_map(setup, out, label=label)
    one = write_one_joint_figure(out)
    print(md.read_text())
    print(f"wrote {png}, {md} and {one} ({time.perf_counter() - t0:.1f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="excavator_experiments", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--out",
        default=None,
        help="output directory (created; default out/experiments, with --map docs)",
    )
    ap.add_argument(
        "--config-dir",
        default=None,
        help="directory with plant.yaml, model.yaml, hardware_interface.yaml, "
        "osc_controller.yaml, trajectories/ (default: the package's config directory)",
    )
    ap.add_argument(
        "--no-gain-limit", action="store_true", help="skip the gain-limit bisection (faster)"
    )
    ap.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="processes: 2 runs E1+E5 beside E2-E4 (the same results); 1 = one process "
        "(default: 2 on a machine with 2 or more CPUs)",
    )
    ap.add_argument(
        "--mass-scale", type=float, default=1.0, help="scale the plant's masses (T6 sensitivity)"
    )
    ap.add_argument(
        "--only",
        type=_only,
        default=None,
        help="comma-separated experiments to run, e.g. E1,E4 (default: all)",
    )
    ap.add_argument(
        "--trajectory",
        default=None,
        help="path of E1-E4: a name in the config directory's trajectories/ or a YAML path "
        "(default excavation)",
    )
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument(
        "--map",
        action="store_true",
        help="instead of E1-E5: the stability map of the online loop (linearised growth rate "
        "over model friction x compliance f_n x masses; stability_map.md and .png in --out)",
    )
    a = ap.parse_args(argv)
    cdir = Path(a.config_dir) if a.config_dir else config_dir()
    out = Path(a.out or ("docs" if a.map else "out/experiments"))
    if a.map:
        return _map(cdir, a, out)
    setup = _setup_of(cdir, a)
    if setup is None:
        return 1
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    jobs = a.jobs if a.jobs is not None else (2 if (os.cpu_count() or 1) >= 2 else 1)
    if jobs < 1:
        print(f"excavator_experiments: --jobs must be >= 1, got {jobs}", file=sys.stderr)
        return 2
    res = run_all_parallel(
        setup, gain_limit=not a.no_gain_limit, only=a.only, workers=jobs, t0=t0
    )
    wall = time.perf_counter() - t0
    meta = {
        "config_dir": str(cdir),
        "mass_scale": a.mass_scale,
        "wall_s": wall,
        "only": list(a.only or EXPERIMENTS),
        "trajectory": setup.excavation.name,
        "gains_hz": list(setup.live_gains.natural_frequency_hz),
    }
    (out / "results.json").write_text(
        json.dumps(_jsonable(res, meta), indent=2, default=float) + "\n"
    )
    md = markdown(res, meta)
    (out / "results.md").write_text(md)
    figs = [] if a.no_figures else figures(res["cases"], out)
    print(md)
    print(
        f"wrote {out / 'results.json'}, {out / 'results.md'}"
        + (f" and {len(figs)} figures" if figs else "")
    )
    print(f"experiments wall time: {wall:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
