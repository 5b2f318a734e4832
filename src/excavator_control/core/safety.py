"""Fail-safe checks of the hardware interface: plausible inputs, a healthy loop, safe speeds.

ROS-free; ``hardware_interface`` calls it per message and latches the first fault it names
(spool neutral until ``~/reset``), the same way as its watchdog. Two kinds of check:

- **Plausibility** of every decoded input (:meth:`LoopMonitor.check_reading`,
  :meth:`LoopMonitor.check_stamp`): joint angles within the joint range plus a margin (an
  encoder at int32 min/max decodes to thousands of radians), chamber pressures within
  ``[pressure_min_pa, pressure_max_pa]`` (the supply pressure plus a margin), stamps within
  ``stamp_tolerance_s`` of now, past and future (a reading or command from the future or from
  long ago is not acted on). An implausible message is *rejected* (not acted on; its reason
  logged and counted); a stream of them ends in the sensor timeout or the watchdog.
- **Loop health** (:meth:`LoopMonitor.after_cycle`, once per answered reading; the rate,
  latency and oscillation checks only while the spools are commanded to move): estimated
  joint speed above ``overspeed_factor`` x the machine's limit; the sensor stream's rate over
  ``rate_window_s`` below ``min_sensor_rate_fraction`` of ``expected_sensor_rate_hz``; the
  median latency from a reading's stamp to its valve command over the window above
  ``max_answer_latency_s``; and an oscillating loop: over ``oscillation_window_s`` at least
  ``oscillation_min_reversals`` reversals of a joint's estimated velocity about its mean with
  an AC amplitude (RMS about the mean) above ``oscillation_speed_fraction`` of its speed limit
  (a motion has
  a steady velocity; an unstable loop swings the joint back and forth). The spool itself is not
  judged: the fast inner loop's quantisation chatter swings it by +-1 at ~46 Hz while the
  piston moves by hundredths of a millimetre (docs/model.md). Each returns a fault text
  naming the check, the joint and the figures; the node latches it.

The loop-health checks are what makes a degraded real-time loop (a starved machine, a slow
link) fail safe instead of going unstable: the loop's stability depends on its rate and
latency, so when they degrade the valves go neutral (cylinders locked) and the fault says why.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .config import check_joint_vector as _v3
from .shapes import floats as _floats

if TYPE_CHECKING:
    from .shapes import Floats
from .shapes import all_in, seq, within

__all__ = ["SafetyParams", "LoopMonitor"]



Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SafetyParams:
    """Fail-safe limits of ``hardware_interface`` (``config/hardware_interface.yaml``).

    Attributes:
        joint_velocity_limit_rad_s: the machine's joint speed limits (machine.yaml), rad/s.
        overspeed_factor: fault when an estimated joint speed exceeds limit x this (> 1).
        speed_governor_fraction: the hardware interface's speed governor (not a fault): from
            this fraction of a joint's limit, the spool that would drive the joint faster is
            scaled down linearly, to neutral at the limit (a valve command cannot then push a
            joint past its limit; the overspeed fault stays for what the valves do not
            control: an overrunning load, a stuck spool). 1 turns the governor off.
        joint_range_margin_deg: a reading whose angles lie beyond the joint limits by more
            than this is implausible, deg.
        pressure_min_pa / pressure_max_pa: plausible chamber pressures, Pa (a transducer
            reads about 0 to supply; the max is supply plus a margin).
        stamp_tolerance_s: readings and torque commands stamped further than this from the
            node's clock (past or future) are rejected; realtime only (lockstep matches
            stamps exactly), s.
        expected_sensor_rate_hz: the driver's sensor rate, Hz; 0 disables the rate check.
        min_sensor_rate_fraction: fault when the rate over ``rate_window_s`` falls below this
            fraction of ``expected_sensor_rate_hz``.
        rate_window_s: window of the rate and latency checks, s.
        max_answer_latency_s: fault when the median latency reading stamp -> valve command
            over the window exceeds this, s; 0 disables it.
        oscillation_window_s: window of the oscillation check, s.
        oscillation_min_reversals: reversals of a joint's velocity about its mean within the
            window that count as oscillation (together with the amplitude).
        oscillation_speed_fraction: RMS of a joint's velocity about its mean within the window,
            as a fraction of its speed limit, above which reversals count as oscillation.
    """

    joint_velocity_limit_rad_s: Vec3 = (1.4, 1.85, 4.7)
    overspeed_factor: float = 1.1
    speed_governor_fraction: float = 0.9
    joint_range_margin_deg: float = 5.0
    pressure_min_pa: float = -1.0e6
    pressure_max_pa: float = 2.1e7
    stamp_tolerance_s: float = 0.1
    expected_sensor_rate_hz: float = 500.0
    min_sensor_rate_fraction: float = 0.25
    rate_window_s: float = 0.5
    max_answer_latency_s: float = 0.02
    oscillation_window_s: float = 0.25
    oscillation_min_reversals: int = 8
    oscillation_speed_fraction: float = 0.5

    def __post_init__(self) -> None:
        _v3("joint_velocity_limit_rad_s", self.joint_velocity_limit_rad_s, positive=True)
        checks = {
            "overspeed_factor": 1.0 <= self.overspeed_factor <= 10.0,
            "speed_governor_fraction": 0.5 <= self.speed_governor_fraction <= 1.0,
            "joint_range_margin_deg": 0.0 <= self.joint_range_margin_deg <= 90.0,
            "pressure_max_pa": self.pressure_min_pa < self.pressure_max_pa <= 1.0e9,
            "pressure_min_pa": -1.0e8 <= self.pressure_min_pa,
            "stamp_tolerance_s": 1e-4 <= self.stamp_tolerance_s <= 10.0,
            "expected_sensor_rate_hz": 0.0 <= self.expected_sensor_rate_hz <= 1.0e5,
            "min_sensor_rate_fraction": 0.0 < self.min_sensor_rate_fraction < 1.0,
            "rate_window_s": 0.01 <= self.rate_window_s <= 10.0,
            "max_answer_latency_s": 0.0 <= self.max_answer_latency_s <= 10.0,
            "oscillation_window_s": 0.01 <= self.oscillation_window_s <= 10.0,
            "oscillation_min_reversals": 2 <= self.oscillation_min_reversals <= 10_000,
            "oscillation_speed_fraction": 0.0 < self.oscillation_speed_fraction <= 10.0,
        }
        for k, ok in checks.items():
            if not ok:
                raise ValueError(f"{k}: out of range ({getattr(self, k)})")


class LoopMonitor:
    """The checks of :class:`SafetyParams` over one hardware interface's streams.

    Args:
        p: the limits.
        names: joint names (for the messages), in the order of every array.
        lower_rad / upper_rad: the joint limits, rad, (3,).
    """

    def __init__(self, p: SafetyParams, names: list[str], lower_rad: np.ndarray,
                 upper_rad: np.ndarray) -> None:
        self.p = p
        self.names = list(names)
        margin = math.radians(p.joint_range_margin_deg)
        self._lo = np.asarray(lower_rad, dtype=float) - margin
        self._hi = np.asarray(upper_rad, dtype=float) + margin
        self._vmax = np.asarray(p.joint_velocity_limit_rad_s, dtype=float) * p.overspeed_factor
        self._vosc = np.asarray(p.joint_velocity_limit_rad_s, dtype=float) * (
            p.oscillation_speed_fraction)
        self._tol = p.stamp_tolerance_s
        # the same bounds as Python floats for shapes.within (every reading, at the sensor rate)
        self._bounds = tuple(zip(self._lo.tolist(), self._hi.tolist(), strict=True))
        self._vmax_l = self._vmax.tolist()
        self._vbounds = tuple((-m, m) for m in self._vmax_l)  # |v| <= vmax (NaN: outside)
        self._t: deque[float] = deque()  # reading times in the rate window, s
        self._lat: deque[float] = deque()  # answer latencies in the rate window, s
        self._u: deque[list[float]] = deque()  # joint velocities in the oscillation window
        self._tu: deque[float] = deque()
        self._t0: float | None = None  # first reading of the current stream, s
        self._n = 0
        # running figures of the windows, so the per-reading call skips the exact (numpy)
        # checks whenever they cannot fail; the decisions are the exact checks' (see
        # after_cycle)
        self._lat_over = 0  # latencies in the window above max_answer_latency_s
        self._s1 = [0.0, 0.0, 0.0]  # per joint: sum of the window's velocities
        self._s2 = [0.0, 0.0, 0.0]  # and of their squares
        self._sums_age = 0  # updates since the sums were last recomputed from the window
        # the exact oscillation check runs when a running RMS exceeds 0.9 x its threshold:
        # the running sums' rounding error is ~1e-13 of the threshold, the gate's margin 19 %
        self._vosc_gate2 = [(0.9 * v) ** 2 for v in self._vosc.tolist()]
        self.counters = {"implausible": 0, "stale_stamps": 0, "faults": 0}

    # -- plausibility ----------------------------------------------------------------------
    def check_stamp(self, what: str, t: float, now: float) -> None:
        """Raise ValueError when ``t`` is further than the tolerance from ``now`` (s)."""
        d = t - now
        if d > self._tol or d < -self._tol:
            self.counters["stale_stamps"] += 1
            side = "ahead of" if d > 0 else "behind"
            raise ValueError(
                f"{what} stamp {abs(d):.3f} s {side} this node's clock (tolerance "
                f"{self._tol:g} s; clocks not synchronised, or a stale/replayed message)"
            )

    def check_reading(self, q: Floats, p_a: Floats, p_b: Floats) -> None:
        """Raise ValueError when decoded angles (rad) or pressures (Pa) are implausible
        (non-finite values included). Arrays or sequences of floats, (3,)."""
        pmin, pmax = self.p.pressure_min_pa, self.p.pressure_max_pa
        if (
            within(seq(q), self._bounds)
            and all_in(seq(p_a), pmin, pmax)
            and all_in(seq(p_b), pmin, pmax)
        ):  # (NaN fails every comparison)
            return
        qa = np.asarray(q, dtype=float)
        bad = ~((qa >= self._lo) & (qa <= self._hi))
        if bad.any():
            self.counters["implausible"] += 1
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"implausible angle of '{self.names[i]}': {math.degrees(qa[i]):.1f} deg outside "
                f"the joint range {math.degrees(self._lo[i]):.1f}..{math.degrees(self._hi[i]):.1f}"
                " deg (limits + margin): encoder or calibration fault"
            )
        p = self.p
        for side, arr in (("a", np.asarray(p_a, dtype=float)), ("b", np.asarray(p_b, dtype=float))):
            bad = ~((arr >= p.pressure_min_pa) & (arr <= p.pressure_max_pa))
            if bad.any():
                self.counters["implausible"] += 1
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"implausible pressure_{side} of '{self.names[i]}': {arr[i]:.4g} Pa outside "
                    f"[{p.pressure_min_pa:.4g}, {p.pressure_max_pa:.4g}] Pa: transducer fault"
                )

    # -- loop health -----------------------------------------------------------------------
    def restart(self) -> None:
        """Forget the windows (after a fault reset, a sensor timeout, a new stream)."""
        self._t.clear()
        self._lat.clear()
        self._u.clear()
        self._tu.clear()
        self._t0 = None
        self._lat_over = 0
        self._s1 = [0.0, 0.0, 0.0]
        self._s2 = [0.0, 0.0, 0.0]
        self._sums_age = 0

    def after_cycle(self, t: float, velocity: Floats, u: Floats | None,
                    latency_s: float | None) -> str:
        """Account one answered reading at time ``t`` (s): the estimated joint velocity
        (rad/s, an array or a sequence of floats), the spool command sent (None when neutral
        for another reason) and the latency from the reading's stamp to that command (s,
        None if unknown). Returns a fault text, or "" while the loop is healthy.

        The window checks run on running figures first (the count of latencies over the
        bound, per-joint sums of the velocities and their squares) and exactly (numpy) only
        when those say they could fail, so their decisions are the exact ones."""
        p = self.p
        # (a copy of floats: the window keeps it)
        vl = list(velocity) if type(velocity) is list else _floats(velocity)
        if not within(vl, self._vbounds):  # (the exact test when it may fail: NaN is not over)
            va = np.asarray(vl)
            over = np.flatnonzero(np.abs(va) > self._vmax)
            if len(over):
                i = int(over[0])
                return self._fault(
                    f"overspeed: '{self.names[i]}' at {va[i]:+.2f} rad/s, limit "
                    f"{self._vmax[i] / p.overspeed_factor:.2f} rad/s x {p.overspeed_factor:g}"
                )
        if u is None:  # not commanding motion: a slow stream is no danger; start afresh
            self.restart()
            return ""
        if self._t0 is None:
            self._t0 = t
        w = p.rate_window_s
        self._t.append(t)
        while self._t and self._t[0] < t - w:
            self._t.popleft()
        if latency_s is not None:
            lat, lmax = self._lat, p.max_answer_latency_s
            lat.append(latency_s)
            if latency_s > lmax:
                self._lat_over += 1
            while len(lat) > len(self._t):
                if lat.popleft() > lmax:
                    self._lat_over -= 1
        if t - self._t0 >= w:
            if p.expected_sensor_rate_hz > 0:
                rate = (len(self._t) - 1) / w
                if rate < p.min_sensor_rate_fraction * p.expected_sensor_rate_hz:
                    return self._fault(
                        f"loop degraded: sensor readings at {rate:.0f} Hz over the last "
                        f"{w:g} s, below {p.min_sensor_rate_fraction:g} x the expected "
                        f"{p.expected_sensor_rate_hz:g} Hz"
                    )
            # the median every 8th reading (16 ms at 500 Hz against a 0.5 s window): it is
            # the costliest part of this per-reading call
            # (the median can exceed the bound only if at least half the window does)
            if (p.max_answer_latency_s > 0 and len(self._lat) >= 5 and self._n % 8 == 0
                    and 2 * self._lat_over >= len(self._lat)):
                med = float(np.median(self._lat))
                if med > p.max_answer_latency_s:
                    return self._fault(
                        f"loop degraded: median latency reading -> valve command {med * 1e3:.1f}"
                        f" ms over the last {w:g} s > {p.max_answer_latency_s * 1e3:g} ms"
                    )
        s1, s2 = self._s1, self._s2
        self._u.append(vl)
        self._tu.append(t)
        for j, v in enumerate(vl):
            s1[j] += v
            s2[j] += v * v
        while self._tu and self._tu[0] < t - p.oscillation_window_s:
            self._tu.popleft()
            for j, v in enumerate(self._u.popleft()):
                s1[j] -= v
                s2[j] -= v * v
        self._sums_age += 1
        if self._sums_age >= 1024:  # bound the running sums' rounding error
            self._resum()
        self._n += 1
        if self._n % 8 == 0 and len(self._u) >= 2 * p.oscillation_min_reversals and (
            self._tu[-1] - self._tu[0] >= 0.8 * p.oscillation_window_s
        ) and self._may_oscillate():
            arr = np.array(self._u)
            ac = arr - arr.mean(axis=0)
            amp = np.sqrt(np.mean(ac**2, axis=0))
            s = np.sign(ac)
            rev = np.sum((s[1:] * s[:-1]) < 0, axis=0)
            osc = (amp > self._vosc) & (rev >= p.oscillation_min_reversals)
            if osc.any():
                i = int(np.flatnonzero(osc)[0])
                return self._fault(
                    f"loop oscillating: '{self.names[i]}' swings {amp[i]:.2f} rad/s RMS with "
                    f"{int(rev[i])} velocity reversals in {p.oscillation_window_s:g} s"
                )
        return ""

    def _may_oscillate(self) -> bool:
        """Whether a joint's running RMS about the window mean exceeds 0.9 x the oscillation
        threshold (below it the exact check cannot find an oscillation)."""
        n = len(self._u)
        return any(b / n - (a / n) ** 2 > g
                   for a, b, g in zip(self._s1, self._s2, self._vosc_gate2, strict=True))

    def _resum(self) -> None:
        self._s1 = [math.fsum(v[j] for v in self._u) for j in range(3)]
        self._s2 = [math.fsum(v[j] * v[j] for v in self._u) for j in range(3)]
        self._sums_age = 0

    def _fault(self, text: str) -> str:
        self.counters["faults"] += 1
        self.restart()
        return text
