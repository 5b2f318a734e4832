"""excavator_resimulate: drive the controller's simple model open loop with a bag's recorded
joint torques and compare the predicted joint angles with the recorded ones (paper Fig. 6).

``excavator_resimulate BAG [--model config/model.yaml] [--out DIR] [--torque measured|commanded]``

Input torque (default ``measured``): the ``/joint_states`` effort, i.e. the hydraulic torque
the actuators applied, computed by the hardware interface from the chamber pressures. That is
the input of the model's actuator side (``ModelSim``: ``tau`` acts where the hydraulics act),
so the comparison tests the model, not the inner torque loop. ``commanded`` uses
``/joint_torque_command`` (what the controller asked for; the inner torque loop tracks it
only approximately, so the prediction then also contains the torque-loop error).

Initial state: the first ``/joint_states`` sample (angles, recorded velocity; springs
pre-loaded for gravity). The model then runs open loop, with no correction from the
measurements, so its error drifts and grows: the figures are reported over the whole run and
over its first 2 s. Writes into ``--out`` (default ``resim/<bag name>``):
``resim_joints.png`` (predicted vs recorded angles), ``resim_error.png`` (prediction error over
time), ``resim.json``. ROS-free.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from excavator_control.core.analysis import (
    JOINT_STATES,
    TORQUE_CMD,
    AnalysisError,
    JointStates,
    load_topics,
    read_joint_states,
    stamp_ns,
)
from excavator_control.core.config import ConfigError
from excavator_control.core.model import ModelParams, ModelSim, load_model_params
from excavator_control.core.paths import resolve_config_path

__all__ = ["ResimResult", "error_stats", "main", "resimulate", "run"]


@dataclass
class ResimResult:
    """Recorded and predicted joint angles on the recorded stamps: ``t`` (N,) s from the first
    sample, ``q_rec``, ``q_sim`` (N, J) rad; predicted and recorded tip poses (N, 3)."""

    t: np.ndarray
    q_rec: np.ndarray
    q_sim: np.ndarray
    tip_rec: np.ndarray
    tip_sim: np.ndarray
    names: list[str]
    torque_source: str
    compliant: bool


def _commanded_torque(bt, names: Sequence[str], t_ns: np.ndarray) -> np.ndarray:
    """Zero-order hold of /joint_torque_command onto the joint-state stamps (0 before the first)."""
    items = bt.get(TORQUE_CMD)
    if not items:
        raise AnalysisError(
            f"{bt.path}: topic {TORQUE_CMD} has no messages (use --torque measured)"
        )
    st, rows = [], []
    for _, m in items:
        nm = list(m.joint_names)
        rows.append(np.asarray(m.effort, dtype=float)[[nm.index(n) for n in names]])
        st.append(stamp_ns(m.header.stamp))
    st_a = np.asarray(st, dtype=np.int64)
    order = np.argsort(st_a, kind="stable")
    st_a, rows_a = st_a[order], np.asarray(rows)[order]
    idx = np.searchsorted(st_a, t_ns, side="right") - 1
    out = np.where(idx[:, None] >= 0, rows_a[np.clip(idx, 0, None)], 0.0)
    return out


def resimulate(
    js: JointStates,
    tau: np.ndarray,
    mp: ModelParams,
    arm,
    *,
    compliant: bool | None = None,
    step_s: float = 5e-4,
    torque_source: str = "measured",
    hold: str = "linear",
) -> ResimResult:
    """Open-loop forward simulation of the model over the joint-state stamps.

    Args:
        js: recorded joint states (initial state and the reference to compare with).
        tau: input torque at each stamp, N m, (N, J).
        compliant: simulate the model's springs (default: as the model says).
        hold: ``linear`` (the input over [t_k, t_k+1] is the mean of the two samples: the
            pressures are sampled, the torque varies continuously) or ``zoh``.
    """
    sim = ModelSim(mp, arm, step_s=step_s, compliant=compliant)
    s = sim.initial_state(js.position[0])
    s.qd = js.velocity[0].copy()
    s.omega_a = js.velocity[0].copy()
    n = js.t_s.size
    q = np.empty((n, js.position.shape[1]))
    q[0] = s.q
    for k in range(n - 1):
        dt = float(js.t_s[k + 1] - js.t_s[k])
        u = 0.5 * (tau[k] + tau[k + 1]) if hold == "linear" else tau[k]
        s = sim.step(s, u, dt)
        if not np.all(np.isfinite(s.q)):
            q[k + 1 :] = np.nan
            break
        q[k + 1] = s.q
    am = sim.arm
    tip_rec = np.array([am.tip_pose(x) for x in js.position])
    tip_sim = np.array(
        [am.tip_pose(x) if np.all(np.isfinite(x)) else np.full(3, np.nan) for x in q]
    )
    return ResimResult(
        js.t_s.copy(),
        js.position.copy(),
        q,
        tip_rec,
        tip_sim,
        list(js.names),
        torque_source,
        sim.compliant,
    )


def error_stats(r: ResimResult, first_s: float = 2.0) -> dict[str, Any]:
    """Per joint RMS and max |predicted - recorded| angle (deg), over the run and the first
    ``first_s`` seconds; tip position error (mm) likewise."""
    e = np.degrees(r.q_sim - r.q_rec)
    tip = np.hypot(*(r.tip_sim[:, :2] - r.tip_rec[:, :2]).T) * 1000.0

    def stats(mask: np.ndarray) -> dict[str, Any]:
        em = e[mask]
        return {
            "duration_s": float(r.t[mask][-1] - r.t[mask][0]) if mask.any() else 0.0,
            "rms_deg": {n: float(np.sqrt(np.mean(em[:, j] ** 2))) for j, n in enumerate(r.names)},
            "max_abs_deg": {n: float(np.max(np.abs(em[:, j]))) for j, n in enumerate(r.names)},
            "final_deg": {n: float(em[-1, j]) for j, n in enumerate(r.names)},
            "tip_rms_mm": float(np.sqrt(np.mean(tip[mask] ** 2))),
            "tip_max_mm": float(np.max(tip[mask])),
        }

    return {
        "run": stats(np.ones_like(r.t, dtype=bool)),
        f"first_{first_s:g}_s": stats(r.t <= first_s + 1e-9),
        "finite": bool(np.all(np.isfinite(e))),
    }


def _plots(r: ResimResult, out: Path, title: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    J = len(r.names)
    fig, axs = plt.subplots(J, 1, figsize=(7.5, 2.3 * J + 0.6), sharex=True)
    for j, ax in enumerate(np.atleast_1d(axs)):
        ax.plot(r.t, np.degrees(r.q_rec[:, j]), color="k", lw=1.6, label="recorded (encoder)")
        ax.plot(
            r.t,
            np.degrees(r.q_sim[:, j]),
            color="tab:red",
            ls="--",
            lw=1.4,
            label="predicted (model, open loop)",
        )
        ax.set_ylabel(f"q{j + 1} {r.names[j]} (deg)")
        ax.grid(True, alpha=0.3)
    np.atleast_1d(axs)[0].legend(loc="best", fontsize=8)
    np.atleast_1d(axs)[0].set_title(
        f"{title}: viscous-friction model driven by the {r.torque_source} torques"
    )
    np.atleast_1d(axs)[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "resim_joints.png", dpi=110)
    plt.close(fig)
    fig, axs = plt.subplots(2, 1, figsize=(7.5, 5.6), sharex=True)
    for j in range(J):
        axs[0].plot(r.t, np.degrees(r.q_sim[:, j] - r.q_rec[:, j]), label=r.names[j])
    axs[0].set_ylabel("predicted - recorded (deg)")
    axs[0].legend(loc="best", fontsize=8)
    axs[0].grid(True, alpha=0.3)
    axs[0].set_title(f"{title}: open-loop prediction error")
    axs[1].plot(r.t, np.hypot(*(r.tip_sim[:, :2] - r.tip_rec[:, :2]).T) * 1000, color="k")
    axs[1].set_ylabel("tip position error (mm)")
    axs[1].set_xlabel("time (s)")
    axs[1].grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "resim_error.png", dpi=110)
    plt.close(fig)
    return ["resim_joints.png", "resim_error.png"]


def run(
    bag: str,
    model: str = "model.yaml",
    out: str | Path | None = None,
    torque: str = "measured",
    start_s: float = 0.0,
    duration_s: float | None = None,
    compliant: bool | None = None,
    plots: bool = True,
) -> dict[str, Any]:
    """Re-simulate one bag; writes figures and resim.json into ``out``; returns the figures."""
    if torque not in ("measured", "commanded"):
        raise ValueError(f"torque must be 'measured' or 'commanded', got {torque!r}")
    model_path = resolve_config_path(model, key="--model")
    mp, arm = load_model_params(model_path)
    bt = load_topics(bag, [TORQUE_CMD] if torque == "commanded" else [], required=[JOINT_STATES])
    js = read_joint_states(bt, arm.joint_names)
    sel = js.t_s >= start_s - 1e-12
    if duration_s is not None:
        sel &= js.t_s <= start_s + duration_s + 1e-12
    if sel.sum() < 2:
        end = "end" if duration_s is None else f"{start_s + duration_s:g} s"
        raise AnalysisError(
            f"{bag}: fewer than 2 /joint_states samples from {start_s:g} s to {end}"
        )
    idx = np.nonzero(sel)[0]
    js = JointStates(
        js.stamp_ns[idx],
        js.t_s[idx] - js.t_s[idx[0]],
        js.position[idx],
        js.velocity[idx],
        js.effort[idx],
        js.names,
    )
    tau = js.effort if torque == "measured" else _commanded_torque(bt, arm.joint_names, js.stamp_ns)
    r = resimulate(js, tau, mp, arm, compliant=compliant, torque_source=torque)
    stats = error_stats(r)
    out_dir = Path(out) if out is not None else Path("resim") / Path(bag).name
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = _plots(r, out_dir, Path(bag).name) if plots else []
    doc = {
        "bag": str(bag),
        "model": str(model_path),
        "torque": torque,
        "compliant": r.compliant,
        "start_s": start_s,
        "samples": int(r.t.size),
        "viscous_nm_s_rad": [float(x) for x in mp.b],
        "errors": stats,
        "figures": figs,
        "out": str(out_dir),
    }
    (out_dir / "resim.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


def _print(doc: dict[str, Any]) -> None:
    print(
        f"{doc['bag']}: {doc['samples']} samples, {doc['torque']} torque, "
        f"{'compliant' if doc['compliant'] else 'stiff'} model, b = "
        + " / ".join(f"{b:.4g}" for b in doc["viscous_nm_s_rad"])
        + " N m s/rad"
    )
    for key, s in doc["errors"].items():
        if not isinstance(s, dict):
            continue
        names = list(s["rms_deg"])
        print(
            f"  {key.replace('_', ' ')} ({s['duration_s']:.2f} s): "
            + ", ".join(
                f"{n} RMS {s['rms_deg'][n]:.2f} max {s['max_abs_deg'][n]:.2f} deg" for n in names
            )
            + f"; tip RMS {s['tip_rms_mm']:.1f} max {s['tip_max_mm']:.1f} mm"
        )
    if not doc["errors"]["finite"]:
        print("  the prediction diverged (non-finite)")
    print(f"figures: {', '.join(str(Path(doc['out']) / f) for f in doc['figures'])}")


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``excavator_resimulate``."""
    ap = argparse.ArgumentParser(
        prog="excavator_resimulate",
        description="Open-loop prediction of the recorded joint angles by the "
        "simple model driven with the recorded torques (paper Fig. 6).",
    )
    ap.add_argument("bag", metavar="BAG")
    ap.add_argument(
        "--model", default="model.yaml", help="model YAML (default: the package's model.yaml)"
    )
    ap.add_argument("--out", default=None, help="output directory (default resim/<bag name>)")
    ap.add_argument(
        "--torque",
        choices=("measured", "commanded"),
        default="measured",
        help="input: the /joint_states effort (hydraulic torque, default) or /joint_torque_command",
    )
    ap.add_argument("--start-s", type=float, default=0.0, help="start this far into the bag, s")
    ap.add_argument("--duration-s", type=float, default=None, help="simulate at most this long, s")
    ap.add_argument("--stiff", action="store_true", help="without the model's compliance springs")
    ap.add_argument("--no-plots", action="store_true")
    a = ap.parse_args(argv)
    try:
        doc = run(
            a.bag,
            a.model,
            a.out,
            a.torque,
            a.start_s,
            a.duration_s,
            False if a.stiff else None,
            plots=not a.no_plots,
        )
    except (AnalysisError, ConfigError, ValueError, OSError) as exc:
        print(f"excavator_resimulate: error: {exc}", file=sys.stderr)
        return 1
    _print(doc)
    return 0 if doc["errors"]["finite"] else 1


if __name__ == "__main__":
    sys.exit(main())
