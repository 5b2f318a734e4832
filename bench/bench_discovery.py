#!/usr/bin/env python3
"""Benchmark of DDS discovery at a graph's start-up (a script, not a test).

Per trial, on a ROS domain of its own (localhost discovery): a listener process subscribes to
three topics; then three processes start at once, each publishing one of them at 500 Hz and
subscribing the other two (a valve driver, a hardware interface and a controller coming up
together, as a launch or a test's graph starts them). Measured: for each publisher, the time
from its "ready" (node, publisher and subscriptions created) to the listener's first message
of it. That is discovery (participants, then endpoints) plus one message.

Each ``--profiles`` entry runs ``--trials`` times, interleaved (A B A B ...: the same minute
for both), with FASTDDS_DEFAULT_PROFILES_FILE set to it (``none``: unset, Fast DDS's own
defaults). Printed per profile: the latencies' p50 / p90 / max and how many exceeded 1 s.

Usage (repo root, venv active):
``python bench/bench_discovery.py [--trials 8] [--profiles none config/fastdds.xml]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from ros_helpers import reserve_domain_id  # noqa: E402

TOPICS = ("a", "b", "c")

PUBLISHER = r"""
import sys, time
import rclpy
from std_msgs.msg import String
rclpy.init()
k = sys.argv[1]
node = rclpy.create_node("bench_discovery_" + k)
pub = node.create_publisher(String, "/bench_discovery/" + k, 10)
subs = [node.create_subscription(String, "/bench_discovery/" + j, lambda m: None, 10)
        for j in sys.argv[2:]]
print("ready", time.time(), flush=True)
node.create_timer(0.002, lambda: pub.publish(String(data="x")))
try:
    rclpy.spin(node)
except BaseException:
    pass
"""

LISTENER = r"""
import sys, time
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("bench_discovery_listener")
first = {}
for k in sys.argv[1:]:
    node.create_subscription(String, "/bench_discovery/" + k,
                             lambda m, k=k: first.setdefault(k, time.time()), 10)
print("ready", time.time(), flush=True)
t0 = time.monotonic()
while len(first) < len(sys.argv) - 1 and time.monotonic() - t0 < 20.0:
    rclpy.spin_once(node, timeout_sec=0.01)
print("first", *[first.get(k, float("nan")) for k in sys.argv[1:]], flush=True)
"""


def _ready_time(proc: subprocess.Popen) -> float:
    line = proc.stdout.readline() if proc.stdout else ""
    if not line.startswith("ready"):
        raise RuntimeError(f"process {proc.args!r} did not start: {line!r}")
    return float(line.split()[1])


def trial(env: dict[str, str]) -> list[float]:
    """One start-up: the three publishers' ready -> first message at the listener, s."""
    procs: list[subprocess.Popen] = []

    def start(code: str, *args: str) -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, "-c", code, *args], env=env, text=True,
                             stdout=subprocess.PIPE, stdin=subprocess.DEVNULL)
        procs.append(p)
        return p

    try:
        listener = start(LISTENER, *TOPICS)
        _ready_time(listener)
        pubs = [start(PUBLISHER, k, *[j for j in TOPICS if j != k]) for k in TOPICS]
        ready = [_ready_time(p) for p in pubs]
        line = listener.stdout.readline() if listener.stdout else ""
        first = [float(x) for x in line.split()[1:]] if line.startswith("first") else []
        if len(first) != len(TOPICS):
            return [float("nan")] * len(TOPICS)
        return [f - r for f, r in zip(first, ready, strict=True)]
    finally:
        for p in procs:  # only the processes this trial started, by handle
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--profiles", nargs="+", default=["none", "config/fastdds.xml"],
                    help="FASTDDS_DEFAULT_PROFILES_FILE per variant ('none': unset)")
    a = ap.parse_args()
    domain, lock = reserve_domain_id()
    base = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    for k in ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        base.pop(k, None)
    envs = {}
    for prof in a.profiles:
        env = dict(base)
        if prof != "none":
            path = (ROOT / prof) if not os.path.isabs(prof) else Path(prof)
            if not path.is_file():
                ap.error(f"--profiles: no file {path}")
            env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(path)
        envs[prof] = env
    print(f"bench_discovery: {a.trials} trials per profile, interleaved, ROS_DOMAIN_ID {domain}, "
          f"load {os.getloadavg()[0]:.1f}", flush=True)
    lat: dict[str, list[float]] = {p: [] for p in a.profiles}
    t0 = time.monotonic()
    for _ in range(a.trials):
        for prof, env in envs.items():
            lat[prof] += trial(env)
    print(f"(took {time.monotonic() - t0:.0f} s, load now {os.getloadavg()[0]:.1f})")
    print(f"{'profile':28s} {'n':>3s} {'p50 s':>7s} {'p90 s':>7s} {'max s':>7s}  > 1 s")
    for prof, xs in lat.items():
        x = np.asarray(xs, dtype=float)
        ok = x[np.isfinite(x)]
        lost = int(np.sum(~np.isfinite(x)))
        print(f"{prof:28s} {x.size:3d} {np.percentile(ok, 50):7.2f} {np.percentile(ok, 90):7.2f} "
              f"{ok.max():7.2f}  {int(np.sum(ok > 1.0)) + lost} of {x.size}"
              + (f" ({lost} never within 20 s)" if lost else ""))
    lock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
