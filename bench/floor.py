"""Run the DDS floor (bench/floor_nodes.py) and measure it like bench_graph measures the graph.

``run_floor(work, duration, executor)`` starts the three floor processes on an isolated domain,
lets them run ``duration`` s after a warm-up and returns the same figures bench_graph prints for
the real graph: answer latency at the driver (sensor stamp -> ValveCommand received), sensor
stamp -> torque command, sensor stamp -> first valve command after it, CPU per process.
"""

from __future__ import annotations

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


def answer_latencies(diags) -> np.ndarray:
    """Answer latencies (s) from the driver's reports (floor sim or valve_sim)."""
    out: list[float] = []
    for arr in diags:
        for s in arr.status:
            for kv in s.values:
                if kv.key == "answer_latency_ns" and kv.value:
                    out.extend(int(x) * 1e-9 for x in kv.value.split(","))
    return np.array(out)


def run_floor(work: Path, duration: float, executor: str = "events", warmup: float = 2.0,
              rate: float = 500.0, ctrl_rate: float = 200.0, recorder_factory=None,
              wire: str = "typed") -> dict:
    """Start the floor graph, measure for ``duration`` s; returns a dict of figures.
    ``wire``: ``typed`` (rclpy's message objects) or ``raw`` (node_kit/wire.py's bytes)."""
    from diagnostic_msgs.msg import DiagnosticArray

    from excavator_control.nodes.qos import STATUS

    g = RosGraph(work / f"floor_{executor}_{wire}", cwd=ROOT)
    try:
        common = ["--executor", executor, "--rate", str(rate), "--ctrl-rate", str(ctrl_rate),
                  "--wire", wire]
        procs = {
            role: g.start([sys.executable, str(FLOOR), role, *common], name=f"floor_{role}")
            for role in ("sim", "hi", "ctrl")
        }
        probe = g.probe("floor_probe")
        reports = probe.subscribe("/floor/report", DiagnosticArray, STATUS, maxlen=1000)
        rec = recorder_factory(probe) if recorder_factory else None
        if not probe.spin_until(lambda: len(reports) > 1, 30.0):
            raise RuntimeError("floor graph did not come up:\n" + g.outputs()[-3000:])
        probe.spin_for(warmup)
        n0 = reports.received
        cpu0 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
        t0 = time.monotonic()
        if rec is not None:
            rec.recording = True
        while time.monotonic() - t0 < duration:
            probe.spin_once(0.005)
        if rec is not None:
            rec.recording = False
        wall = time.monotonic() - t0
        cpu = {k: (cpu_seconds(p.pid) - cpu0[k]) / wall * 100.0 for k, p in procs.items()}
        probe.spin_until(lambda: reports.received > n0 + int(duration) - 1, 3.0)
        lat = answer_latencies(reports.since(n0))
        out = {"executor": executor, "wire": wire, "wall": wall, "cpu": cpu, "answer": lat}
        if rec is not None:
            out["msgs"] = rec.take()
        for p in procs.values():
            p.stop()
        return out
    finally:
        g.close()
