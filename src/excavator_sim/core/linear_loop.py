"""Linearised small-signal model of the offline closed loop (issue 10 item 3, the stability map).

:func:`excavator_sim.core.experiments.small_signal_growth` measures the online loop's growth
rate by simulating 6 s of the nonlinear chain (~1-3 s of CPU). This module gives the same
number from the eigenvalues of the loop linearised at a pose, in about a millisecond, so the
growth rate can be mapped over whole parameter grids (:mod:`excavator_sim.core.stability_map`).

What is linearised (around rest at the pose, the equilibrium the probe starts from):

- **plant** (continuous, per joint, joint-space equivalent; ``config/plant.yaml``): the valve
  (the plant's first-order spool, or a :class:`~excavator_sim.core.valves.ValveVariant` first
  or second order), the oil column ``dtau_h/dt = k_h (k_q x_s - omega_a)``, the actuator
  ``I_a domega_a/dt = tau_h - b omega_a - tau_s`` with viscous friction ``b`` (the probe's
  plant is viscous), the spring ``tau_s = K (theta_a - q) + D (omega_a - q_dot)`` and the
  links ``M(q0) dq_ddot + G(q0) dq = tau_s`` (``G`` the gravity gradient; the velocity terms
  vanish at rest). Discretised exactly (matrix exponential) over each sensor period with the
  valve command held, and a transport delay ``L`` handled exactly by splitting the period
  where the delayed command changes (no Padé approximation is needed in discrete time);
- **hardware interface** (:class:`excavator_control.core.hardware.HardwareCore`, the same
  arithmetic): the second-order tracking filter with its first-order-hold sub-steps, or the
  two :class:`~excavator_control.core.hardware.FlowObserver` with their steady-state Kalman
  gains and their own valve model and command buffer; the inner torque loop
  ``u = (v_ff + k_t (tau_d - tau_h)) / k_q`` at the sensor rate;
- **controller** (:class:`excavator_control.core.controller.ControllerCore`): the OSC law's
  Jacobians with respect to the measured angles and velocities at the pose, taken by central
  differences of the law itself (so ``b̂ q̇``, ``M̂ J^-1 (k_p e + k_d ė)``, ``ĝ(q)``,
  whatever the mode computes), at the control rate (200 Hz on 500 Hz sensing: the pattern
  repeats every 5 sensor periods) with the torque command held in between.

The loop is periodic with period ``N T`` (``N`` sensor periods); the eigenvalues ``lambda`` of
its monodromy matrix give the growth rates ``ln|lambda| / (N T)``. What is left out: encoder
quantisation and pressure noise (the probe makes them negligible too), the spool's rate limit
and saturation, the relief valve, the tip-pose dependence of ``M`` over the 2 mm probe, the
transparent plant spool behind a valve variant (16 us).

``friction_velocity="actuator"`` / ``"actuator_measured"`` are design options that do not
exist in the chain: the controller's friction term evaluated on the actuator velocity the
feedforward observer estimates / on the true actuator velocity sampled like the encoders (an
ideal piston-velocity sensor), the task-space PD still on the published (link) velocity
(docs/model.md, "The stability map and the design search").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.linalg import expm

from excavator_control.core.arm import ArmModel
from excavator_control.core.controller import ControllerCore
from excavator_control.core.hardware import FlowObserver, HardwareParams
from excavator_control.core.model import compliance_gains

from .valves import ValveVariant

if TYPE_CHECKING:
    from .experiments import Setup

__all__ = ["LinearResult", "linear_growth", "linearise_loop", "FRICTION_VELOCITIES"]

FRICTION_VELOCITIES = ("published", "actuator", "actuator_measured")


@dataclass(frozen=True)
class LinearResult:
    """Eigen-analysis of the linearised loop.

    Attributes:
        growth_per_s: largest growth rate ``ln|lambda| / (N T)`` over all modes, 1/s (> 0
            grows); the number :func:`~excavator_sim.core.experiments.small_signal_growth`
            estimates from the nonlinear run.
        frequency_hz: that mode's frequency, Hz (``angle(lambda) / (2 pi N T)``; modes above
            ``1 / (2 N T)`` alias).
        rates_per_s: every mode's growth rate, descending, 1/s.
        period_s: the loop's period ``N T``, s.
        n_states: size of the lifted state.
    """

    growth_per_s: float
    frequency_hz: float
    rates_per_s: np.ndarray
    period_s: float
    n_states: int


_KALMAN_CACHE: dict[tuple[Any, ...], tuple[np.ndarray, np.ndarray]] = {}


def _steady_kalman(
    R: np.ndarray, q: np.ndarray, dt: float, n: int = 20000
) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state gains (K1, K2) of :class:`FlowObserver`'s covariance recursion, (3,) each."""
    key = (tuple(R), tuple(q), dt)
    if key in _KALMAN_CACHE:
        return _KALMAN_CACHE[key]
    P11, P12, P22 = R.copy(), np.zeros(3), np.full(3, 0.01)
    K1 = K2 = np.zeros(3)
    for _ in range(n):
        p11 = P11 + 2 * dt * P12 + dt * dt * P22 + q * dt**3 / 3.0
        p12 = P12 + dt * P22 + q * dt * dt / 2.0
        p22 = P22 + q * dt
        S = p11 + R
        k1, k2 = p11 / S, p12 / S
        P11, P12, P22 = (1 - k1) * p11, (1 - k1) * p12, p22 - k2 * p12
        if np.allclose(k1, K1, rtol=1e-12, atol=0) and np.allclose(k2, K2, rtol=1e-12, atol=0):
            break
        K1, K2 = k1, k2
    _KALMAN_CACHE[key] = (K1, K2)
    return K1, K2


def _controller_jacobians(
    setup: Setup, q0: np.ndarray, mode: str, friction_scale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dtau/dq, dtau/dqd, b̂) of the controller's law at rest at ``q0``, x_d = tip(q0)."""
    model = setup.model.with_(friction_scale=setup.model.friction_scale * friction_scale)
    ctrl = ControllerCore(
        setup.model_arm,
        model,
        setup.live_gains,
        np.asarray(setup.model_arm.joint_effort_limit_nm) * 1e6,  # no saturation here
    )
    law = ctrl.law
    x_d = ctrl.arm_model.tip_pose(q0)
    z = np.zeros(3)

    def tau(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return law.compute(mode, q, qd, x_d, z, z, np.zeros(3)).effort

    hq, hv = 1e-6, 1e-5
    Jq = np.zeros((3, 3))
    Jv = np.zeros((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = hq
        Jq[:, i] = (tau(q0 + d, z) - tau(q0 - d, z)) / (2 * hq)
        d[i] = hv
        Jv[:, i] = (tau(q0, d) - tau(q0, -d)) / (2 * hv)
    b_hat = np.asarray(model.b, dtype=float) if mode == "online" else np.zeros(3)
    return Jq, Jv, b_hat


def linearise_loop(
    setup: Setup,
    pose: tuple[float, float, float],
    friction_scale: float = 1.0,
    mode: str = "online",
    friction_velocity: str = "published",
) -> LinearResult:
    """Eigen-analysis of the closed loop of ``setup`` linearised at ``pose`` (x m, y m, theta
    deg), with the model's friction scaled by ``friction_scale`` (see the module docstring).

    ``mode``: ``online`` (model compensation from measured state), ``none`` or ``cached`` (the
    PD alone: a cache is open loop and does not enter the small-signal dynamics).
    ``friction_velocity``: ``published`` (the chain as it is), ``actuator`` (design option:
    the friction term on the feedforward observer's velocity; needs ``flow_observer``) or
    ``actuator_measured`` (on the true actuator velocity at the sample).
    """
    if mode not in ("online", "none", "cached", "hold"):
        raise ValueError(f"mode: one of online, none, cached, hold; got {mode!r}")
    if friction_velocity not in FRICTION_VELOCITIES:
        raise ValueError(
            f"friction_velocity: one of {list(FRICTION_VELOCITIES)}, got {friction_velocity!r}"
        )
    hw: HardwareParams = setup.hardware
    if friction_velocity == "actuator" and not hw.flow_observer:
        raise ValueError("friction_velocity='actuator' needs hardware.flow_observer = True")
    p = setup.plant
    if not p.compliance.enabled:
        raise ValueError("linearise_loop: the plant's compliance must be enabled")
    plant_arm = ArmModel(setup.plant_arm)
    x, y, th = pose
    q0 = np.asarray(setup.kinematics().ik(np.array([x, y, math.radians(th)])), dtype=float)
    # --- plant, continuous ------------------------------------------------------------
    K, D = compliance_gains(p.compliance, plant_arm)
    M = plant_arm.mass_matrix(q0)
    G = np.zeros((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = 1e-6
        G[:, i] = (plant_arm.gravity(q0 + d) - plant_arm.gravity(q0 - d)) / 2e-6
    Minv = np.linalg.inv(M)
    Ia = np.asarray(p.actuator_inertia_kgm2, dtype=float)
    b = np.asarray(p.friction.viscous_nm_s_rad, dtype=float)
    kq = np.asarray(p.valve.flow_gain_rad_s, dtype=float)
    kh = np.asarray(p.hydraulics.oil_stiffness_nm_rad, dtype=float)
    v = setup.valve
    if v is not None and not isinstance(v, ValveVariant):
        raise TypeError(f"setup.valve: a ValveVariant or None, got {type(v).__name__}")
    if v is None:
        vmodel, vbw, vz, lat = "first_order", np.asarray(p.valve.bandwidth_hz, float), 0.7, 0.0
    else:
        vmodel, vbw, vz, lat = v.model, np.full(3, v.bandwidth_hz), v.damping_ratio, v.latency_s
    nv = 1 if vmodel == "first_order" else 2
    idx = 0
    iv, ith, ita, iom = [], [], [], []
    for _ in range(3):
        iv.append(list(range(idx, idx + nv)))
        idx += nv
        ith.append(idx)
        ita.append(idx + 1)
        iom.append(idx + 2)
        idx += 3
    iq = list(range(idx, idx + 3))
    iqd = list(range(idx + 3, idx + 6))
    npl = idx + 6
    A = np.zeros((npl, npl))
    B = np.zeros((npl, 3))
    for j in range(3):
        w = 2 * math.pi * vbw[j]
        xs = iv[j][0]
        if nv == 1:
            A[xs, xs] = -w
            B[xs, j] = w
        else:
            xr = iv[j][1]
            A[xs, xr] = 1.0
            A[xr, xs] = -w * w
            A[xr, xr] = -2 * vz * w
            B[xr, j] = w * w
        A[ith[j], xs] = kh[j] * kq[j]
        A[ith[j], iom[j]] = -kh[j]
        A[ita[j], iom[j]] = 1.0
        # actuator: (tau_h - b om - K (ta - q) - D (om - qd)) / Ia
        A[iom[j], ith[j]] = 1 / Ia[j]
        A[iom[j], iom[j]] = -(b[j] + D[j]) / Ia[j]
        A[iom[j], ita[j]] = -K[j] / Ia[j]
        A[iom[j], iq[j]] = K[j] / Ia[j]
        A[iom[j], iqd[j]] = D[j] / Ia[j]
        A[iq[j], iqd[j]] = 1.0
    # links: Minv (tau_s - G q)
    Ts_row = np.zeros((3, npl))
    for j in range(3):
        Ts_row[j, ita[j]] = K[j]
        Ts_row[j, iq[j]] = -K[j]
        Ts_row[j, iom[j]] = D[j]
        Ts_row[j, iqd[j]] = -D[j]
    Gq = np.zeros((3, npl))
    Gq[:, iq] = G
    A[iqd, :] = Minv @ (Ts_row - Gq)
    T = 1.0 / setup.sensor_rate_hz
    h = p.step_s
    m_lat = int(math.floor(lat / T + 1e-9))
    r = lat - m_lat * T
    r = math.ceil(r / h - 1e-9) * h if r > 1e-12 else 0.0
    if r >= T - 1e-12:
        m_lat, r = m_lat + 1, 0.0

    def disc(tau: float) -> tuple[np.ndarray, np.ndarray]:
        Mx = np.zeros((npl + 3, npl + 3))
        Mx[:npl, :npl] = A * tau
        Mx[:npl, npl:] = B * tau
        E = expm(Mx)
        return E[:npl, :npl], E[:npl, npl:]

    seg = [(T - r, m_lat)] if r == 0.0 else [(r, m_lat + 1), (T - r, m_lat)]
    segs = [(disc(tau_s), back) for tau_s, back in seg]
    # --- hardware interface ------------------------------------------------------------
    kt = np.asarray(hw.torque_loop_gain_rad_s_per_nm, dtype=float)
    kq_hi = np.asarray(hw.flow_gain_rad_s, dtype=float)
    obs: list[dict[str, Any]] = []
    if hw.flow_observer:
        for bw in (hw.observer_bandwidth_hz, hw.feedforward_observer_bandwidth_hz):
            fo = FlowObserver(hw, bw)
            K1, K2 = _steady_kalman(fo.R, fo.q, T)
            lat_o = float(hw.valve_latency_s)
            mo = int(math.floor(lat_o / T + 1e-9))
            ro = lat_o - mo * T
            back = 1 + mo + (1 if ro > 1e-9 else 0)
            obs.append(
                dict(
                    K1=K1,
                    K2=K2,
                    Tv=1.0 / (2 * math.pi * np.asarray(hw.valve_bandwidth_hz)),
                    back=back,
                )
            )
        n_est = 4 * 3 * 2
    else:
        n_est = 3 * 3
    nbuf = max([1 + m_lat + 1] + [o["back"] for o in obs])
    # lifted state: plant | estimator | tau_d | buffer u_{k-1} ... u_{k-nbuf}
    ie = npl
    itd = ie + n_est
    ib = itd + 3
    n = ib + 3 * nbuf
    Jq, Jv, b_hat = _controller_jacobians(setup, q0, mode, friction_scale)
    Jv_pd = Jv - np.diag(b_hat)
    # schedule: control steps within the block
    N = 1
    while (
        abs(
            N * setup.control_rate_hz / setup.sensor_rate_hz
            - round(N * setup.control_rate_hz / setup.sensor_rate_hz)
        )
        > 1e-9
    ):
        N += 1
        if N > 100:
            raise ValueError("control and sensor rates have no common period <= 100 samples")
    ctrl_at = []
    nxt = 0.0
    for k in range(N):
        t = k * T
        if t >= nxt - 1e-9:
            ctrl_at.append(k)
            nxt += 1.0 / setup.control_rate_hz
    S = np.eye(n)
    # u_{k-i}, i >= 1
    ubuf: Callable[[int], np.ndarray] = lambda i: S[ib + 3 * (i - 1) : ib + 3 * i]  # noqa: E731
    for k in range(N):
        yq = S[iq]
        ytau = S[ith]
        new = S.copy()
        if hw.flow_observer:
            vel = []
            for o_i, o in enumerate(obs):
                base = ie + 12 * o_i
                s_, be, xm, tp = (S[base + 3 * c : base + 3 * c + 3] for c in range(4))
                u_o = ubuf(o["back"])
                a = np.exp(-T / o["Tv"])[:, None]
                cmx = (o["Tv"] / T)[:, None] * (1 - a)
                mean_xs = u_o + (xm - u_o) * cmx
                xm_n = u_o + (xm - u_o) * a
                dp = kq_hi[:, None] * mean_xs * T - (ytau - tp) / kh_hi(hw)[:, None]
                pred = s_ + dp + T * be
                nu = yq - pred
                s_n = pred + o["K1"][:, None] * nu
                be_n = be + o["K2"][:, None] * nu
                vel.append(dp / T + be_n)
                for c, val in enumerate((s_n, be_n, xm_n, ytau)):
                    new[base + 3 * c : base + 3 * c + 3] = val
            v_pub, v_ff = vel
        else:
            xf, vf, qp = (S[ie + 3 * c : ie + 3 * c + 3] for c in range(3))
            w, zf = 2 * math.pi * hw.velocity_filter_hz, hw.velocity_filter_damping
            nsub = max(1, int(math.ceil(T * w / 0.2)))
            hh = T / nsub
            for i in range(nsub):
                qi = qp + (i + 1) / nsub * (yq - qp)
                vf = (vf + hh * w * w * (qi - xf)) / (1.0 + 2.0 * zf * w * hh)
                xf = xf + hh * vf
            new[ie : ie + 3], new[ie + 3 : ie + 6], new[ie + 6 : ie + 9] = xf, vf, yq
            v_pub = v_ff = vf
        if k in ctrl_at:
            if friction_velocity == "actuator":
                v_fric = v_ff
            elif friction_velocity == "actuator_measured":
                v_fric = S[iom]
            else:
                v_fric = v_pub
            td = Jq @ yq + Jv_pd @ v_pub + b_hat[:, None] * v_fric
            new[itd : itd + 3] = td
        else:
            td = S[itd : itd + 3]
        u_k = (v_ff + kt[:, None] * (td - ytau)) / kq_hi[:, None]
        # plant over the period, the (delayed) command per segment
        xp = S[:npl]
        for (Ad, Bd), back in segs:
            u_seg = u_k if back == 0 else ubuf(back)
            xp = Ad @ xp + Bd @ u_seg
        new[:npl] = xp
        # shift the buffer
        for i in range(nbuf, 1, -1):
            new[ib + 3 * (i - 1) : ib + 3 * i] = S[ib + 3 * (i - 2) : ib + 3 * (i - 1)]
        new[ib : ib + 3] = u_k
        S = new
    lam = np.linalg.eigvals(S)
    mag = np.maximum(np.abs(lam), 1e-300)
    rates = np.log(mag) / (N * T)
    i = int(np.argmax(rates))
    order = np.sort(rates)[::-1]
    return LinearResult(
        float(rates[i]),
        float(abs(np.angle(lam[i])) / (2 * math.pi * N * T)),
        order,
        N * T,
        n,
    )


def kh_hi(hw: HardwareParams) -> np.ndarray:
    """The hardware interface's declared oil stiffness, N m/rad (3,)."""
    return np.asarray(hw.oil_stiffness_nm_rad, dtype=float)


def linear_growth(
    setup: Setup,
    pose: tuple[float, float, float],
    friction_scale: float = 1.0,
    mode: str = "online",
    **kw: str,
) -> float:
    """Growth rate (1/s) of the linearised loop (:func:`linearise_loop`)."""
    return linearise_loop(setup, pose, friction_scale, mode, **kw).growth_per_s
