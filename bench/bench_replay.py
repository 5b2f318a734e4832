#!/usr/bin/env python3
"""Benchmark of the replay node's timing (a script, not a test).

Makes a bag (JointState at 500 Hz, SensorReading at 100 Hz, ``--seconds`` long; the same bag
as tests/test_replay.py), replays it ``--runs`` times at rate 1.0 with ``publish_clock`` to a
receiver process (``use_sim_time``) on an isolated ROS domain (tests/ros_helpers.py), for each
``--priority`` (the replay's ``realtime_priority``; 0 = normal scheduling), and prints per run:

- timing error at the receiver: DDS receive time - bag time, around its median, |p50|/p99/max;
- the replay's own scheduling error (actual publish time - due time), from its log;
- the receiver's sim clock (from /clock) vs the message's bag time at receipt, p50/p99/max;
- the 1-minute load average.

On an idle 2-core machine the receiver's p99 is ~1-3 ms; under load (other jobs on the cores,
the VM itself stalling for ~0.1 s now and then) it reaches tens of ms, which is why the test
checks the timing's behaviour (the bulk on time, none early) and not these figures.

Usage (repo root, venv active):
``python bench/bench_replay.py [--runs 3] [--seconds 3] [--priority 0 50]``
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT / "src", ROOT / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from ros_helpers import RosGraph, wait_until  # noqa: E402
from test_replay import RECV_SCRIPT, bag_time, make_bag  # noqa: E402


def pcts(values: np.ndarray) -> tuple[float, float, float]:
    v = np.abs(values)
    return float(np.percentile(v, 50)), float(np.percentile(v, 99)), float(v.max())


def one_run(tmp: Path, bag: Path, expected: int, priority: int) -> dict:
    g = RosGraph(tmp)
    try:
        script = tmp / "recv.py"
        script.write_text(RECV_SCRIPT)
        out = tmp / "rows.json"
        recv = g.start(
            [
                sys.executable,
                str(script),
                str(out),
                "/joint_states",
                "/valve/sensors",
                str(expected),
                "3.0",
                "1",
            ],
            name="receiver",
        )
        if not recv.wait_for_output(r"READY", 60):
            raise RuntimeError(f"receiver did not start:\n{recv.output()}")
        replay = g.start(
            [sys.executable, "-m", "excavator_control.nodes.replay"],
            params_files=[ROOT / "config" / "replay.yaml"],
            params={
                "bag": str(bag),
                "wait_for_subscribers_s": 30.0,
                "start_delay_s": 0.5,
                "publish_clock": True,
                "realtime_priority": priority,
            },
            name="replay",
        )
        if replay.wait(120) != 0 or recv.wait(60) != 0:
            raise RuntimeError(f"replay or receiver failed:\n{g.outputs()}")
        wait_until(out.exists, 5.0)
        rows = json.loads(out.read_text())
        log = replay.output()
    finally:
        g.close()
    delay = np.array([r[2] - bag_time(r[0], r[1]) for r in rows], dtype=float)
    lag = np.array([bag_time(r[0], r[1]) - r[3] for r in rows], dtype=float) / 1e6
    m = re.search(r"scheduling error p50 (\d+) us, p99 (\d+) us, max (\d+) us", log)
    return {
        "received": len(rows),
        "rx": pcts((delay - np.median(delay)) / 1e6),
        "sched": tuple(int(x) / 1e3 for x in m.groups()) if m else None,
        "clock": pcts(lag),
        "granted": "not granted" not in log,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--priority", type=int, nargs="+", default=[0, 50])
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_replay_") as d:
        base = Path(d)
        bag = base / "bag"
        n_js, n_sr = make_bag(bag, a.seconds)
        print(
            f"bag: {n_js} JointState (500 Hz) + {n_sr} SensorReading (100 Hz), {a.seconds:g} s; "
            f"rate 1.0, publish_clock; figures in ms"
        )
        for prio in a.priority:
            for k in range(a.runs):
                r = one_run(base / f"p{prio}_{k}", bag, n_js + n_sr, prio)
                load = os.getloadavg()[0]
                sched = "/".join(f"{x:.3f}" for x in r["sched"]) if r["sched"] else "?"
                note = "" if r["granted"] or prio == 0 else " (priority not granted)"
                print(
                    f"priority {prio:2d} run {k + 1}: received {r['received']}/{n_js + n_sr}; "
                    f"receiver error p50/p99/max {r['rx'][0]:.3f}/{r['rx'][1]:.3f}/"
                    f"{r['rx'][2]:.3f}; replay scheduling {sched}; sim clock lag "
                    f"{r['clock'][0]:.2f}/{r['clock'][1]:.2f}/{r['clock'][2]:.2f}; "
                    f"load {load:.1f}{note}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
