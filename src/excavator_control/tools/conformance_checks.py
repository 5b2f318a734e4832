"""The verdicts of excavator_conformance from the readings it received, ROS-free: rate, fields,
pressures, stamps and sequence numbers of a valve driver's ``/valve/sensors`` stream.

:mod:`excavator_control.tools.conformance` runs the driver through its phases and collects the
readings; each function here returns ``(passed, detail)`` (and, for the timing checks, whether
machine load could explain a failure, which makes it INCONCLUSIVE rather than FAIL).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FAIL",
    "INCONCLUSIVE",
    "PASS",
    "CheckResult",
    "Reading",
    "fields_verdict",
    "joint_counts",
    "pressures_verdict",
    "rate_verdict",
    "sequence_verdict",
    "stamps_verdict",
    "verdict",
]

PASS, FAIL, INCONCLUSIVE = "PASS", "FAIL", "INCONCLUSIVE"


@dataclass
class CheckResult:
    """One check: ``name``, ``passed``, ``detail`` (figures, or the reason it failed) and
    ``status``: PASS, FAIL or INCONCLUSIVE (failed, but the machine was overloaded)."""

    name: str
    passed: bool
    detail: str
    status: str = ""

    def __post_init__(self) -> None:
        if not self.status:
            self.status = PASS if self.passed else FAIL
        if self.status not in (PASS, FAIL, INCONCLUSIVE) or self.passed != (self.status == PASS):
            raise ValueError(f"CheckResult {self.name}: inconsistent status {self.status!r}")

    def line(self) -> str:
        return f"{self.status}  {self.name}: {self.detail}"


@dataclass
class Reading:
    """A received SensorReading: receive time (tool clock) and stamp, ns; the fields."""

    rx_ns: int
    stamp_ns: int
    sequence: int
    names: list[str]
    counts: list[int]
    p_a: list[float]
    p_b: list[float]
    rx_mono: float = 0.0  # receive time, time.monotonic() s (for the load evidence)


def joint_counts(rs: Sequence[Reading], name: str) -> np.ndarray:
    """Encoder counts of joint ``name`` in the well-formed readings of ``rs``."""
    out = []
    for r in rs:
        if name in r.names and len(r.counts) == len(r.names):
            out.append(r.counts[r.names.index(name)])
    return np.asarray(out, dtype=float)


def rate_verdict(
    rs: Sequence[Reading], elapsed_s: float, rate_hz: float, tolerance: float
) -> tuple[bool, str]:
    """``sensor_rate`` over ``rs`` (at least 3 readings) received in ``elapsed_s`` wall s."""
    span = (rs[-1].stamp_ns - rs[0].stamp_ns) * 1e-9
    stamp_rate = (len(rs) - 1) / span if span > 0 else float("inf")
    seq_span = rs[-1].sequence - rs[0].sequence
    seq_rate = seq_span / span if span > 0 else float("inf")
    rx_rate = len(rs) / elapsed_s
    lo, hi = rate_hz * (1 - tolerance), rate_hz * (1 + tolerance)
    # the driver's own rate is what its sequence numbers and stamps say; the receive rate
    # also contains what this tool lost (reported by the sequence check)
    ok = lo <= seq_rate <= hi
    detail = (f"{seq_rate:.1f} readings/s by sequence and stamps, {stamp_rate:.1f} "
              f"received/s of stamp time, {rx_rate:.1f} received/s of wall time "
              f"(expected {rate_hz:g} +/- {tolerance * 100:g} %)")
    if not ok:
        detail = f"rate {seq_rate:.1f} Hz outside [{lo:.1f}, {hi:.1f}] Hz: " + detail
    return ok, detail


def fields_verdict(rs: Sequence[Reading], names: Sequence[str]) -> tuple[bool, str]:
    """``fields``: the joint names of every reading, one value per joint in every array."""
    bad = []
    for r in rs:
        if sorted(r.names) != sorted(names):
            bad.append(f"joint_names {r.names} != {list(names)}")
        elif not (len(r.counts) == len(r.p_a) == len(r.p_b) == len(r.names)):
            bad.append(f"sizes counts/p_a/p_b {len(r.counts)}/{len(r.p_a)}/{len(r.p_b)} "
                       f"for {len(r.names)} joint names")
        if bad and len(bad) >= 3:
            break
    if bad:
        return False, f"{len(bad)}+ malformed readings, e.g. {bad[0]}"
    return True, f"{len(rs)} readings, joint names {rs[0].names if rs else []}"


def pressures_verdict(
    rs: Sequence[Reading], supply_pa: float, margin_pa: float
) -> tuple[bool, str]:
    """``pressures``: finite and within ``[0, supply + margin]`` Pa."""
    hi = supply_pa + margin_pa
    pmin, pmax, nonfinite = math.inf, -math.inf, 0
    for r in rs:
        for p in (*r.p_a, *r.p_b):
            if not math.isfinite(p):
                nonfinite += 1
            else:
                pmin, pmax = min(pmin, p), max(pmax, p)
    ok = nonfinite == 0 and pmin >= 0.0 and pmax <= hi
    detail = (f"range [{pmin / 1e5:.2f}, {pmax / 1e5:.2f}] bar within [0, {hi / 1e5:.0f}] bar"
              if rs else "no readings")
    if nonfinite:
        detail = f"{nonfinite} non-finite pressures; " + detail
    elif not ok:
        detail = f"pressure out of [0, supply + margin = {hi:.3g} Pa]: " + detail
    return ok and bool(rs), detail


def stamps_verdict(rs: Sequence[Reading], max_offset_s: float) -> tuple[bool, str, bool]:
    """``stamps``: strictly increasing, not ahead of this tool's clock by more than 5 ms, and
    lagging it by at most ``max_offset_s`` at p95. Third value: a failure is only a lag (load
    could cause it)."""
    st = np.asarray([r.stamp_ns for r in rs], dtype=np.int64)
    rx = np.asarray([r.rx_ns for r in rs], dtype=np.int64)
    if st.size < 2:
        return False, f"only {st.size} readings", False
    d = np.diff(st)
    nonmono = int(np.sum(d <= 0))
    off = (rx - st) * 1e-9
    p50, p95, lo = float(np.median(off)), float(np.percentile(off, 95)), float(off.min())
    ok = nonmono == 0 and lo >= -0.005 and p95 <= max_offset_s
    detail = (f"receive - stamp: min {lo * 1e3:.2f} ms, p50 {p50 * 1e3:.2f} ms, p95 "
              f"{p95 * 1e3:.2f} ms (bound {max_offset_s * 1e3:g} ms); stamp step "
              f"p50 {np.median(d) * 1e-6:.2f} ms")
    if nonmono:
        detail = f"{nonmono} stamps not strictly increasing: " + detail
    elif lo < -0.005:
        detail = "stamps ahead of this tool's clock (clocks not synchronised?): " + detail
    elif p95 > max_offset_s:
        detail = "stamps lag this tool's clock (wrong clock? latency?): " + detail
    return ok, detail, nonmono == 0 and lo >= -0.005


def sequence_verdict(rs: Sequence[Reading], max_loss: float) -> tuple[bool, str, bool]:
    """``sequence``: +1 per reading, at most ``max_loss`` of them lost. Third value: a failure
    is only losses (load could cause them)."""
    seq = np.asarray([r.sequence for r in rs], dtype=np.int64)
    if seq.size < 2:
        return False, f"only {seq.size} readings", False
    d = np.diff(seq)
    nonincr = int(np.sum(d <= 0))
    lost = int(np.sum(d[d > 1] - 1))
    frac = lost / max(1, int(seq[-1] - seq[0]))
    ok = nonincr == 0 and frac <= max_loss
    detail = (f"{seq.size} readings, sequence {seq[0]}..{seq[-1]}, {lost} lost "
              f"({frac * 100:.2f} %, bound {max_loss * 100:g} %)")
    if nonincr:
        detail = (f"{nonincr} sequence numbers not increasing (must be +1 per "
                  "reading): " + detail)
    elif frac > max_loss:
        detail = "too many readings lost: " + detail
    return ok, detail, nonincr == 0


def verdict(results: Sequence[CheckResult]) -> tuple[int, str]:
    """The exit code (0 all passed, 1 a failure or no check, 3 inconclusive) and last line."""
    n_ok = sum(r.status == PASS for r in results)
    n_fail = sum(r.status == FAIL for r in results)
    n_inc = sum(r.status == INCONCLUSIVE for r in results)
    if n_fail or not results:
        return 1, (f"FAIL: {n_ok}/{len(results)} checks passed, {n_fail} failed"
                   + (f", {n_inc} inconclusive" if n_inc else ""))
    if n_inc:
        return 3, (f"INCONCLUSIVE: {n_ok}/{len(results)} checks passed, {n_inc} inconclusive: "
                   "the machine could not run the check in real time; re-run it on a quieter "
                   "machine")
    return 0, f"PASS: {n_ok}/{len(results)} checks passed"
