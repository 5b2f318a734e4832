"""node_kit/matching.MatchWatch: endpoints the ROS graph lists but DDS has not matched are
named (ERROR once per episode, "matched again" after), counting only the graph's endpoints whose
QoS is compatible with ours. Fakes for the node and the endpoints: no ROS graph is started."""

from __future__ import annotations

from types import SimpleNamespace

from excavator_control.core.stats import ThrottledLog
from excavator_control.node_kit.matching import (
    MatchWatch,
    as_in_graph,
    delivered_to,
    node_fq_name,
    readers_value,
)
from excavator_control.node_kit.qos import COMMAND, SENSOR, STATUS

STARTS_NODES = False


class _Logger:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, text: str) -> None:
        self.lines.append(("info", text))

    def warning(self, text: str) -> None:
        self.lines.append(("warning", text))

    def error(self, text: str) -> None:
        self.lines.append(("error", text))


class _Node:
    """The graph: endpoint infos per topic (only their ``qos_profile`` is read)."""

    def __init__(self) -> None:
        self.subs: dict[str, list] = {}
        self.pubs: dict[str, list] = {}
        self.fail = False

    def get_subscriptions_info_by_topic(self, topic: str) -> list:
        if self.fail:
            raise RuntimeError("node destroyed")
        return self.subs.get(topic, [])

    def get_publishers_info_by_topic(self, topic: str) -> list:
        return self.pubs.get(topic, [])


class _Endpoint:
    def __init__(self, qos) -> None:
        self.qos_profile = qos
        self.matched = 0

    def get_subscription_count(self) -> int:
        return self.matched

    def get_publisher_count(self) -> int:
        return self.matched


def _info(qos):
    return SimpleNamespace(qos_profile=qos)


def test_a_listed_compatible_reader_left_unmatched_is_named_once_then_cleared() -> None:
    node, logger = _Node(), _Logger()
    watch = MatchWatch(node, ThrottledLog(logger), hold_s=10.0)
    pub = _Endpoint(SENSOR)  # best effort: a reliable reader is incompatible with it
    watch.writer(pub, "/valve/sensors")
    node.subs["/valve/sensors"] = [_info(SENSOR), _info(COMMAND)]  # one compatible, one not
    pub.matched = 1
    assert watch.check(0.0) == 0 and not logger.lines  # the incompatible one does not count
    pub.matched = 0  # DDS lost (or never made) the match of the compatible one
    assert watch.check(1.0) == 0 and not logger.lines  # within hold_s: discovery may settle
    assert watch.check(11.0) == 1 and watch.unmatched == 1
    assert len(logger.lines) == 1 and logger.lines[0][0] == "error"
    text = logger.lines[0][1]
    assert "/valve/sensors" in text and "1 readers" in text and "matched 0" in text, text
    assert watch.check(30.0) == 1 and len(logger.lines) == 1  # once per episode
    pub.matched = 1
    assert watch.check(31.0) == 0 and logger.lines[-1][0] == "info"
    assert "matched every listed endpoint again" in logger.lines[-1][1]


def test_a_reader_counts_the_graphs_compatible_writers() -> None:
    node, logger = _Node(), _Logger()
    watch = MatchWatch(node, ThrottledLog(logger), hold_s=2.0)
    sub = _Endpoint(COMMAND)  # reliable: a best-effort writer is incompatible with it
    watch.reader(sub, "/valve/command")
    node.pubs["/valve/command"] = [_info(SENSOR)]
    assert watch.check(0.0) == 0 and watch.check(5.0) == 0 and not logger.lines
    node.pubs["/valve/command"].append(_info(STATUS))  # reliable: compatible
    watch.check(6.0)
    assert watch.check(8.5) == 1 and "1 writers" in logger.lines[-1][1]


def test_a_failing_graph_query_is_skipped() -> None:
    node, logger = _Node(), _Logger()
    watch = MatchWatch(node, ThrottledLog(logger), hold_s=0.0)
    watch.writer(_Endpoint(SENSOR), "/x")
    node.fail = True
    assert watch.check(0.0) == 0 and not logger.lines


def _sub(qos, node: str, ns: str = "/"):
    return SimpleNamespace(qos_profile=qos, node_name=node, node_namespace=ns)


def test_readers_names_the_nodes_a_writer_delivers_to_once_dds_matched_them() -> None:
    node = _Node()
    watch = MatchWatch(node, ThrottledLog(_Logger()))
    pub = _Endpoint(STATUS)
    watch.writer(pub, "/osc/tracking")
    watch.graph_writer("/osc/follow_trajectory/_action/status")
    watch.reader(_Endpoint(SENSOR), "/joint_states")  # readers are not listed
    node.subs["/osc/tracking"] = [_sub(STATUS, "recorder"), _sub(SENSOR, "plotter", "/lab")]
    node.subs["/osc/follow_trajectory/_action/status"] = [_sub(STATUS, "recorder")]
    # the graph lists the recorder's reader, DDS has not matched it yet: not confirmed
    r = watch.readers()
    assert set(r) == {"/osc/tracking", "/osc/follow_trajectory/_action/status"}, r
    assert r["/osc/tracking"].startswith("unconfirmed:"), r
    assert delivered_to(r["/osc/tracking"]) == set()
    # a graph-only writer (an action server's) rests on the graph: listed = delivered
    assert delivered_to(r["/osc/follow_trajectory/_action/status"]) == {"/recorder"}
    pub.matched = 2  # matched both: both compatible with a reliable writer
    assert delivered_to(watch.readers()["/osc/tracking"]) == {"/recorder", "/lab/plotter"}
    # check() skips graph-only writers (no DDS count to compare) and counts nothing here
    assert watch.check(100.0) == 0
    node.fail = True  # a failing graph query leaves the topic out, never raises
    assert watch.readers() == {}


def test_readers_values_round_trip() -> None:
    assert readers_value(["/a", "/b"], True) == "/a /b"
    assert delivered_to(readers_value(["/a", "/b"], True)) == {"/a", "/b"}
    assert delivered_to(readers_value(["/a"], False)) == set()
    assert delivered_to(readers_value([], True)) == set()
    assert node_fq_name("/", "recorder") == "/recorder"
    assert node_fq_name("/lab", "recorder") == "/lab/recorder"
    assert node_fq_name("/lab/", "recorder") == "/lab/recorder"


def test_our_default_durations_are_compared_as_the_graph_reports_them() -> None:
    """The ROS graph reports a remote reader's unset deadline / lease as infinite and its
    liveliness as automatic; our profile says 0 (default). Compared raw, rclpy calls every
    such reader incompatible with our writer (a real graph did: no reader was ever counted)."""
    from rclpy.duration import Infinite
    from rclpy.qos import LivelinessPolicy, QoSCompatibility, QoSProfile, qos_check_compatible

    def graph_view(q: QoSProfile) -> QoSProfile:
        return QoSProfile(history=q.history, depth=q.depth, reliability=q.reliability,
                          durability=q.durability, deadline=Infinite, lifespan=Infinite,
                          liveliness=LivelinessPolicy.AUTOMATIC,
                          liveliness_lease_duration=Infinite)

    assert qos_check_compatible(STATUS, graph_view(STATUS))[0] == QoSCompatibility.ERROR
    assert qos_check_compatible(as_in_graph(STATUS), graph_view(STATUS))[0] == QoSCompatibility.OK
    assert STATUS.deadline.nanoseconds == 0  # a copy: the shared profile is untouched
    # a best-effort writer still does not match a reliable reader
    assert qos_check_compatible(as_in_graph(SENSOR), graph_view(COMMAND))[0] == (
        QoSCompatibility.ERROR)
    node = _Node()
    watch = MatchWatch(node, ThrottledLog(_Logger()))
    pub = _Endpoint(STATUS)
    watch.writer(pub, "/osc/tracking")
    node.subs["/osc/tracking"] = [SimpleNamespace(qos_profile=graph_view(STATUS),
                                                  node_name="recorder", node_namespace="/")]
    assert watch.readers()["/osc/tracking"].startswith("unconfirmed:")
    pub.matched = 1
    assert watch.readers()["/osc/tracking"] == "/recorder"
