#!/usr/bin/env python3
"""Benchmark: neutral-after-kill figures and the torque-command gaps at the HI, in real time
(a script, not a test; docs/faults.md).

Starts valve_sim, hardware_interface and osc_controller (real time, the arm at hold_test's
first pose, the sessions at ``--nice``) on an isolated domain (tests/ros_helpers.py) and:

1. ``gaps``: holds for ``--gap-s`` s, then runs hold_test goals for ``--gap-s`` s, and reads
   the HI's own gap figures between receipts of valid torque commands (``hardware_interface:
   commands`` on /diagnostics: p50/p99/max over the last 4000, counts above 10/20/50 ms since
   start): would a watchdog of 20 ms latch spurious faults?
2. ``hi``: ``--episodes`` SIGKILLs of hardware_interface on the held arm (restarting it each
   time): valve_sim's applied spool neutral after its receipt of the last valve command (its
   own stamps, ``applied_neutral_since_s`` / ``last_neutral_after_command_s``); the physical
   spool (< 0.01, /sim/true_state); the tip's motion within 0.5 s.
3. ``ctl``: ``--episodes`` SIGKILLs of osc_controller while holding (restarting it and
   resetting the HI each time): the HI's first neutral valve command after its receipt of the
   last torque command (its stamps), valve_sim's applied neutral after that.

Episodes in which a stall of the machine had already latched the HI (neutral before the
kill) are not timeout episodes: counted separately, not in the figures.

Usage (repo root, venv active): ``python bench/bench_faults.py [--episodes 10] [--gap-s 20]
[--only gaps hi ctl] [--nice -10]``
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import ros_helpers  # noqa: E402
from fault_helpers import (  # noqa: E402
    KillFigures,
    controller_kill_figures,
    hi_fault,
    hi_kill_figures,
    kill,
    motion,
    newest_diag,
    percentiles,
    reset_hi,
    wait_diag,
)
from ros_helpers import RosGraph, stamp_ns  # noqa: E402


def _moving(w, after_ns: int, n: int = 10) -> bool:
    from test_graph import _spool_zero

    vs = list(w.valve)[-n:]
    return len(vs) == n and stamp_ns(vs[0]) > after_ns and not any(_spool_zero(v) for v in vs)


def _rearm(probe, w, attempts: int = 8) -> bool:
    for _ in range(attempts):
        t0 = probe.now_ns()
        if hi_fault(w):
            try:
                reset_hi(probe)
            except AssertionError:
                continue
        if probe.spin_until(lambda t=t0: _moving(w, t), 5.0):
            return True
        wait_diag(w, "hardware_interface: watchdog", lambda d: True, 3.0, after_ns=t0)
    return False


def _gaps(probe, w, seconds: float) -> dict:
    from test_osc_controller_node import GoalClient, make_goal

    out = {}
    _rearm(probe, w)
    for phase in ("idle", "goals"):
        d0 = wait_diag(w, "hardware_interface: commands", lambda d: True, 10.0,
                       after_ns=probe.now_ns())
        t_end = time.monotonic() + seconds
        goals = GoalClient(probe) if phase == "goals" else None
        n_goals = n_ok = 0
        trips0 = newest_diag(w, "hardware_interface: watchdog")
        while time.monotonic() < t_end:
            if goals is None:
                probe.spin_for(min(1.0, t_end - time.monotonic()))
                continue
            _rearm(probe, w, 2)
            status, _res, _ = goals.run(make_goal("hold_test", mode="none"), timeout=30.0)
            n_goals += 1
            n_ok += status == "succeeded"
        d1 = wait_diag(w, "hardware_interface: commands", lambda d: True, 10.0,
                       after_ns=probe.now_ns())
        trips1 = newest_diag(w, "hardware_interface: watchdog")
        v0, v1 = d0[1], d1[1]
        counts = {ms: int(v1[f"command_gaps_over_{ms}ms"]) - int(v0[f"command_gaps_over_{ms}ms"])
                  for ms in (10, 20, 50)}
        n_cmd = int(v1["torque_commands"]) - int(v0["torque_commands"])
        out[phase] = dict(counts=counts, n=n_cmd, p50=float(v1["command_gap_p50_s"]),
                          p99=float(v1["command_gap_p99_s"]), max=float(v1["command_gap_max_s"]),
                          trips=int(trips1[1]["watchdog_trips"]) - int(trips0[1]["watchdog_trips"]),
                          goals=(n_ok, n_goals))
        print(f"  gaps {phase:5s}: {n_cmd} torque commands in {seconds:.0f} s; gaps p50 "
              f"{out[phase]['p50'] * 1e3:.1f} / p99 {out[phase]['p99'] * 1e3:.1f} / max "
              f"{out[phase]['max'] * 1e3:.1f} ms (the last 4000); gaps > 10/20/50 ms: "
              f"{counts[10]}/{counts[20]}/{counts[50]}; watchdog trips (50 ms) "
              f"{out[phase]['trips']}" + (f"; goals succeeded {n_ok}/{n_goals}"
                                          if phase == "goals" else ""), flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--gap-s", type=float, default=20.0)
    ap.add_argument("--only", nargs="*", default=["gaps", "hi", "ctl"])
    ap.add_argument("--nice", type=int, default=-10)
    ns = ap.parse_args()
    from test_faults import _watch
    from test_graph import STEP_POSE_DEG, plant_at, start_nodes

    tmp = Path(tempfile.mkdtemp(prefix="bench_faults_"))
    g = RosGraph(tmp, cwd=ROOT)
    print(f"bench_faults: {ros_helpers.machine_overloaded()[1]}, nice {ns.nice}, logs {tmp}")
    try:
        p = start_nodes(g, plant=plant_at(tmp, STEP_POSE_DEG), nice=ns.nice)
        probe = g.probe("bench_probe")
        w = _watch(probe, commands=False)
        assert _rearm(probe, w), g.outputs()[-3000:]
        if "gaps" in ns.only:
            _gaps(probe, w, ns.gap_s)
        if "hi" in ns.only:
            figs, skipped = [], 0
            while len(figs) < ns.episodes and skipped < 3 * ns.episodes:
                if not _rearm(probe, w):
                    skipped += 1
                    continue
                n_true = w.true.received
                t_kill = probe.now_ns()
                kill(p["hi"])
                fig = hi_kill_figures(w, t_kill, KillFigures("hi"))
                probe.spin_for(0.5)
                fig.tip_m = motion(w.true.since(n_true)).tip_m
                if fig.by_timeout:
                    figs.append(fig)
                else:
                    skipped += 1
                p["hi"] = start_nodes(g, order=("hi",), nice=ns.nice)["hi"]
                p["hi"].wait_for_output(r"realtime: joints", 60.0)
            print(f"  SIGKILL hardware_interface x{len(figs)} ({skipped} not counted): "
                  f"valve_sim applied neutral after its last valve command "
                  f"{percentiles([f.sim_neutral_after_cmd_s for f in figs])} (its stamps); "
                  f"physical spool < 0.01 {percentiles([f.physical_after_s for f in figs])}; "
                  f"tip motion within 0.5 s max "
                  f"{max((f.tip_m for f in figs), default=math.nan) * 1e3:.1f} mm", flush=True)
        if "ctl" in ns.only:
            figs, skipped = [], 0
            while len(figs) < ns.episodes and skipped < 3 * ns.episodes:
                if not _rearm(probe, w):
                    skipped += 1
                    continue
                n_true = w.true.received
                t_kill = probe.now_ns()
                kill(p["ctl"])
                fig = controller_kill_figures(w, t_kill - 10_000_000, KillFigures("ctl"))
                probe.spin_for(0.3)
                fig.tip_m = motion(w.true.since(n_true)).tip_m
                if fig.notes:
                    skipped += 1
                    print(f"    not counted: {fig.notes}")
                else:
                    figs.append(fig)
                p["ctl"] = start_nodes(g, order=("ctl",), nice=ns.nice)["ctl"]
                p["ctl"].wait_for_output(r"hardware fault", 60.0)
            print(f"  SIGKILL osc_controller x{len(figs)} ({skipped} not counted): HI neutral "
                  f"after its last torque command "
                  f"{percentiles([f.hi_neutral_after_cmd_s for f in figs])} (its stamps); "
                  f"valve_sim applied neutral after it "
                  f"{percentiles([f.sim_neutral_after_torque_s for f in figs])}; physical "
                  f"spool < 0.01 {percentiles([f.physical_after_s for f in figs])}; tip "
                  f"motion max {max((f.tip_m for f in figs), default=math.nan) * 1e3:.1f} mm",
                  flush=True)
        print(f"bench_faults: done ({ros_helpers.machine_overloaded()[1]})")
    finally:
        g.close()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())

