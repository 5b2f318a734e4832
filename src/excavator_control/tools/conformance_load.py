"""Evidence of machine load for ``excavator_conformance``: tell a slow machine from a bad driver.

A real-time check on an overloaded computer sees a driver that publishes slowly, loses
readings and lags. That is not the driver's fault if the machine could not give the driver
(and the check) the CPU they need. :class:`LoadProbe` measures that while the check runs, with
no ROS in it:

- **timer lateness**: a thread sleeps to absolute deadlines every ``period_s`` (2 ms, like a
  500 Hz driver) and records how late it wakes;
- **CPU availability**: every ``busy_every``-th tick it busy-loops for ``busy_s`` (5 ms, longer
  than a scheduler slice) and records ``thread CPU time / wall time`` over that slice (1.0 = a
  core was free; 0.5 = it got half of one);
- **CPU pressure** (Linux PSI, ``/proc/pressure/cpu``, "some"): the share of the window during
  which runnable tasks waited for a CPU (0 on an idle machine; near 1 when the cores are
  oversubscribed).

:func:`judge` turns a window of those samples, plus what the driver itself reported on
``/diagnostics`` (valve_sim's ``late_ticks`` / ``skipped_steps`` / ``lockstep_timeouts``,
any driver's keys of that name) and the check's own receive stalls, into a list of reasons;
an empty list means "the machine kept up". Thresholds are module constants.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CPU_AVAILABLE_MIN",
    "CPU_PRESSURE_MAX",
    "DRIVER_LOAD_KEYS",
    "LATE_P99_MAX_S",
    "RX_STALL_MAX_S",
    "LoadEvidence",
    "LoadProbe",
    "judge",
]

#: The probe's 2 ms timer woke later than this at the 99th percentile: overloaded, s.
LATE_P99_MAX_S = 0.010
#: Median CPU availability of the busy slices below this: overloaded (fraction of a core).
CPU_AVAILABLE_MIN = 0.80
#: PSI CPU "some" pressure above this share of the window: overloaded.
CPU_PRESSURE_MAX = 0.50
PSI_CPU = "/proc/pressure/cpu"
#: The check received no reading for this long (wall) while the driver's stamps advanced by
#: much less: the check itself was starved, s.
RX_STALL_MAX_S = 0.100
#: Counters a driver may report on /diagnostics (values of its status) that mean "I could not
#: run in real time": any increase during a check's window is evidence of load.
DRIVER_LOAD_KEYS = ("late_ticks", "skipped_steps", "lockstep_timeouts", "dropped_steps",
                    "overruns")


@dataclass
class LoadEvidence:
    """Figures of one time window (``t0``..``t1``, ``time.monotonic()`` s)."""

    t0: float
    t1: float
    late_p50_s: float = float("nan")
    late_p99_s: float = float("nan")
    late_max_s: float = float("nan")
    cpu_available: float = float("nan")  # median over the window's busy slices
    cpu_pressure: float = float("nan")  # PSI "some": share of the window with tasks waiting
    missed_ticks: int = 0
    driver_counters: dict[str, int] = field(default_factory=dict)  # increase in the window
    rx_stall_s: float = 0.0

    def summary(self) -> str:
        parts = [f"probe timer late p50 {self.late_p50_s * 1e3:.1f} ms / p99 "
                 f"{self.late_p99_s * 1e3:.1f} ms / max {self.late_max_s * 1e3:.0f} ms",
                 f"CPU available {self.cpu_available * 100:.0f} % of a core"]
        if self.cpu_pressure == self.cpu_pressure:
            parts.append(f"CPU pressure (PSI some) {self.cpu_pressure * 100:.0f} %")
        if self.driver_counters:
            parts.append("driver reports " + ", ".join(
                f"{k} +{v}" for k, v in sorted(self.driver_counters.items())))
        if self.rx_stall_s > 0:
            parts.append(f"check's own longest receive stall {self.rx_stall_s * 1e3:.0f} ms")
        return "; ".join(parts)


class LoadProbe:
    """Background timer + busy-slice probe (see module doc). ``start()``, ``stop()``;
    :meth:`evidence` for a window. Thread-safe reads."""

    def __init__(self, period_s: float = 0.002, busy_s: float = 0.005,
                 busy_every: int = 50) -> None:
        if not (period_s > 0 and busy_s > 0 and busy_every >= 1):
            raise ValueError("LoadProbe: need period_s > 0, busy_s > 0 and busy_every >= 1")
        self.period_s = period_s
        self.busy_s = busy_s
        self.busy_every = busy_every
        self._late: list[tuple[float, float]] = []  # (t, lateness s)
        self._cpu: list[tuple[float, float]] = []  # (t, availability)
        self._missed: list[tuple[float, int]] = []
        self._psi: list[tuple[float, int]] = []  # (t, PSI cpu some total, us)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> LoadProbe:
        self._thread = threading.Thread(target=self._loop, name="load-probe", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)

    def _loop(self) -> None:
        deadline = time.monotonic() + self.period_s
        k = 0
        while not self._stop.is_set():
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now = time.monotonic()
            late = now - deadline
            missed = int(late // self.period_s)
            k += 1
            cpu = None
            if k % self.busy_every == 0:
                w0, c0 = time.perf_counter(), time.thread_time()
                while time.perf_counter() - w0 < self.busy_s:
                    pass
                w1, c1 = time.perf_counter(), time.thread_time()
                cpu = min(1.0, (c1 - c0) / (w1 - w0)) if w1 > w0 else None
                psi = read_psi_total()
                if psi is not None:
                    with self._lock:
                        self._psi.append((time.monotonic(), psi))
            with self._lock:
                self._late.append((now, late))
                if missed:
                    self._missed.append((now, missed))
                if cpu is not None:
                    self._cpu.append((now, cpu))
            deadline += (missed + 1) * self.period_s
            if cpu is not None:  # the busy slice is not lateness: restart the grid after it
                deadline = max(deadline, time.monotonic() + self.period_s)

    def evidence(self, t0: float, t1: float) -> LoadEvidence:
        with self._lock:
            late = np.asarray([x for t, x in self._late if t0 <= t <= t1])
            cpu = np.asarray([x for t, x in self._cpu if t0 <= t <= t1])
            missed = sum(n for t, n in self._missed if t0 <= t <= t1)
            psi = [(t, x) for t, x in self._psi if t0 <= t <= t1]
        e = LoadEvidence(t0=t0, t1=t1, missed_ticks=missed)
        if len(psi) >= 2 and psi[-1][0] > psi[0][0]:
            e.cpu_pressure = (psi[-1][1] - psi[0][1]) * 1e-6 / (psi[-1][0] - psi[0][0])
        if late.size:
            e.late_p50_s = float(np.median(late))
            e.late_p99_s = float(np.percentile(late, 99))
            e.late_max_s = float(late.max())
        if cpu.size:
            e.cpu_available = float(np.median(cpu))
        return e


def read_psi_total(path: str = PSI_CPU) -> int | None:
    """The "some" total (us) of Linux's CPU pressure, or None if unavailable."""
    try:
        with open(path, encoding="ascii") as f:
            for line in f:
                if line.startswith("some"):
                    for field_ in line.split():
                        if field_.startswith("total="):
                            return int(field_[6:])
    except (OSError, ValueError):
        return None
    return None


def driver_counter_increase(samples: Sequence[tuple[float, Mapping[str, str]]], t0: float,
                            t1: float) -> dict[str, int]:
    """Increase of :data:`DRIVER_LOAD_KEYS` over ``t0..t1`` from ``(receive time, values)``
    diagnostics samples of the driver: last sample at or before ``t0`` (else the first) to the
    last one at or before ``t1 + 1.5 s`` (diagnostics come at 1-2 Hz)."""
    def num(v: Mapping[str, str], k: str) -> int | None:
        try:
            return int(float(v[k]))
        except (KeyError, ValueError):
            return None

    if not samples:
        return {}
    before = [s for s in samples if s[0] <= t0] or [samples[0]]
    after = [s for s in samples if s[0] <= t1 + 1.5]
    if not after:
        return {}
    a, b = before[-1][1], after[-1][1]
    out = {}
    for k in DRIVER_LOAD_KEYS:
        x, y = num(a, k), num(b, k)
        if x is not None and y is not None and y > x:
            out[k] = y - x
    return out


def judge(e: LoadEvidence) -> list[str]:
    """Reasons to believe the machine could not run the check in real time (empty: it could)."""
    reasons = []
    if e.late_p99_s == e.late_p99_s and e.late_p99_s > LATE_P99_MAX_S:
        reasons.append(f"the check's 2 ms probe timer woke {e.late_p99_s * 1e3:.1f} ms late at "
                       f"p99 (> {LATE_P99_MAX_S * 1e3:g} ms)")
    if e.cpu_available == e.cpu_available and e.cpu_available < CPU_AVAILABLE_MIN:
        reasons.append(f"a busy-loop probe got {e.cpu_available * 100:.0f} % of a core "
                       f"(< {CPU_AVAILABLE_MIN * 100:g} %)")
    if e.cpu_pressure == e.cpu_pressure and e.cpu_pressure > CPU_PRESSURE_MAX:
        reasons.append(f"runnable tasks waited for a CPU {e.cpu_pressure * 100:.0f} % of the time "
                       f"(PSI, > {CPU_PRESSURE_MAX * 100:g} %)")
    if e.driver_counters:
        reasons.append("the driver reports it fell behind real time (" + ", ".join(
            f"{k} +{v}" for k, v in sorted(e.driver_counters.items())) + ")")
    if e.rx_stall_s > RX_STALL_MAX_S:
        reasons.append(f"the check itself received nothing for {e.rx_stall_s * 1e3:.0f} ms "
                       "while the driver's stamps kept advancing")
    return reasons
