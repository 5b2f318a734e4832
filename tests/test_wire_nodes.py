"""The nodes' hot paths on bytes (node_kit/wire.py) against their typed paths
(``EXCAVATOR_WIRE=typed``): the same inputs give the same outputs, field for field; bytes that
are no message are rejected with a reason and counted; a bad ``EXCAVATOR_WIRE`` is named."""

from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

ROOT = Path(__file__).resolve().parents[1]
NAMES = ["boom", "arm", "bucket"]


class _Capture:
    """Stands in for an rclpy publisher: keeps what was published."""

    def __init__(self) -> None:
        self.sent: list = []

    def publish(self, msg) -> None:
        # (a typed message is the node's prepared one, overwritten by the next: a copy)
        self.sent.append(msg if isinstance(msg, bytes) else copy.deepcopy(msg))


def _as_msg(x, msg_type):
    from rclpy.serialization import deserialize_message

    return deserialize_message(x, msg_type) if isinstance(x, bytes) else x


class _Clock:
    """The node module's ``time``, driven by the inputs (the same times in every run)."""

    def __init__(self) -> None:
        self.ns = 0

    def time_ns(self) -> int:
        return self.ns

    def monotonic(self) -> float:
        return self.ns * 1e-9

    perf_counter = staticmethod(time.perf_counter)


def _run_hi(monkeypatch, wire: str, inputs: list) -> tuple[list, list, object]:
    """A hardware_interface in this process (its own domain) fed ``inputs`` through its
    subscription callbacks (raw bytes or typed messages as ``wire`` says), its clock 0.3 ms
    after each input's stamp."""
    from rclpy.serialization import serialize_message

    import excavator_control.nodes.hardware_interface as hi_module
    import ros_helpers
    from excavator_control.nodes.hardware_interface import HardwareInterface

    clock = _Clock()
    monkeypatch.setattr(hi_module, "time", clock)

    monkeypatch.setenv("EXCAVATOR_WIRE", wire)
    domain_id, lock = ros_helpers.reserve_domain_id()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id, args=[
        "t", "--ros-args", "--params-file", str(ROOT / "config" / "hardware_interface.yaml"),
        "-p", "watchdog_timeout_s:=10.0", "-p", "watchdog_latch_s:=10.0", "-p",
        "watchdog_arm_s:=0.0", "-p", "expected_sensor_rate_hz:=0.0"])
    try:
        hi = HardwareInterface(context=ctx)
        cmd, js = _Capture(), _Capture()
        hi.pub_cmd._pub, hi.pub_js._pub = cmd, js
        for kind, msg in inputs:
            clock.ns = _stamp_of(msg) + 300_000
            if wire == "raw":
                raw = msg if isinstance(msg, bytes) else serialize_message(msg)
                (hi._on_reading_raw if kind == "reading" else hi._on_torque_raw)(raw)
            elif not isinstance(msg, bytes):
                (hi._on_reading if kind == "reading" else hi._on_torque)(msg)
        figures = dict(hi.figures.counters), dict(hi.core.counters), hi.figures.last_reading_reject
        hi.destroy_node()
        return cmd.sent, js.sent, figures
    finally:
        rclpy.shutdown(context=ctx)
        lock.close()


def _stamp_of(msg) -> int:
    if isinstance(msg, bytes):
        return _stamp_of.last
    st = msg.header.stamp
    _stamp_of.last = st.sec * 1_000_000_000 + st.nanosec
    return _stamp_of.last


_stamp_of.last = 0


def _inputs(order: list[str]) -> list:
    from excavator_msgs.msg import JointTorqueCommand, SensorReading

    rng = np.random.default_rng(7)
    out = []
    t0 = 1_700_000_000 * 10**9
    q = np.radians([16.3, -52.3, -84.0])
    idx = [NAMES.index(n) for n in order]
    for k in range(40):
        t = t0 + k * 2_000_000
        counts = np.round((q + 0.01 * np.sin(k / 5.0)) * 572.96).astype(int)
        p_a = 5e6 + 1e5 * rng.standard_normal(3)
        m = SensorReading(joint_names=order, sequence=k,
                          encoder_counts=[int(counts[i]) for i in idx],
                          pressure_a_pa=[float(p_a[i]) for i in idx],
                          pressure_b_pa=[1e5, 1e5, 1e5])
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(t, 1_000_000_000)
        out.append(("reading", m))
        if k % 2 == 0:
            c = JointTorqueCommand(joint_names=order,
                                   effort=[float(x) for x in 1000.0 * rng.standard_normal(3)])
            c.header.stamp = c.state_stamp = m.header.stamp
            out.append(("torque", c))
    return out


@pytest.mark.parametrize("order", [NAMES, ["bucket", "boom", "arm"]])
def test_hardware_interface_bytes_and_typed_paths_publish_the_same(monkeypatch, order) -> None:
    from sensor_msgs.msg import JointState

    from excavator_msgs.msg import ValveCommand

    inputs = _inputs(order)
    raw_cmd, raw_js, raw_fig = _run_hi(monkeypatch, "raw", inputs)
    typ_cmd, typ_js, typ_fig = _run_hi(monkeypatch, "typed", inputs)
    assert all(isinstance(x, bytes) for x in raw_cmd + raw_js)
    assert all(isinstance(x, ValveCommand) for x in typ_cmd)
    assert len(raw_cmd) == len(typ_cmd) > 30 and len(raw_js) == len(typ_js) == 40
    for a, b in zip(raw_cmd, typ_cmd, strict=True):
        a, b = _as_msg(a, ValveCommand), b
        assert (a.sensor_stamp, a.joint_names, list(a.spool)) == (
            b.sensor_stamp, b.joint_names, list(b.spool))
    for a, b in zip(raw_js, typ_js, strict=True):
        a = _as_msg(a, JointState)
        assert (a.header, a.name, list(a.position), list(a.velocity), list(a.effort)) == (
            b.header, b.name, list(b.position), list(b.velocity), list(b.effort))
    assert any(abs(x) > 0.01 for m in typ_cmd for x in m.spool)  # the loop acted
    assert raw_fig == typ_fig


def test_hardware_interface_rejects_bytes_that_are_no_message(monkeypatch) -> None:
    inputs = _inputs(NAMES)[:6]
    inputs[1:1] = [("reading", b""), ("reading", b"\x00\x01\x00\x00\x07"),
                   ("torque", b"\x00\x01\x00\x00" + b"\xff" * 40)]
    cmd, js, (fig, core, last) = _run_hi(monkeypatch, "raw", inputs)
    assert fig["readings_rejected"] == 2 and "undecodable SensorReading" in last
    assert core["rejected"] == 1
    assert fig["readings"] == 4 and len(js) == 4  # the good readings around them went on


def test_a_bad_wire_setting_is_named(monkeypatch) -> None:
    from excavator_control.core.errors import ConfigError
    from excavator_control.node_kit.wire import wire_enabled

    monkeypatch.setenv("EXCAVATOR_WIRE", "fast")
    with pytest.raises(ConfigError, match="EXCAVATOR_WIRE='fast'"):
        wire_enabled()
    monkeypatch.setenv("EXCAVATOR_WIRE", "Typed")
    assert wire_enabled() is False
    monkeypatch.delenv("EXCAVATOR_WIRE")
    assert wire_enabled() is True
