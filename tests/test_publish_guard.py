"""node_kit/publish.GuardedPublisher: a write the middleware refuses (rclpy's RCLError, "cannot
publish data") is counted, logged at most once per second per topic and survived; the
hardware interface's reading callback goes on through one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from excavator_control.core.stats import ThrottledLog
from excavator_control.node_kit.publish import GuardedPublisher

ROOT = Path(__file__).resolve().parents[1]


class _Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def __getattr__(self, level: str):
        return lambda text: self.lines.append((level, text))


class _Refusing:
    topic_name = "/valve/command"

    def __init__(self, refuse: int) -> None:
        self.refuse = refuse
        self.sent: list[object] = []

    def publish(self, msg: object) -> None:
        if self.refuse > 0:
            self.refuse -= 1
            raise _rclpy.RCLError("Failed to publish: cannot publish data, at rmw_publish.cpp")
        self.sent.append(msg)

    def get_subscription_count(self) -> int:
        return 7


def test_refused_writes_are_counted_logged_once_and_survived() -> None:
    log = _Log()
    pub = GuardedPublisher(_Refusing(refuse=3), ThrottledLog(log, period_s=1.0))
    assert [pub.publish(k) for k in range(5)] == [False, False, False, True, True]
    assert pub.failures == 3 and pub._pub.sent == [3, 4]
    assert pub.last_failure == "Failed to publish: cannot publish data"
    # one ERROR line in the second (throttled), naming the topic and the count
    assert len(log.lines) == 1 and log.lines[0][0] == "error"
    assert "/valve/command" in log.lines[0][1] and "1 so far" in log.lines[0][1]
    assert pub.get_subscription_count() == 7  # everything else is the publisher's


def test_other_errors_still_raise() -> None:
    class _Broken:
        def publish(self, msg: object) -> None:
            raise TypeError("wrong message type")

    pub = GuardedPublisher(_Broken(), ThrottledLog(_Log()), topic="/x")
    with pytest.raises(TypeError):
        pub.publish(object())


def test_the_hardware_interface_reading_path_survives_a_refused_valve_command() -> None:
    """The HI's reading callback: a refused ValveCommand write is counted (publish_failures on
    /diagnostics) and the next reading is answered (before, rclpy's RCLError ended the node
    through run_node's crash path)."""
    import time

    import rclpy

    import ros_helpers
    from excavator_control.nodes.hardware_interface import HardwareInterface
    from excavator_msgs.msg import JointTorqueCommand, SensorReading

    domain_id, lock = ros_helpers.reserve_domain_id()  # (its own domain: nothing else hears it)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id, args=["t", "--ros-args", "--params-file",
                                  str(ROOT / "config" / "hardware_interface.yaml"),
                                  "-p", "watchdog_timeout_s:=10.0", "-p",
                                  "watchdog_latch_s:=10.0", "-p", "expected_sensor_rate_hz:=0.0"])
    try:
        hi = HardwareInterface(context=ctx)
        inner = _Refusing(refuse=2)
        hi.pub_cmd._pub = inner
        counts = np.round(np.radians([16.3, -52.3, -84.0]) * 572.96).astype(int).tolist()
        msg = SensorReading(joint_names=["boom", "arm", "bucket"], encoder_counts=counts,
                            pressure_a_pa=[6.0e6, 4.0e6, 1.0e6], pressure_b_pa=[1e5, 1e5, 1e5])
        cmd = JointTorqueCommand(joint_names=["boom", "arm", "bucket"],
                                 effort=[3000.0, 1000.0, 50.0])
        for k in range(4):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(),
                                                                   1_000_000_000)
            msg.sequence = k
            cmd.header.stamp = cmd.state_stamp = msg.header.stamp
            hi._on_torque(cmd)
            hi._on_reading(msg)
        assert hi.pub_cmd.failures == 2
        assert len(inner.sent) == 2  # the readings after the refusals were answered
        assert hi.figures.counters["readings"] == 4
        hi._on_diagnostics()
        assert hi.counters["publish_failures"] == 2
        hi.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
        lock.close()
