"""Least-squares identification of joint friction from recorded motion. ROS-free.

The data are what a real machine has: ``/joint_states`` (encoder angles, the hardware
interface's filtered velocity, the hydraulic torque from the chamber pressures), never the
simulator's ``/sim/true_state``. The rigid-body terms come from the controller's model
(``config/model.yaml``: the arm's ``M(q)``, ``v(q, qd)``, ``g(q)`` and the actuator inertia
``I_a``).

Method, per recorded stretch (resampled onto a uniform grid, split at gaps):

1. Zero-phase smoothing and differentiation (Savitzky-Golay, window ``window_s``, order 3):
   velocity ``qd`` from the encoder position (default) or from the recorded velocity shifted by
   its estimated filter delay; acceleration ``qdd`` = derivative of that velocity; the torque
   ``tau`` smoothed with the same filter (same bandwidth and zero phase for every signal, so
   only the low-frequency content of the motion is fitted).
2. The friction acts on the ACTUATOR side of the compliance spring (plant: ``I_a dw_a/dt =
   tau_h - tau_f(w_a) - tau_s``, link: ``M qdd + v + g = tau_s``) but the encoders measure the
   link. With the model's springs (``compliance.enabled``; ``springs=True``) the link-side
   torque ``tau_s = M qdd + v + g`` (pinocchio RNEA) gives the spring stretch ``s`` from
   ``K s + D ds/dt = tau_s`` and the actuator velocity ``w_a = qd + ds/dt``; the regression is
   ``tau - tau_s - I_a dw_a/dt = b w_a [+ Fc sign(w_a)]``. Without springs it is the rigid
   ``tau - (M + I_a) qdd - v - g = b qd [+ Fc sign(qd)]``.
3. The left-hand side is smoothed, so it holds the friction averaged over the window, and so
   must every regressor: ``b w`` is linear (the smoothed ``b w_a`` is ``b`` times the smoothed
   velocity) but ``Fc sign(w)`` is not, so the Coulomb column is ``sign(w)`` through the same
   filter. Within half a window of a velocity reversal the smoothed Coulomb torque is partly
   of the other sign; a bare ``sign(w)`` there biased ``b`` and ``Fc`` by an amount that
   depended on how many such samples the threshold let in (exact synthetic data: bucket
   ``b`` -0.8 % at a 0.1 rad/s threshold, +0.6 % at 0.03; now exact at every threshold).
4. Only samples with ``|w| > velocity_threshold_rad_s`` are used (the stiction and Stribeck
   regime is excluded, where friction is not Coulomb + viscous; the paper: viscous friction
   dominates path tracking). The threshold is per joint: slow joints (boom) need a low one
   to keep enough data, a joint with a wide Stribeck region (the bucket: 0.056 rad/s in
   ``config/plant.yaml``) a higher one; the default ``(0.03, 0.03, 0.1)`` rad/s (with 0.03
   on the bucket its viscous friction reads 11-16 % high on the excavation trajectory, most of
   it the plant's own Stribeck excess, docs/analysis.md). Ordinary least squares per
   joint; standard errors from the OLS covariance ``sigma^2 (X^T X)^-1`` with the residual
   variance ``sigma^2 = RSS / (n - p)``. Those assume independent residuals; the smoothed
   residuals are correlated over about one window, so :attr:`JointFit.se_window` also gives the
   standard error for one independent sample per window (``se * sqrt(window_s / dt)``).

What is identified is the friction as it acts at the fit's bandwidth (~4 Hz). If the
actuator velocity oscillates faster than that (spool chatter), a Coulomb level is averaged
over the oscillation: where the chatter's amplitude is comparable with the motion's speed the
low-frequency friction is a smooth curve, not ``Fc sign(w)``, and the fit returns a lower
``Fc`` and a slightly higher ``b`` that describe that curve (docs/analysis.md, "Limits").

Main entry points: :func:`identify`, :func:`fitted_model_yaml`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import JointStates
from .arm import ArmParams
from .identification_data import (
    IdentConfig,
    IdentificationError,
    Segment,
    estimate_delay,
    regression_data,
    segments,
)
from .identification_payload import PayloadFit, fit_payload
from .model import ModelParams

__all__ = [
    "IdentConfig",
    "IdentificationError",
    "IdentResult",
    "JointFit",
    "PayloadFit",
    "Segment",
    "estimate_delay",
    "fitted_model_yaml",
    "identify",
    "regression_data",
    "segments",
]


@dataclass
class JointFit:
    """Fit of one joint. Units: viscous N m s/rad, Coulomb N m, residual N m.

    ``fitted`` False = not enough usable samples (``reason`` says why); the other figures are
    then NaN and the prior is kept.
    """

    name: str
    fitted: bool
    samples: int
    prior_viscous_nm_s_rad: float
    viscous_nm_s_rad: float = math.nan
    se: float = math.nan
    ci95: tuple[float, float] = (math.nan, math.nan)
    se_window: float = math.nan
    ci95_window: tuple[float, float] = (math.nan, math.nan)
    coulomb_nm: float | None = None
    coulomb_se: float | None = None
    coulomb_ci95: tuple[float, float] | None = None
    r2: float = math.nan
    residual_rms_nm: float = math.nan
    lhs_rms_nm: float = math.nan
    velocity_range_rad_s: tuple[float, float] = (math.nan, math.nan)
    reason: str = ""
    #: viscous-only fits: b of the same data fitted jointly with a Coulomb term (a check: a large
    #: difference means the Coulomb friction is absorbed into b; fit with ``coulomb=True``).
    viscous_with_coulomb_nm_s_rad: float | None = None

    @property
    def value(self) -> float:
        """The viscous friction to use: fitted, else the prior."""
        return self.viscous_nm_s_rad if self.fitted else self.prior_viscous_nm_s_rad

    def as_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["value"] = self.value
        return d


def _t975(dof: int) -> float:
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.975, max(dof, 1)))


def fit_joint(
    name: str,
    w: np.ndarray,
    y: np.ndarray,
    prior: float,
    *,
    coulomb: bool,
    dt: float,
    window_s: float,
    min_samples: int,
    c: np.ndarray | None = None,
) -> JointFit:
    """OLS of ``y = b w [+ Fc c]`` on the usable samples of one joint, with ``c`` the
    Coulomb regressor (the smoothed ``sign(w)`` of :func:`regression_data`; ``None`` =
    ``sign(w)``)."""
    n = int(w.size)
    if n < min_samples:
        return JointFit(
            name,
            False,
            n,
            prior,
            reason=f"only {n} samples with |velocity| above the threshold (need {min_samples})",
        )
    X = w[:, None] if not coulomb else np.column_stack([w, np.sign(w) if c is None else c])
    p = X.shape[1]
    XtX = X.T @ X
    try:
        cov_unscaled = np.linalg.inv(XtX)
    except np.linalg.LinAlgError:
        return JointFit(name, False, n, prior, reason="singular regression (no velocity variation)")
    if coulomb and np.linalg.cond(XtX) > 1e12:
        return JointFit(
            name,
            False,
            n,
            prior,
            reason="viscous and Coulomb terms not separable (velocity of one sign and magnitude)",
        )
    theta = cov_unscaled @ (X.T @ y)
    r = y - X @ theta
    rss = float(r @ r)
    dof = n - p
    sigma2 = rss / max(dof, 1)
    se = np.sqrt(np.diag(cov_unscaled) * sigma2)
    t = _t975(dof)
    inflate = math.sqrt(max(window_s / dt, 1.0))
    n_win = max(int(n / inflate**2), p + 1)
    t_win = _t975(n_win - p)
    tss = float(np.sum((y - y.mean()) ** 2))
    fit = JointFit(
        name=name,
        fitted=True,
        samples=n,
        prior_viscous_nm_s_rad=prior,
        viscous_nm_s_rad=float(theta[0]),
        se=float(se[0]),
        ci95=(float(theta[0] - t * se[0]), float(theta[0] + t * se[0])),
        se_window=float(se[0] * inflate),
        ci95_window=(
            float(theta[0] - t_win * se[0] * inflate),
            float(theta[0] + t_win * se[0] * inflate),
        ),
        r2=1.0 - rss / tss if tss > 0 else math.nan,
        residual_rms_nm=math.sqrt(rss / n),
        lhs_rms_nm=float(np.sqrt(np.mean(y**2))),
        velocity_range_rad_s=(float(w.min()), float(w.max())),
    )
    if coulomb:
        fit.coulomb_nm = float(theta[1])
        fit.coulomb_se = float(se[1])
        fit.coulomb_ci95 = (float(theta[1] - t * se[1]), float(theta[1] + t * se[1]))
    if fit.viscous_nm_s_rad <= 0:
        fit.fitted = False
        fit.reason = f"non-physical estimate {fit.viscous_nm_s_rad:.4g} N m s/rad (<= 0)"
    return fit



@dataclass
class IdentResult:
    """All joints' fits plus what the data were."""

    joints: list[JointFit]
    config: IdentConfig
    springs_used: bool
    sources: list[str]
    segments: int
    samples_total: int
    dt_s: float
    delays_s: list[float]
    payload: PayloadFit | None = None

    def viscous(self) -> list[float]:
        return [j.value for j in self.joints]

    def as_dict(self) -> dict[str, Any]:
        return {
            "payload": self.payload.as_dict() if self.payload is not None else None,
            "joints": [j.as_dict() for j in self.joints],
            "config": dict(self.config.__dict__),
            "springs_used": self.springs_used,
            "sources": self.sources,
            "segments": self.segments,
            "samples_total": self.samples_total,
            "dt_s": self.dt_s,
            "velocity_delay_s": self.delays_s,
        }


def identify(
    data: Sequence[JointStates],
    mp: ModelParams,
    arm: ArmParams,
    cfg: IdentConfig = IdentConfig(),
    sources: Sequence[str] | None = None,
) -> IdentResult:
    """Fit viscous (and with ``cfg.coulomb`` Coulomb) friction per joint from recorded joint
    states (one :class:`JointStates` per bag; their joint order must be the arm's); with
    ``cfg.payload`` also a bucket payload (:func:`fit_payload`; ``arm`` is the model's, with
    its payload, if any, already applied as :func:`~excavator_control.core.model.load_model_params`
    returns it)."""
    sources = list(sources) if sources is not None else [f"data{i}" for i in range(len(data))]
    cfg.thresholds(len(arm.joint_names))  # one threshold or one per joint, else ValueError
    segs: list[Segment] = []
    for js, src in zip(data, sources, strict=True):
        if list(js.names) != list(arm.joint_names):
            raise IdentificationError(
                f"{src}: joint names {js.names} do not match the model's {list(arm.joint_names)}"
            )
        segs += segments(js, cfg.max_gap_s, src)
    if not segs:
        raise IdentificationError("no usable /joint_states data (fewer than 3 samples per segment)")
    payload = None
    if cfg.payload or cfg.mass_scale:
        rd, payload = fit_payload(segs, mp, arm, cfg)
    else:
        rd = regression_data(segs, mp, arm, cfg)
    prior = mp.b
    fits = []
    for j, name in enumerate(arm.joint_names):
        m = rd.mask[:, j]
        f = fit_joint(
            name,
            rd.w[m, j],
            rd.y[m, j],
            float(prior[j]),
            coulomb=cfg.coulomb,
            dt=rd.dt,
            window_s=cfg.window_s,
            min_samples=cfg.min_samples,
            c=rd.c[m, j],
        )
        if not cfg.coulomb and f.fitted:
            chk = fit_joint(
                name,
                rd.w[m, j],
                rd.y[m, j],
                float(prior[j]),
                coulomb=True,
                dt=rd.dt,
                window_s=cfg.window_s,
                min_samples=cfg.min_samples,
                c=rd.c[m, j],
            )
            if chk.fitted:
                f.viscous_with_coulomb_nm_s_rad = chk.viscous_nm_s_rad
        fits.append(f)
    return IdentResult(
        fits,
        cfg,
        bool(cfg.springs and mp.compliance.enabled),
        list(sources),
        rd.segments,
        rd.samples_total,
        rd.dt,
        rd.delays_s,
        payload,
    )


def _machine_file_for(out_path: Path, model_path: Path, mp: ModelParams) -> str:
    """The machine file as the output YAML must name it (relative to the output's directory
    when it sits in the same directory, else absolute)."""
    mf = Path(mp.machine_file)
    if not mf.is_absolute():
        mf = (model_path.parent / mf).resolve()
    if mf.parent == out_path.resolve().parent:
        return mf.name
    return str(mf)


def _num(x: float) -> str:
    """A float as YAML reads it back as a float: 6 significant digits, always with a '.'
    (PyYAML reads ``1e-05`` as a string and ``1`` as an int)."""
    s = f"{float(x):.6g}"
    mant, e, exp = s.partition("e")
    if "." not in mant:
        mant += ".0"
    return mant + (e + exp if e else "")


def _flow(v: Sequence[float]) -> str:
    return "[" + ", ".join(_num(x) for x in v) + "]"


def fitted_model_yaml(
    res: IdentResult,
    mp: ModelParams,
    model_path: str | Path,
    out_path: str | Path,
    header: Sequence[str] = (),
) -> str:
    """Text of a model YAML (``config/model.yaml`` format, loadable by ``load_model_params``):
    the input model with ``viscous_nm_s_rad`` replaced by the fitted values (prior kept for
    joints that could not be fitted), ``friction_scale`` 1.0 and the payload
    (``payload_mass_kg``, ``payload_com_m``: the fitted one, else the input model's), under a
    header comment that says where it came from and gives the fit figures."""
    model_path, out_path = Path(model_path), Path(out_path)
    c = mp.compliance
    same_dir = model_path.resolve().parent == out_path.resolve().parent
    base_name = model_path.name if same_dir else str(model_path)
    lines = ["# Fitted by excavator_identify (excavator_control.core.identification)."]
    lines += [f"# {h}" for h in header]
    lines.append(
        f"# Base model: {base_name} (rigid body, actuator inertia and springs taken from it)."
    )
    lines.append(
        f"# Data: {', '.join(res.sources)}; {res.segments} segment(s), {res.samples_total} samples "
        f"at {res.dt_s * 1000:.2f} ms."
    )
    cfg = res.config
    coul = " + Fc sign(w)" if cfg.coulomb else ""
    w_is = "actuator velocity via the model springs" if res.springs_used else "link velocity"
    lines += [
        f"# Method: OLS of tau - M qdd - v - g - I_a dw/dt = b w{coul}, w = {w_is},",
        f"#   velocity from {cfg.velocity_source}, Savitzky-Golay {cfg.window_s:g} s order "
        f"{cfg.polyorder}, |w| > {cfg.threshold_text()} rad/s.",
    ]
    for j in res.joints:
        if j.fitted:
            lines.append(
                f"# {j.name}: b = {j.viscous_nm_s_rad:.5g} N m s/rad, SE {j.se:.3g} "
                f"(per-window {j.se_window:.3g}), 95 % CI [{j.ci95[0]:.5g}, {j.ci95[1]:.5g}],"
            )
            s = (
                f"#   R^2 {j.r2:.4f}, residual RMS {j.residual_rms_nm:.3g} N m, "
                f"n {j.samples}, prior {j.prior_viscous_nm_s_rad:.5g}"
            )
            if j.coulomb_nm is not None:
                s += f"; Coulomb {j.coulomb_nm:.3g} N m (SE {j.coulomb_se:.2g}; not in the model)"
            lines.append(s)
        else:
            lines.append(
                f"# {j.name}: NOT fitted ({j.reason}); prior {j.prior_viscous_nm_s_rad:.5g} kept"
            )
    pl = res.payload
    if pl is not None and pl.fitted and pl.mass_scale is not None:
        lines.append(
            f"# mass_scale: {pl.mass_scale:.5g} (SE {pl.se_mass_scale:.2g}); prior "
            f"{pl.prior_mass_scale:.5g}"
        )
    if pl is not None and pl.fitted and pl.payload_fitted:
        lines.append(
            f"# payload: {pl.mass_kg:.4g} kg (SE {pl.se_mass_kg:.2g}, per-window "
            f"{pl.se_mass_kg_window:.2g}) at ({pl.com_m[0]:.4g}, {pl.com_m[1]:.4g}) m in the "
            f"bucket frame (SE {pl.se_com_m[0]:.2g}, {pl.se_com_m[1]:.2g}); prior "
            f"{pl.prior_mass_kg:.4g} kg; {pl.iterations} pass(es), {pl.rows} rows"
        )
    elif pl is not None and not pl.fitted:
        lines.append(f"# payload: NOT fitted ({pl.reason}); prior {pl.prior_mass_kg:.4g} kg kept")
    p_mass, p_com = pl.value if pl is not None else (mp.payload_mass_kg, mp.payload_com_m)
    m_scale = pl.scale_value if pl is not None else mp.mass_scale
    lines += [
        "model:",
        f"  machine_file: {_machine_file_for(out_path, model_path, mp)}",
        f"  mass_scale: {_num(m_scale)}",
        f"  payload_mass_kg: {_num(p_mass)}",
        f"  payload_com_m: {_flow(p_com)}",
        f"  actuator_inertia_kgm2: {_flow(mp.actuator_inertia_kgm2)}",
        f"  viscous_nm_s_rad: {_flow(res.viscous())}",
        "  friction_scale: 1.0",
        "  compliance:",
        f"    enabled: {'true' if c.enabled else 'false'}",
        f"    natural_frequency_hz: {_flow(c.natural_frequency_hz)}",
        f"    damping_ratio: {_flow(c.damping_ratio)}",
        f"    reference_joint_deg: {_flow(c.reference_joint_deg)}",
        "",
    ]
    return "\n".join(lines)
