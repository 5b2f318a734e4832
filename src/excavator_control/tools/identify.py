"""excavator_identify: fit the model's joint friction to recorded sessions.

``excavator_identify BAG [BAG...] [--model model.yaml] [--out fitted_model.yaml] [--viscous-only]
[--payload] [--mass-scale]``

Least squares per joint of the viscous friction and a Coulomb level (``--viscous-only``: viscous
alone, which absorbs the Coulomb level into b and over-estimates it) from
``/joint_states`` (position, velocity, effort = hydraulic torque from the pressures) and the
model's rigid-body terms; see :mod:`excavator_control.core.identification` for the method.
Prints per joint the estimate, its standard error, 95 % confidence interval, R^2, residual RMS
and the number of samples used, and writes a model YAML in the format of
``config/model.yaml`` (``friction_scale`` 1.0, header comment with the fit) that
``load_model_params`` and ``compensation_cacher`` (``-p model_file:=<abs path>``) accept.
``--payload`` also fits a load in the bucket (a point mass: mass and centre of mass in the bucket
frame) jointly with the friction of all joints, and writes it as ``payload_mass_kg`` /
``payload_com_m`` (the model adds it to the bucket link); ``--mass-scale`` fits the model's
``mass_scale`` (all links' masses and inertias times one factor) the same way. ``--json``
writes the figures
machine-readably; ``--plant`` compares with a simulator's true
friction (``config/plant.yaml``: validation only, a real machine has no such file).
Exit 1 with a message naming the file on bad input. ROS-free.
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

from excavator_control.core.analysis import (
    JOINT_STATES,
    AnalysisError,
    load_topics,
    read_joint_states,
)
from excavator_control.core.config import ConfigError
from excavator_control.core.identification import (
    IdentConfig,
    IdentificationError,
    IdentResult,
    fitted_model_yaml,
    identify,
)
from excavator_control.core.model import load_model_params
from excavator_control.core.paths import resolve_config_path

__all__ = ["main", "run", "plant_viscous"]


def plant_viscous(path: str | Path) -> np.ndarray:
    """The simulator's true actuator-side viscous friction (``plant.friction.viscous_nm_s_rad``)."""
    from excavator_control.core.config import load_yaml

    data = load_yaml(Path(path))
    try:
        return np.asarray(data["plant"]["friction"]["viscous_nm_s_rad"], dtype=float)
    except (KeyError, TypeError) as exc:
        raise ConfigError("key 'plant.friction.viscous_nm_s_rad' missing", file=str(path)) from exc


def run(
    bags: Sequence[str],
    model: str = "model.yaml",
    out: str | None = "fitted_model.yaml",
    cfg: IdentConfig | None = None,
    plant: str | None = None,
) -> dict[str, Any]:
    """Fit and (if ``out``) write the model YAML; returns the figures (JSON-able)."""
    cfg = cfg if cfg is not None else IdentConfig()
    model_path = resolve_config_path(model, key="--model")
    mp, arm = load_model_params(model_path)
    data = []
    for b in bags:
        bt = load_topics(b, [], required=[JOINT_STATES])
        data.append(read_joint_states(bt, arm.joint_names))
    res: IdentResult = identify(data, mp, arm, cfg, sources=[str(b) for b in bags])
    if not any(j.fitted for j in res.joints):
        reasons = "; ".join(f"{j.name}: {j.reason}" for j in res.joints)
        span = " / ".join(
            f"{np.degrees(np.ptp(np.concatenate([d.position[:, k] for d in data]))):.1f}"
            for k in range(len(arm.joint_names))
        )
        n = sum(d.t_s.size for d in data)
        dur = sum(float(d.t_s[-1]) for d in data)
        raise IdentificationError(
            f"{', '.join(map(str, bags))}: no joint could be fitted ({reasons}); did the arm "
            f"move? (joint ranges {span} deg; {n} joint states over {dur:.1f} s, "
            f"{res.segments} gap-free segment(s) usable)"
        )
    doc = res.as_dict()
    doc["model"] = str(model_path)
    if plant is not None:
        truth = plant_viscous(resolve_config_path(plant, key="--plant"))
        doc["plant"] = {
            "file": str(plant),
            "viscous_nm_s_rad": truth.tolist(),
            # None for joints not fitted (their value is the prior)
            "error_pct": [
                100.0 * (j.value / t - 1.0) if j.fitted else None
                for j, t in zip(res.joints, truth, strict=True)
            ],
        }
    if out:
        header = []
        if plant is not None:
            header.append(
                "Versus the plant's true friction ("
                + str(plant)
                + "): "
                + ", ".join(
                    f"{j.name} {e:+.1f} %" if e is not None else f"{j.name} not fitted"
                    for j, e in zip(res.joints, doc["plant"]["error_pct"], strict=True)
                )
            )
        text = fitted_model_yaml(res, mp, model_path, Path(out), header)
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(str(out) + ".tmp")
        tmp.write_text(text)
        tmp.replace(out)
        load_model_params(out)  # what we wrote must load
        doc["out"] = str(out)
    return doc


def _fmt_report(doc: dict[str, Any]) -> str:
    c = doc["config"]
    lines = [
        f"data: {', '.join(doc['sources'])}: {doc['segments']} segment(s), "
        f"{doc['samples_total']} samples at {doc['dt_s'] * 1000:.2f} ms",
        f"method: velocity from {c['velocity_source']}, Savitzky-Golay {c['window_s']:g} s, "
        f"|w| > {'/'.join(f'{v:g}' for v in np.atleast_1d(c['velocity_threshold_rad_s']))} rad/s, "
        + (
            "actuator velocity through the model springs"
            if doc["springs_used"]
            else "link velocity (rigid model)"
        )
        + (", viscous + Coulomb" if c["coulomb"] else ", viscous only"),
    ]
    if doc.get("velocity_delay_s"):
        lines.append(
            "recorded-velocity delay: "
            + ", ".join(f"{d * 1000:.1f} ms" for d in doc["velocity_delay_s"])
        )
    hdr = (
        f"{'joint':7s} {'b (N m s/rad)':>14s} {'SE':>9s} {'95 % CI':>23s} {'SE/window':>10s} "
        f"{'R^2':>7s} {'resid RMS':>10s} {'n':>6s} {'prior':>9s}"
    )
    if c["coulomb"]:
        hdr += f" {'Fc (N m)':>9s} {'SE':>6s}"
    if "plant" in doc:
        hdr += f" {'plant':>9s} {'error':>8s}"
    lines.append(hdr)
    for i, j in enumerate(doc["joints"]):
        if j["fitted"]:
            row = (
                f"{j['name']:7s} {j['viscous_nm_s_rad']:14.5g} {j['se']:9.3g} "
                f"{'[{:.5g}, {:.5g}]'.format(*j['ci95']):>23s} "
                f"{j['se_window']:10.3g} {j['r2']:7.4f} {j['residual_rms_nm']:10.3g} "
                f"{j['samples']:6d} "
                f"{j['prior_viscous_nm_s_rad']:9.5g}"
            )
            if c["coulomb"]:
                row += f" {j['coulomb_nm']:9.3g} {j['coulomb_se']:6.2g}"
        else:
            row = (
                f"{j['name']:7s} NOT FITTED: {j['reason']}; "
                f"prior {j['prior_viscous_nm_s_rad']:.5g} kept"
            )
        if "plant" in doc:
            err = f"{doc['plant']['error_pct'][i]:+7.1f}%" if j["fitted"] else "     n/a"
            row += f" {doc['plant']['viscous_nm_s_rad'][i]:9.5g} {err}"
        lines.append(row)
    pl = doc.get("payload")
    if pl is not None and not pl["fitted"]:
        lines.append(
            f"payload / mass scale: NOT FITTED: {pl['reason']}; prior "
            f"{pl['prior_mass_kg']:.4g} kg, "
            f"mass scale {pl['prior_mass_scale']:.4g} kept"
        )
    elif pl is not None:
        if pl["payload_fitted"]:
            lines.append(
                f"payload: {pl['mass_kg']:.4g} kg (SE {pl['se_mass_kg']:.2g}, per-window "
                f"{pl['se_mass_kg_window']:.2g}) at x {pl['com_m'][0]:.4g} m, y "
                f"{pl['com_m'][1]:.4g} m in the bucket frame (SE {pl['se_com_m'][0]:.2g}, "
                f"{pl['se_com_m'][1]:.2g}); prior {pl['prior_mass_kg']:.4g} kg; "
                f"{pl['iterations']} pass(es)"
            )
        if pl["mass_scale"] is not None:
            lines.append(
                f"mass scale: {pl['mass_scale']:.5g} (SE {pl['se_mass_scale']:.2g}); prior "
                f"{pl['prior_mass_scale']:.5g}; {pl['iterations']} pass(es)"
            )
    if doc.get("out"):
        lines.append(f"wrote {doc['out']}")
    return "\n".join(lines)


def _thresholds(text: str) -> float | tuple[float, ...]:
    """``--threshold``: ``0.05`` or ``0.03,0.03,0.1`` (rad/s)."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number or comma-separated numbers (rad/s), got {text!r}"
        ) from None
    return vals[0] if len(vals) == 1 else vals


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``excavator_identify``."""
    ap = argparse.ArgumentParser(
        prog="excavator_identify",
        description="Least-squares fit of joint viscous (and Coulomb) friction "
        "from recorded /joint_states; writes a model YAML.",
    )
    ap.add_argument("bags", nargs="+", metavar="BAG")
    ap.add_argument(
        "--model",
        default="model.yaml",
        help="base model YAML (rigid body, actuator inertia, springs); relative names are "
        "taken from the package's config directory (default model.yaml)",
    )
    ap.add_argument("--out", default="fitted_model.yaml", help="model YAML to write ('' = none)")
    ap.add_argument(
        "--viscous-only",
        action="store_true",
        help="fit the viscous coefficient alone (default: viscous + a Coulomb level per joint)",
    )
    # the default; kept for old scripts
    ap.add_argument("--coulomb", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument(
        "--velocity-source",
        choices=("position", "recorded"),
        default="position",
        help="velocity from the encoder angle (default) or the recorded (filtered) velocity, "
        "delay-compensated",
    )
    ap.add_argument(
        "--window-s",
        type=float,
        default=IdentConfig.window_s,
        help="Savitzky-Golay window, s (default %(default)s)",
    )
    ap.add_argument(
        "--threshold",
        type=_thresholds,
        default=IdentConfig.velocity_threshold_rad_s,
        help="use samples with |velocity| above this, rad/s: one value, or one per joint "
        "separated by commas (default "
        + ",".join(f"{v:g}" for v in np.atleast_1d(IdentConfig.velocity_threshold_rad_s))
        + ")",
    )
    ap.add_argument(
        "--no-springs",
        action="store_true",
        help="fit on the link velocity (ignore the model's compliance springs)",
    )
    ap.add_argument(
        "--plant",
        default=None,
        help="compare with the simulator's true friction in this plant YAML",
    )
    ap.add_argument(
        "--payload",
        action="store_true",
        help="also fit a payload in the bucket (point mass: kg and centre of mass in the bucket "
        "frame, m) jointly with all joints' friction; written as payload_mass_kg/payload_com_m",
    )
    ap.add_argument(
        "--mass-scale",
        action="store_true",
        help="also fit the model's mass_scale (every link's mass and inertia x one factor) "
        "jointly with all joints' friction; written as mass_scale",
    )
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    try:
        cfg = IdentConfig(
            window_s=a.window_s,
            velocity_threshold_rad_s=a.threshold,
            coulomb=not a.viscous_only,
            velocity_source=a.velocity_source,
            springs=not a.no_springs,
            payload=a.payload,
            mass_scale=a.mass_scale,
        )
        doc = run(a.bags, a.model, a.out or None, cfg, a.plant)
    except (AnalysisError, IdentificationError, ConfigError, ValueError, OSError) as exc:
        print(f"excavator_identify: error: {exc}", file=sys.stderr)
        return 1
    print(_fmt_report(doc))
    if a.json:
        Path(a.json).write_text(
            json.dumps(doc, indent=2, default=lambda x: None if x is None else float(x)) + "\n"
        )
    for j in doc["joints"]:
        alt = j.get("viscous_with_coulomb_nm_s_rad")
        if alt and j["fitted"] and abs(j["viscous_nm_s_rad"] / alt - 1.0) > 0.05:
            print(
                f"warning: {j['name']}: the viscous-only b = {j['viscous_nm_s_rad']:.5g} is "
                f"{100 * (j['viscous_nm_s_rad'] / alt - 1):+.0f} % off the b = {alt:.5g} of a fit "
                "with a Coulomb term: Coulomb friction is absorbed into b. That b predicts "
                "open-loop motion (and caches) better, but over-estimates the viscous friction, "
                "which destabilises ONLINE compensation (E1: +10 % is unstable); the default "
                "(without --viscous-only) fits both",
                file=sys.stderr,
            )
    bad = [j["name"] for j in doc["joints"] if not j["fitted"]]
    if bad:
        print(
            f"warning: not identifiable from these data: {', '.join(bad)} (prior kept)",
            file=sys.stderr,
        )
    return 0 if not math.isnan(sum(j["value"] for j in doc["joints"])) else 1


if __name__ == "__main__":
    sys.exit(main())
