"""excavator_msgs: every message and action type imports and survives a CDR round trip.

The types are taken from the package's own msg/ and action/ files, so a new message is covered
without touching this file. Each field is filled with a non-default value (recursively, from the
type's rosidl introspection), serialized with rclpy and deserialized again.
"""

import importlib
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
MSG_PKG = REPO_ROOT / "src" / "excavator_msgs"
MSG_NAMES = sorted(p.stem for p in (MSG_PKG / "msg").glob("*.msg"))
ACTION_NAMES = sorted(p.stem for p in (MSG_PKG / "action").glob("*.action"))

rclpy_serialization = pytest.importorskip("rclpy.serialization")
definition = pytest.importorskip("rosidl_parser.definition")


def _basic_value(typename: str, k: int):
    """A non-default value of a rosidl basic type (k varies it between elements)."""
    if typename == "boolean":
        return True
    if typename == "octet":
        return bytes([0xA5 ^ k])
    if typename in ("char", "uint8", "byte"):
        return 200 - k
    if typename == "wchar":
        return "é"
    if typename in ("float", "double", "long double"):
        return -1.25 - k  # exactly representable in float32
    if typename.startswith("int"):
        return -7 - k
    if typename.startswith("uint"):
        return 7 + k
    raise AssertionError(f"unhandled basic type {typename}")


def _value(slot_type, k: int = 0):
    d = definition
    if isinstance(slot_type, d.BasicType):
        return _basic_value(slot_type.typename, k)
    if isinstance(slot_type, d.AbstractWString):
        return f"wide ü {k}"
    if isinstance(slot_type, d.AbstractString):
        limit = getattr(slot_type, "maximum_size", None)
        s = f"value {k} µ"
        return s[:limit] if limit else s
    if isinstance(slot_type, d.Array):
        return [_value(slot_type.value_type, k + i) for i in range(slot_type.size)]
    if isinstance(slot_type, d.AbstractSequence):
        n = 2
        if isinstance(slot_type, d.BoundedSequence):
            n = min(n, slot_type.maximum_size)
        items = [_value(slot_type.value_type, k + i) for i in range(n)]
        if (
            isinstance(slot_type.value_type, d.BasicType)
            and slot_type.value_type.typename == "octet"
        ):
            return b"".join(items)
        return items
    if isinstance(slot_type, d.NamespacedType):
        return filled(_resolve(slot_type.namespaces, slot_type.name)(), k)
    raise AssertionError(f"unhandled slot type {slot_type!r}")


def _resolve(namespaces, name: str):
    """The Python class of a namespaced rosidl type (action parts live in a private module)."""
    module = importlib.import_module(".".join(namespaces))
    if hasattr(module, name):
        return getattr(module, name)
    for sub in vars(module).values():  # e.g. excavator_msgs.action._follow_trajectory
        if isinstance(sub, type(module)) and hasattr(sub, name):
            return getattr(sub, name)
    raise AssertionError(f"cannot resolve {'/'.join(namespaces)}/{name}")


def filled(msg, k: int = 0):
    """Set every field of msg to a non-default value; returns msg."""
    for i, (name, slot_type) in enumerate(
        zip(msg.get_fields_and_field_types(), type(msg).SLOT_TYPES, strict=True)
    ):
        setattr(msg, name, _value(slot_type, k + i))
    return msg


def _round_trip(msg_type):
    msg = filled(msg_type())
    assert msg != msg_type(), f"{msg_type.__name__}: filling left it at its defaults"
    data = rclpy_serialization.serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 4
    back = rclpy_serialization.deserialize_message(data, msg_type)
    assert back == msg, f"{msg_type.__name__}: round trip changed the message"
    # Same length again (the bytes themselves may differ: CDR alignment padding is not zeroed).
    again = rclpy_serialization.serialize_message(back)
    assert len(again) == len(data)
    assert rclpy_serialization.deserialize_message(again, msg_type) == msg


def test_all_interfaces_found():
    assert MSG_NAMES, "no .msg files found"
    expected = {
        "ValveCommand",
        "SensorReading",
        "JointTorqueCommand",
        "TaskSpaceTracking",
        "ControllerStatus",
        "TaskSpaceWaypoint",
        "TrueState",
    }
    assert expected <= set(MSG_NAMES)
    assert "FollowTrajectory" in ACTION_NAMES


@pytest.mark.parametrize("name", MSG_NAMES)
def test_message_round_trip(name):
    module = importlib.import_module("excavator_msgs.msg")
    _round_trip(getattr(module, name))


@pytest.mark.parametrize("name", ACTION_NAMES)
@pytest.mark.parametrize(
    "part", ["Goal", "Result", "Feedback", "Impl.FeedbackMessage", "Impl.SendGoalService.Request"]
)
def test_action_round_trip(name, part):
    obj = getattr(importlib.import_module("excavator_msgs.action"), name)
    for attr in part.split("."):
        obj = getattr(obj, attr)
    _round_trip(obj)


def test_constants():
    from excavator_msgs.msg import ControllerStatus

    assert (ControllerStatus.STATE_HOLD, ControllerStatus.STATE_FOLLOWING) == (0, 1)
    assert ControllerStatus.STATE_FAULT == 2


def test_definitions_installed_in_ament_index():
    """Bags embed definitions read from share/<pkg>/msg/<T>.msg via the ament index."""
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory("excavator_msgs"))
    for name in MSG_NAMES:
        installed = share / "msg" / f"{name}.msg"
        assert installed.is_file(), installed
        assert installed.read_text() == (MSG_PKG / "msg" / f"{name}.msg").read_text(), (
            f"{installed} differs from the source: re-run scripts/setup.sh"
        )
    for name in ACTION_NAMES:
        assert (share / "action" / f"{name}.action").is_file()
