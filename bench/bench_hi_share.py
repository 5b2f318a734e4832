#!/usr/bin/env python3
"""What the hardware interface's own Python costs in the running graph (a script, not a test).

valve_sim and osc_controller run once (sensor-synchronised controller at ``--rate``); the
hardware_interface is started in turn as these variants, in interleaved rounds (the same
minute, the same peers), and the CPU of each process is read from /proc over ``--seconds``:

- ``node``: this checkout's hardware_interface, as ``hardware_interface`` runs it;
- ``echo``: the same node (same executor, subscriptions, timers, publishers) whose reading
  callback only publishes a ValveCommand (neutral) and a JointState (the pose of the first
  reading: the controller holds it and sends its torque commands as always) and whose torque
  callback does nothing: the same messages taken and sent, what no Python code goes below;
- ``other`` (with ``--other-src DIR``): the hardware_interface of another source tree (e.g. a
  ``git worktree`` of an earlier commit: ``git worktree add /tmp/prev HEAD~1`` and
  ``--other-src /tmp/prev/src``).

``node - echo`` is what the node's own Python (decode, filter, inner loop, monitors, figures,
the torque commands) costs on this machine, cold caches and all; in-process figures
(``bench/bench_callbacks.py``) are warm and several times lower.

``python bench/bench_hi_share.py [--rounds 4] [--seconds 8] [--other-src DIR]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT / "src", ROOT / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

CONFIG = ROOT / "config"
HI_FILES = [CONFIG / "hardware_interface.yaml", CONFIG / "hardware_interface_realtime.yaml"]


def run_hi(variant: str) -> int:
    """The child: the hardware_interface as ``variant`` (``node`` / ``echo``)."""
    from excavator_control.nodes import hardware_interface as h

    if variant == "echo":
        zeros = [0.0, 0.0, 0.0]

        pose: list[list[float]] = []

        def _reading(self, sec, nsec, sequence, names, counts, p_a, p_b):  # noqa: ANN001
            if not pose:  # the arm's pose at the first reading: the controller holds it
                pose.append(self.core.decode_floats(counts, p_a, p_b)[0])
            self.pub_cmd.publish(self._cmd_wire.encode(sec, nsec, sec, nsec, zeros))
            self.pub_js.publish(self._js_wire.encode(sec, nsec, pose[0], zeros, zeros))

        h.HardwareInterface._reading = _reading  # type: ignore[method-assign]
        h.HardwareInterface._torque = lambda self, *a: None  # type: ignore[method-assign]
    argv = ["hardware_interface", "--ros-args"]
    for f in HI_FILES:
        argv += ["--params-file", str(f)]
    return h.main(argv)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=8.0, help="measured s per variant")
    ap.add_argument("--warmup", type=float, default=3.0, help="s after the first joint state")
    ap.add_argument("--rate", type=float, default=500.0, help="controller rate, Hz")
    ap.add_argument("--other-src", type=Path, help="another source tree's src/ (variant other)")
    ap.add_argument("--run-hi", choices=("node", "echo"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.run_hi:
        return run_hi(args.run_hi)

    import tempfile

    from ros_helpers import RosGraph, cpu_seconds

    variants = ["node", "echo"] + (["other"] if args.other_src else [])
    cpu: dict[str, list[tuple[float, float, float]]] = {v: [] for v in variants}
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_hi_share_") as tmp:
        g = RosGraph(Path(tmp), cwd=Path(tmp))
        try:
            sim = g.start("valve_sim", params_files=[CONFIG / "valve_sim.yaml"])
            ctl = g.start("osc_controller", params_files=[CONFIG / "osc_controller.yaml"],
                          params={"rate_hz": float(args.rate)})
            probe = g.probe("hi_share_probe")
            for r in range(args.rounds):
                for v in variants:
                    if v == "other":
                        env = {"PYTHONPATH": str(args.other_src.resolve())}
                        proc = g.start("hardware_interface", params_files=HI_FILES,
                                       name=f"hi_{v}", env=env)
                    else:
                        proc = g.start([sys.executable, __file__, "--run-hi", v], name=f"hi_{v}")
                    # (no subscription of the probe's own: a reader more would cost the HI)
                    if not probe.spin_until(lambda proc=proc: probe.node.count_publishers(
                            "/joint_states") >= 1 and "realtime:" in proc.output(), 30.0):
                        raise RuntimeError(f"{v}: did not start:\n" + g.outputs()[-3000:])
                    probe.spin_for(args.warmup)
                    pids = (proc.pid, sim.pid, ctl.pid)
                    c0 = [cpu_seconds(p) for p in pids]
                    w0 = time.monotonic()
                    probe.spin_for(args.seconds)
                    dt = time.monotonic() - w0
                    c = tuple(100.0 * (cpu_seconds(p) - a) / dt
                              for p, a in zip(pids, c0, strict=True))
                    cpu[v].append(c)  # type: ignore[arg-type]
                    print(f"round {r + 1} {v:6s} CPU % of one core: hardware_interface "
                          f"{c[0]:5.1f}, valve_sim {c[1]:5.1f}, osc_controller {c[2]:5.1f}",
                          flush=True)
                    proc.stop()
        finally:
            g.close()
    load1 = os.getloadavg()
    med = {v: statistics.median(x[0] for x in cpu[v]) for v in variants}
    print(f"\nmedian over {args.rounds} rounds (load {load0[0]:.1f} -> {load1[0]:.1f}):")
    for v in variants:
        xs = [x[0] for x in cpu[v]]
        print(f"  {v:6s} hardware_interface {med[v]:5.1f} % of one core (rounds "
              f"{min(xs):.1f}-{max(xs):.1f}: differences of a few points are this machine's)")
    if med["node"] > 0:
        own = med["node"] - med["echo"]
        print(f"  the node's own Python: {own:.1f} points = {100 * own / med['node']:.0f} % of "
              f"its CPU (node / echo {med['node'] / max(med['echo'], 1e-9):.2f}x)")
    if "other" in med:
        print(f"  other / node {med['other'] / max(med['node'], 1e-9):.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
