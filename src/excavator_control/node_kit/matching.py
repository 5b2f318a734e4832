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

:meth:`MatchWatch.readers` answers the other half of "is this topic being recorded": which
nodes a writer of ours delivers to. A reader's own match (the recorder's "recording") does not
say that the writer has matched it too: DDS matches each side on its own discovery message, and
in a clean-clone suite (2026-12-18) the controller's writers matched the recorder's readers up to
~1 s after the recorder had reported "recording", so a goal's first action status was lost. The
controller puts :meth:`MatchWatch.readers` on ``/diagnostics`` (:data:`READERS_STATUS`) and
``excavator_goal --wait-recorder`` waits until the recorder is among the readers of every goal
topic. A node is listed once the ROS graph of *our* process lists its subscription; rmw_fastrtps
adds a remote reader to the graph from the same Fast DDS discovery callback
(``on_subscriber_discovery``) in which the reader is matched with the participant's local
writers. For a writer rclpy exposes (a ``Publisher``) the DDS matched count is checked as well;
an action server's feedback and status writers are not exposed, so theirs rest on the graph.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

from rclpy.duration import Infinite
from rclpy.qos import LivelinessPolicy, QoSCompatibility, QoSProfile, qos_check_compatible

from excavator_control.core.stats import ThrottledLog

__all__ = [
    "READERS_STATUS",
    "MatchWatch",
    "as_in_graph",
    "delivered_to",
    "node_fq_name",
    "readers_value",
]

#: Name of the controller's ``/diagnostics`` status listing :meth:`MatchWatch.readers`.
READERS_STATUS = "osc_controller: readers"

_UNCONFIRMED = "unconfirmed:"


def readers_value(nodes: list[str], confirmed: bool) -> str:
    """A :data:`READERS_STATUS` value: the readers' node names, space-separated, prefixed with
    ``unconfirmed:`` while DDS has matched fewer readers than the ROS graph lists."""
    names = " ".join(nodes)
    return names if confirmed else f"{_UNCONFIRMED} {names}".rstrip()


def delivered_to(value: str) -> set[str]:
    """The node names a :data:`READERS_STATUS` value confirms (none while unconfirmed)."""
    if value.startswith(_UNCONFIRMED):
        return set()
    return set(value.split())


def node_fq_name(namespace: str, name: str) -> str:
    """``/ns/name`` (``/name`` in the root namespace), as ROS 2 prints node names."""
    return namespace.rstrip("/") + "/" + name


@dataclass
class _Watched:
    endpoint: Any
    topic: str
    writer: bool
    since: float | None = None
    reported: bool = False
    #: our QoS as the graph reports it (:func:`as_in_graph`; None for a graph-only writer)
    qos: QoSProfile | None = None

    def __post_init__(self) -> None:
        if self.endpoint is not None:
            self.qos = as_in_graph(self.endpoint.qos_profile)


def as_in_graph(qos: QoSProfile) -> QoSProfile:
    """``qos`` with its "default" durations (0) and liveliness as the middleware applies them
    and the ROS graph reports them (infinite, automatic). Without this, rclpy's
    ``qos_check_compatible`` finds our own profile (deadline 0 = default) incompatible with
    every reader the graph lists ("Subscription has a deadline, but publisher does not": the
    graph says infinite)."""
    out = copy.copy(qos)
    for attr in ("deadline", "lifespan", "liveliness_lease_duration"):
        if getattr(out, attr).nanoseconds == 0:
            setattr(out, attr, Infinite)
    if out.liveliness == LivelinessPolicy.SYSTEM_DEFAULT:
        out.liveliness = LivelinessPolicy.AUTOMATIC
    return out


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

    def graph_writer(self, topic: str) -> None:
        """A writer of ours that rclpy does not expose (an action server's feedback and status):
        :meth:`readers` lists its readers from the ROS graph alone; :meth:`check` skips it."""
        self._watched.append(_Watched(None, topic, True))

    def readers(self) -> dict[str, str]:
        """Watched writer topic -> :func:`readers_value` of the nodes it delivers to: the nodes
        of the subscriptions the ROS graph lists on the topic (with QoS compatible with ours),
        confirmed when DDS has matched at least that many (see the module docstring). Never
        raises (a topic whose query fails is left out)."""
        out: dict[str, str] = {}
        for w in self._watched:
            if not w.writer:
                continue
            try:
                if w.endpoint is None:
                    infos, confirmed = self._node.get_subscriptions_info_by_topic(w.topic), True
                else:
                    infos, matched = self._other_side(w)
                    confirmed = matched >= len(infos)
            except Exception:  # noqa: BLE001 - e.g. the node is being destroyed
                continue
            nodes = sorted({node_fq_name(i.node_namespace, i.node_name) for i in infos})
            out[w.topic] = readers_value(nodes, confirmed)
        return out

    def _other_side(self, w: _Watched) -> tuple[list[Any], int]:
        """(the other side's endpoints in the ROS graph with QoS compatible with ours, the
        number DDS has matched)."""
        ours = w.qos
        assert ours is not None  # (only endpoints we hold are compared)
        if w.writer:
            infos = self._node.get_subscriptions_info_by_topic(w.topic)
            matched = w.endpoint.get_subscription_count()
        else:
            infos = self._node.get_publishers_info_by_topic(w.topic)
            matched = w.endpoint.get_publisher_count()
        compatible = []
        for info in infos:
            theirs = as_in_graph(info.qos_profile)  # (a no-op on what the graph reports)
            pub_qos, sub_qos = (ours, theirs) if w.writer else (theirs, ours)
            if qos_check_compatible(pub_qos, sub_qos)[0] != QoSCompatibility.ERROR:
                compatible.append(info)
        return compatible, matched

    def check(self, now: float) -> int:
        """Compare the counts of every watched endpoint at ``now`` (s, monotonic); log what
        changed; returns :attr:`unmatched`. Never raises (a graph query failing at shutdown
        is skipped)."""
        n = 0
        for w in self._watched:
            if w.endpoint is None:  # a graph-only writer: no DDS count to compare
                continue
            try:
                infos, matched = self._other_side(w)
                listed = len(infos)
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
