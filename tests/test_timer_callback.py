"""node_kit/common.timer_callback: a timer callback whose signature rclpy reads without
``inspect`` working through a bound method at every call; it calls through, takes no
``TimerInfo``, and fires under both executors the nodes use."""

from __future__ import annotations

import inspect
import time

import pytest

from excavator_control.node_kit.common import timer_callback


class _Ticker:
    def __init__(self) -> None:
        self.calls = 0

    def tick(self) -> None:
        self.calls += 1


def test_calls_through_with_an_empty_signature() -> None:
    t = _Ticker()
    cb = timer_callback(t.tick)
    cb()
    assert t.calls == 1
    sig = inspect.signature(cb)
    assert sig == inspect.Signature() and not sig.parameters
    # no __wrapped__: inspect must not go back to the bound method (the slow path)
    assert not hasattr(cb, "__wrapped__")
    assert cb.__name__ == "tick"


def test_a_callback_raising_propagates() -> None:
    def boom() -> None:
        raise RuntimeError("in the timer")

    with pytest.raises(RuntimeError, match="in the timer"):
        timer_callback(boom)()


@pytest.mark.parametrize("executor", ["events", "single"])
def test_fires_in_an_rclpy_executor_without_timer_info(executor: str) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor

    import ros_helpers

    domain_id, lock = ros_helpers.reserve_domain_id()  # (its own domain: nothing else hears it)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id, args=["test_timer_callback"])
    try:
        node = rclpy.create_node("timer_callback_test", context=ctx)
        t = _Ticker()
        node.create_timer(0.005, timer_callback(t.tick))
        ex = (EventsExecutor if executor == "events" else SingleThreadedExecutor)(context=ctx)
        ex.add_node(node)
        deadline = time.monotonic() + 10.0
        while t.calls < 5 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert t.calls >= 5, f"{t.calls} timer calls in 10 s"
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
        lock.close()
