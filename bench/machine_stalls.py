#!/usr/bin/env python3
"""Is it the machine? A sleeper that wakes every ``--period-ms`` and records every late wake-up.

Runs at SCHED_FIFO ``--priority`` (default 99, the top: nothing in this machine's kernel
scheduler can keep it from running once its timer fires; without the permission it warns
and runs at normal priority, which then measures CPU contention too). A wake-up later than
``--threshold-ms`` beyond its period is a stall of the machine itself (a virtual CPU the host
did not run, an interrupt storm), not of DDS or of the graph's scheduling. Each such stall is
written as one line ``<CLOCK_MONOTONIC s> <gap ms> <steal ms in the gap> <system time s>``
(steal from /proc/stat: time the hypervisor ran something else; the system time to compare
with ROS stamps and log lines) to ``--out`` (default stdout); at the end
(SIGINT/SIGTERM or ``--seconds``) one summary line: wake-ups, gaps > 5/20/50/100 ms, max, steal.

CLOCK_MONOTONIC is one clock for all processes, so a benchmark can attribute the stalls to
its own phases (bench/bench_recorder.py does).

Usage: ``python bench/machine_stalls.py [--seconds 60] [--out stalls.txt]``
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time

_HZ = os.sysconf("SC_CLK_TCK")


def steal_ms() -> float:
    """Total steal time of all CPUs since boot, ms (/proc/stat, ``cpu`` line, 8th value)."""
    with open("/proc/stat") as f:
        fields = f.readline().split()
    return 1000.0 * int(fields[8]) / _HZ if len(fields) > 8 else 0.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=0.0, help="0 = until SIGINT/SIGTERM")
    ap.add_argument("--period-ms", type=float, default=1.0)
    ap.add_argument("--threshold-ms", type=float, default=5.0)
    ap.add_argument("--priority", type=int, default=99)
    ap.add_argument("--out", default="")
    ns = ap.parse_args()
    stop = [False]

    def on_signal(_s: int, _f: object) -> None:
        stop[0] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    if ns.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(ns.priority))
        except OSError as exc:
            print(f"machine_stalls: SCHED_FIFO {ns.priority} not permitted ({exc}); "
                  "normal priority (measures CPU contention too)", file=sys.stderr)
    out = open(ns.out, "w", buffering=1) if ns.out else sys.stdout
    period = ns.period_ms / 1000.0
    thr = ns.threshold_ms / 1000.0
    t_end = time.monotonic() + ns.seconds if ns.seconds > 0 else float("inf")
    wakes = 0
    over = {5: 0, 20: 0, 50: 0, 100: 0}
    worst = 0.0
    steal0 = steal_prev = steal_ms()
    prev = time.monotonic()
    while not stop[0] and prev < t_end:
        time.sleep(period)
        now = time.monotonic()
        wakes += 1
        late = now - prev - period
        if late > thr:
            s = steal_ms()
            out.write(f"{now:.6f} {1000.0 * (now - prev):.1f} {s - steal_prev:.0f} "
                      f"{time.time():.6f}\n")
            steal_prev = s
            for ms in over:
                over[ms] += 1000.0 * late > ms
            worst = max(worst, now - prev)
        prev = now
    print(f"# machine_stalls: {wakes} wake-ups, late > 5/20/50/100 ms "
          f"{over[5]}/{over[20]}/{over[50]}/{over[100]}, longest gap {1000.0 * worst:.1f} ms, "
          f"steal {steal_ms() - steal0:.0f} ms", file=out, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
