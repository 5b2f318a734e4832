"""Publishers whose refused writes are counted and logged instead of raised.

Fast DDS can refuse a write (``RCLError: cannot publish data``): a reliable writer whose
readers stalled, a peer killed mid-exchange, a whole-machine stall. rclpy raises it from
``publish``; in a callback that ends the node (``run_node``'s crash path), in valve_sim's
integration thread it ends the simulation, in the controller's action thread it ended the
action server. For a node of a machine one lost message is a smaller harm than a dead node:
the next cycle publishes again, and the receivers' own timeouts cover a gap. So the
time-critical nodes wrap their publishers in :class:`GuardedPublisher`: ``publish`` returns
False on a refused write, counts it (``failures``, on the nodes' ``/diagnostics``) and logs
it at most once per second per topic. Anything else (a destroyed publisher at shutdown, a
wrong message type) still raises.
"""

from __future__ import annotations

import time
from typing import Any

from excavator_control.core.stats import ThrottledLog

__all__ = ["GuardedPublisher", "guarded"]


def _rcl_error() -> type[BaseException]:
    try:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        err: type[BaseException] = _rclpy.RCLError
        return err
    except (ImportError, AttributeError):  # pragma: no cover - another rclpy layout
        return RuntimeError


class GuardedPublisher:
    """An rclpy publisher whose middleware refusals are counted, logged (throttled) and
    survived; every other attribute is the wrapped publisher's."""

    __slots__ = ("_pub", "_log", "topic", "failures", "last_failure", "_error")

    def __init__(self, publisher: Any, log: ThrottledLog, topic: str | None = None) -> None:
        self._pub = publisher
        self._log = log
        self.topic: str = topic or str(getattr(publisher, "topic_name", "?"))
        self.failures = 0
        self.last_failure = ""
        self._error = _rcl_error()

    def publish(self, msg: Any) -> bool:
        """Publish ``msg``; False (counted, logged) if the middleware refused the write."""
        try:
            self._pub.publish(msg)
            return True
        except self._error as exc:
            self.failures += 1
            self.last_failure = str(exc).split(",")[0]
            self._log.log("publish:" + self.topic,
                          f"publish on {self.topic} refused by the middleware ({self.failures} "
                          f"so far; going on): {self.last_failure}", time.monotonic(),
                          level="error")
            return False

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pub, name)


def guarded(node: Any, publisher: Any, log: ThrottledLog | None = None) -> GuardedPublisher:
    """``publisher`` of ``node`` wrapped (a fresh throttled log on the node's logger unless
    ``log`` is given)."""
    return GuardedPublisher(publisher, log or ThrottledLog(node.get_logger(), period_s=1.0))
