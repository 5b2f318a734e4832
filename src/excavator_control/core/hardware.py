"""Core of ``hardware_interface``: sensor decoding, velocity estimate, inner torque loop,
limits and the watchdog. ROS-free; the node only converts messages and calls this.

Data flow per sensor sample (default 500 Hz):

1. :meth:`HardwareCore.update_sensors`: encoder counts -> joint angles (calibration offsets
   and signs), a second-order tracking filter -> joint velocities, chamber pressures ->
   actuator torques ``tau_h = (p_a A_cap - p_b A_rod) r``.
2. :meth:`HardwareCore.set_command`: a joint torque command, validated (finite, right size,
   known joints, magnitude below ``reject_effort_nm``) or rejected with a reason.
3. :meth:`HardwareCore.compute_spool`: inner torque loop on the measured pressures (paper
   footnote 1), ``u = (qd + k_t (tau_d - tau_h)) / k_q``, then soft joint limits (never push
   further past a limit), spool rate limit and saturation. Neutral (0) while no command has
   arrived yet, on a command older than ``watchdog_timeout_s`` (a hold: a fresh command
   resumes), on stale sensors, and from a latched fault (a command older than
   ``watchdog_latch_s``, or the loop monitor's) until :meth:`reset`.
"""

from __future__ import annotations

import array
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from .config import check_joint_vector as _v3
from .errors import ExcavatorError
from .safety import SafetyParams
from .shapes import floats as _floats

if TYPE_CHECKING:
    from .shapes import Floats

__all__ = [
    "HardwareParams",
    "HardwareCore",
    "CommandRejected",
    "JointEstimate",
    "FlowObserver",
]

Vec3 = tuple[float, float, float]


class CommandRejected(ExcavatorError):
    """A torque command was refused; ``str()`` is the logged reason (a run-time rejection of
    one message: the node logs it and goes on; it never reaches ``run_node``)."""


@dataclass(frozen=True)
class HardwareParams:
    """``hardware_interface`` parameters (``config/hardware_interface.yaml``).

    Attributes:
        joint_names: joints in the order of every array.
        encoder_counts_per_rad / encoder_offset_counts / encoder_sign: calibration,
            ``q = sign * (counts - offset) / counts_per_rad``.
        cap_area_m2 / rod_area_m2 / moment_arm_m: cylinder geometry for pressures -> torque.
        flow_gain_rad_s: valve model k_q, joint speed per unit spool, rad/s.
        torque_loop_gain_rad_s_per_nm: k_t of the inner torque loop, (rad/s)/(N m).
        flow_observer: False: the encoders alone through a 2nd-order tracking filter (its
            velocity is published and is the flow feedforward); True: two
            :class:`FlowObserver` (one published, one the flow feedforward).
        velocity_filter_hz: bandwidth of the tracking filter, Hz.
        velocity_filter_damping: its damping ratio.
        oil_stiffness_nm_rad: k_h of each oil column, N m/rad (``dtau_h/dt = k_h (k_q x_s -
            omega_a)``); flow observer only.
        valve_bandwidth_hz: declared first-order bandwidth of each servo valve, Hz (the
            observer's model of the spool, ``x_s`` from the commanded ``u``).
        valve_latency_s: declared delay between this core's output and the valve, s.
        observer_bandwidth_hz: crossover of the flow observer whose velocity is published
            (``estimate.velocity``, the controller's joint velocity), Hz: below it the velocity
            follows the (link) encoders, above it the flow balance of the valve and the oil
            column (the actuator). Above the compliance modes, so the controller sees the link.
        feedforward_observer_bandwidth_hz: crossover of a second flow observer whose velocity
            is the inner loop's flow feedforward, Hz. Below the compliance modes: the
            feedforward is the ACTUATOR's velocity there (the link's swing on its spring is
            not fed forward as flow, which would pump the mode; docs/model.md).
        pressure_noise_std_pa: declared noise of each chamber pressure transducer, Pa (the
            observer's measurement noise besides the encoder quantisation).
        spool_limit: |u| <= spool_limit (<= 1).
        spool_rate_limit_per_s: max |du/dt| of the spool command, 1/s.
        joint_lower_deg / joint_upper_deg: hard joint limits, deg.
        soft_limit_margin_deg: inside the hard limits, commands pushing outward are zeroed.
        effort_limit_nm: torque commands are saturated to this (counted, reported).
        reject_effort_nm: torque commands beyond this are nonsense and rejected.
        watchdog_timeout_s: no valid command for this long -> spools neutral (a *hold*,
            counted): the inner loop stops acting on a torque command this old; a fresh
            command resumes it (the spool ramps from neutral at the rate limit).
        watchdog_latch_s: no valid command for this long (>= watchdog_timeout_s) -> a latched
            fault, neutral until :meth:`reset` (the controller is gone, not just late).
        watchdog_arm_s: commands must flow this long (no gap > watchdog_latch_s) before the
            spools move and the watchdog can latch; until then neutral (0 = the first command).
        sensor_timeout_s: no sensor reading for this long -> neutral, sensor fault reported.
    """

    joint_names: tuple[str, str, str] = ("boom", "arm", "bucket")
    encoder_counts_per_rad: Vec3 = (572.96, 572.96, 572.96)
    encoder_offset_counts: tuple[int, int, int] = (0, 0, 0)
    encoder_sign: tuple[int, int, int] = (1, 1, 1)
    cap_area_m2: Vec3 = (2.827e-3, 2.376e-3, 1.963e-3)
    rod_area_m2: Vec3 = (1.865e-3, 1.414e-3, 1.257e-3)
    moment_arm_m: Vec3 = (0.21, 0.19, 0.09)
    flow_gain_rad_s: Vec3 = (1.4, 1.85, 4.7)
    torque_loop_gain_rad_s_per_nm: Vec3 = (5.236e-4, 9.817e-4, 4.488e-3)
    flow_observer: bool = False
    velocity_filter_hz: float = 80.0
    velocity_filter_damping: float = 0.8
    oil_stiffness_nm_rad: Vec3 = (1.2e6, 6.4e5, 1.4e5)
    valve_bandwidth_hz: Vec3 = (45.0, 45.0, 45.0)
    valve_latency_s: float = 0.0
    observer_bandwidth_hz: Vec3 = (10.0, 10.0, 10.0)
    feedforward_observer_bandwidth_hz: Vec3 = (2.0, 2.0, 2.0)
    pressure_noise_std_pa: float = 2.0e4
    spool_limit: float = 1.0
    spool_rate_limit_per_s: float = 200.0
    joint_lower_deg: Vec3 = (-27.1, -148.1, -164.2)
    joint_upper_deg: Vec3 = (62.6, -29.2, 44.9)
    soft_limit_margin_deg: float = 1.0
    effort_limit_nm: Vec3 = (10690.0, 8130.0, 3180.0)
    reject_effort_nm: float = 1.0e5
    watchdog_timeout_s: float = 0.020
    watchdog_latch_s: float = 0.100
    watchdog_arm_s: float = 0.0
    sensor_timeout_s: float = 0.050

    def __post_init__(self) -> None:
        if len(self.joint_names) != 3 or len(set(self.joint_names)) != 3:
            raise ValueError(f"joint_names: need 3 distinct names, got {list(self.joint_names)}")
        for n in (
            "encoder_counts_per_rad",
            "cap_area_m2",
            "rod_area_m2",
            "moment_arm_m",
            "flow_gain_rad_s",
            "torque_loop_gain_rad_s_per_nm",
            "effort_limit_nm",
            "oil_stiffness_nm_rad",
            "valve_bandwidth_hz",
            "observer_bandwidth_hz",
            "feedforward_observer_bandwidth_hz",
        ):
            _v3(n, getattr(self, n), positive=True)
        _v3("encoder_offset_counts", self.encoder_offset_counts)
        if any(s not in (-1, 1) for s in self.encoder_sign):
            raise ValueError(f"encoder_sign: each must be 1 or -1, got {list(self.encoder_sign)}")
        for lo, hi in zip(self.joint_lower_deg, self.joint_upper_deg, strict=True):
            if not lo < hi:
                raise ValueError(
                    f"joint limits: lower {list(self.joint_lower_deg)} must be < upper "
                    f"{list(self.joint_upper_deg)}"
                )
        checks = {
            "valve_latency_s": 0 <= self.valve_latency_s <= 0.1,
            "pressure_noise_std_pa": self.pressure_noise_std_pa >= 0,
            "velocity_filter_hz": self.velocity_filter_hz > 0,
            "velocity_filter_damping": self.velocity_filter_damping > 0,
            "spool_limit": 0 < self.spool_limit <= 1.0,
            "spool_rate_limit_per_s": self.spool_rate_limit_per_s > 0,
            "soft_limit_margin_deg": self.soft_limit_margin_deg >= 0,
            "reject_effort_nm": self.reject_effort_nm > 0,
            "watchdog_timeout_s": self.watchdog_timeout_s > 0,
            "watchdog_arm_s": self.watchdog_arm_s >= 0,
            "sensor_timeout_s": self.sensor_timeout_s > 0,
        }
        for k, ok in checks.items():
            if not ok:
                raise ValueError(f"{k}: out of range ({getattr(self, k)})")
        if not self.watchdog_latch_s >= self.watchdog_timeout_s:
            raise ValueError(f"watchdog_latch_s: out of range ({self.watchdog_latch_s}; must be "
                             f">= watchdog_timeout_s {self.watchdog_timeout_s})")


class JointEstimate:
    """Decoded joint state at time ``t`` (s): angles rad, velocities rad/s, torques N m (3,).

    Kept as Python floats (``pos``, ``vel``, ``eff``: the per-reading path of the hardware
    interface works on them); ``position``, ``velocity`` and ``effort`` are numpy copies."""

    __slots__ = ("t", "pos", "vel", "eff")

    def __init__(self, t: float, position: Floats, velocity: Floats, effort: Floats) -> None:
        self.t = t
        # (lists are taken as they are: the core hands over new lists of floats)
        self.pos = position if type(position) is list else _floats(position)
        self.vel = velocity if type(velocity) is list else _floats(velocity)
        self.eff = effort if type(effort) is list else _floats(effort)

    @property
    def position(self) -> NDArray[np.float64]:
        return np.array(self.pos)

    @property
    def velocity(self) -> NDArray[np.float64]:
        return np.array(self.vel)

    @property
    def effort(self) -> NDArray[np.float64]:
        return np.array(self.eff)

    def __repr__(self) -> str:
        return f"JointEstimate(t={self.t}, position={self.pos}, velocity={self.vel}, " \
            f"effort={self.eff})"


class FlowObserver:
    """Per-joint velocity observer that fuses the encoders with the flow balance of the valve.

    The oil column gives ``omega_a = k_q x_s - (dtau_h/dt) / k_h``: the actuator velocity from
    the spool position (modelled from the commands this core sent: first order at
    ``valve_bandwidth_hz`` after ``valve_latency_s``) and the measured pressure torque. Its
    integral, the *flow position* ``p(t) = k_q int x_s dt - tau_h / k_h``, moves with the piston
    but drifts (flow-gain error, leakage, the relief valve, spring deflection between piston and
    link). A two-state Kalman filter per joint estimates that drift: state ``gamma = q - p``
    (rad) and its rate ``beta`` (rad/s, a random walk), measured through the encoder angle
    ``q_enc - p = gamma + n`` with ``n`` the quantisation (variance ``Delta^2 / 12``,
    ``Delta = 1 / counts_per_rad``) plus the pressure noise over ``k_h``. The velocity is
    ``dp/dt + beta``: the encoders' below ``observer_bandwidth_hz``, the flow balance's above.

    The random walk's intensity is chosen so the steady-state filter has the declared
    bandwidth: for a constant-velocity Kalman filter with measurement variance ``R`` per
    sample of period ``dt`` and process noise (rate of ``beta``) of spectral density ``q``, the
    closed-loop poles have ``omega_n = (q / (R dt))^(1/4)`` and damping 0.71; so
    ``q = omega_o^4 R dt``. Arrays (3,); no ROS.
    """

    def __init__(
        self, p: HardwareParams, bandwidth_hz: Vec3 | None = None, nominal_dt_s: float = 2.0e-3
    ) -> None:
        self._kq = np.asarray(p.flow_gain_rad_s, dtype=float)
        self._kh = np.asarray(p.oil_stiffness_nm_rad, dtype=float)
        self._Tv = 1.0 / (2.0 * math.pi * np.asarray(p.valve_bandwidth_hz, dtype=float))
        self._lat = float(p.valve_latency_s)
        A, B, r = (np.asarray(x, dtype=float)
                   for x in (p.cap_area_m2, p.rod_area_m2, p.moment_arm_m))
        sig_tau = p.pressure_noise_std_pa * r * np.hypot(A, B)
        delta = 1.0 / np.asarray(p.encoder_counts_per_rad, dtype=float)
        #: measurement variance per sample, rad^2
        self.R = delta**2 / 12.0 + (sig_tau / self._kh) ** 2
        bw = p.observer_bandwidth_hz if bandwidth_hz is None else bandwidth_hz
        w_o = 2.0 * math.pi * np.asarray(bw, dtype=float)
        #: spectral density of beta's random walk, (rad/s)^2 / s
        self.q = w_o**4 * self.R * nominal_dt_s
        self._cmds: list[tuple[float, NDArray[np.float64]]] = []
        self.initialised = False

    def reset(self, t: float, q: np.ndarray, tau_h: np.ndarray) -> None:
        """Start at rest at the measured angle ``q`` (rad) and torque ``tau_h`` (N m)."""
        self.t = t
        self.xs = np.zeros(3)
        self.p = -tau_h / self._kh
        self.tau = tau_h.copy()
        self.gamma = q - self.p
        self.beta = np.zeros(3)
        self.P11 = self.R.copy()
        self.P12 = np.zeros(3)
        self.P22 = np.full(3, 0.01)  # (0.1 rad/s)^2: at rest, give or take
        self.velocity = np.zeros(3)
        self.flow_velocity = np.zeros(3)
        self.initialised = True

    def note_command(self, t: float, u: np.ndarray) -> None:
        """The spool command (normalised, (3,)) this core sent at ``t`` (s)."""
        self._cmds.append((t, np.asarray(u, dtype=float).copy()))
        if len(self._cmds) > 64:
            del self._cmds[:-64]

    def _command_at(self, t: float) -> np.ndarray:
        """The command in effect at the valve at ``t``: the last one sent before ``t - latency``."""
        for tc, u in reversed(self._cmds):
            if tc <= t - self._lat + 1e-9:
                return u
        return np.zeros(3)

    def update(self, t: float, q: np.ndarray, tau_h: np.ndarray) -> np.ndarray:
        """One sample (angle rad, torque N m) at ``t`` (s, after the previous one); returns the
        velocity estimate (rad/s, (3,))."""
        if not self.initialised:
            self.reset(t, q, tau_h)
            return self.velocity.copy()
        dt = t - self.t
        if dt > 0.02:  # a gap: the flow model has lost track, restart at rest-like state
            self.reset(t, q, tau_h)
            return self.velocity.copy()
        u = self._command_at(self.t)
        # valve model over the interval: exact first order, mean spool for the flow
        a = np.exp(-dt / self._Tv)
        mean_xs = u + (self.xs - u) * (self._Tv / dt) * (1.0 - a)
        self.xs = u + (self.xs - u) * a
        dp = self._kq * mean_xs * dt - (tau_h - self.tau) / self._kh
        self.p = self.p + dp
        self.tau = tau_h.copy()
        # Kalman predict (constant velocity of gamma, white rate of beta)
        g = self.gamma + dt * self.beta
        qn = self.q
        P11 = self.P11 + 2 * dt * self.P12 + dt * dt * self.P22 + qn * dt**3 / 3.0
        P12 = self.P12 + dt * self.P22 + qn * dt * dt / 2.0
        P22 = self.P22 + qn * dt
        # update with the encoder
        nu = (q - self.p) - g
        S = P11 + self.R
        K1, K2 = P11 / S, P12 / S
        self.gamma = g + K1 * nu
        self.beta = self.beta + K2 * nu
        self.P11 = (1 - K1) * P11
        self.P12 = (1 - K1) * P12
        self.P22 = P22 - K2 * P12
        self.t = t
        self.flow_velocity = dp / dt
        self.velocity = self.flow_velocity + self.beta
        return self.velocity.copy()


class HardwareCore:
    """State machine of the hardware interface (see module docstring)."""

    FAULT_NONE = ""

    def __init__(self, p: HardwareParams, safety: SafetyParams | None = None) -> None:
        """``safety``: the limits of the speed governor (``joint_velocity_limit_rad_s``,
        ``speed_governor_fraction``); None = :class:`SafetyParams`' defaults (= the shipped
        config/hardware_interface.yaml)."""
        self.p = p
        sp = safety if safety is not None else SafetyParams()
        #: speed governor: (start, limit) per joint as Python floats, rad/s; None = off
        f = sp.speed_governor_fraction
        self._gov: list[tuple[float, float]] | None = None if f >= 1.0 else [
            (f * v, v) for v in map(float, sp.joint_velocity_limit_rad_s)]
        self.names = list(p.joint_names)
        self._names_t = tuple(self.names)
        self._cpr = np.asarray(p.encoder_counts_per_rad, dtype=float)
        self._off = np.asarray(p.encoder_offset_counts, dtype=float)
        self._sign = np.asarray(p.encoder_sign, dtype=float)
        self._A = np.asarray(p.cap_area_m2)
        self._B = np.asarray(p.rod_area_m2)
        self._r = np.asarray(p.moment_arm_m)
        self._kq = np.asarray(p.flow_gain_rad_s)
        self._kt = np.asarray(p.torque_loop_gain_rad_s_per_nm)
        self._lo = np.radians(p.joint_lower_deg) + math.radians(p.soft_limit_margin_deg)
        self._hi = np.radians(p.joint_upper_deg) - math.radians(p.soft_limit_margin_deg)
        self._emax = np.asarray(p.effort_limit_nm)
        self._emax_l = [float(e) for e in p.effort_limit_nm]
        # the same as Python floats for the per-sample paths
        self._kt_l, self._kq_l = self._kt.tolist(), self._kq.tolist()
        self._cpr_l, self._off_l = self._cpr.tolist(), self._off.tolist()
        self._sign_l = self._sign.tolist()
        self._A_l, self._B_l, self._r_l = self._A.tolist(), self._B.tolist(), self._r.tolist()
        self._lo_l, self._hi_l = self._lo.tolist(), self._hi.tolist()
        self._orders: dict[tuple[str, ...], np.ndarray] = {}  # joint order -> index array
        self._w = 2.0 * math.pi * p.velocity_filter_hz
        self._z = p.velocity_filter_damping
        flow = p.flow_observer
        self._observer = FlowObserver(p) if flow else None
        self._ff_observer = FlowObserver(p, p.feedforward_observer_bandwidth_hz) if flow else None
        #: the inner loop's flow feedforward velocity, rad/s (3,)
        self.feedforward_velocity = np.zeros(3)
        # filter state (Python floats)
        self._xf: list[float] | None = None
        self._vf = [0.0, 0.0, 0.0]
        self.estimate: JointEstimate | None = None
        self._t_sensor: float | None = None
        # command state
        self._tau_d = [0.0, 0.0, 0.0]  # the accepted torque command, N m (Python floats)
        self._t_cmd: float | None = None
        self._t_stream = 0.0
        #: the watchdog is armed once commands have flowed for watchdog_arm_s without a gap
        #: longer than watchdog_latch_s; until then the output is neutral and a gap only
        #: restarts the count (start-up stalls do not latch a fault)
        self.armed = False
        #: the output is neutral on a command older than watchdog_timeout_s (a hold, not yet a
        #: fault): a fresh command ends it, watchdog_latch_s latches the fault
        self.holding = False
        #: the command's age at the first neutral output of the latest hold, s (None: none yet)
        self.hold_after_command_s: float | None = None
        self._u = [0.0, 0.0, 0.0]  # the last output (Python floats)
        self._t_u: float | None = None
        self.fault: str = self.FAULT_NONE
        self.counters = {
            "rejected": 0,
            "saturated": 0,
            "soft_limited": 0,
            "speed_governed": 0,
            "watchdog_holds": 0,
            "watchdog_trips": 0,
            "sensor_timeouts": 0,
        }
        self.last_reject_reason = ""

    # -- sensors -------------------------------------------------------------------------
    def decode(
        self, counts: np.ndarray, p_a: np.ndarray, p_b: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Counts -> angles (rad), pressures (Pa) -> torques (N m)."""
        q = self._sign * (np.asarray(counts, dtype=float) - self._off) / self._cpr
        tau = (np.asarray(p_a) * self._A - np.asarray(p_b) * self._B) * self._r
        return q, tau

    def decode_floats(
        self, counts: Sequence[int], p_a: Sequence[float], p_b: Sequence[float]
    ) -> tuple[list[float], list[float]]:
        """:meth:`decode` on Python floats (three values each, in our joint order): the same
        IEEE operations in the same order, so the same results bit for bit."""
        q = [s * (c - o) / k for s, c, o, k in zip(
            self._sign_l, counts, self._off_l, self._cpr_l, strict=True)]
        tau = [(a * ca - b * cb) * r for a, ca, b, cb, r in zip(
            p_a, self._A_l, p_b, self._B_l, self._r_l, strict=True)]
        return q, tau

    def update_sensors(
        self, t: float, counts: np.ndarray, p_a: np.ndarray, p_b: np.ndarray
    ) -> JointEstimate:
        """Take one sensor sample at time ``t`` (s). Raises ValueError on malformed input."""
        counts = np.asarray(counts)
        p_a = np.asarray(p_a, dtype=float)
        p_b = np.asarray(p_b, dtype=float)
        if counts.shape != (3,) or p_a.shape != (3,) or p_b.shape != (3,):
            raise ValueError(
                f"sensor reading: expected 3 values per field, got {counts.shape}, "
                f"{p_a.shape}, {p_b.shape}"
            )
        if not (np.all(np.isfinite(p_a)) and np.all(np.isfinite(p_b))):
            raise ValueError("sensor reading: non-finite pressure")
        q, tau = self.decode(counts, p_a, p_b)
        return self.update_decoded(t, q, tau)

    def update_decoded(self, t: float, q: Floats, tau: Floats) -> JointEstimate:
        """:meth:`update_sensors` after :meth:`decode` or :meth:`decode_floats` (the node
        decodes once for its plausibility checks): angles ``q`` (rad) and torques ``tau``
        (N m), finite, (3,), arrays or Python floats."""
        if self._t_sensor is not None and t - self._t_sensor <= 0:
            raise ValueError(
                f"sensor reading: time went backwards or repeated (dt = {t - self._t_sensor:.6f} s)"
            )
        ql = q if type(q) is list else _floats(q)
        obs, ff = self._observer, self._ff_observer
        if obs is not None and ff is not None:
            qa, ta = np.array(ql), np.asarray(tau, dtype=float)
            self._vf = obs.update(t, qa, ta).tolist()
            self.feedforward_velocity = ff.update(t, qa, ta)
            vf = list(self._vf)
        elif self._xf is None or self._t_sensor is None:
            self._xf = list(ql)
            self._vf = [0.0, 0.0, 0.0]
            vf = [0.0, 0.0, 0.0]
        else:
            vf = self._track(t - self._t_sensor, ql)
        self._t_sensor = t
        self.estimate = JointEstimate(t, ql, vf, tau)
        return self.estimate

    def _track(self, dt: float, qs: list[float]) -> list[float]:
        """One sample of the 2nd-order tracking filter (semi-implicit sub-steps):
        ``xf'' = w^2 (q - xf) - 2 z w xf'``; returns the new velocity (a new list).

        Written on Python floats, joint by joint: for three joints that is ~10x cheaper than
        numpy's per-call overhead and gives the same IEEE operations in the same order (the
        same results, bit for bit, as the former array form)."""
        dt = min(dt, 0.02)
        w, z = self._w, self._z
        n = max(1, int(math.ceil(dt * w / 0.2)))
        h = dt / n
        hww = h * w * w
        den = 1.0 + 2.0 * z * w * h
        # the new sample is interpolated linearly over the sub-steps (first-order hold);
        # holding it biased a ramp's velocity low (0.8 % at 30 Hz, 11 % at 100 Hz)
        q0s = self.estimate.pos if self.estimate is not None else qs
        assert self._xf is not None  # (set at the first reading, before any _track)
        xs = list(self._xf)
        vs = list(self._vf)
        fr = [(i + 1) / n for i in range(n)]
        for j in range(3):
            q0, dq, x, v = q0s[j], qs[j] - q0s[j], xs[j], vs[j]
            for f in fr:
                v = (v + hww * ((q0 + f * dq) - x)) / den
                x = x + h * v
            xs[j], vs[j] = x, v
        self._xf = xs
        self._vf = vs
        return list(vs)

    # -- commands ------------------------------------------------------------------------
    def order_of(self, names: list[str]) -> np.ndarray:
        """Index array mapping ``names`` onto our joint order; CommandRejected if they differ."""
        key = tuple(names)
        idx = self._orders.get(key)
        if idx is None:
            if len(names) != 3 or sorted(names) != sorted(self.names):
                unknown = [n for n in names if n not in self.names]
                raise CommandRejected(
                    f"joint names {list(names)} do not match {self.names}"
                    + (f" (unknown: {unknown})" if unknown else "")
                )
            idx = np.array([names.index(n) for n in self.names])
            if len(self._orders) < 16:
                self._orders[key] = idx
        return idx

    def set_command(self, t: float, names: Sequence[str], effort: Floats) -> None:
        """Accept a torque command (N m, in the order of ``names``) at time ``t``; raises
        CommandRejected (counted). ``effort``: a list, an ``array.array`` (a message's field)
        or an array."""
        try:
            tp = type(effort)
            if tp is tuple or tp is list:  # (a tuple: the raw wire's fields)
                vals = list(map(float, effort))
            elif isinstance(effort, array.array):
                vals = effort.tolist()
            else:
                arr = np.asarray(effort, dtype=float)
                if arr.shape != (len(names),):
                    raise CommandRejected(
                        f"effort has {arr.size} values for {len(names)} joint names"
                    )
                vals = arr.tolist()
            if len(vals) != len(names):
                raise CommandRejected(
                    f"effort has {len(vals)} values for {len(names)} joint names"
                )
            if tuple(names) != self._names_t:  # (ours, as a list or a tuple: no mapping)
                idx = self.order_of(list(names)).tolist()
                vals = [vals[i] for i in idx]
            # finite and within the sanity bound, in one pass (a loop: no generators per
            # command; NaN fails the comparison)
            bound = self.p.reject_effort_nm
            for e in vals:
                if not -bound <= e <= bound:
                    if not all(math.isfinite(x) for x in vals):
                        raise CommandRejected(f"non-finite effort {vals}")
                    raise CommandRejected(
                        f"effort {vals} beyond the sanity bound {self.p.reject_effort_nm} N m"
                    )
        except CommandRejected as exc:
            self.counters["rejected"] += 1
            self.last_reject_reason = str(exc)
            raise
        for e, m in zip(vals, self._emax_l, strict=True):
            if e > m or e < -m:
                self.counters["saturated"] += 1
                vals = [min(max(e, -m), m) for e, m in zip(vals, self._emax_l, strict=True)]
                break
        self._tau_d = vals
        if self._t_cmd is None or (not self.armed and t - self._t_cmd > self.p.watchdog_latch_s):
            self._t_stream = t  # a new command stream starts (before arming, gaps restart it)
        self._t_cmd = t
        self.holding = False  # a fresh command ends a hold (not a latched fault)
        if not self.armed and t - self._t_stream >= self.p.watchdog_arm_s:
            self.armed = True

    def reset(self) -> str:
        """Clear a latched fault. Motion resumes with the next fresh command."""
        old = self.fault
        self.fault = self.FAULT_NONE
        self._t_cmd = None  # require a fresh command stream after the reset
        self.armed = False
        self.holding = False
        self._u = [0.0, 0.0, 0.0]
        return old

    def command_age(self, t: float) -> float | None:
        return None if self._t_cmd is None else t - self._t_cmd

    def check_timeouts(self, t: float) -> bool:
        """The watchdog on any clock tick: a command older than ``watchdog_timeout_s`` starts
        a hold (neutral output), one older than ``watchdog_latch_s`` latches the fault.
        Returns True when a hold began at this call (the caller sends neutral at once)."""
        if self.fault != self.FAULT_NONE or not self.armed or self._t_cmd is None:
            return False
        age = t - self._t_cmd
        began = False
        if age > self.p.watchdog_timeout_s and not self.holding:
            self.holding = True
            self.hold_after_command_s = age
            self.counters["watchdog_holds"] += 1
            began = True
        if age > self.p.watchdog_latch_s:
            self.fault = (f"watchdog: no valid torque command for {age:.3f} s (neutral after "
                          f"{self.hold_after_command_s:.3f} s, timeout "
                          f"{self.p.watchdog_timeout_s:.3f} s; latched after "
                          f"{self.p.watchdog_latch_s:.3f} s)")
            self.counters["watchdog_trips"] += 1
        return began

    def sensors_stale(self, t: float) -> bool:
        return self._t_sensor is None or t - self._t_sensor > self.p.sensor_timeout_s

    def compute_spool(self, t: float) -> np.ndarray:
        """Spool command (normalised, (3,)) for time ``t``; neutral whenever not safe to move."""
        return np.array(self.compute_spool_floats(t))

    def compute_spool_floats(self, t: float) -> list[float]:
        """:meth:`compute_spool` as Python floats (a new list; the node's per-reading path)."""
        self.check_timeouts(t)  # sets holding / fault from the command's age
        est = self.estimate
        if (
            self.fault
            or not self.armed
            or self._t_cmd is None
            or self.holding
            or est is None
            or self.sensors_stale(t)
        ):
            return self._output(t, [0.0, 0.0, 0.0])
        v_ff = est.vel if self._ff_observer is None else self.feedforward_velocity.tolist()
        # joint by joint on Python floats (three joints: numpy's per-call overhead was most of
        # the cost), the same IEEE operations as the array form
        u = [(v + kt * (td - e)) / kq for v, kt, td, e, kq in zip(
            v_ff, self._kt_l, self._tau_d, est.eff, self._kq_l, strict=True)]
        # rate limit, then saturation
        if self._t_u is not None:
            du = max(t - self._t_u, 0.0) * self.p.spool_rate_limit_per_s
            u = [min(max(x, p - du), p + du)
                 for x, p in zip(u, self._u, strict=True)]
        lim = self.p.spool_limit
        u = [min(max(x, -lim), lim) for x in u]
        if self._gov is not None:
            # speed governor: the spool that drives a joint faster fades out between the
            # governor's start and the joint's speed limit (the other direction stays free)
            governed = False
            for i, (v, (v0, v1)) in enumerate(zip(est.vel, self._gov, strict=True)):
                if abs(v) > v0 and u[i] * v > 0:
                    u[i] *= max(0.0, (v1 - abs(v)) / (v1 - v0))
                    governed = True
            if governed:
                self.counters["speed_governed"] += 1
        # soft limits last, so nothing can undo them: never push further past a limit
        pushed = False
        for i, (q, lo, hi) in enumerate(zip(est.pos, self._lo_l, self._hi_l, strict=True)):
            if (q >= hi and u[i] > 0) or (q <= lo and u[i] < 0):
                u[i] = 0.0
                pushed = True
        if pushed:
            self.counters["soft_limited"] += 1
        return self._output(t, u)

    def _output(self, t: float, u: list[float]) -> list[float]:
        self._u = u
        self._t_u = t
        obs, ff = self._observer, self._ff_observer
        if obs is not None and ff is not None:
            ua = np.array(u)
            obs.note_command(t, ua)
            ff.note_command(t, ua)
        return list(u)

    def neutral(self) -> np.ndarray:
        """The safe output (spool neutral), and forget the previous output."""
        self._u = [0.0, 0.0, 0.0]
        obs, ff = self._observer, self._ff_observer
        if obs is not None and ff is not None:
            t = self._t_u if self._t_u is not None else 0.0
            obs.note_command(t, np.zeros(3))
            ff.note_command(t, np.zeros(3))
        return np.zeros(3)
