#!/usr/bin/env python3
"""CPU cost (thread CPU time: robust to a loaded machine) of the nodes' hot-path callbacks,
in-process (no DDS wait): a benchmark, not a test.

Builds hardware_interface and osc_controller in a private context (no other node running),
feeds their callbacks prepared messages directly and times them (median and p99 over
``--n`` calls): the hardware interface's reading -> valve command + joint state, the
controller's joint state -> cycle. Publishing goes to DDS with no subscriber. Run it next to
``git stash`` / another checkout to compare code paths in the same minute.

``--wire raw typed`` (default both, in this order, one invocation): ``raw`` feeds the raw
subscriptions' callbacks bytes (``node_kit/wire.py``, the default path), ``typed`` the typed
callbacks rclpy's message objects with ``EXCAVATOR_WIRE=typed`` (the nodes then publish typed
messages too). In-process neither includes rclpy's take: the typed path's conversion of each
received message into a Python object (~17 us for a SensorReading) is not in its figure.

``python bench/bench_callbacks.py [--n 5000] [--wire raw typed]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--wire", nargs="+", choices=("raw", "typed"), default=["raw", "typed"])
    args = ap.parse_args(argv)
    import os

    for wire in args.wire:
        os.environ["EXCAVATOR_WIRE"] = wire
        print(f"[{wire}]")
        run(args.n, wire == "raw")
    return 0


def run(n: int, raw: bool) -> None:
    """Time the two nodes' hot callbacks ``n`` times each (``raw``: fed bytes)."""
    import rclpy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from excavator_control.nodes.hardware_interface import HardwareInterface
    from excavator_control.nodes.osc_controller import OscController
    from excavator_msgs.msg import JointTorqueCommand, SensorReading

    ctx = rclpy.Context()
    # the commanding path (not the neutral one of a latched fault): this loop feeds the node
    # slower than 500 Hz, so the watchdog and the sensor-rate check are widened
    rclpy.init(context=ctx, args=["bench", "--ros-args", "--params-file",
                                  str(ROOT / "config" / "hardware_interface.yaml"),
                                  "-p", "watchdog_timeout_s:=10.0", "-p",
                                  "watchdog_latch_s:=10.0", "-p",
                                  "expected_sensor_rate_hz:=0.0"])
    hi = HardwareInterface(context=ctx)
    q0 = np.radians([16.3, -52.3, -84.0])
    counts = np.round(q0 * 572.96).astype(int).tolist()
    msg = SensorReading(joint_names=["boom", "arm", "bucket"], encoder_counts=counts,
                        pressure_a_pa=[6.0e6, 4.0e6, 1.0e6], pressure_b_pa=[1e5, 1e5, 1e5])
    cmd = JointTorqueCommand(joint_names=["boom", "arm", "bucket"], effort=[3000.0, 1000.0, 50.0])
    times = []
    for k in range(n):
        t = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
        msg.sequence = k
        if k % 2 == 0:
            cmd.header.stamp = msg.header.stamp
            cmd.state_stamp = msg.header.stamp
            if raw:
                hi._on_torque_raw(serialize_message(cmd))
            else:
                hi._on_torque(cmd)
        raw_msg = serialize_message(msg) if raw else None
        w0 = time.thread_time()
        if raw_msg is not None:
            hi._on_reading_raw(raw_msg)
        else:
            hi._on_reading(msg)
        times.append(time.thread_time() - w0)
    a = np.array(times[100:]) * 1e6
    print(f"hardware_interface reading -> valve command + joint state: p50 {np.median(a):.1f} us, "
          f"p99 {np.percentile(a, 99):.1f} us (n = {len(a)}"
          + (f"; FAULT latched: {hi.core.fault}" if hi.core.fault else "; commanding") + ")")
    hi.destroy_node()
    rclpy.shutdown(context=ctx)

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["bench", "--ros-args", "--params-file",
                                  str(ROOT / "config" / "osc_controller.yaml")])
    ctl = OscController(context=ctx)
    js = JointState(name=["boom", "arm", "bucket"], position=q0.tolist(), velocity=[0.0] * 3,
                    effort=[0.0] * 3)

    class _TimedPublisher:
        """The command publisher, noting when (thread CPU time) the command is handed over."""

        def __init__(self, pub) -> None:
            self.pub, self.at = pub, None

        def publish(self, m) -> None:
            self.at = time.thread_time()
            self.pub.publish(m)

        def __getattr__(self, name):  # (the rest of the publisher: failures, topic, ...)
            return getattr(self.pub, name)

    timed = ctl.pub_cmd = _TimedPublisher(ctl.pub_cmd)
    times, cyc, to_cmd = [], [], []
    for _ in range(n):
        t = time.time_ns()
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(t, 1_000_000_000)
        c0 = ctl.counters["cycles"]
        timed.at = None
        raw_js = serialize_message(js) if raw else None
        w0 = time.thread_time()
        if raw_js is not None:
            ctl._on_joint_state_raw(raw_js)
        else:
            ctl._on_joint_state(js)
        dt = time.thread_time() - w0
        (cyc if ctl.counters["cycles"] > c0 else times).append(dt)
        if ctl.counters["cycles"] > c0 and timed.at is not None:
            to_cmd.append(timed.at - w0)
        time.sleep(0.0005)
    a = np.array(times[50:]) * 1e6
    c = np.array(cyc[20:]) * 1e6
    nan = float("nan")
    print(f"osc_controller joint state, no cycle: p50 {np.median(a) if len(a) else nan:.1f}"
          f" us; with a control cycle: p50 {np.median(c) if len(c) else nan:.1f} us, "
          f"p99 {np.percentile(c, 99) if len(c) else nan:.1f} us (n = {len(c)}); the command "
          f"handed to DDS after p50 {np.median(np.array(to_cmd[20:]) * 1e6) if to_cmd else nan:.1f}"
          " us of it")
    ctl.destroy_node()
    rclpy.shutdown(context=ctx)


if __name__ == "__main__":
    sys.exit(main())
