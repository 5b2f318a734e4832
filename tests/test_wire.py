"""node_kit/wire.py against rclpy's own serializer: every encoded message decodes to the
intended one, every decoded field equals rclpy's decoding, on random values and shapes."""

from __future__ import annotations

import math
import random

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from excavator_control.node_kit.wire import (  # noqa: E402
    Decoder,
    Encoder,
    UnsupportedLayout,
    compile_layout,
)
from excavator_msgs.msg import (  # noqa: E402
    JointTorqueCommand,
    SensorReading,
    TaskSpaceTracking,
    TrueState,
    ValveCommand,
)

STAMPS = ["header.stamp.sec", "header.stamp.nanosec"]


def _names(rng: random.Random, n: int) -> list[str]:
    return ["".join(rng.choice("abcdefghij_") for _ in range(rng.randint(1, 11)))
            for _ in range(n)]


def _float(rng: random.Random) -> float:
    return rng.choice([0.0, -0.0, 1e-300, -3.5e7, rng.uniform(-1e6, 1e6), math.inf,
                       rng.gauss(0.0, 1.0)])


def _reading(rng: random.Random, n: int) -> SensorReading:
    m = SensorReading(joint_names=_names(rng, n), sequence=rng.randrange(2**64))
    m.header.stamp.sec = rng.randrange(-2**31, 2**31)
    m.header.stamp.nanosec = rng.randrange(10**9)
    m.header.frame_id = "".join(rng.choice("xyz/") for _ in range(rng.randint(0, 9)))
    m.encoder_counts = [rng.randrange(-2**31, 2**31) for _ in range(n)]
    m.pressure_a_pa = [_float(rng) for _ in range(n)]
    m.pressure_b_pa = [_float(rng) for _ in range(rng.choice([n, n, max(0, n - 1)]))]
    return m


READING_FIELDS = [*STAMPS, "sequence", "joint_names", "encoder_counts", "pressure_a_pa",
                  "pressure_b_pa", "header.frame_id"]


def _expected(m: SensorReading) -> tuple:
    st = m.header.stamp
    return (st.sec, st.nanosec, m.sequence, tuple(m.joint_names), tuple(m.encoder_counts),
            tuple(m.pressure_a_pa), tuple(m.pressure_b_pa), m.header.frame_id)


def test_layout_size_matches_rclpy_bytes() -> None:
    rng = random.Random(1)
    for _ in range(200):
        m = _reading(rng, rng.randint(0, 5))
        raw = serialize_message(m)
        lay = compile_layout(m)
        # the middleware pads the payload to 4 bytes (or more); the fields end where ours do
        assert lay.struct.size <= len(raw) < lay.struct.size + 12
        assert lay.matches(lay.struct.unpack_from(raw))


def test_decoder_equals_rclpy_on_random_shapes_and_values(monkeypatch) -> None:
    monkeypatch.setattr(Decoder, "LEARN_INTERVAL_S", 0.0)
    rng = random.Random(2)
    dec = Decoder(SensorReading, READING_FIELDS)
    shape = _reading(rng, 3)
    for k in range(600):
        if k % 50 == 0:  # a new shape now and then: names, frame, lengths
            shape = _reading(rng, rng.randint(0, 6))
        m = _reading(rng, len(shape.joint_names))
        m.joint_names = shape.joint_names
        m.header.frame_id = shape.header.frame_id
        if len(m.pressure_b_pa) != len(shape.pressure_b_pa):
            m.pressure_b_pa = [_float(rng) for _ in shape.pressure_b_pa]
        got = dec.decode(serialize_message(m))
        assert got == _expected(m)
    assert dec.fast > 500  # the same shape is read without rclpy
    assert dec.learned >= 10


def test_decoder_nan_values_and_the_slow_path_agree() -> None:
    rng = random.Random(3)
    dec = Decoder(SensorReading, READING_FIELDS)
    m = _reading(rng, 3)
    dec.decode(serialize_message(m))
    m.pressure_a_pa = [math.nan, 1.0, -math.nan]
    got = dec.decode(serialize_message(m))
    assert math.isnan(got[5][0]) and got[5][1] == 1.0 and math.isnan(got[5][2])
    assert dec.fast == 1


def test_decoder_rejects_garbage_and_truncated_bytes() -> None:
    rng = random.Random(4)
    dec = Decoder(SensorReading, READING_FIELDS)
    raw = serialize_message(_reading(rng, 3))
    dec.decode(raw)
    for bad in (b"", b"\x00\x01\x00\x00", raw[:20], raw[:-30]):
        with pytest.raises(ValueError, match="SensorReading"):
            dec.decode(bad)
    assert dec.decode(raw) is not None


def test_decoder_learns_a_renamed_driver(monkeypatch) -> None:
    monkeypatch.setattr(Decoder, "LEARN_INTERVAL_S", 0.0)
    rng = random.Random(5)
    dec = Decoder(SensorReading, READING_FIELDS)
    a = _reading(rng, 3)
    b = _reading(rng, 3)
    b.joint_names = ["bucket", "boom", "arm"]
    for m in (a, a, b, b, b, a):
        assert dec.decode(serialize_message(m)) == _expected(m)
    assert dec.slow == 3 and dec.fast == 3


def test_a_stream_of_odd_shapes_costs_the_slow_path_then_the_fast_one_returns(
        monkeypatch) -> None:
    import excavator_control.node_kit.wire as wire

    clock = [100.0]
    monkeypatch.setattr(wire.time, "monotonic", lambda: clock[0])
    rng = random.Random(6)
    dec = Decoder(SensorReading, READING_FIELDS)
    good = serialize_message(_reading(rng, 3))
    dec.decode(good)
    dec.decode(good)
    assert (dec.learned, dec.fast) == (1, 1)
    clock[0] += Decoder.LEARN_INTERVAL_S
    odd = _reading(rng, 5)
    assert dec.decode(serialize_message(odd)) == _expected(odd)
    assert dec.learned == 2  # the odd shape replaced the good one
    fast = dec.fast
    for _ in range(200):  # the good shape again, and others, within one learning interval
        m = _reading(rng, rng.randint(0, 6))
        assert dec.decode(serialize_message(m)) == _expected(m)
        dec.decode(good)
    assert dec.learned == 2 and dec.fast == fast  # none learned: too soon; rclpy's path
    clock[0] += Decoder.LEARN_INTERVAL_S
    for _ in range(3):
        dec.decode(good)
    assert dec.learned == 3 and dec.fast == fast + 2  # learned again, then read fast


def _roundtrip(enc: Encoder, proto, values) -> None:
    raw = enc.encode(*values)
    assert isinstance(raw, bytes), enc.fallback
    got = deserialize_message(raw, enc.msg_type)
    want = proto
    for path, v in zip(enc.variable, values, strict=True):
        obj = want
        *head, last = path.split(".")
        for part in head:
            obj = getattr(obj, part)
        setattr(obj, last, v)
    assert got == want


@pytest.mark.parametrize("n", [1, 3, 5])
def test_encoders_of_the_hot_messages_equal_rclpy(n: int) -> None:
    rng = random.Random(10 + n)
    names = _names(rng, n)
    cases = [
        (ValveCommand, ValveCommand(joint_names=names, spool=[0.0] * n),
         [*STAMPS, "sensor_stamp.sec", "sensor_stamp.nanosec", "spool"]),
        (JointState, JointState(name=names, position=[0.0] * n, velocity=[0.0] * n,
                                effort=[0.0] * n),
         [*STAMPS, "position", "velocity", "effort"]),
        (JointTorqueCommand, JointTorqueCommand(joint_names=names, effort=[0.0] * n),
         [*STAMPS, "state_stamp.sec", "state_stamp.nanosec", "effort"]),
        (SensorReading, SensorReading(joint_names=names, encoder_counts=[0] * n,
                                      pressure_a_pa=[0.0] * n, pressure_b_pa=[0.0] * n),
         [*STAMPS, "sequence", "encoder_counts", "pressure_a_pa", "pressure_b_pa"]),
        (TrueState, TrueState(joint_names=names, position_rad=[0.0] * n,
                              velocity_rad_s=[0.0] * n, spool=[0.0] * n),
         [*STAMPS, "position_rad", "velocity_rad_s", "spool", "tip_pose"]),
    ]
    for mode in ("hold", "cached", ""):
        cases.append((TaskSpaceTracking, TaskSpaceTracking(
            mode=mode, joint_names=names, effort_feedforward=[0.0] * n,
            effort_feedback=[0.0] * n, effort_total=[0.0] * n),
            [*STAMPS, "time_from_start_s", "desired_pose", "error", "effort_total"]))
    for msg_type, proto, variable in cases:
        proto.header.frame_id = rng.choice(["", "base", "odom_x"])
        enc = Encoder(msg_type, proto, variable)
        assert not enc.fallback
        for _ in range(30):
            values = []
            for path in variable:
                cur = proto
                for part in path.split("."):
                    cur = getattr(cur, part)
                if path.endswith(".sec"):
                    values.append(rng.randrange(-2**31, 2**31))
                elif path.endswith("nanosec"):
                    values.append(rng.randrange(10**9))
                elif path == "sequence":
                    values.append(rng.randrange(2**64))
                elif path == "encoder_counts":
                    values.append([rng.randrange(-2**31, 2**31) for _ in cur])
                elif isinstance(cur, float):
                    values.append(_float(rng))
                else:
                    values.append([_float(rng) for _ in cur])
            _roundtrip(enc, proto, values)


def test_encoder_refuses_wrong_values_with_the_type_named() -> None:
    enc = Encoder(ValveCommand, ValveCommand(joint_names=["a", "b"], spool=[0.0, 0.0]),
                  [*STAMPS, "sensor_stamp.sec", "sensor_stamp.nanosec", "spool"])
    with pytest.raises(ValueError, match="ValveCommand"):
        enc.encode(1, 2, 3, 4, [0.1, 0.2, 0.3])  # three values for two joints
    with pytest.raises(ValueError, match="ValveCommand"):
        enc.encode(1, -5, 3, 4, [0.1, 0.2])  # a negative uint32
    with pytest.raises(UnsupportedLayout, match="joint_names"):
        Encoder(ValveCommand, ValveCommand(), ["joint_names"])


def test_encoder_falls_back_to_typed_messages_when_rclpy_disagrees(monkeypatch) -> None:
    import rclpy.serialization as ser

    def wrong(raw, msg_type):
        return msg_type()  # as if the middleware read our bytes otherwise

    monkeypatch.setattr(ser, "deserialize_message", wrong)
    proto = ValveCommand(joint_names=["a"], spool=[0.0])
    enc = Encoder(ValveCommand, proto, [*STAMPS, "spool"])
    assert "typed messages" in enc.fallback
    msg = enc.encode(7, 8, [0.5])
    assert isinstance(msg, ValveCommand) and msg.header.stamp.sec == 7 and msg.spool[0] == 0.5
