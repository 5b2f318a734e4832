#!/usr/bin/env python3
"""Benchmark: neutral-after-kill figures and the torque-command gaps at the HI, in real time
(a script, not a test; docs/faults.md).

Starts valve_sim, hardware_interface and osc_controller (real time, the arm at hold_test's
first pose, the sessions at ``--nice``) on an isolated domain (tests/ros_helpers.py) and:

1. ``gaps``: holds for ``--gap-s`` s, then runs hold_test goals for ``--gap-s`` s, and reads
   the HI's own gap figures between receipts of valid torque commands (``hardware_interface:
   commands`` on /diagnostics: p50/p99/max over the last 4000, counts above 10/20/50 ms since
   start), and the HI's watchdog holds (a gap > ``watchdog_timeout_s``: neutral, then
   resumed) and trips (> ``watchdog_latch_s``: latched) in each phase.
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
    armed,
    controller_kill_figures,
    hi_fault,
    hi_kill_figures,
    hi_kill_motion,
    kill,
    motion,
    newest_diag,
    percentiles,
    reset_hi,
    wait_diag,
)
from ros_helpers import RosGraph, stamp_ns  # noqa: E402


def _pct(xs, unit: str, fmt: str = ".1f") -> str:
    import numpy as np

    a = np.array([x for x in xs if math.isfinite(x)])
    if not len(a):
        return "n/a"
    return (f"p50 {np.percentile(a, 50):{fmt}} / p99 {np.percentile(a, 99):{fmt}} / max "
            f"{a.max():{fmt}} {unit} (n={len(a)})")


def _rearm(probe, w, attempts: int = 8) -> bool:
    """Reset a latched HI fault until the HI is armed and valve_sim's applied spool open, on
    their own statuses stamped after the attempt began (fault_helpers.armed; the probe's copy
    of the command streams lags behind the nodes, and the bench does not take them)."""
    for _ in range(attempts):
        t0 = probe.now_ns()
        if hi_fault(w):
            try:
                reset_hi(probe)
            except AssertionError:
                continue
        if probe.spin_until(lambda t=t0: armed(w, t), 5.0):
            return True
        wait_diag(w, "hardware_interface: watchdog", lambda d: True, 3.0, after_ns=t0)
    return False


def _gaps(probe, w, seconds: float) -> dict:
    from test_osc_controller_node import GoalClient, make_goal

    out = {}
    _rearm(probe, w)
    for phase in ("idle", "goals"):
        t_phase = probe.now_ns()
        d0 = wait_diag(w, "hardware_interface: commands", lambda d: True, 10.0,
                       after_ns=t_phase)
        s0 = wait_diag(w, "valve_sim: driver", lambda d: True, 10.0, after_ns=t_phase)
        n_true = w.true.received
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
        s1 = wait_diag(w, "valve_sim: driver", lambda d: True, 10.0, after_ns=probe.now_ns())
        dec = {k: int(s1[1].get(k, 0)) - int(s0[1].get(k, 0))
               for k in ("commands_decayed", "commands_decayed_below_10pct", "skipped_steps")}
        t_a = s0[0]
        m = motion(x for x in w.true.since(max(0, n_true - 200)) if t_a <= stamp_ns(x) <= s1[0])
        v0, v1 = d0[1], d1[1]
        counts = {ms: int(v1[f"command_gaps_over_{ms}ms"]) - int(v0[f"command_gaps_over_{ms}ms"])
                  for ms in (10, 20, 50)}
        n_cmd = int(v1["torque_commands"]) - int(v0["torque_commands"])
        out[phase] = dict(counts=counts, n=n_cmd, p50=float(v1["command_gap_p50_s"]),
                          p99=float(v1["command_gap_p99_s"]), max=float(v1["command_gap_max_s"]),
                          trips=int(trips1[1]["watchdog_trips"]) - int(trips0[1]["watchdog_trips"]),
                          holds=(int(trips1[1].get("watchdog_holds", 0))
                                 - int(trips0[1].get("watchdog_holds", 0))),
                          goals=(n_ok, n_goals))
        wd = trips1[1]
        print(f"  gaps {phase:5s}: {n_cmd} torque commands in {seconds:.0f} s; gaps p50 "
              f"{out[phase]['p50'] * 1e3:.1f} / p99 {out[phase]['p99'] * 1e3:.1f} / max "
              f"{out[phase]['max'] * 1e3:.1f} ms (the last 4000); gaps > 10/20/50 ms: "
              f"{counts[10]}/{counts[20]}/{counts[50]}; watchdog holds "
              f"({float(wd['watchdog_timeout_s']) * 1e3:.0f} ms) {out[phase]['holds']}, trips "
              f"({float(wd.get('watchdog_latch_s', wd['watchdog_timeout_s'])) * 1e3:.0f} ms) "
              f"{out[phase]['trips']}" + (f"; goals succeeded {n_ok}/{n_goals}"
                                          if phase == "goals" else ""), flush=True)
        print(f"    valve_sim: stale commands decayed {dec['commands_decayed']}, below 10 % "
              f"{dec['commands_decayed_below_10pct']}, skipped steps {dec['skipped_steps']}; "
              f"ground truth: {m}", flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--gap-s", type=float, default=20.0)
    ap.add_argument("--only", nargs="*", default=["gaps", "hi", "ctl"])
    ap.add_argument("--nice", type=int, default=-10)
    ap.add_argument("--hi-mid-goal", action="store_true",
                    help="kill the HI 0.3 s into a hold_test goal (an open spool) instead of "
                    "on the held arm")
    ap.add_argument("--sim", nargs="*", default=[], metavar="NAME:=VALUE",
                    help="valve_sim parameter overrides, e.g. command_decay_tau_s:=0.005")
    ns = ap.parse_args()
    from test_faults import _watch
    from test_graph import STEP_POSE_DEG, plant_at, start_nodes

    tmp = Path(tempfile.mkdtemp(prefix="bench_faults_"))
    g = RosGraph(tmp, cwd=ROOT)
    print(f"bench_faults: {ros_helpers.machine_overloaded()[1]}, nice {ns.nice}, logs {tmp}")
    try:
        import yaml

        sim_over = {k: yaml.safe_load(v) for k, v in (a.split(":=", 1) for a in ns.sim)}
        print(f"  valve_sim overrides: {sim_over}")
        p = start_nodes(g, plant=plant_at(tmp, STEP_POSE_DEG), nice=ns.nice, sim=sim_over)
        probe = g.probe("bench_probe")
        w = _watch(probe, commands=False)
        assert _rearm(probe, w), g.outputs()[-3000:]
        if "gaps" in ns.only:
            _gaps(probe, w, ns.gap_s)
        if "hi" in ns.only:
            figs, skipped, spools, goals = [], 0, [], None
            while len(figs) < ns.episodes and skipped < 3 * ns.episodes:
                if not _rearm(probe, w):
                    skipped += 1
                    continue
                if ns.hi_mid_goal:
                    from test_faults import KILL_AFTER_S
                    from test_osc_controller_node import GoalClient, make_goal

                    if goals is None:
                        goals = GoalClient(probe)
                    try:
                        _h, fb = goals.send(make_goal("hold_test", mode="none"))
                    except AssertionError as exc:  # refused (e.g. too far from its start)
                        print(f"    goal not accepted: {exc}")
                        skipped += 1
                        continue
                    if not probe.spin_until(lambda fb=fb: fb and fb[-1].time_from_start_s
                                            > KILL_AFTER_S, 10.0):
                        skipped += 1
                        continue
                n_true = w.true.received
                t_kill = probe.now_ns()
                kill(p["hi"])
                fig = hi_kill_figures(w, t_kill, KillFigures("hi"))
                fig, _m = hi_kill_motion(w, n_true, t_kill, fig)
                # the physical spool (ground truth, valve_sim's stamps) in the 0.5 s before
                # the kill (holding) and after it (the held last command, then neutral)
                st = [s for s in w.true.since(max(0, n_true - 200))]
                pre = [max(abs(x) for x in s.spool) for s in st
                       if t_kill - 500_000_000 <= stamp_ns(s) < t_kill]
                post = [max(abs(x) for x in s.spool) for s in st
                        if t_kill <= stamp_ns(s) <= t_kill + 100_000_000]
                if fig.by_timeout:
                    figs.append(fig)
                    spools.append((max(pre, default=math.nan), max(post, default=math.nan),
                                   sum(pre) / max(len(pre), 1)))
                    print(f"    episode {len(figs)}: neutral "
                          f"{fig.sim_neutral_after_cmd_s * 1e3:.1f} ms after the last command; "
                          f"tip {fig.tip_m * 1e3:.1f} mm; physical "
                          f"|spool| holding max {spools[-1][0]:.2f} mean {spools[-1][2]:.2f}, "
                          f"after the kill max {spools[-1][1]:.2f}", flush=True)
                else:
                    skipped += 1
                p["hi"] = start_nodes(g, order=("hi",), nice=ns.nice)["hi"]
                p["hi"].wait_for_output(r"realtime: joints", 60.0)
            print(f"  SIGKILL hardware_interface x{len(figs)} ({skipped} not counted): "
                  f"valve_sim applied neutral after its last valve command "
                  f"{percentiles([f.sim_neutral_after_cmd_s for f in figs])} (its stamps), its "
                  f"last open step ended {percentiles([f.sim_open_after_cmd_s for f in figs])} "
                  f"after it; stalls: {[n for f in figs for n in f.notes]}; "
                  f"physical spool < 0.01 {percentiles([f.physical_after_s for f in figs])}; "
                  f"tip motion within 0.5 s {_pct([f.tip_m * 1e3 for f in figs], 'mm')}; "
                  f"physical |spool| in the 0.5 s before the kill (holding): max "
                  f"{_pct([x[0] for x in spools], '', '.2f')}, mean "
                  f"{_pct([x[2] for x in spools], '', '.2f')}; in the 0.1 s after it: max "
                  f"{_pct([x[1] for x in spools], '', '.2f')}", flush=True)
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
                probe.spin_until(lambda t=t_kill: w.true.last is not None
                                 and stamp_ns(w.true.last) > t + 300_000_000, 10.0)
                fig.tip_m = motion(s for s in w.true.since(max(0, n_true - 200))
                                   if t_kill <= stamp_ns(s) <= t_kill + 300_000_000).tip_m
                # the HI's longest hot-path publish since start (a publish that blocked after
                # the peer's death holds the HI's whole loop: docs/faults.md "Watchdog")
                cm = wait_diag(w, "hardware_interface: commands", lambda d: True, 5.0,
                               after_ns=t_kill)
                pub_max = float(cm[1]["publish_max_s"]) if cm else math.nan
                print(f"    episode: HI neutral {fig.hi_neutral_after_cmd_s * 1e3:.1f} ms, "
                      f"valve_sim {fig.sim_neutral_after_torque_s * 1e3:.1f} ms after the HI's "
                      f"last torque command (by its timeout: {fig.by_timeout}); HI publish max "
                      f"so far {pub_max * 1e3:.1f} ms", flush=True)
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

