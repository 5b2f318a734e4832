#!/usr/bin/env python3
"""The swap, measured: the graph on a driver that is not valve_sim, over the valve class.

For each mode (lockstep, real time) the graph runs once on valve_sim (``driver:=sim``, the
baseline of the same invocation) and once per valve variant on ``tests/contract_driver.py``
(``driver:=external``): a driver written from docs/driver_contract.md alone, with its own arm
model and its own oil columns (about 12x softer than valve_sim's), its valve set by
``--valve first:HZ | second:HZ:ZETA`` and ``--latency-ms``. The hardware interface is
calibrated to that machine the way docs/driver_contract.md section 5 says: the
valve-robust loop's bandwidth (12.5 Hz, config/hardware_interface_realtime.yaml) kept, so
``k_t = 2 pi f_t / k_h`` with the driver's ``k_h`` (a copy of config/ passed as ``config_dir``).

Each run: the controller holds the driver's start pose for ``--hold-s`` (the measured tip's
largest excursion, mm, from ``/osc/tracking``), then ``excavator_goal excavation --mode none
--approach`` (the slow approach to the path's first pose, then the path with feedback only):
the goal's RMS tip error. Prints one row per run and, per mode, each driver's feedback-only
RMS as a multiple of valve_sim's (issue 13: within 1.5x; hold within 5 mm).

``--reset``: a watchdog that latched during start-up or the hold (a saturated machine) is
reset once before the goal, as the test and an operator do; the row says so.

Usage (repo root, venv active): ``python bench/bench_swap.py [--modes lockstep realtime]
[--valves first:160 second:40:0.5+4 ...] [--hold-s 3] [--reset] [--record true]``
(``+N``: N ms of latency).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT / "src", ROOT / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from contract_driver import calibrated_config  # noqa: E402
from ros_helpers import RosGraph, console_script  # noqa: E402

DRIVER = ROOT / "tests" / "contract_driver.py"
DEFAULT_VALVES = ["first:160", "first:30", "second:40:0.5+4", "second:100:0.9+2"]


def _set_nice(launch, nice: int) -> list[str]:
    """Autogroup nice ``nice`` for the launcher's time-critical nodes (not the recorder)."""
    from ros_helpers import descendants, set_autogroup_nice

    done = []
    for pid in descendants(launch.pid):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        for node in ("valve_sim", "hardware_interface", "osc_controller"):
            if f"/{node} " in cmd or cmd.endswith(f"/{node}"):
                note = set_autogroup_nice(pid, nice)
                done.append(f"{node}:{nice}" if not note else note)
    return done


def _reset_if_latched(probe, diags) -> str:
    """Reset the HI once if its watchdog latched before the goal (fault_helpers, as the test
    does); what was done ("" = nothing latched)."""
    from fault_helpers import reset_if_latched

    latched, ok = reset_if_latched(probe, diags)
    return f"reset ({latched[:60]}): {'ok' if ok else 'failed'}" if latched else ""


def run_one(work: Path, name: str, lockstep: bool, valve: str | None, hold_s: float,
            config: Path | None, record: bool = False, nice: int = 0,
            driver: Path = DRIVER, reset: bool = False) -> dict:
    """One graph: hold, then the excavation path with feedback only. ``valve`` None =
    valve_sim; ``record``: with the launch file's recorder; ``reset``: reset a watchdog that
    latched before the goal, once."""
    from diagnostic_msgs.msg import DiagnosticArray

    from excavator_control.nodes.qos import STATUS
    from excavator_msgs.msg import TaskSpaceTracking

    g = RosGraph(work / name, cwd=work)
    res: dict = {"name": name, "mode": "lockstep" if lockstep else "realtime", "record": record}
    try:
        args = ["excavator_launch", f"lockstep:={'true' if lockstep else 'false'}",
                f"record:={'true' if record else 'false'}", f"session:={name}",
                f"driver:={'sim' if valve is None else 'external'}"]
        if config is not None:
            args.append(f"config_dir:={config}")
        launch = g.start(args, name="launch")
        drv = None
        if valve is not None:
            spec, _, lat = valve.partition("+")
            drv = g.start([sys.executable, str(driver), *(["--lockstep"] if lockstep else []),
                           "--valve", spec, "--latency-ms", lat or "0"], name="contract_driver")
        probe = g.probe("swap_probe")
        track = probe.subscribe("/osc/tracking", TaskSpaceTracking, STATUS, maxlen=None)
        diags = probe.subscribe("/diagnostics", DiagnosticArray, STATUS, maxlen=200)
        if not probe.spin_until(lambda: len(track) > 50, 120.0):
            res["error"] = "no /osc/tracking: " + g.outputs()[-2000:]
            return res
        if nice:
            res["nice"] = _set_nice(launch, nice)
        # the hold: the measured tip over hold_s of the controller's own (stamp) time
        probe.spin_for(1.0)
        n0 = len(track)

        def span_s() -> float:
            s = track[n0:]
            if len(s) < 2:
                return 0.0
            a, b = s[0].header.stamp, s[-1].header.stamp
            return (b.sec - a.sec) + (b.nanosec - a.nanosec) * 1e-9

        probe.spin_until(lambda: span_s() >= hold_s, 120.0)
        poses = np.array([m.actual_pose[:2] for m in track[n0:]])
        res["hold_mm"] = float(np.max(np.linalg.norm(poses - poses[0], axis=1))) * 1e3
        if reset:
            res["reset"] = _reset_if_latched(probe, diags)
        t0 = time.monotonic()
        r = subprocess.run([console_script("excavator_goal"), "excavation", "--mode", "none",
                            "--approach", "--json", "--timeout", "600"], cwd=work,
                           env=dict(os.environ, **g.env), capture_output=True, text=True,
                           timeout=900)
        res["goal_wall_s"] = time.monotonic() - t0
        try:
            out = json.loads(r.stdout.strip().splitlines()[-1])
        except (IndexError, json.JSONDecodeError):
            out = {"status": f"exit {r.returncode}", "message": r.stderr[-300:]}
        res["status"] = out.get("status")
        result = out.get("result") or {}
        res["rms_mm"] = float(result.get("rms_tip_error_m", math.nan)) * 1e3
        res["message"] = result.get("message", out.get("message", ""))
        if drv is not None:
            drv.stop(timeout=10)
        launch.stop(timeout=30)
    finally:
        g.close()
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modes", nargs="+", default=["lockstep", "realtime"],
                    choices=("lockstep", "realtime"))
    ap.add_argument("--valves", nargs="+", default=DEFAULT_VALVES,
                    help="contract_driver valves: first:HZ or second:HZ:ZETA, +N = N ms latency")
    ap.add_argument("--hold-s", type=float, default=3.0)
    ap.add_argument("--record", nargs="+", default=["false"], choices=("false", "true"),
                    help="with the recorder (record:=true) or not; both = each run twice, "
                    "interleaved")
    ap.add_argument("--nice", type=int, default=0,
                    help="autogroup nice of valve_sim, hardware_interface and osc_controller, "
                    "set from outside once they run (the driver and the recorder stay at 0)")
    ap.add_argument("--drivers", nargs="+", type=lambda x: Path(x).resolve(), default=[DRIVER],
                    help="driver scripts to compare (each valve run once per driver, "
                    "interleaved; default tests/contract_driver.py)")
    ap.add_argument("--reset", action="store_true",
                    help="reset the HI once if its watchdog latched before the goal (as the "
                    "test does), and say so in the row")
    ap.add_argument("--keep", action="store_true",
                    help="keep each run's logs (and bags) in a directory that is printed")
    a = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_swap_") as d:
        work = Path(tempfile.mkdtemp(prefix="bench_swap_")) if a.keep else Path(d)
        if a.keep:
            print(f"logs and bags kept in {work}", flush=True)
        cfg = calibrated_config(work / "config_contract_driver")
        for mode in a.modes:
            ls = mode == "lockstep"
            names: dict[str, int] = {}
            runs = [(None, None)] + [(v, d) for v in a.valves for d in a.drivers]
            for v, drv in runs:
                for rec in (r == "true" for r in a.record):
                    tag = "valve_sim" if v is None else v.replace(":", "_").replace("+", "p")
                    if drv is not None and len(a.drivers) > 1:
                        tag += f"_{drv.stem}"
                    name = f"{mode}_{'rec' if rec else 'norec'}_{tag}"
                    names[name] = names.get(name, 0) + 1
                    name += f"_{names[name]}" if names[name] > 1 else ""  # listed twice
                    rows.append(run_one(work, name, ls, v, a.hold_s,
                                        None if v is None else cfg, rec, a.nice,
                                        drv or DRIVER, a.reset))
                    print(json.dumps(rows[-1]), flush=True)
    print(f"\nload average {load0:.2f} -> {os.getloadavg()[0]:.2f}")
    print(f"{'mode':9} {'rec':4} {'driver / valve':22} {'hold mm':>8} {'fb RMS mm':>10} "
          f"{'x sim':>6}  status")
    for mode in a.modes:
        for r in (r for r in rows if r["mode"] == mode):
            base = next((b for b in rows if b["mode"] == mode and b["record"] == r["record"]
                         and b["name"].endswith("valve_sim")), {})
            ok = r.get("status") == "succeeded" and base.get("status") == "succeeded"
            ratio = r["rms_mm"] / base["rms_mm"] if ok else math.nan
            label = ("valve_sim" if r is base
                     else "contract " + r["name"].split("_", 2)[2])
            print(f"{mode:9} {'yes' if r['record'] else 'no':4} {label:22} "
                  f"{r.get('hold_mm', math.nan):8.2f} "
                  f"{r.get('rms_mm', math.nan):10.1f} {ratio:6.2f}  {r.get('status')} "
                  f"{'(after a reset) ' if r.get('reset') else ''}"
                  f"{r.get('message', r.get('error', ''))[:60]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
