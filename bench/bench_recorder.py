#!/usr/bin/env python3
"""Benchmark of the recorder beside the real-time graph (a script, not a test).

Starts valve_sim, hardware_interface and osc_controller (real time, the arm holding at
hold_test's first pose) on an isolated domain (tests/ros_helpers.py), then runs phases of
``--duration`` s, alternating the variants ``--rounds`` times in one invocation (this
machine's absolute times move 2-5x from minute to minute: compare within the run):

- ``off``: no recorder (the baseline of the graph's own figures);
- ``single`` / ``events``: the recorder (config/recorder.yaml) with ``executor`` set so.

Per phase it prints:

- the recorder's CPU (% of one core, /proc) and its messages per second (from the bag);
- losses: ``/valve/sensors`` readings missing from the bag (their ``sequence``) and the
  per-topic counts;
- the graph's health with the recorder beside it, from the HI's own records (/diagnostics
  ``hardware_interface: commands`` and ``watchdog``): torque-command gaps > 10/20/50 ms and
  watchdog trips in the phase; the CPU of the three nodes;
- with ``--churn-s S``: a short-lived ROS process (init, a node for 1 s, exit: a tool such as
  ``excavator_goal`` coming and going) is started every S s during each phase;
- the machine's own stalls in the phase (bench/machine_stalls.py, a SCHED_FIFO 99 sleeper
  waking every 1 ms): wake-ups > 20 / 50 ms late and the hypervisor's steal time. A graph gap
  that the sleeper saw too is the machine's, not the graph's.

Usage (repo root, venv active):
``python bench/bench_recorder.py [--duration 20] [--rounds 2] [--variants off single events]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT / "src", ROOT / "tests", ROOT / "bench"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from bench_faults import _rearm  # noqa: E402

import ros_helpers  # noqa: E402
from fault_helpers import newest_diag, wait_diag  # noqa: E402
from ros_helpers import RosGraph, cpu_seconds  # noqa: E402

CONFIG = ROOT / "config"


def _bag_figures(bag: Path) -> tuple[dict[str, int], int, int, float]:
    """(per-topic counts, sensor readings in the bag, readings missing by ``sequence``, the
    bag's duration s)."""
    from rclpy.serialization import deserialize_message

    from excavator_control.core.bag_reader import BagReader
    from excavator_msgs.msg import SensorReading

    counts: dict[str, int] = {}
    seqs: list[int] = []
    reader = BagReader(bag)
    for m in reader.messages():
        counts[m.topic] = counts.get(m.topic, 0) + 1
        if m.topic == "/valve/sensors":
            seqs.append(int(deserialize_message(m.data, SensorReading).sequence))
    missing = (max(seqs) - min(seqs) + 1 - len(set(seqs))) if seqs else 0
    return counts, len(seqs), missing, reader.duration_ns * 1e-9


def _machine_stalls(path: Path, t0: float, t1: float) -> tuple[int, int, float, float]:
    """(wake-ups > 20 ms late, > 50 ms late, longest gap ms, steal ms) in [t0, t1]."""
    n20 = n50 = 0
    worst = steal = 0.0
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            continue
        t, gap, st = (float(x) for x in line.split()[:3])
        if t0 <= t <= t1:
            n20 += gap - 1.0 > 20.0
            n50 += gap - 1.0 > 50.0
            worst = max(worst, gap)
            steal += st
    return n20, n50, worst, steal


_CHURN = ("import rclpy, time; rclpy.init(); n = rclpy.create_node('churn'); "
          "time.sleep(1.0); n.destroy_node(); rclpy.shutdown()")


def _hold(g: RosGraph, probe, seconds: float, churn_s: float) -> int:
    """Spin the probe for ``seconds``; with ``churn_s`` > 0 start a short-lived ROS process
    every ``churn_s`` s (each waited for, by PID). Returns how many were started."""
    if churn_s <= 0:
        probe.spin_for(seconds)
        return 0
    t_end = time.monotonic() + seconds
    procs: list[subprocess.Popen] = []
    try:
        while time.monotonic() < t_end:
            procs.append(subprocess.Popen([sys.executable, "-c", _CHURN], env=g.env,
                                          stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
            probe.spin_for(min(churn_s, max(0.0, t_end - time.monotonic())))
    finally:
        for pr in procs:
            try:
                pr.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pr.kill()
                pr.wait()
    return len(procs)


def _phase(g: RosGraph, probe, w, nodes: dict, variant: str, k: int, seconds: float,
           tmp: Path, churn_s: float = 0.0) -> dict:
    rec = None
    if variant != "off":
        rec = g.start("recorder", name=f"recorder_{variant}",
                      params_files=[CONFIG / "recorder.yaml"],
                      params={"bag_dir": str(tmp / "bags"), "session": f"{variant}_{k}",
                              "executor": variant})
        # recording: every configured topic with a publisher matched (its status)
        if rec.wait_for_output(r"recording /valve/sensors", 30.0) is None:
            raise SystemExit(f"recorder did not start:\n{rec.output()[-2000:]}")
        probe.spin_for(2.0)  # past its start-up (imports, discovery)
    _rearm(probe, w)
    t0 = probe.now_ns()
    d0 = wait_diag(w, "hardware_interface: commands", lambda d: True, 10.0, after_ns=t0)
    wd0 = newest_diag(w, "hardware_interface: watchdog")
    pids = {n: p.pid for n, p in nodes.items()}
    if rec is not None:
        pids["recorder"] = rec.pid
    cpu0 = {n: cpu_seconds(pid) for n, pid in pids.items()}
    m0 = time.monotonic()
    n_churn = _hold(g, probe, seconds, churn_s)
    dt = time.monotonic() - m0
    ms = _machine_stalls(tmp / "machine_stalls.txt", m0, m0 + dt)
    cpu = {n: 100.0 * (cpu_seconds(pid) - cpu0[n]) / dt for n, pid in pids.items()}
    d1 = wait_diag(w, "hardware_interface: commands", lambda d: True, 10.0,
                   after_ns=probe.now_ns())
    wd1 = newest_diag(w, "hardware_interface: watchdog")
    v0, v1 = d0[1], d1[1]
    gaps = {ms: int(v1[f"command_gaps_over_{ms}ms"]) - int(v0[f"command_gaps_over_{ms}ms"])
            for ms in (10, 20, 50)}
    trips = int(wd1[1]["watchdog_trips"]) - int(wd0[1]["watchdog_trips"])
    out = dict(variant=variant, cpu=cpu, gaps=gaps, trips=trips, load=os.getloadavg()[0],
               machine=ms)
    churn = f"{n_churn} short-lived processes; " if churn_s > 0 else ""
    line = (f"  {variant:6s} #{k}: load {out['load']:.1f}; {churn}torque-command gaps > "
            f"10/20/50 ms {gaps[10]}/{gaps[20]}/{gaps[50]}, watchdog trips {trips}; "
            f"machine stalls > 20/50 ms {ms[0]}/{ms[1]} (longest {ms[2]:.0f} ms, steal "
            f"{ms[3]:.0f} ms); CPU "
            + " / ".join(f"{n} {c:.0f} %" for n, c in cpu.items()))
    if rec is not None:
        rc = rec.stop(timeout=20.0)
        counts, n_sens, missing, dur = _bag_figures(tmp / "bags" / f"{variant}_{k}")
        total = sum(counts.values())
        out.update(rc=rc, counts=counts, sensors=n_sens, missing=missing, total=total)
        line += (f"\n          bag: {total} messages (~{total / max(dur, 1e-9):.0f}/s over its "
                 f"{dur:.1f} s), sensors {n_sens}, missing by sequence {missing}, rc {rc}")
    print(line, flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=20.0, help="s per phase (default 20)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--variants", nargs="+", default=["off", "single", "events"],
                    choices=["off", "single", "events"])
    ap.add_argument("--churn-s", type=float, default=0.0,
                    help="start a short-lived ROS process every this many s (0 = none)")
    ap.add_argument("--nice", type=int, default=None,
                    help="nice of the graph's nodes (default: the tests' real-time nice)")
    ns = ap.parse_args()
    from test_faults import _watch
    from test_graph import STEP_POSE_DEG, plant_at, start_nodes

    tmp = Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    g = RosGraph(tmp, cwd=ROOT)
    print(f"bench_recorder: {ros_helpers.machine_overloaded()[1]}, logs {tmp}", flush=True)
    results = []
    stalls = subprocess.Popen(
        [sys.executable, str(ROOT / "bench" / "machine_stalls.py"),
         "--out", str(tmp / "machine_stalls.txt")], start_new_session=True)
    try:
        nodes = start_nodes(g, plant=plant_at(tmp, STEP_POSE_DEG), nice=ns.nice)
        probe = g.probe("bench_probe")
        w = _watch(probe, commands=False)
        assert _rearm(probe, w), g.outputs()[-3000:]
        for k in range(ns.rounds):
            for v in ns.variants:
                results.append(_phase(g, probe, w, nodes, v, k, ns.duration, tmp, ns.churn_s))
    finally:
        g.close()
        stalls.terminate()  # by PID
        stalls.wait(timeout=10)
    print("summary (mean over rounds):")
    for v in ns.variants:
        rs = [r for r in results if r["variant"] == v]
        if not rs:
            continue
        mean = {key: sum(r["cpu"].get(key, 0.0) for r in rs) / len(rs) for key in rs[0]["cpu"]}
        g10 = sum(r["gaps"][10] for r in rs) / len(rs)
        g50 = sum(r["gaps"][50] for r in rs) / len(rs)
        tr = sum(r["trips"] for r in rs)
        m50 = sum(r["machine"][1] for r in rs) / len(rs)
        extra = ""
        if "missing" in rs[0]:
            extra = (f"; sensors missing {sum(r['missing'] for r in rs)} of "
                     f"{sum(r['sensors'] for r in rs) + sum(r['missing'] for r in rs)}")
        print(f"  {v:6s}: CPU " + " / ".join(f"{n} {c:.0f} %" for n, c in mean.items())
              + f"; gaps > 10 ms {g10:.1f}, > 50 ms {g50:.1f} per phase (machine stalls > 50 ms "
              f"{m50:.1f}); trips {tr}{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
