#!/usr/bin/env python3
"""Benchmark of the whole graph in real time (a script, not a test).

Starts valve_sim (realtime, 500 Hz sensors), hardware_interface and osc_controller as
processes on an isolated ROS domain (tests/ros_helpers.py) and, for each controller rate
(default 200 and 500 Hz), measures two phases of ``--duration`` s each:

- ``idle``: the arm holding;
- ``goals``: a goal every ``--goal-period`` s whose validation loads a large feedforward table
  (``--table-s`` s at 2 kHz, ~10 MB: tens of ms to load; the file is touched before each goal
  so the controller's table cache never hits) and is then rejected (the table is made for
  another controller: its hashes are compared after the whole file is read and checked, so
  every goal costs the full load; the trajectory starts far from the arm too); goal
  validation runs in the controller's action thread, beside the control path;
- ``follow``: the controller following the excavation trajectory with its cached table (the
  paper's method: the table is made by compensation_cacher at the start of the bench), the
  arm moving; the phase measures the first ``--duration`` s of the 13 s goal.

Per phase it prints:

- controller period deviation ``|dt - T|`` p50/p99/max and overruns (compute > period), from
  the controller's own statistics (``stats_window_s`` = the phase length) and its status;
- compute time per cycle p50/p99/max;
- latency from stamps: sensor reading stamp -> torque command computed (``header.stamp`` -
  ``state_stamp``) and sensor reading stamp -> the first valve command computed after that
  torque command (the whole graph, sensor to spool), p50/p99;
- spool chatter: RMS of the valve command's sample-to-sample change per joint (the fast inner
  torque loop rings on the encoder quantisation; latency makes it worse: docs/model.md);
- CPU (% of one core, from /proc) and RSS per node;
- in ``goals``: goal validation time p50/max (the controller's diagnostics); in ``follow``:
  whether the controller was still following at the phase's end.

Usage (repo root, venv active):
``python bench/bench_graph.py [--duration 10] [--rates 200 500] [--nice -10]``
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT / "src", ROOT / "tests", ROOT / "bench"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from ros_helpers import RosGraph, console_script, cpu_seconds, stamp_ns  # noqa: E402

CONFIG = ROOT / "config"


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def pct(a, q) -> float:
    return float(np.percentile(a, q)) if len(a) else math.nan


def make_long_trajectory(directory: Path, table_s: float) -> tuple[str, Path]:
    """A trajectory far from the arm's start pose and a matching 2 kHz table for it."""
    from excavator_control.core.arm import ArmModel
    from excavator_control.core.cacher import controller_description
    from excavator_control.core.model import load_model_params
    from excavator_control.core.table import FeedforwardTable
    from excavator_control.core.trajectory import load_trajectory
    from excavator_control.nodes.osc_controller import OscControllerParams

    for f in (CONFIG / "trajectories").glob("*.yaml"):
        shutil.copy(f, directory / f.name)
    name = "bench_long"
    (directory / f"{name}.yaml").write_text(
        f"name: {name}\ntype: waypoints\ntheta_unit: deg\nwaypoints:\n"
        "  - {t: 0.0, x: 1.90, y: -0.40, theta: -120.0}\n"
        f"  - {{t: {table_s:.1f}, x: 1.95, y: -0.40, theta: -120.0}}\n"
    )
    traj = load_trajectory(directory / f"{name}.yaml")
    model, arm = load_model_params(CONFIG / "model.yaml")
    rate = 2000.0
    params = OscControllerParams(cache_rate_hz=rate, cache_step_s=5e-4)
    n = int(round(table_s * rate)) + 1
    g = ArmModel(arm).gravity(np.radians([16.3, -52.3, -84.0]))
    extras = {"sim_joint_position_rad": np.zeros((n, 3)), "sim_tip_pose": np.zeros((n, 3))}
    table = FeedforwardTable.create(
        np.tile(g, (n, 1)),
        rate_hz=rate,
        joint_names=list(arm.joint_names),
        trajectory_name=name,
        trajectory_hash=traj.content_hash,
        model=model.identity(arm),
        controller=controller_description(params.cache_spec, model),
        creator_tool="bench",
        creator_version="0",
        extras=extras,
        extra_units={"sim_joint_position_rad": "rad", "sim_tip_pose": "m, m, rad"},
    )
    path = table.save(directory / f"{name}.fftable.npz")
    return name, path


class Recorder:
    """Raw (undeserialized) subscriptions on the probe: cheap enough at 500 Hz."""

    def __init__(self, probe) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from excavator_control.nodes.qos import STATUS
        from excavator_msgs.msg import ControllerStatus, JointTorqueCommand, ValveCommand

        # every message, as a recorder keeps them (COMMAND keeps the last 1: a bench process
        # that lags behind nodes at a raised priority would drop most valve commands and the
        # graph latency would pair a torque command with a later valve command)
        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        self.probe = probe
        self.raw = {"cmd": [], "valve": []}
        self.types = {"cmd": JointTorqueCommand, "valve": ValveCommand}
        self.recording = False
        node = probe.node
        node.create_subscription(
            JointTorqueCommand,
            "/joint_torque_command",
            lambda m: self._on("cmd", m),
            deep,
            raw=True,
        )
        node.create_subscription(
            ValveCommand, "/valve/command", lambda m: self._on("valve", m), deep, raw=True
        )
        self.status = probe.subscribe("/osc/status", ControllerStatus, STATUS, maxlen=100)
        from diagnostic_msgs.msg import DiagnosticArray

        self.diags = probe.subscribe("/diagnostics", DiagnosticArray, STATUS, maxlen=100)

    def _on(self, key: str, data: bytes) -> None:
        if self.recording:
            self.raw[key].append(data)

    def take(self) -> dict:
        from rclpy.serialization import deserialize_message

        out = {k: [deserialize_message(b, self.types[k]) for b in v] for k, v in self.raw.items()}
        for v in self.raw.values():
            v.clear()
        return out

    def answer_latency(self, after_ns: int) -> list[float]:
        """valve_sim's answer latency p50s over the phase (its 2 Hz diagnostics windows)."""
        out = []
        for arr in self.diags:
            if stamp_ns(arr) < after_ns:
                continue
            for s in arr.status:
                if s.name.startswith("valve_sim"):
                    for kv in s.values:
                        if kv.key == "answer_latency_p50_s":
                            out.append(float(kv.value))
        return out

    def watchdog(self) -> tuple[int, int, bool]:
        """hardware_interface's watchdog (holds, trips, fault latched) by its latest status."""
        for arr in reversed(list(self.diags)):
            for st in arr.status:
                if st.name == "hardware_interface: watchdog":
                    v = {kv.key: kv.value for kv in st.values}
                    return (int(v.get("watchdog_holds", 0)), int(v.get("watchdog_trips", 0)),
                            st.level == b"\x02")
        return 0, 0, False

    def controller_diag(self, after_ns: int) -> dict | None:
        from excavator_control.nodes.common import level_int  # noqa: F401

        for arr in reversed(list(self.diags)):
            if stamp_ns(arr) < after_ns:
                break
            vals = {}
            for s in arr.status:
                if s.name.startswith("osc_controller"):
                    vals.update({kv.key: kv.value for kv in s.values})
            if vals:
                return vals
        return None


def inner_loop(msgs: dict) -> np.ndarray:
    """The hardware interface's inner loop latency (s): each ValveCommand's header stamp (when
    it was computed) minus the stamp of the reading it answers."""
    # (a neutral keep-alive sent before the HI's first reading carries sensor_stamp 0: it
    # answers no reading)
    return np.array([(stamp_ns(v) - stamp_ns(v.sensor_stamp)) * 1e-9 for v in msgs["valve"]
                     if stamp_ns(v.sensor_stamp) > 0])


def latency(msgs: dict) -> tuple[np.ndarray, np.ndarray]:
    """(sensor -> torque command, sensor -> valve command) latencies in s."""
    cmds = msgs["cmd"]
    valves = sorted(msgs["valve"], key=stamp_ns)
    v_stamps = np.array([stamp_ns(v) for v in valves], dtype=np.int64)
    to_cmd, to_valve = [], []
    for c in cmds:
        t_s, t_c = stamp_ns(c.state_stamp), stamp_ns(c)
        to_cmd.append((t_c - t_s) * 1e-9)
        i = int(np.searchsorted(v_stamps, t_c, side="right"))
        if i < len(v_stamps):
            to_valve.append((v_stamps[i] - t_s) * 1e-9)
    return np.array(to_cmd), np.array(to_valve)


def stamp_gaps(msgs: dict) -> str:
    """Gaps between consecutive stamps of the torque and the valve commands: how often the
    stream stopped (a stall of a node or of the transport), counted above 20 and 50 ms."""
    out = []
    for key, label in (("cmd", "torque"), ("valve", "valve")):
        s = np.sort(np.array([stamp_ns(m) for m in msgs[key]], dtype=np.int64)) * 1e-9
        if len(s) < 2:
            out.append(f"{label} n/a")
            continue
        d = np.diff(s)
        out.append(f"{label} > 20 ms: {int(np.sum(d > 0.02))}, > 50 ms: "
                   f"{int(np.sum(d > 0.05))}, max {np.max(d) * 1e3:.1f} ms")
    return "; ".join(out)


def chatter(msgs: dict) -> np.ndarray:
    """RMS of the spool command's change between consecutive valve commands, per joint."""
    valves = sorted(msgs["valve"], key=stamp_ns)
    u = np.array([list(v.spool) for v in valves], dtype=float)
    if len(u) < 3:
        return np.full(3, math.nan)
    return np.sqrt(np.mean(np.diff(u, axis=0) ** 2, axis=0))


#: graph variants: executor, driver side in one process, controller cycle, EXCAVATOR_WIRE
#: (raw: the hot messages as CDR bytes, node_kit/wire.py; typed: rclpy's message objects)
VARIANTS = {
    "events": ("events", False, "sensor", "raw"),
    "events-typed": ("events", False, "sensor", "typed"),
    "events-driver-side": ("events", True, "sensor", "raw"),
    "single": ("single", False, "sensor", "raw"),
    "old": ("single", False, "timer", "typed"),  # the code path before the real-time work
}


def make_follow_table(work: Path) -> None:
    """The excavation trajectory and its cached table (compensation_cacher simulating the
    controller of config/osc_controller.yaml, as the main job does) in the bench's
    directories."""
    import subprocess

    from excavator_control.tools.main_job import cacher_overrides

    shutil.copy(CONFIG / "trajectories" / "excavation.yaml", work / "trajectories")
    r = subprocess.run(
        [console_script("compensation_cacher"), "--ros-args", "--params-file",
         str(CONFIG / "compensation_cacher.yaml"), "-p", "trajectories:=[excavation]",
         "-p", f"trajectory_dir:={work / 'trajectories'}",
         "-p", f"table_dir:={work / 'tables'}", *cacher_overrides()],
        capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        raise RuntimeError("compensation_cacher failed:\n" + (r.stdout + r.stderr)[-3000:])


def run_rate(rate: float, args, work: Path, traj_name: str, table: Path,
             variant: str = "events") -> list[dict]:
    from rclpy.action import ActionClient

    from excavator_msgs.action import FollowTrajectory
    from excavator_msgs.msg import ControllerStatus

    executor, combined, cycle, wire = VARIANTS[variant]
    g = RosGraph(work / f"rate_{int(rate)}_{variant}", cwd=ROOT)
    results = []
    try:
        env = {"EXCAVATOR_EXECUTOR": executor, "EXCAVATOR_WIRE": wire}
        rt = {"thread_priority": args.priority} if args.priority else {}

        def start(script: str, **kw):
            argv = [console_script(script)]
            if args.nice:
                argv = ["nice", "-n", str(args.nice), *argv]
            return g.start(argv, name=script, env=env, **kw)

        if combined:
            procs = {"driver_side": start("driver_side", params_files=[
                CONFIG / "valve_sim.yaml", CONFIG / "hardware_interface.yaml",
                CONFIG / "hardware_interface_realtime.yaml"], params=rt)}
        else:
            procs = {
                "valve_sim": start("valve_sim", params_files=[CONFIG / "valve_sim.yaml"],
                                   params=rt),
                "hardware_interface": start(
                    "hardware_interface", params_files=[
                        CONFIG / "hardware_interface.yaml",
                        CONFIG / "hardware_interface_realtime.yaml"],
                    params=rt),
            }
        procs["osc_controller"] = start(
            "osc_controller",
            params_files=[CONFIG / "osc_controller.yaml"],
            params={
                "rate_hz": float(rate),
                "cycle": cycle,
                "stats_window_s": float(args.duration),
                "trajectory_dir": str(work / "trajectories"),
                "table_dir": str(work / "tables"),
                **rt,
            },
        )
        probe = g.probe("bench_probe")
        rec = Recorder(probe)
        client = ActionClient(probe.node, FollowTrajectory, "/osc/follow_trajectory")
        if not probe.spin_until(lambda: client.server_is_ready() and len(rec.status) > 0, 30.0):
            raise RuntimeError("graph did not come up:\n" + g.outputs()[-3000:])
        probe.spin_for(args.warmup)
        for phase in ("idle", "goals", "follow"):
            if phase == "goals" and args.goal_period <= 0:
                continue
            if phase == "follow":
                if not args.follow:
                    continue
                # the last rejected goals of the previous phase end first (the arm holds)
                probe.spin_for(1.0)
                if rec.watchdog()[2]:  # a latched fault (counted in the previous phase)
                    from std_srvs.srv import Trigger
                    reset = probe.node.create_client(Trigger, "/hardware_interface/reset")
                    fut = reset.call_async(Trigger.Request())
                    probe.spin_until(fut.done, 10.0)
                    probe.spin_until(lambda: not rec.watchdog()[2], 5.0)
                    probe.spin_for(1.0)  # the controller learns the fault is cleared
                client.send_goal_async(FollowTrajectory.Goal(
                    trajectory_name="excavation", compensation_mode="cached"))
                if not probe.spin_until(lambda: rec.status.last is not None and (
                        rec.status.last.state == ControllerStatus.STATE_FOLLOWING), 10.0):
                    raise RuntimeError("the excavation goal did not start:\n"
                                       + g.outputs()[-3000:])
            wd0 = rec.watchdog()
            cpu0 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
            st0 = rec.status.last
            t0 = time.monotonic()
            t0_ns = probe.now_ns()
            rec.recording = True
            next_goal = t0
            sent = 0
            while (now := time.monotonic()) - t0 < args.duration:
                if phase == "goals" and now >= next_goal:
                    os.utime(table)  # a "new" file: the controller loads and validates it again
                    goal = FollowTrajectory.Goal(
                        trajectory_name=traj_name, compensation_mode="cached", table_path=str(table)
                    )
                    client.send_goal_async(goal)
                    sent += 1
                    next_goal += args.goal_period
                probe.spin_once(0.005)
            rec.recording = False
            wall = time.monotonic() - t0
            cpu = {k: (cpu_seconds(p.pid) - cpu0[k]) / wall * 100.0 for k, p in procs.items()}
            rss = {k: rss_mb(p.pid) for k, p in procs.items()}
            # the controller's statistics over (about) this phase
            probe.spin_until(
                lambda t=t0_ns: rec.controller_diag(t + int(args.duration * 1e9)) is not None, 5.0
            )
            diag = rec.controller_diag(t0_ns) or {}
            st1 = rec.status.last
            following = st1.state == ControllerStatus.STATE_FOLLOWING
            wd1 = rec.watchdog()
            msgs = rec.take()
            to_cmd, to_valve = latency(msgs)
            results.append(
                dict(
                    variant=variant,
                    inner=inner_loop(msgs),
                    answer=np.array(rec.answer_latency(t0_ns)),
                    rate=rate,
                    phase=phase,
                    wall=wall,
                    cpu=cpu,
                    rss=rss,
                    diag=diag,
                    sent=sent,
                    following=following,
                    watchdog=(wd1[0] - wd0[0], wd1[1] - wd0[1]),
                    cycles=st1.cycles - st0.cycles,
                    overruns=st1.overruns - st0.overruns,
                    to_cmd=to_cmd,
                    to_valve=to_valve,
                    chatter=chatter(msgs),
                    gaps=stamp_gaps(msgs),
                    n_cmd=len(msgs["cmd"]),
                    n_valve=len(msgs["valve"]),
                )
            )
        for p in procs.values():
            p.stop()
    finally:
        g.close()
    return results


def _p(a, q) -> str:
    return f"{pct(a, q) * 1e3:.2f}" if len(a) else "n/a"


def report(r: dict) -> None:
    d = r["diag"]

    def ms(key: str) -> str:
        try:
            return f"{float(d[key]) * 1e3:.3f}"
        except (KeyError, ValueError):
            return "n/a"

    title = f"[{r['variant']}] rate {r['rate']:.0f} Hz, {r['phase']}" + (
        f" ({r['sent']} goals validated, each loading the table: validation p50 "
        f"{ms('validation_p50_s')} ms, max {ms('validation_max_s')} ms)"
        if r["phase"] == "goals"
        else (" (excavation, cached: " + ("still following at the end)" if r["following"]
                                         else "NOT following at the end: it ended early)"))
        if r["phase"] == "follow"
        else ""
    )
    print(title)
    n_cycles = max(r["cycles"], 1)
    print(
        f"  controller period deviation (ms): p50 {ms('period_dev_p50_s')}, p99 "
        f"{ms('period_dev_p99_s')}, max {ms('period_dev_max_s')}; overruns {r['overruns']} "
        f"of {r['cycles']} cycles ({100.0 * r['overruns'] / n_cycles:.2f} %, compute > period); "
        f"{r['n_cmd'] / r['wall']:.0f} commands/s received"
    )
    print(
        f"  compute per cycle (ms): p50 {ms('compute_p50_s')}, p99 {ms('compute_p99_s')}, "
        f"max {ms('compute_max_s')}"
    )
    for label, a in (
        ("HI inner loop: sensor stamp -> its valve command", r["inner"]),
        ("sensor stamp -> torque command computed", r["to_cmd"]),
        ("sensor stamp -> valve command out (graph)", r["to_valve"]),
    ):
        print(
            f"  latency {label} (ms): p50 {_p(a, 50)}, p99 {_p(a, 99)}, "
            f"max {np.max(a) * 1e3 if len(a) else math.nan:.2f}  (n = {len(a)})"
        )
    print(f"  command stamp gaps: {r['gaps']}")
    print(f"  hardware_interface watchdog: {r['watchdog'][0]} holds (neutral: no fresh torque "
          f"command), {r['watchdog'][1]} trips (latched fault)")
    if len(r["answer"]):
        print(f"  valve_sim answer latency (receive - sensor stamp), median of its 0.5 s "
              f"windows (ms): {np.median(r['answer']) * 1e3:.2f}")
    print(
        "  spool chatter (RMS change between valve commands, boom/arm/bucket): "
        + " / ".join(f"{c:.3f}" for c in r["chatter"])
    )
    print(
        "  CPU % of one core / RSS MB: "
        + ", ".join(f"{k} {r['cpu'][k]:.0f} % / {r['rss'][k]:.0f} MB" for k in r["cpu"])
    )


def report_floor(f: dict) -> None:
    print(f"[floor, {f['executor']}, {f['wire']} messages] the graph's topology and messages, "
          "no work in the callbacks")
    a = f["answer"]
    print(f"  round trip sensor stamp -> ValveCommand received by the sim (ms): p50 {_p(a, 50)}, "
          f"p99 {_p(a, 99)}, max {np.max(a) * 1e3 if len(a) else math.nan:.2f}  (n = {len(a)})")
    if "msgs" in f:
        inner = inner_loop(f["msgs"])
        to_cmd, to_valve = latency(f["msgs"])
        for label, x in (("inner loop (stamp -> its valve command)", inner),
                         ("sensor stamp -> torque command", to_cmd),
                         ("sensor stamp -> valve command out (graph)", to_valve)):
            print(f"  latency {label} (ms): p50 {_p(x, 50)}, p99 {_p(x, 99)}")
        print(f"  command stamp gaps: {stamp_gaps(f['msgs'])}")
    print("  CPU % of one core: " + ", ".join(f"{k} {v:.0f} %" for k, v in f["cpu"].items()))


def summary(floors: dict[str, dict], results: list[dict]) -> None:
    """Ratios to the floor of the same run (the figures that count on a noisy machine): each
    variant against the floor of its messages (typed or raw, ``VARIANTS``)."""
    print("\nsummary (same invocation; each variant over the floor of its messages)")
    for wire, f in floors.items():
        fc = f["cpu"]
        print(f"  floor, {wire} messages: round trip p50 {pct(f['answer'], 50) * 1e3:.2f} ms, "
              f"CPU sim / HI / ctrl {fc['sim']:.0f} / {fc['hi']:.0f} / {fc['ctrl']:.0f} %")
    print("  variant              phase  inner p50/floor  inner p99 ms  graph p50/p99 ms  "
          "overruns %  CPU sim/HI/ctrl %  CPU / floor's       chatter boom  watchdog trips")
    # (phases: idle = holding; goals = goals validated and rejected; follow = the excavation)
    for r in results:
        floor = floors[VARIANTS[r["variant"]][3]]
        rt = pct(floor["answer"], 50)
        fc = floor["cpu"]
        cpu = r["cpu"]
        sim = cpu.get("valve_sim", cpu.get("driver_side", math.nan))
        hi = cpu.get("hardware_interface", math.nan)
        ctl = cpu["osc_controller"]
        # (driver side in one process: its CPU against the floor's sim + HI)
        sim_floor = fc["sim"] if "valve_sim" in cpu else fc["sim"] + fc["hi"]
        ratios = (f"{sim / sim_floor:.2f} / {hi / fc['hi']:.2f} / {ctl / fc['ctrl']:.2f}x"
                  if min(fc.values()) > 0 else "n/a")
        ov = 100.0 * r["overruns"] / max(r["cycles"], 1)
        print(f"  {r['variant']:<20} {r['phase']:<6} {pct(r['inner'], 50) / rt:>14.2f}x "
              f"{pct(r['inner'], 99) * 1e3:>12.2f}  {pct(r['to_valve'], 50) * 1e3:>7.2f} / "
              f"{pct(r['to_valve'], 99) * 1e3:<7.2f} {ov:>9.2f}  "
              f"{sim:>4.0f} / {hi:>3.0f} / {ctl:>3.0f}   {ratios:<18} {r['chatter'][0]:.3f}"
              f"         {r['watchdog'][1]}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="s per phase (default 10)")
    ap.add_argument("--warmup", type=float, default=2.0, help="s before measuring (default 2)")
    ap.add_argument("--rates", type=float, nargs="+", default=[200.0])
    ap.add_argument("--variants", nargs="+",
                    default=["old", "events-typed", "events", "events-driver-side"],
                    choices=sorted(VARIANTS),
                    help="graph variants: old = SingleThreadedExecutor + timer cycle + typed "
                    "messages (the code path before the real-time work), single, events, "
                    "events-typed (rclpy's typed messages instead of node_kit/wire.py's "
                    "bytes), events-driver-side (valve_sim + hardware_interface in one "
                    "process); default old events-typed events events-driver-side")
    ap.add_argument(
        "--goal-period",
        type=float,
        default=0.25,
        help="s between goals in the 'goals' phase; 0 = skip it (default 0.25)",
    )
    ap.add_argument("--no-follow", dest="follow", action="store_false",
                    help="skip the 'follow' phase (the excavation goal with its cached table)")
    ap.add_argument(
        "--table-s",
        type=float,
        default=60.0,
        help="length of the bench table at 2 kHz, s (default 60: ~10 MB, loads in "
        "tens of ms; a real 13 s excavation table at 500 Hz is ~0.5 MB)",
    )
    ap.add_argument(
        "--nice",
        type=int,
        default=0,
        help="run the nodes under `nice -n N` (e.g. -10, needs the privilege); default 0",
    )
    ap.add_argument("--priority", type=int, default=0,
                    help="thread_priority (SCHED_FIFO) of the nodes and the floor; default 0")
    args = ap.parse_args(argv)
    from floor import run_floor

    work = Path(tempfile.mkdtemp(prefix="bench_graph_"))
    try:
        (work / "trajectories").mkdir()
        (work / "tables").mkdir()
        name, table = make_long_trajectory(work / "trajectories", args.table_s)
        if args.follow:
            make_follow_table(work)
        start_load = os.getloadavg()[0]
        print(
            f"bench_graph: {os.cpu_count()} cores, load average "
            f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; {args.duration:g} s per phase; "
            f"nodes at nice {args.nice}, thread_priority {args.priority}; "
            f"table {table.stat().st_size / 1e6:.1f} MB"
        )
        floors = {}
        for wire in sorted({VARIANTS[v][3] for v in args.variants}, reverse=True):
            floors[wire] = run_floor(work, args.duration, "events", warmup=args.warmup,
                                     recorder_factory=Recorder, wire=wire)
            report_floor(floors[wire])
        results = []
        for rate in args.rates:
            for variant in args.variants:
                for r in run_rate(rate, args, work, name, table, variant):
                    report(r)
                    results.append(r)
        summary(floors, results)
        load = os.getloadavg()
        print(f"load average at the end {' '.join(f'{x:.2f}' for x in load)}")
        if start_load > (os.cpu_count() or 1):  # the graph itself adds ~1.5-2 to the load
            print(
                "NOTE: the machine was overloaded by other processes during the run: the "
                "timing figures above say more about the machine than about the graph"
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
