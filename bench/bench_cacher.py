"""Benchmark: compensation cacher speed as a multiple of real time, and the wall time of the
whole experiments command (E1-E5, offline). Prints figures; asserts nothing.

Each cache is timed on the compiled path (numba, closed-form rigid body, the whole table in
one compiled loop: ``fastdyn.cache_run``), on the per-sample loop it replaced (the same kernels
called once per sample from Python: ``cacher._run_stepwise``) and on the reference path
(pinocchio + Python loops, ``fastdyn.AVAILABLE = False``), in the same run;
``--reference-experiments`` also times the experiments command with ``EXCAVATOR_NO_NUMBA=1``
(slow: ~90 s on a quiet 2-core machine).

    python bench/bench_cacher.py [--skip-experiments] [--reference-experiments] [--repeats N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

from excavator_control.core import cacher, fastdyn
from excavator_control.core.cacher import CacheSpec, cache_trajectory
from excavator_control.core.model import load_model_params
from excavator_control.core.osc import TaskGains
from excavator_control.core.paths import config_dir
from excavator_control.core.trajectory import load_trajectory


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skip-experiments", action="store_true")
    ap.add_argument("--reference-experiments", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    c = config_dir()
    model, arm = load_model_params(c / "model.yaml")
    compiled = fastdyn.AVAILABLE
    print(f"compiled path: {'numba' if compiled else 'NOT AVAILABLE (reference only)'}")
    print(
        f"{'trajectory':12s} {'cache':22s} {'sim s':>6s} {'wall s (median)':>16s} "
        f"{'x real time':>12s} {'per-sample loop':>16s}"
        f" {'ref x real time':>16s} {'speed-up':>9s} {'max |diff| N m':>15s}"
    )
    for name in ("excavation", "step_x"):
        traj = load_trajectory(c / "trajectories" / f"{name}.yaml")
        for label, spec in (
            ("3 Hz compliant 500 Hz", CacheSpec(TaskGains.uniform(3.0, 0.7))),
            ("12 Hz stiff 500 Hz", CacheSpec(TaskGains.uniform(12.0, 0.7), compliant=False)),
        ):
            walls = []
            for _ in range(a.repeats):
                t0 = time.perf_counter()
                table = cache_trajectory(model, arm, traj, spec)
                walls.append(time.perf_counter() - t0)
            w = statistics.median(walls)
            # the per-sample loop (the compiled path before the whole-table kernel)
            compiled_loop = cacher._run_compiled
            cacher._run_compiled = cacher._run_stepwise
            try:
                steps = []
                for _ in range(a.repeats):
                    t0 = time.perf_counter()
                    stepwise = cache_trajectory(model, arm, traj, spec)
                    steps.append(time.perf_counter() - t0)
            finally:
                cacher._run_compiled = compiled_loop
            ws = statistics.median(steps)
            assert (stepwise.effort_nm == table.effort_nm).all()
            # the reference path once (it is the slow one)
            fastdyn.AVAILABLE = False
            try:
                t0 = time.perf_counter()
                ref = cache_trajectory(model, arm, traj, spec)
                wr = time.perf_counter() - t0
            finally:
                fastdyn.AVAILABLE = compiled
            diff = float(abs(table.effort_nm - ref.effort_nm).max())
            print(
                f"{name:12s} {label:22s} {table.end_time_s:6.1f} {w:16.3f} "
                f"{table.end_time_s / w:12.1f} {table.end_time_s / ws:16.1f}"
                f" {ref.end_time_s / wr:16.1f} {wr / w:8.1f}x {diff:15.2e}"
            )
    if not a.skip_experiments:
        runs = [("compiled", {})]
        if a.reference_experiments:
            runs.append(("reference (EXCAVATOR_NO_NUMBA=1)", {"EXCAVATOR_NO_NUMBA": "1"}))
        for label, env in runs:
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                r = subprocess.run(
                    [
                        sys.executable,
                        "-m",
                        "excavator_sim.tools.experiments",
                        "--out",
                        d,
                        "--no-figures",
                    ],
                    capture_output=True,
                    text=True,
                    env={**os.environ, **env},
                )
                wall = time.perf_counter() - t0
            if r.returncode != 0:
                print(r.stderr, file=sys.stderr)
                return 1
            print(
                f"experiments command (E1-E5 + gain-limit search, no figures), {label}: "
                f"{wall:.1f} s wall"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
