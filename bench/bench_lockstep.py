#!/usr/bin/env python3
"""Lockstep speed: the deterministic graph's real-time factor beside its DDS floor, one run.

Two phases in one invocation (this machine's absolute speed moves 2-5x from minute to minute;
the ratio to the floor of the same run is the figure):

1. **floor**: ``bench/floor_nodes.py --lockstep`` (three processes, the lockstep protocol with
   the graph's topics, types and QoS, no work in the callbacks): steps per wall second;
2. **graph**: ``excavator_launch lockstep:=true record:=false`` holding its start pose (the
   real nodes, valve_sim owning ``/clock``): ``real_time_factor`` from valve_sim's
   ``/diagnostics`` (sim seconds per wall second over each report period).

Prints steps/s and the real-time factor of each, the graph's share of the floor, and the load
average. ``--goal`` also sends the main job's cached excavation goal once the hold is measured
(13 s of sim time) and reports the goal's real-time factor.

Usage (repo root, venv active): ``python bench/bench_lockstep.py [--duration 10]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT / "src", ROOT / "tests", ROOT / "bench"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from ros_helpers import RosGraph, cpu_seconds  # noqa: E402

FLOOR = ROOT / "bench" / "floor_nodes.py"
STEP_S = 0.002


def _values(arr, name_prefix: str) -> dict | None:
    for s in arr.status:
        if s.name.startswith(name_prefix):
            return {kv.key: kv.value for kv in s.values}
    return None


def child_pids(pid: int) -> dict[str, int]:
    """Descendant processes of ``pid`` by name (``/proc/<pid>/task/*/children``)."""
    out: dict[str, int] = {}
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            for task in Path(f"/proc/{p}/task").iterdir():
                todo.extend(int(c) for c in (task / "children").read_text().split())
            if p != pid:
                cmd = Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0")
                name = next((Path(c.decode()).name for c in cmd[:2]
                             if c and not c.decode().endswith(("python", "python3"))), "?")
                out[name] = p
        except OSError:
            continue
    return out


def run_floor(work: Path, duration: float, executor: str) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray

    from excavator_control.nodes.qos import STATUS

    g = RosGraph(work / "floor_lockstep", cwd=ROOT)
    try:
        procs = {role: g.start([sys.executable, str(FLOOR), role, "--lockstep", "--executor",
                                executor], name=f"floor_{role}")
                 for role in ("sim", "hi", "ctrl")}
        probe = g.probe("floor_probe")
        reports = probe.subscribe("/floor/report", DiagnosticArray, STATUS, maxlen=1000)
        if not probe.spin_until(lambda: len(reports) > 1, 30.0):
            raise RuntimeError("lockstep floor did not come up:\n" + g.outputs()[-3000:])
        n0 = reports.received
        cpu0 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
        t0 = time.monotonic()
        probe.spin_for(duration)
        wall = time.monotonic() - t0
        cpu = {k: (cpu_seconds(p.pid) - cpu0[k]) / wall * 100.0 for k, p in procs.items()}
        steps = wall_s = 0.0
        for arr in reports.since(n0):
            v = _values(arr, "floor: sim")
            if v:
                steps += float(v["steps"])
                wall_s += float(v["wall_s"])
        for p in procs.values():
            p.stop()
    finally:
        g.close()
    rate = steps / wall_s if wall_s else float("nan")
    return dict(steps_per_s=rate, rtf=rate * STEP_S, cpu=cpu)


def run_graph(work: Path, duration: float, goal: bool, launch_args: list[str],
              launch_file: str | None = None, name: str = "") -> dict:
    from diagnostic_msgs.msg import DiagnosticArray

    from excavator_control.nodes.qos import STATUS

    g = RosGraph(work / f"graph_lockstep_{name or 'default'}", cwd=ROOT)
    try:
        launch = g.start(["excavator_launch", *([launch_file] if launch_file else []),
                          "lockstep:=true", "record:=false", *launch_args], name="launch")
        probe = g.probe("bench_probe")
        diags = probe.subscribe("/diagnostics", DiagnosticArray, STATUS, maxlen=None)

        def rtf_samples(n_from: int) -> list[float]:
            out = []
            for arr in diags.since(n_from):
                v = _values(arr, "valve_sim: driver")
                if v and float(v.get("real_time_factor", 0.0)) > 0:
                    out.append(float(v["real_time_factor"]))
            return out

        if not probe.spin_until(lambda: len(rtf_samples(0)) > 2, 90.0):
            raise RuntimeError("lockstep graph did not come up:\n" + g.outputs()[-3000:])
        probe.spin_for(2.0)
        n0 = diags.received
        kids = child_pids(launch.pid)
        cpu0 = {k: cpu_seconds(p) for k, p in kids.items()}
        t0 = time.monotonic()
        probe.spin_for(duration)
        wall = time.monotonic() - t0
        cpu = {k: (cpu_seconds(p) - cpu0[k]) / wall * 100.0 for k, p in kids.items()}
        hold = rtf_samples(n0)
        res = dict(hold_rtf=float(np.mean(hold)) if hold else float("nan"),
                   hold_min=float(np.min(hold)) if hold else float("nan"), cpu=cpu)
        if goal:
            import subprocess

            t0 = time.monotonic()
            n1 = diags.received
            env = dict(os.environ, **g.env)
            r = subprocess.run(["excavator_goal", "excavation", "--mode", "none"], env=env,
                               capture_output=True, text=True, timeout=900)
            res["goal_wall_s"] = time.monotonic() - t0
            res["goal_rc"] = r.returncode
            probe.spin_for(0.6)
            s = rtf_samples(n1)
            res["goal_rtf"] = float(np.mean(s)) if s else float("nan")
        launch.stop(timeout=30)
    finally:
        g.close()
    return res


def _variant_args(work: Path, variant: str) -> list[str]:
    """Launch arguments of a graph variant (``every``: a copy of config/ whose controller
    answers every joint state)."""
    if variant == "one_process":
        return ["one_process:=true"]
    if variant == "every":
        import shutil

        cfg = work / "config_every"
        if not cfg.exists():
            shutil.copytree(ROOT / "config", cfg)
            f = cfg / "osc_controller.yaml"
            text = f.read_text()
            if "lockstep_answer: due" not in text:
                raise SystemExit(f"bench_lockstep: no 'lockstep_answer: due' in {f}")
            f.write_text(text.replace("lockstep_answer: due", "lockstep_answer: every"))
        return [f"config_dir:={cfg}"]
    return []


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="s per phase (default 10)")
    ap.add_argument("--executor", choices=("events", "single"), default="events",
                    help="the floor's executor (the graph's comes from its YAML files)")
    ap.add_argument("--goal", action="store_true",
                    help="also run a feedback-only excavation goal and time it")
    ap.add_argument("--variants", nargs="+", default=["separate", "every", "one_process"],
                    choices=("separate", "every", "one_process"),
                    help="graph variants: separate (three processes), every (separate, the "
                         "controller's lockstep_answer: every, the protocol before 'due': the "
                         "HI waits on every reading), one_process (valve_sim and "
                         "hardware_interface in one, launch one_process:=true)")
    ap.add_argument("--launch-file", default=None,
                    help="another launch file for the graph (default: the package's)")
    args = ap.parse_args(argv)
    import tempfile

    with tempfile.TemporaryDirectory(prefix="bench_lockstep_") as d:
        work = Path(d)
        load0 = os.getloadavg()[0]
        floor = run_floor(work, args.duration, args.executor)
        # a list, not a dict: a variant named twice (A B A B) is measured twice, interleaved
        graphs = [(v, run_graph(work, args.duration, args.goal, _variant_args(work, v),
                                args.launch_file, name=f"{v}_{i}"))
                  for i, v in enumerate(args.variants)]
        load1 = os.getloadavg()[0]
    print(f"load average {load0:.2f} -> {load1:.2f}")
    print(f"floor (lockstep protocol, no work): {floor['steps_per_s']:.0f} steps/s = "
          f"{floor['rtf']:.2f}x real time; CPU % of a core "
          + " / ".join(f"{k} {v:.0f}" for k, v in floor["cpu"].items()))
    for name, graph in graphs:
        print(f"graph {name}, hold: {graph['hold_rtf']:.2f}x real time (min report "
              f"{graph['hold_min']:.2f}), {graph['hold_rtf'] / floor['rtf']:.2f} of the floor; "
              "CPU % of a core " + " / ".join(f"{k} {v:.0f}" for k, v in graph["cpu"].items()))
        if "goal_rtf" in graph:
            print(f"graph {name}, goal (feedback-only excavation, 13 s sim): "
                  f"{graph['goal_rtf']:.2f}x real time, {graph['goal_wall_s']:.1f} s wall incl. "
                  f"the client (exit {graph['goal_rc']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
