"""Endpoints the ROS graph lists but DDS has not matched: a named error instead of silence.

Seen in a clean-clone suite (2026-12-18, `tests/test_recording_start.py`, lockstep): valve_sim's
``/valve/sensors`` writer matched no reader for the whole minute of the test (neither
hardware_interface's nor the recorder's) while its other writers did, and nothing said why
(the HI reported a sensor timeout, the controller "no joint state received yet"). Fast DDS had
printed ``TYPELOOKUP_SERVICE_REPLY_LISTENER Error registering remote type: TypeIdentifier unknown
to TypeObjectRegistry`` once, 3 s earlier, while valve_sim's node was still setting up; the ROS
graph (rmw's discovery information) listed the readers all along.

:class:`MatchWatch` compares, for the endpoints a node registers with it, the number of
endpoints the ROS graph shows on the topic with QoS compatible with ours against the number
DDS has matched, and logs an ERROR naming the topic and both numbers when the matched count
stays lower for ``hold_s`` (then "matched again" when it recovers). The nodes call
:meth:`MatchWatch.check` from their diagnostics timers (a few graph queries, ~0.1 ms each) and
put :attr:`MatchWatch.unmatched` on ``/diagnostics``. It names the condition; it does not repair
it (restarting the node that logs it is the known remedy).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rclpy.qos import QoSCompatibility, qos_check_compatible

from excavator_control.core.stats import ThrottledLog

__all__ = ["MatchWatch"]


@dataclass
class _Watched:
    endpoint: Any
    topic: str
    writer: bool
    since: float | None = None
    reported: bool = False


class MatchWatch:
    """Watches registered publishers and subscriptions of ``node`` (see module docstring)."""

    def __init__(self, node: Any, log: ThrottledLog, hold_s: float = 10.0) -> None:
        self._node = node
        self._log = log
        self.hold_s = float(hold_s)
        self._watched: list[_Watched] = []
        #: endpoints unmatched for longer than ``hold_s`` at the last check
        self.unmatched = 0

    def writer(self, publisher: Any, topic: str) -> None:
        self._watched.append(_Watched(publisher, topic, True))

    def reader(self, subscription: Any, topic: str) -> None:
        self._watched.append(_Watched(subscription, topic, False))

    def _counts(self, w: _Watched) -> tuple[int, int]:
        """(compatible endpoints of the other side in the ROS graph, matched by DDS)."""
        ours = w.endpoint.qos_profile
        if w.writer:
            infos = self._node.get_subscriptions_info_by_topic(w.topic)
            matched = w.endpoint.get_subscription_count()
        else:
            infos = self._node.get_publishers_info_by_topic(w.topic)
            matched = w.endpoint.get_publisher_count()
        compatible = 0
        for info in infos:
            pub_qos, sub_qos = (ours, info.qos_profile) if w.writer else (info.qos_profile, ours)
            if qos_check_compatible(pub_qos, sub_qos)[0] != QoSCompatibility.ERROR:
                compatible += 1
        return compatible, matched

    def check(self, now: float) -> int:
        """Compare the counts of every watched endpoint at ``now`` (s, monotonic); log what
        changed; returns :attr:`unmatched`. Never raises (a graph query failing at shutdown
        is skipped)."""
        n = 0
        for w in self._watched:
            try:
                listed, matched = self._counts(w)
            except Exception:  # noqa: BLE001 - e.g. the node is being destroyed
                continue
            if listed > matched:
                if w.since is None:
                    w.since = now
                if now - w.since >= self.hold_s:
                    n += 1
                    if not w.reported:
                        w.reported = True
                        side = "readers" if w.writer else "writers"
                        self._log.log(
                            "match:" + w.topic,
                            f"{w.topic}: the ROS graph lists {listed} {side} with compatible "
                            f"QoS but DDS matched {matched} for {now - w.since:.0f} s: their "
                            "messages are not delivered (Fast DDS failed to match the "
                            "endpoints; restarting this node matches them anew)",
                            now, level="error")
            else:
                if w.reported:
                    self._log.log("matched:" + w.topic, f"{w.topic}: DDS matched every listed "
                                  f"endpoint again ({matched})", now, level="info")
                w.since, w.reported = None, False
        self.unmatched = n
        return n
