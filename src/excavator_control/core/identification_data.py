"""Identification data: settings, recorded stretches, delay estimate, the regression per joint.

What :mod:`.identification` fits: smoothed, differentiated joint data split at gaps, and the
friction regression's left-hand side and regressors (method in that module's docstring).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .analysis import JointStates
from .arm import ArmModel, ArmParams
from .compliance import compliance_gains
from .errors import ExcavatorError
from .model import ModelParams

__all__ = [
    "VELOCITY_SOURCES",
    "IdentConfig",
    "IdentificationError",
    "RegressionData",
    "Segment",
    "estimate_delay",
    "regression_data",
    "segments",
]

VELOCITY_SOURCES = ("position", "recorded")


class IdentificationError(ExcavatorError):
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

    y: np.ndarray = savgol_filter(x, n, order, deriv=deriv, delta=delta, axis=0, mode="interp")
    return y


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
