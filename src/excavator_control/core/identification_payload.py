"""Identification of the bucket payload (mass and centre of mass) and of a mass scale.

A point mass in the bucket link's frame fitted from the same regression as the friction
(:mod:`.identification_data`); used by :func:`excavator_control.core.identification.identify`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .arm import ArmModel, ArmParams, with_payload
from .identification_data import IdentConfig, RegressionData, Segment, regression_data
from .model import ModelParams

__all__ = ["PayloadFit", "fit_payload"]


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
        (float(mp.payload_com_m[0]), float(mp.payload_com_m[1])),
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
