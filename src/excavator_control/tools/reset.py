"""excavator_reset: clear the hardware interface's latched fault (watchdog or sensor timeout).

    excavator_reset [--service /hardware_interface/reset] [--timeout 10]

Calls the ``std_srvs/Trigger`` reset service of ``hardware_interface`` (what
``ros2 service call /hardware_interface/reset std_srvs/srv/Trigger`` does on a full ROS 2
install) and prints its answer. After a reset the spool stays neutral until a fresh torque
command stream arrives (the controller sends one while it holds; docs/controller.md).

Exit status: 0 the service answered with success (also "nothing to clear"); 1 it answered
with failure (the reason is printed); 2 usage error; 3 no such service within ``--timeout``.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["main"]

SERVICE = "/hardware_interface/reset"
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_NO_SERVICE = 0, 1, 2, 3


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="excavator_reset",
        description="Clear hardware_interface's latched fault (calls its reset service).",
        epilog="Exit status: 0 reset (or nothing to clear), 1 refused, 2 usage, 3 no service.",
    )
    ap.add_argument("--service", default=SERVICE, help="reset service name (default %(default)s)")
    ap.add_argument(
        "--timeout", type=float, default=10.0, help="wait this long for the service, s (default 10)"
    )
    a = ap.parse_args(argv)
    if not a.timeout > 0:
        ap.error(f"--timeout must be > 0, got {a.timeout}")
    return a


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    import rclpy
    from rclpy.client import Client
    from std_srvs.srv import Trigger

    rclpy.init()
    node = rclpy.create_node("excavator_reset")
    try:
        client: Client[Any, Any] = node.create_client(Trigger, a.service)
        if not client.wait_for_service(timeout_sec=a.timeout):
            print(f"excavator_reset: no service {a.service} within {a.timeout:g} s "
                  "(is hardware_interface running, in this ROS_DOMAIN_ID?)", file=sys.stderr)
            return EXIT_NO_SERVICE
        future = client.call_async(Trigger.Request())
        rclpy.spin_until_future_complete(node, future, timeout_sec=a.timeout)
        if not future.done() or future.result() is None:
            print(f"excavator_reset: {a.service} did not answer within {a.timeout:g} s",
                  file=sys.stderr)
            return EXIT_NO_SERVICE
        res = future.result()
        assert res is not None  # checked above
        print(f"{a.service}: {res.message}")
        return EXIT_OK if res.success else EXIT_FAILED
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
