#!/usr/bin/env python3
"""What loading and validating a feedforward table costs (a script, not a test).

``load_table`` (ZIP container, the metadata member's CRC-32 (the arrays' run only when the
payload hash mismatches), metadata, shapes, payload sha256, model / controller hashes, finite
values, uniform time) of two tables: a real one's size
(13 s at 500 Hz, the excavation) and bench_graph's large one (60 s at 2 kHz, ~10 MB, the
``goals`` phase validates one every 0.25 s). Median wall and thread-CPU time over ``--n``
loads. ``--other-src DIR`` runs the same measurement with another source tree's ``src/`` (a
``git worktree`` of an earlier commit) in a subprocess right after, for a ratio from the same
minute; ``--rounds`` alternates the two.

``python bench/bench_table_load.py [--n 20] [--rounds 3] [--other-src DIR]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def measure(n: int) -> dict[str, tuple[float, float]]:
    """{table: (median wall ms, median thread CPU ms)} of ``n`` loads each."""
    sys.path.insert(0, str(ROOT / "bench"))
    import numpy as np
    from bench_graph import make_long_trajectory

    from excavator_control.core.table import FeedforwardTable, load_table

    out = {}
    with tempfile.TemporaryDirectory(prefix="bench_table_load_") as tmp:
        d = Path(tmp)
        (d / "trajectories").mkdir()
        _, big = make_long_trajectory(d / "trajectories", 60.0)
        m = 13 * 500 + 1  # (the cacher's tables: efforts + 4 arrays of 3 per sample)
        small = FeedforwardTable.create(
            np.ones((m, 3)), rate_hz=500.0, joint_names=["boom", "arm", "bucket"],
            trajectory_name="real_size", trajectory_hash="0" * 64, model={"m": 1},
            controller={"k": 1}, creator_tool="bench_table_load", creator_version="0",
            extras={f"x{i}": np.ones((m, 3)) for i in range(4)},
            extra_units={f"x{i}": "1" for i in range(4)}).save(d / "real_size.fftable.npz")
        for label, path in (("real size (13 s at 500 Hz)", small), ("bench (60 s at 2 kHz)", big)):
            load_table(path)  # (page cache warm, imports done)
            wall, cpu = [], []
            for _ in range(n):
                w0, c0 = time.perf_counter(), time.thread_time()
                load_table(path)
                cpu.append(time.thread_time() - c0)
                wall.append(time.perf_counter() - w0)
            mb = path.stat().st_size / 1e6
            out[f"{label}, {mb:.1f} MB"] = (statistics.median(wall) * 1e3,
                                          statistics.median(cpu) * 1e3)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20, help="loads per table and round")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--other-src", type=Path, help="another source tree's src/ to compare")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.json:
        print(json.dumps(measure(args.n)))
        return 0
    runs: dict[str, list[dict[str, tuple[float, float]]]] = {"this": [], "other": []}
    for _ in range(args.rounds):
        for which in ("this", "other") if args.other_src else ("this",):
            env = dict(os.environ)
            src = args.other_src.resolve() if which == "other" else ROOT / "src"
            env["PYTHONPATH"] = os.pathsep.join([str(src), env.get("PYTHONPATH", "")])
            res = subprocess.run([sys.executable, __file__, "--json", "--n", str(args.n)],
                                 env=env, capture_output=True, text=True, check=True)
            runs[which].append(json.loads(res.stdout.strip().splitlines()[-1]))
    for label in runs["this"][0]:
        line = [f"{label}:"]
        for which in ("this", "other"):
            if not runs[which]:
                continue
            w = statistics.median(r[label][0] for r in runs[which])
            c = statistics.median(r[label][1] for r in runs[which])
            line.append(f"{which} wall {w:6.2f} ms, CPU {c:6.2f} ms")
        if runs["other"]:
            ratio = (statistics.median(r[label][0] for r in runs["this"])
                     / statistics.median(r[label][0] for r in runs["other"]))
            line.append(f"this / other {ratio:.2f}x")
        print("  ".join(line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
