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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import JointStates
from .arm import ArmModel, ArmParams, with_payload
from .model import ModelParams, compliance_gains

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

VELOCITY_SOURCES = ("position", "recorded")


class IdentificationError(ValueError):
    """Not enough (or unusable) data to fit."""


@dataclass(frozen=True)
class IdentConfig:
    """Settings of the fit.

    Attributes:
        window_s: Savitzky-Golay window, s (0.3 s: ~4 Hz bandwidth, below the 2.5-5 Hz
            compliance modes, above the trajectory's content).
        polyorder: its polynomial order.
        velocity_threshold_rad_s: per joint, samples with |velocity| at or below this are not
            used, rad/s (one value for all joints, or one per joint).
        coulomb: also fit a Coulomb level ``Fc sign(w)``.
        velocity_source: ``position`` (derivative of the encoder angle) or ``recorded`` (the
            /joint_states velocity, shifted by its estimated filter delay).
        springs: reconstruct the actuator velocity through the model's compliance springs
            (only if the model has them enabled).
        max_gap_s: a gap in the stamps longer than this splits the data into segments.
        min_samples: joints with fewer usable samples are not fitted (prior kept).
        payload: also fit a point mass in the bucket (mass and centre of mass in the bucket
            frame) jointly with the friction of all joints (see :func:`fit_payload`).
        mass_scale: also fit the model's ``mass_scale`` (every link's mass and inertia times
            one factor: a heavier or lighter machine), jointly like the payload.
        payload_iterations: at most this many relinearisations of the payload fit.
    """

    window_s: float = 0.3
    polyorder: int = 3
    velocity_threshold_rad_s: float | tuple[float, ...] = (0.03, 0.03, 0.1)
    coulomb: bool = False
    velocity_source: str = "position"
    springs: bool = True
    max_gap_s: float = 0.05
    min_samples: int = 200
    payload: bool = False
    mass_scale: bool = False
    payload_iterations: int = 6

    def __post_init__(self) -> None:
        if self.payload_iterations < 1:
            raise ValueError(f"payload_iterations must be >= 1, got {self.payload_iterations}")
        if self.window_s <= 0:
            raise ValueError(f"window_s must be > 0, got {self.window_s}")
        if not 2 <= self.polyorder <= 6:
            raise ValueError(f"polyorder must be in [2, 6], got {self.polyorder}")
        thr = np.atleast_1d(np.asarray(self.velocity_threshold_rad_s, dtype=float))
        if thr.ndim != 1 or thr.size < 1 or not np.all(np.isfinite(thr)) or np.any(thr < 0):
            raise ValueError(
                "velocity_threshold_rad_s must be one value or one per joint, each a finite "
                f"number >= 0 (rad/s), got {self.velocity_threshold_rad_s}"
            )
        if self.velocity_source not in VELOCITY_SOURCES:
            raise ValueError(
                f"velocity_source must be one of {VELOCITY_SOURCES}, got {self.velocity_source!r}"
            )
        if self.max_gap_s <= 0 or self.min_samples < 3:
            raise ValueError("max_gap_s must be > 0 and min_samples >= 3")

    def thresholds(self, joints: int) -> np.ndarray:
        """The velocity threshold per joint, rad/s, (joints,)."""
        thr = np.atleast_1d(np.asarray(self.velocity_threshold_rad_s, dtype=float))
        if thr.size == 1:
            return np.full(joints, float(thr[0]))
        if thr.size != joints:
            raise ValueError(f"velocity_threshold_rad_s has {thr.size} values for {joints} joints")
        return thr

    def threshold_text(self) -> str:
        """``0.03`` or ``0.03/0.03/0.1`` for reports."""
        thr = np.atleast_1d(np.asarray(self.velocity_threshold_rad_s, dtype=float))
        return "/".join(f"{v:g}" for v in thr)


@dataclass
class Segment:
    """A gap-free stretch on a uniform grid: ``t`` (N,) s, ``q``, ``qd``, ``tau`` (N, J)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    source: str = ""

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])


def segments(js: JointStates, max_gap_s: float = 0.05, source: str = "") -> list[Segment]:
    """Split ``/joint_states`` at stamp gaps > ``max_gap_s`` and resample each piece onto a
    uniform grid at the median sample period (linear interpolation across lost samples)."""
    t = js.t_s
    if t.size < 3:
        return []
    dt = float(np.median(np.diff(t)))
    if dt <= 0:
        return []
    cuts = np.nonzero(np.diff(t) > max(max_gap_s, 3 * dt))[0] + 1
    out = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, t.size], strict=True):
        if b - a < 3:
            continue
        tt = t[a:b]
        n = int(math.floor((tt[-1] - tt[0]) / dt + 1e-9)) + 1
        grid = tt[0] + dt * np.arange(n)
        res = [
            np.column_stack([np.interp(grid, tt, x[a:b, j]) for j in range(x.shape[1])])
            for x in (js.position, js.velocity, js.effort)
        ]
        out.append(Segment(grid, res[0], res[1], res[2], source))
    return out


def _savgol(x: np.ndarray, n: int, order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    from scipy.signal import savgol_filter

    return savgol_filter(x, n, order, deriv=deriv, delta=delta, axis=0, mode="interp")


def _window(dt: float, window_s: float, order: int) -> int:
    n = int(round(window_s / dt))
    n = max(n, order + 2)
    return n if n % 2 == 1 else n + 1


def estimate_delay(seg: Segment, window_s: float = 0.1, max_delay_s: float = 0.05) -> float:
    """Delay (s) of the recorded velocity behind the zero-phase derivative of the position,
    from a least-squares fit over fractional shifts (the hardware interface's velocity filter
    is causal, low-frequency group delay 2 zeta / omega_n: 3.2 ms for the default 80 Hz, zeta 0.8
    filter; 3.0 ms estimated on the excavation run)."""
    n = _window(seg.dt, window_s, 3)
    if seg.t.size <= n:
        return 0.0
    v_pos = _savgol(seg.q, n, 3, deriv=1, delta=seg.dt)
    moving = np.abs(v_pos) > 0.01
    if not moving.any():
        return 0.0
    best, best_err = 0.0, math.inf
    for d in np.arange(0.0, max_delay_s, seg.dt / 10):
        shifted = np.column_stack(
            [np.interp(seg.t + d, seg.t, seg.qd[:, j]) for j in range(seg.qd.shape[1])]
        )
        err = float(np.sum(((shifted - v_pos)[moving]) ** 2))
        if err < best_err:
            best, best_err = float(d), err
    return best


@dataclass
class RegressionData:
    """Stacked regression rows of all segments: velocity regressor ``w``, left-hand side ``y``
    and Coulomb regressor ``c`` (``sign(w)`` smoothed like ``y``), (N, J), with the
    usable-sample ``mask``; ``delays_s`` per segment (recorded source)."""

    w: np.ndarray
    y: np.ndarray
    c: np.ndarray
    mask: np.ndarray
    dt: float
    delays_s: list[float] = field(default_factory=list)
    segments: int = 0
    samples_total: int = 0
    #: (N, J, 10 J) pinocchio's joint torque regressor at the smoothed (q, qd, qdd): link
    #: torque per unit of each link's dynamic parameters (m, m c, I at the joint origin); the
    #: bucket's first three columns are a payload's per unit (m, m cx, m cy) (kg, kg m, kg m).
    #: ``None`` unless asked for (``payload_regressor=True``).
    p: np.ndarray | None = None


def regression_data(
    segs: Sequence[Segment],
    mp: ModelParams,
    arm: ArmParams,
    cfg: IdentConfig,
    payload_regressor: bool = False,
) -> RegressionData:
    """Build the regression (see module docstring) from the segments; with
    ``payload_regressor`` also the payload columns :attr:`RegressionData.p`."""
    import pinocchio as pin

    am = ArmModel(arm)
    I_a = np.asarray(mp.actuator_inertia_kgm2, dtype=float)
    use_springs = cfg.springs and mp.compliance.enabled
    if use_springs:
        K, D = compliance_gains(mp.compliance, am)
    ws, ys, ms, cs, ps, delays = [], [], [], [], [], []
    dts = []
    total = 0
    for seg in segs:
        dt = seg.dt
        n = _window(dt, cfg.window_s, cfg.polyorder)
        trim = n // 2 + 1
        if seg.t.size <= 2 * trim + 3:
            continue
        total += seg.t.size
        dts.append(dt)
        q = _savgol(seg.q, n, cfg.polyorder)
        if cfg.velocity_source == "position":
            qd = _savgol(seg.q, n, cfg.polyorder, deriv=1, delta=dt)
        else:
            d = estimate_delay(seg)
            delays.append(d)
            v = np.column_stack(
                [np.interp(seg.t + d, seg.t, seg.qd[:, j]) for j in range(seg.qd.shape[1])]
            )
            qd = _savgol(v, n, cfg.polyorder)
        qdd = _savgol(qd, n, cfg.polyorder, deriv=1, delta=dt)
        tau = _savgol(seg.tau, n, cfg.polyorder)
        link = np.array(
            [pin.rnea(am.model, am.data, q[i], qd[i], qdd[i]) for i in range(q.shape[0])]
        )
        if use_springs:
            # stretch s: K s + D s' = tau_s, exact for tau_s held over each step
            a = np.exp(-K / D * dt)
            s = np.empty_like(link)
            s[0] = link[0] / K
            for k in range(1, s.shape[0]):
                s[k] = a * s[k - 1] + (1.0 - a) * link[k - 1] / K
            sd = (link - K * s) / D
            sdd = np.gradient(sd, dt, axis=0)
            w = qd + sd
            y = tau - link - I_a * (qdd + sdd)
        else:
            w = qd
            y = tau - link - I_a * qdd
        sl = slice(trim, q.shape[0] - trim)
        if payload_regressor:
            ps.append(
                np.array(
                    [
                        pin.computeJointTorqueRegressor(am.model, am.data, q[i], qd[i], qdd[i])
                        for i in range(sl.start, sl.stop)
                    ]
                )
            )
        # Coulomb regressor through the same filter as the torque (see the module docstring)
        c = _savgol(np.sign(w), n, cfg.polyorder)
        w, y, c = w[sl], y[sl], c[sl]
        ws.append(w)
        ys.append(y)
        cs.append(c)
        ms.append(np.abs(w) > cfg.thresholds(w.shape[1]))
    if not ws:
        raise IdentificationError(
            f"no segment long enough for a {cfg.window_s:g} s window (need more than "
            f"~{2 * cfg.window_s:g} s of gap-free /joint_states)"
        )
    return RegressionData(
        np.vstack(ws),
        np.vstack(ys),
        np.vstack(cs),
        np.vstack(ms),
        float(np.median(dts)),
        delays,
        len(ws),
        total,
        np.concatenate(ps) if payload_regressor else None,
    )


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
class PayloadFit:
    """The bucket payload: a point mass ``mass_kg`` at ``com_m`` (x, y in the bucket link's
    frame, m), the TOTAL (the base model's payload ``prior_*`` plus the fitted correction).

    ``se_*`` are standard errors from the weighted OLS covariance (independent residuals;
    ``*_window`` for one independent sample per smoothing window, as :class:`JointFit`), the
    centre of mass's by the delta method (``c = (m c) / m``). ``fitted`` False (``reason``):
    the prior is kept.
    """

    fitted: bool
    prior_mass_kg: float
    prior_com_m: tuple[float, float]
    mass_kg: float = math.nan
    com_m: tuple[float, float] = (math.nan, math.nan)
    se_mass_kg: float = math.nan
    se_com_m: tuple[float, float] = (math.nan, math.nan)
    se_mass_kg_window: float = math.nan
    se_com_m_window: tuple[float, float] = (math.nan, math.nan)
    iterations: int = 0
    rows: int = 0
    reason: str = ""
    #: the model's mass_scale: prior, and fitted (``None``: not fitted, prior kept) with its SE
    prior_mass_scale: float = 1.0
    mass_scale: float | None = None
    se_mass_scale: float | None = None
    payload_fitted: bool = True

    @property
    def scale_value(self) -> float:
        """The model's ``mass_scale`` to use: fitted, else the prior."""
        return (
            self.mass_scale
            if self.fitted and self.mass_scale is not None
            else (self.prior_mass_scale)
        )

    @property
    def value(self) -> tuple[float, tuple[float, float]]:
        """``(mass_kg, com_m)`` to use: fitted, else the prior."""
        if self.fitted:
            return self.mass_kg, self.com_m
        return self.prior_mass_kg, self.prior_com_m

    def as_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["value"] = {
            "mass_kg": self.value[0],
            "com_m": list(self.value[1]),
            "mass_scale": self.scale_value,
        }
        return d


def _point(m: float, mc: np.ndarray) -> tuple[float, tuple[float, float]]:
    """(m, m c) -> (m, c); c = 0 for m = 0."""
    if m == 0.0:
        return 0.0, (0.0, 0.0)
    return m, (float(mc[0] / m), float(mc[1] / m))


def fit_payload(
    segs: Sequence[Segment], mp: ModelParams, arm: ArmParams, cfg: IdentConfig
) -> tuple[RegressionData, PayloadFit]:
    """Joint fit of every joint's friction and one bucket payload (``cfg.payload``) and/or the
    model's mass scale (``cfg.mass_scale``).

    The payload's link torque is linear in ``theta = (m, m cx, m cy)`` (plus ``m |c|^2``
    times the bucket's rotational inertia column, small, taken at the current estimate):
    ``tau_p = P(q, qd, qdd) theta``, ``P`` the bucket's columns of pinocchio's joint torque
    regressor (:attr:`RegressionData.p`); a mass scale ``s`` multiplies every link's dynamic
    parameters, so its column is the regressor times the links' parameters at scale 1 (the
    springs, ``K`` and ``D`` from the model's mass matrix, scale with it: the stretch does
    not change). All joints' usable rows are stacked, ``y_j = b_j w_j [+ Fc_j c_j] + P_j
    theta [+ L_j ds]``, each joint's rows weighted by 1 over its residual RMS (the boom's
    torques are ~10x the bucket's): of a friction-only fit on the first pass, of the previous
    pass's joint fit after that. The springs and the ``m |c|^2`` term make the model only
    nearly linear, so the fit is repeated with the estimate on the arm (``arm`` carries the
    base model's payload and mass scale: the payload is taken off first, and the base model's
    values are the starting point) until the mass changes by less than 1e-3 kg, ``m c`` by
    less than 1e-4 kg m and the scale by less than 1e-4. Returns the regression data of the
    last pass (with the estimate applied: the friction fits are made on it) and the
    :class:`PayloadFit` (the TOTAL payload and scale)."""
    from dataclasses import replace as _replace

    m0 = float(mp.payload_mass_kg)
    mc0 = m0 * np.asarray(mp.payload_com_m, dtype=float)
    s0 = float(arm.mass_scale)
    prior = PayloadFit(
        False,
        m0,
        tuple(float(v) for v in mp.payload_com_m),
        prior_mass_scale=float(mp.mass_scale),
        payload_fitted=cfg.payload,
    )
    J = len(arm.joint_names)
    # the arm without the base model's payload (removing a point mass is exact), then the
    # TOTAL payload (m, m cx, m cy) and scale on it, starting from the prior
    bare = with_payload(arm, -m0, mp.payload_com_m) if m0 > 0 else arm
    pi1 = None
    if cfg.mass_scale:
        unit = ArmModel(_replace(bare, mass_scale=1.0)).model
        pi1 = np.concatenate([unit.inertias[i].toDynamicParameters() for i in range(1, J + 1)])
    theta = np.array([m0, *mc0])
    scale = s0
    sigma: np.ndarray | None = None
    rd = None
    it = 0
    cov = None
    rows = 0
    nsh = (3 if cfg.payload else 0) + (1 if cfg.mass_scale else 0)
    if nsh == 0:
        raise ValueError("fit_payload: neither payload nor mass_scale asked for")
    for it in range(1, cfg.payload_iterations + 1):
        try:
            arm_k = with_payload(
                _replace(bare, mass_scale=scale), *_point(float(theta[0]), theta[1:])
            )
        except ValueError as exc:
            prior.reason = f"the estimate left the bucket unphysical ({exc})"
            prior.iterations = it
            return regression_data(segs, mp, arm, cfg), prior
        rd = regression_data(segs, mp, arm_k, cfg, payload_regressor=True)
        assert rd.p is not None
        kb = rd.p.shape[2] - 10  # the bucket joint's dynamic parameters
        shared = []
        if cfg.payload:
            shared.append(rd.p[:, :, kb : kb + 3])
        if cfg.mass_scale:
            shared.append((rd.p @ pi1)[:, :, None])
        S = np.concatenate(shared, axis=2)  # (N, J, nsh)
        masks = [rd.mask[:, j] for j in range(J)]
        used = [j for j in range(J) if masks[j].sum() >= cfg.min_samples]
        if not used:
            prior.reason = "no joint has enough samples above the velocity threshold"
            return rd, prior
        npj = 2 if cfg.coulomb else 1
        if sigma is None:
            sigma = np.ones(J)
            for j in used:
                m = masks[j]
                X = rd.w[m, j][:, None]
                if cfg.coulomb:
                    X = np.column_stack([X, rd.c[m, j]])
                r = rd.y[m, j] - X @ np.linalg.lstsq(X, rd.y[m, j], rcond=None)[0]
                sigma[j] = max(float(np.sqrt(np.mean(r**2))), 1e-9)
        blocks, rhs = [], []
        ncol = npj * len(used) + nsh
        for k, j in enumerate(used):
            m = masks[j]
            n = int(m.sum())
            X = np.zeros((n, ncol))
            X[:, npj * k] = rd.w[m, j]
            if cfg.coulomb:
                X[:, npj * k + 1] = rd.c[m, j]
            X[:, -nsh:] = S[m, j, :]
            blocks.append(X / sigma[j])
            rhs.append(rd.y[m, j] / sigma[j])
        X = np.vstack(blocks)
        y = np.concatenate(rhs)
        rows = int(y.size)
        XtX = X.T @ X
        if np.linalg.cond(XtX) > 1e14:
            prior.reason = (
                "payload / mass scale not separable from the friction (the bucket's orientation "
                "and the arm's pose must vary)"
            )
            return rd, prior
        cov_u = np.linalg.inv(XtX)
        th = cov_u @ (X.T @ y)
        r = y - X @ th
        cov = cov_u * float(r @ r) / max(rows - ncol, 1)
        # reweight: each joint's residual RMS of this joint fit (the friction-only residuals
        # of the first pass also hold the unmodelled load)
        at = 0
        for j, blk in zip(used, blocks, strict=True):
            rj = r[at : at + blk.shape[0]] * sigma[j]
            at += blk.shape[0]
            sigma[j] = max(float(np.sqrt(np.mean(rj**2))), 1e-9)
        step = th[npj * len(used) :]
        done = True
        if cfg.payload:
            theta = theta + step[:3]
            done = abs(step[0]) < 1e-3 and bool(np.all(np.abs(step[1:3]) < 1e-4))
        if cfg.mass_scale:
            scale = scale + float(step[-1])
            done = done and abs(float(step[-1])) < 1e-4
            if not scale > 0:
                prior.reason = f"non-physical mass scale {scale:.4g} (<= 0)"
                prior.iterations = it
                return regression_data(segs, mp, arm, cfg), prior
        if done:
            break
    assert cov is not None and rd is not None
    m_tot = float(theta[0])
    mc_tot = theta[1:]
    inflate = math.sqrt(max(cfg.window_s / rd.dt, 1.0))
    fit = PayloadFit(
        True,
        m0,
        prior.prior_com_m,
        mass_kg=m0,
        com_m=prior.prior_com_m,
        iterations=it,
        rows=rows,
        prior_mass_scale=prior.prior_mass_scale,
        payload_fitted=cfg.payload,
    )
    if cfg.payload:
        if not m_tot > 0:
            prior.reason = f"non-physical payload mass {m_tot:.4g} kg (<= 0)"
            prior.iterations = it
            return regression_data(segs, mp, arm, cfg), prior
        c = mc_tot / m_tot
        C = cov[-nsh:, -nsh:][:3, :3]
        # delta method: c = mc / m, gradient d c_i / d (m, mcx, mcy)
        G = np.array([[-c[0] / m_tot, 1.0 / m_tot, 0.0], [-c[1] / m_tot, 0.0, 1.0 / m_tot]])
        se_c = np.sqrt(np.diag(G @ C @ G.T))
        se_m = float(np.sqrt(C[0, 0]))
        fit.mass_kg, fit.com_m = m_tot, (float(c[0]), float(c[1]))
        fit.se_mass_kg, fit.se_com_m = se_m, (float(se_c[0]), float(se_c[1]))
        fit.se_mass_kg_window = se_m * inflate
        fit.se_com_m_window = (float(se_c[0] * inflate), float(se_c[1] * inflate))
    if cfg.mass_scale:
        # the model's mass_scale multiplies the machine file's; arm.mass_scale = mp.mass_scale
        # x the machine's own (1 in practice)
        fit.mass_scale = float(mp.mass_scale) * scale / s0
        fit.se_mass_scale = float(np.sqrt(cov[-1, -1])) * float(mp.mass_scale) / s0
    # the friction fits are made on the data with the final estimate applied
    final = with_payload(_replace(bare, mass_scale=scale), fit.mass_kg, fit.com_m)
    return regression_data(segs, mp, final, cfg), fit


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
