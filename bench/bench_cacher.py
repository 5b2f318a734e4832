"""Benchmark: compensation cacher speed as a multiple of real time, and the wall time of the
whole experiments command (E1-E5, offline). Prints figures; asserts nothing.

    python bench/bench_cacher.py [--skip-experiments]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time

from excavator_control.core.cacher import CacheSpec, cache_trajectory
from excavator_control.core.model import load_model_params
from excavator_control.core.osc import TaskGains
from excavator_control.core.paths import config_dir
from excavator_control.core.trajectory import load_trajectory


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skip-experiments", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    c = config_dir()
    model, arm = load_model_params(c / "model.yaml")
    print(
        f"{'trajectory':12s} {'cache':22s} {'sim s':>6s} {'wall s (median)':>16s} {'x real time':>12s}"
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
            print(
                f"{name:12s} {label:22s} {table.end_time_s:6.1f} {w:16.3f} {table.end_time_s / w:12.1f}"
            )
    if not a.skip_experiments:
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
            )
            wall = time.perf_counter() - t0
        if r.returncode != 0:
            print(r.stderr, file=sys.stderr)
            return 1
        print(f"experiments command (E1-E5 + gain-limit search, no figures): {wall:.1f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
