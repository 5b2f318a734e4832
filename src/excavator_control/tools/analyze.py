"""excavator_analyze: a recorded session (bag) -> tracking metrics, plots and a report.

``excavator_analyze BAG [BAG2] [--out DIR] [--label A --label B]``

Per goal (a stretch of ``/osc/tracking`` with mode != hold): RMS and max tip position error,
per axis x, y, theta, duration, mode (and the error against the simulator's true tip when the
bag has ``/sim/true_state``); controller period statistics; overruns; watchdog and other
``/diagnostics`` events. Writes into ``--out`` (default ``analysis/<bag name>``):

- ``report.md``: the tables and links to the figures;
- ``metrics.json``: everything in the tables, machine-readable;
- ``goal<i>_path.png`` (tip path vs reference in X-Y, like the paper's Fig. 10a),
  ``goal<i>_error.png`` (errors over time), ``goal<i>_torque.png`` (feedforward and feedback
  torque per joint over time, like Fig. 10b).

With two bags (e.g. cached vs feedback-only) the tables are side by side (goals matched by
order) and the plots overlaid. Exit code 0, or 1 with a message naming the file/topic on bad
input (missing path, not a bag, no /osc/tracking). ROS-free.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from excavator_control.core.analysis import AnalysisError, BagAnalysis, analyze_bag

__all__ = ["main", "run", "write_outputs"]

COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple")
AXES = ("x", "y", "theta")


def _mm(v: float) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v * 1000:.1f}"


def _deg(v: float) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{math.degrees(v):.2f}"


def _ms(v: Any) -> str:
    return "n/a" if v is None or not isinstance(v, (int, float)) else f"{v * 1000:.3f}"


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _goal_slices(analyses: Sequence[BagAnalysis], i: int):
    for k, a in enumerate(analyses):
        if i < len(a.goals):
            g = a.goals[i]
            yield k, a, g, slice(g.start, g.stop)


def plot_path(analyses: Sequence[BagAnalysis], i: int, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    ref_drawn = False
    for k, a, g, sl in _goal_slices(analyses, i):
        tr = a.tracking
        if not ref_drawn:
            ax.plot(
                tr.desired[sl, 0],
                tr.desired[sl, 1],
                color="0.6",
                lw=4,
                alpha=0.6,
                label="reference",
            )
            ax.plot(
                tr.desired[sl.start, 0], tr.desired[sl.start, 1], "o", color="0.4", label="start"
            )
            ref_drawn = True
        ax.plot(
            tr.actual[sl, 0],
            tr.actual[sl, 1],
            color=COLORS[k % 4],
            lw=1.4,
            ls="-" if k == 0 else "--",
            label=f"{a.label} ({g.mode})",
        )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"goal {i}: bucket tip path in the X-Y plane")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_errors(analyses: Sequence[BagAnalysis], i: int, path: Path) -> None:
    plt = _plt()
    fig, axs = plt.subplots(4, 1, figsize=(7.5, 8.0), sharex=True)
    for k, a, g, sl in _goal_slices(analyses, i):
        tr = a.tracking
        t = tr.time_from_start_s[sl]
        e = tr.error[sl]
        c, ls = COLORS[k % 4], "-" if k == 0 else "--"
        axs[0].plot(
            t, np.hypot(e[:, 0], e[:, 1]) * 1000, color=c, ls=ls, label=f"{a.label} ({g.mode})"
        )
        axs[1].plot(t, e[:, 0] * 1000, color=c, ls=ls)
        axs[2].plot(t, e[:, 1] * 1000, color=c, ls=ls)
        axs[3].plot(t, np.degrees(e[:, 2]), color=c, ls=ls)
    for ax, lab in zip(axs, ("|e_xy| (mm)", "e_x (mm)", "e_y (mm)", "e_theta (deg)"), strict=True):
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axs[0].legend(loc="best", fontsize=8)
    axs[0].set_title(f"goal {i}: tracking error (reference - measured)")
    axs[-1].set_xlabel("time from goal start (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_torques(analyses: Sequence[BagAnalysis], i: int, path: Path) -> None:
    plt = _plt()
    names = analyses[0].tracking.joint_names
    fig, axs = plt.subplots(len(names), 1, figsize=(7.5, 2.4 * len(names) + 0.6), sharex=True)
    axs = np.atleast_1d(axs)
    for k, a, _g, sl in _goal_slices(analyses, i):
        tr = a.tracking
        t = tr.time_from_start_s[sl]
        ls = "-" if k == 0 else "--"
        for j, ax in enumerate(axs):
            if j >= tr.effort_ff.shape[1]:
                continue
            ax.plot(
                t,
                tr.effort_ff[sl, j],
                color="tab:blue" if k == 0 else "tab:cyan",
                ls=ls,
                label=f"{a.label}: feedforward",
            )
            ax.plot(
                t,
                tr.effort_fb[sl, j],
                color="tab:orange" if k == 0 else "tab:red",
                ls=ls,
                label=f"{a.label}: feedback",
            )
    for j, ax in enumerate(axs):
        ax.set_ylabel(f"{names[j]} (N m)")
        ax.grid(True, alpha=0.3)
    axs[0].legend(loc="best", fontsize=7, ncol=2)
    axs[0].set_title(f"goal {i}: joint torque commands")
    axs[-1].set_xlabel("time from goal start (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def start_problem(gm: dict[str, Any]) -> str:
    """ "" if the goal's start was recorded, else a sentence saying what is missing."""
    st = gm.get("start") or {}
    if not st.get("missing"):
        return ""
    parts = []
    for topic in st["missing"]:
        off = {
            "/osc/tracking": st.get("first_tracking_offset_s"),
            "/osc/follow_trajectory/_action/feedback": st.get("first_feedback_offset_s"),
            "/osc/follow_trajectory/_action/status": st.get("first_status_offset_s"),
        }.get(topic)
        parts.append(
            f"{topic}"
            + (f" (first sample {off:+.3f} s after acceptance)" if off is not None else "")
        )
    return (
        "PARTIAL GOAL: its start was not recorded (" + ", ".join(parts) + "; first tracking "
        f"sample at time_from_start {st['time_from_start_first_s']:.3f} s): the metrics cover "
        "only the recorded part"
    )


def _goal_rows(gm: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [
        ("mode", gm["mode"]),
        ("start recorded", "yes" if not start_problem(gm) else start_problem(gm)),
        (
            "ended by",
            gm["ended_by"] + (" (cut off: partial goal)" if gm["ended_by"] == "end of bag" else ""),
        ),
        ("duration (s)", f"{gm['duration_s']:.2f}"),
        ("samples", str(gm["samples"])),
        ("RMS tip error (mm)", _mm(gm["rms_tip_error_m"])),
        ("max tip error (mm)", _mm(gm["max_tip_error_m"])),
        ("RMS x / y (mm)", f"{_mm(gm['rms_error'][0])} / {_mm(gm['rms_error'][1])}"),
        ("RMS theta (deg)", _deg(gm["rms_error"][2])),
        ("max abs x / y (mm)", f"{_mm(gm['max_abs_error'][0])} / {_mm(gm['max_abs_error'][1])}"),
        ("max abs theta (deg)", _deg(gm["max_abs_error"][2])),
        (
            "final x / y (mm), theta (deg)",
            f"{_mm(gm['final_error'][0])} / {_mm(gm['final_error'][1])}, "
            f"{_deg(gm['final_error'][2])}",
        ),
        (
            "RMS feedforward torque (N m)",
            " / ".join(f"{v:.0f}" for v in gm["rms_effort_feedforward_nm"]),
        ),
        ("RMS feedback torque (N m)", " / ".join(f"{v:.0f}" for v in gm["rms_effort_feedback_nm"])),
    ]
    if "true_tip" in gm:
        rows.append(
            (
                "RMS / max TRUE tip error (mm)",
                f"{_mm(gm['true_tip']['rms_tip_error_m'])} / "
                f"{_mm(gm['true_tip']['max_tip_error_m'])}",
            )
        )
    return rows


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _timing_rows(m: dict[str, Any]) -> list[list[str]]:
    rows = []
    for topic, s in m["controller_period"].items():
        if "skipped" in s:
            rows.append([f"`{topic}`", s["skipped"], "", "", "", "", ""])
        elif s.get("samples", 0) >= 2 and "dev_p50_s" in s:
            rows.append(
                [
                    f"`{topic}`" + (f" ({s['note']})" if s.get("note") else ""),
                    _ms(s["nominal_s"]),
                    str(s["samples"]),
                    _ms(s["dev_p50_s"]),
                    _ms(s["dev_p99_s"]),
                    _ms(s["dev_max_s"]),
                    str(s["late"]),
                ]
            )
    return rows


def report_markdown(analyses: Sequence[BagAnalysis], figures: dict[int, list[str]]) -> str:
    labels = [a.label for a in analyses]
    lines = [f"# Session analysis: {' vs '.join(labels)}", ""]
    for a in analyses:
        m = a.metrics
        lines.append(
            f"- **{a.label}**: `{m['path']}`, {m['tracking_samples']} tracking samples over "
            f"{m['span_s']:.2f} s, {len(m['goals'])} goal(s)"
        )
    lines.append("")
    n_goals = max(len(a.goals) for a in analyses)
    if n_goals == 0:
        lines += ["No goals (the controller held all the time).", ""]
    for i in range(n_goals):
        lines += [f"## Goal {i}", ""]
        cols = [a for a in analyses if i < len(a.goals)]
        gms = [a.metrics["goals"][i] for a in cols]
        rows_each = [_goal_rows(g) for g in gms]
        names = [r[0] for r in rows_each[0]]
        rows = []
        for r, name in enumerate(names):
            rows.append([name] + [re[r][1] if r < len(re) else "" for re in rows_each])
        if len(gms) == 2 and gms[0]["rms_tip_error_m"] > 0:
            rows.append(
                [
                    "RMS tip error ratio (2nd / 1st)",
                    "",
                    f"{gms[1]['rms_tip_error_m'] / gms[0]['rms_tip_error_m']:.2f}",
                ]
            )
        lines += [_table(["metric"] + [a.label for a in cols], rows), ""]
        for f in figures.get(i, []):
            lines.append(f"![{f}]({f})")
        lines.append("")
    lines += [
        "## Controller timing",
        "",
        "Deviation |dt - nominal| of consecutive header stamps (nominal = 1 / rate_hz of "
        "/osc/status, else the median period); late = dt > 1.5 nominal.",
        "",
    ]
    trows = []
    for a in analyses:
        for row in _timing_rows(a.metrics):
            trows.append([a.label] + row)
    lines += [
        _table(
            ["bag", "topic", "nominal (ms)", "periods", "p50 (ms)", "p99 (ms)", "max (ms)", "late"],
            trows,
        )
        if trows
        else "No stamps to time.",
        "",
    ]
    srows = []
    for a in analyses:
        s = a.metrics["controller_status"]
        if s.get("messages"):
            srows.append(
                [
                    a.label,
                    f"{s['rate_hz']:g}",
                    str(s["cycles"]),
                    str(s["overruns"]),
                    _ms(s["reported_period_dev_p99_s_max"]),
                    _ms(s["reported_period_dev_max_s"]),
                    str(len(s["overrun_events"])),
                ]
            )
        else:
            srows.append([a.label, "no /osc/status", "", "", "", "", ""])
    lines += [
        "/osc/status (the controller's own counters; last message, and the max of its "
        "windowed period deviations):",
        "",
        _table(
            [
                "bag",
                "rate (Hz)",
                "cycles",
                "overruns",
                "reported p99 max (ms)",
                "reported max (ms)",
                "overrun increases",
            ],
            srows,
        ),
        "",
    ]
    lines += [
        "## Faults and diagnostics events",
        "",
        "Level changes of /diagnostics statuses (first non-OK report, and every change after it).",
    ]
    erows = []
    for a in analyses:
        for e in a.metrics["events"]:
            erows.append(
                [
                    a.label,
                    f"{e['t_s']:.3f}",
                    e["name"],
                    f"{e['previous'] or '-'} -> {e['level']}",
                    e["message"].replace("|", "/"),
                ]
            )
    lines += [
        "",
        _table(["bag", "t (s)", "status", "level", "message"], erows)
        if erows
        else "None: no watchdog fault, no sensor timeout, no warnings.",
        "",
    ]
    for a in analyses:
        holds = a.metrics.get("watchdog_holds")
        if holds:
            lines.append(f"{a.label}: the hardware interface held the spools neutral {holds} "
                         "time(s) on a late torque command (> watchdog_timeout_s; a fresh "
                         "command resumed): the controller's rate was not kept then.")
        if a.metrics["watchdog_faults"]:
            lines.append(
                f"**{a.label}: watchdog fault latched at "
                + ", ".join(f"{e['t_s']:.3f} s" for e in a.metrics["watchdog_faults"])
                + "**"
            )
    lines.append("")
    return "\n".join(lines)


def write_outputs(analyses: Sequence[BagAnalysis], out: Path, plots: bool = True) -> dict[str, Any]:
    """Figures, report.md and metrics.json into ``out``; returns the metrics document."""
    out.mkdir(parents=True, exist_ok=True)
    figures: dict[int, list[str]] = {}
    n_goals = max(len(a.goals) for a in analyses)
    if plots:
        for i in range(n_goals):
            names = [f"goal{i}_path.png", f"goal{i}_error.png", f"goal{i}_torque.png"]
            plot_path(analyses, i, out / names[0])
            plot_errors(analyses, i, out / names[1])
            plot_torques(analyses, i, out / names[2])
            figures[i] = names
    doc: dict[str, Any] = {"bags": [a.metrics for a in analyses], "figures": figures}
    if len(analyses) == 2:
        comp = []
        for i in range(min(len(analyses[0].goals), len(analyses[1].goals))):
            g0, g1 = analyses[0].metrics["goals"][i], analyses[1].metrics["goals"][i]
            comp.append(
                {
                    "goal": i,
                    "labels": [analyses[0].label, analyses[1].label],
                    "rms_tip_error_m": [g0["rms_tip_error_m"], g1["rms_tip_error_m"]],
                    "max_tip_error_m": [g0["max_tip_error_m"], g1["max_tip_error_m"]],
                    "rms_ratio_second_over_first": (
                        g1["rms_tip_error_m"] / g0["rms_tip_error_m"]
                        if g0["rms_tip_error_m"] > 0
                        else None
                    ),
                }
            )
        doc["comparison"] = comp
    (out / "metrics.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    (out / "report.md").write_text(report_markdown(analyses, figures))
    return doc


def run(
    bags: Sequence[str],
    out: str | Path | None = None,
    labels: Sequence[str] = (),
    plots: bool = True,
) -> dict[str, Any]:
    """Analyse 1 or 2 bags and write the outputs; raises AnalysisError on bad input."""
    if not 1 <= len(bags) <= 2:
        raise AnalysisError(f"expected 1 or 2 bags, got {len(bags)}")
    if labels and len(labels) != len(bags):
        raise AnalysisError(f"--label given {len(labels)} times for {len(bags)} bag(s)")
    analyses = [analyze_bag(b, labels[i] if labels else None) for i, b in enumerate(bags)]
    if len(analyses) == 2 and analyses[0].label == analyses[1].label:
        for k, a in enumerate(analyses):
            a.label = a.metrics["label"] = f"{a.label} [{k + 1}]"
    out_dir = (
        Path(out) if out is not None else Path("analysis") / "_vs_".join(Path(b).name for b in bags)
    )
    doc = write_outputs(analyses, out_dir, plots)
    doc["out"] = str(out_dir)
    return doc


def _print_summary(doc: dict[str, Any]) -> None:
    for b in doc["bags"]:
        print(f"{b['label']}: {b['path']}")
        for g in b["goals"]:
            if start_problem(g):
                print(f"  goal {g['index']}: {start_problem(g)}")
            print(
                f"  goal {g['index']} [{g['mode']}, {g['duration_s']:.2f} s, "
                f"ended by {g['ended_by']}]: RMS tip error {_mm(g['rms_tip_error_m'])} mm, "
                f"max {_mm(g['max_tip_error_m'])} mm, "
                f"RMS x/y {_mm(g['rms_error'][0])}/{_mm(g['rms_error'][1])} mm, "
                f"theta {_deg(g['rms_error'][2])} deg"
            )
        for topic, s in b["controller_period"].items():
            if "dev_p50_s" in s:
                print(
                    f"  period ({topic}): nominal {_ms(s['nominal_s'])} ms, "
                    f"|dev| p50 {_ms(s['dev_p50_s'])} "
                    f"p99 {_ms(s['dev_p99_s'])} max {_ms(s['dev_max_s'])} ms, late {s['late']}"
                )
                if s.get("note"):
                    print(f"    note: {s['note']}")
        st = b["controller_status"]
        if st.get("messages"):
            print(f"  /osc/status: {st['cycles']} cycles, {st['overruns']} overruns")
        for e in b["events"]:
            print(
                f"  event t={e['t_s']:.3f} s {e['name']}: {e['previous'] or '-'} -> "
                f"{e['level']}: {e['message']}"
            )
    print(f"report: {Path(doc['out']) / 'report.md'}")


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``excavator_analyze``."""
    ap = argparse.ArgumentParser(
        prog="excavator_analyze",
        description="Tracking metrics, controller timing, faults and plots of "
        "one recorded session, or two side by side.",
    )
    ap.add_argument(
        "bags", nargs="+", metavar="BAG", help="bag directory (or .mcap); two to compare"
    )
    ap.add_argument("--out", default=None, help="output directory (default analysis/<bag name(s)>)")
    ap.add_argument(
        "--label", action="append", default=[], help="name of each bag in tables and plots"
    )
    ap.add_argument("--no-plots", action="store_true", help="tables only")
    a = ap.parse_args(argv)
    try:
        doc = run(a.bags, a.out, a.label, plots=not a.no_plots)
    except AnalysisError as exc:
        print(f"excavator_analyze: error: {exc}", file=sys.stderr)
        return 1
    _print_summary(doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
