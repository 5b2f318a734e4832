"""nodes/params.py's run-time hook: every ``ros2 param set`` is validated through the node's
parameter dataclass (the new instance is built, ``__post_init__`` decides) and a parameter the
node does not apply while running is refused with a reason, never "successful" and ignored.
In-process nodes in a private context, wired exactly as the nodes' constructors do."""

from __future__ import annotations

import math

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

from excavator_control.core.hardware import HardwareParams  # noqa: E402
from excavator_control.nodes.hardware_interface import HardwareInterfaceParams  # noqa: E402
from excavator_control.nodes.osc_controller import (  # noqa: E402
    LIVE_PARAMETERS,
    OscControllerParams,
)
from excavator_control.nodes.params import declare_dataclass, watch_parameters  # noqa: E402
from excavator_sim.nodes.valve_sim import ValveSimParams  # noqa: E402


class _Holder:
    def __init__(self) -> None:
        self.current = None
        self.applied: list = []

    def apply(self, new) -> None:
        self.applied.append(new)
        self.current = new


@pytest.fixture()
def make_node():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    nodes = []

    def make(name: str):
        node = rclpy.create_node(name, context=ctx, start_parameter_services=False)
        nodes.append(node)
        return node

    yield make
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown(context=ctx)


def _set(node, name, value):
    (res,) = node.set_parameters([Parameter(name, value=value)])
    return res


def test_osc_controller_live_gains_validated(make_node) -> None:
    node = make_node("osc_controller")
    h = _Holder()
    h.current = declare_dataclass(node, OscControllerParams)
    watch_parameters(node, OscControllerParams, lambda: h.current, live=LIVE_PARAMETERS,
                     apply=h.apply)
    bad = {
        "natural_frequency_hz": [
            (5.0, "expected a list of 3 numbers"),  # crashed the node before (TypeError)
            ([math.nan, 3.0, 3.0], "finite"),
            ([3.0, 3.0], "expected a list of 3 numbers"),
            ([-1.0, 3.0, 3.0], "natural_frequency_hz"),
            ([150.0, 3.0, 3.0], "rate_hz / 2"),
            (["a", "b", "c"], "expected a number"),
        ],
        "damping_ratio": [([0.0, 0.0, 0.0], "damping_ratio"), ([1e308, 1.0, 1.0], "absurd")],
    }
    for name, cases in bad.items():
        for value, match in cases:
            res = _set(node, name, value)
            assert not res.successful, (name, value)
            assert match in res.reason and f"parameter '{name}'" in res.reason, res.reason
    assert not h.applied
    assert list(node.get_parameter("natural_frequency_hz").value) == [3.0, 3.0, 3.0]
    res = _set(node, "natural_frequency_hz", [4, 4, 5])  # ints are numbers
    assert res.successful, res.reason
    assert h.applied[-1].natural_frequency_hz == (4.0, 4.0, 5.0)
    for name, value in (("rate_hz", 100.0), ("cache_rate_hz", 1000.0), ("elbow", "up")):
        res = _set(node, name, value)
        assert not res.successful and "read-only while the node runs" in res.reason, res.reason
    assert _set(node, "use_sim_time", False).successful  # rclpy's own: not ours to refuse
    # a live and a read-only one in one request: refused as a whole, nothing applied
    n = len(h.applied)
    res = node.set_parameters_atomically([Parameter("damping_ratio", value=[0.8, 0.8, 0.8]),
                                          Parameter("rate_hz", value=100.0)])
    assert not res.successful and "read-only" in res.reason and len(h.applied) == n


def test_hardware_interface_and_valve_sim_refuse_what_they_do_not_apply(make_node) -> None:
    """Nodes without live parameters need no call: every declared parameter is refused."""
    hi = make_node("hardware_interface")
    declare_dataclass(hi, HardwareParams)  # no opt-in: declare_dataclass guards them
    declare_dataclass(hi, HardwareInterfaceParams)
    for name, value in (("watchdog_timeout_s", 1e9), ("spool_limit", 5.0),
                        ("spool_limit", 0.5), ("lockstep", True)):
        res = _set(hi, name, value)
        assert not res.successful, (name, value)
        assert "read-only" in res.reason and "restart the node" in res.reason, res.reason
    sim = make_node("valve_sim")
    declare_dataclass(sim, ValveSimParams)
    res = _set(sim, "command_timeout_s", 1e9)
    assert not res.successful and "read-only" in res.reason, res.reason


def test_start_up_bounds() -> None:
    """Values that passed before and then did nothing or broke the node are refused."""
    with pytest.raises(ValueError, match="command_timeout_s"):
        ValveSimParams(command_timeout_s=1e9)
    with pytest.raises(ValueError, match="damping_ratio"):
        OscControllerParams(damping_ratio=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="natural_frequency_hz"):
        OscControllerParams(natural_frequency_hz=(150.0, 3.0, 3.0))


def test_watch_parameters_rejects_unknown_live_fields(make_node) -> None:
    node = make_node("x")
    with pytest.raises(TypeError, match="not fields"):
        watch_parameters(node, ValveSimParams, lambda: ValveSimParams(), live=("nope",))
