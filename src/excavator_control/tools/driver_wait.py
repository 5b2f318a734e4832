"""excavator_driver_wait: wait for a valve driver's readings on ``/valve/sensors`` and say so.

    excavator_driver_wait [--timeout S] [--follow] [--report-every S]

With ``driver:=external`` the launch file starts everything but ``valve_sim``; this tool makes
the wait for the separately started driver visible. It prints, every ``--report-every`` s,
``waiting for a valve driver on /valve/sensors: no publisher`` (or ``1 publisher(s), no
reading yet``: a QoS or domain mismatch), then ``driver up: node '<name>' publishes
/valve/sensors, <rate> Hz, joints [...]`` when readings arrive.

- Without ``--follow``: exits 0 when the driver is up, 1 after ``--timeout`` s without it (a
  script can run it before sending goals).
- ``--follow`` (how the launch file runs it): keeps running until SIGINT/SIGTERM and also
  reports ``driver lost: no reading for X s`` and ``driver back``. It never exits by itself,
  so under ``on_exit: shutdown`` it does not stop the graph.

Wall-clock only (no ``use_sim_time``): the wait is for a process, not for simulated time.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from typing import Any

__all__ = ["main", "parse_args"]

#: No reading for this long (wall time) after the driver was up: "driver lost".
LOST_AFTER_S = 0.5


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="excavator_driver_wait",
        description="Wait for a valve driver's readings on /valve/sensors and report it.",
    )
    ap.add_argument("--timeout", type=float, default=60.0,
                    help="give up after this many s without readings (exit 1; default 60; "
                    "ignored with --follow)")
    ap.add_argument("--follow", action="store_true",
                    help="keep running: report the driver's loss and return; exit on SIGINT")
    ap.add_argument("--report-every", type=float, default=5.0,
                    help="while waiting, print a line this often, s (default 5)")
    ap.add_argument("--topic", default="/valve/sensors")
    if argv is None:
        argv = sys.argv[1:]
    if "--ros-args" in argv:
        argv = argv[: argv.index("--ros-args")]
    a = ap.parse_args(argv)
    if not a.timeout > 0 or not a.report_every > 0:
        ap.error("--timeout and --report-every must be > 0")
    return a


def _say(text: str) -> None:
    print(f"driver_wait: {text}", flush=True)


def main(argv: list[str] | None = None) -> int:
    """Console script ``excavator_driver_wait``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    a = parse_args(argv)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from excavator_control.node_kit.qos import SENSOR
    from excavator_msgs.msg import SensorReading

    stop = {"flag": False}

    def on_signal(_signum: int, _frame: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    context = rclpy.Context()
    rclpy.init(args=["excavator_driver_wait", *ros_args], context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("driver_wait", context=context, start_parameter_services=False)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    rx: list[float] = []  # receive times (monotonic) of the recent readings
    last: dict[str, Any] = {"names": [], "count": 0}

    def on_reading(msg: Any) -> None:
        rx.append(time.monotonic())
        del rx[:-1000]
        last["names"] = list(msg.joint_names)
        last["count"] += 1

    node.create_subscription(SensorReading, a.topic, on_reading, SENSOR)
    t0 = time.monotonic()
    next_report = t0
    up = False
    code = 0
    _say(f"waiting for a valve driver on {a.topic} (docs/driver_contract.md)")
    try:
        while not stop["flag"]:
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            fresh = bool(rx) and now - rx[-1] < LOST_AFTER_S
            if not up and fresh and len(rx) >= 10:
                up = True
                span = rx[-1] - rx[0]
                rate = (len(rx) - 1) / span if span > 0 else float("nan")
                pubs = [i.node_name for i in node.get_publishers_info_by_topic(a.topic)]
                _say(f"driver up after {now - t0:.1f} s: {pubs or 'a node'} publishes "
                     f"{a.topic}, ~{rate:.0f} readings/s, joints {last['names']}")
                if not a.follow:
                    break
            elif up and not fresh:
                up = False
                age = now - rx[-1]
                _say(f"driver lost: no reading on {a.topic} for {age:.1f} s "
                     "(hardware_interface holds the valves neutral)")
                rx.clear()
                next_report = now + a.report_every
            elif not up and now >= next_report:
                next_report = now + a.report_every
                n = node.count_publishers(a.topic)
                what = ("no publisher" if n == 0 else
                        f"{n} publisher(s) but no reading yet (QoS? ROS_DOMAIN_ID?)")
                _say(f"still waiting for a valve driver on {a.topic} after {now - t0:.0f} s: "
                     f"{what}")
            if not a.follow and not up and now - t0 > a.timeout:
                _say(f"no valve driver on {a.topic} within {a.timeout:g} s")
                code = 1
                break
    finally:
        executor.shutdown(timeout_sec=0.5)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return code


if __name__ == "__main__":
    sys.exit(main())
