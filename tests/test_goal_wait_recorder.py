"""excavator_goal --wait-recorder's two conditions (tools/goal.py): the recorder's readers have
matched ("recording" on /recorder/status) and the controller's writers have matched the
recorder (its ``osc_controller: readers`` diagnostics list the recorder for every goal topic).
Built from the real message types; no ROS graph."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from excavator_control.core.recorder_config import GOAL_TOPICS
from excavator_control.node_kit.matching import READERS_STATUS, readers_value
from excavator_control.tools.goal import recorder_waiting, writers_waiting


def _array(*statuses: DiagnosticStatus) -> DiagnosticArray:
    return DiagnosticArray(status=list(statuses))


def _readers(values: dict[str, str]) -> DiagnosticStatus:
    return DiagnosticStatus(name=READERS_STATUS, values=[
        KeyValue(key=k, value=v) for k, v in values.items()])


def test_recorder_waiting_lists_topics_not_yet_recording() -> None:
    assert recorder_waiting(None, GOAL_TOPICS) == list(GOAL_TOPICS)
    arr = _array(*(DiagnosticStatus(name=t, message="recording") for t in GOAL_TOPICS[1:]),
                 DiagnosticStatus(name=GOAL_TOPICS[0], message="waiting for a publisher"))
    assert recorder_waiting(arr, GOAL_TOPICS) == [GOAL_TOPICS[0]]


def test_writers_waiting_needs_every_recorder_confirmed_on_every_goal_topic() -> None:
    rec = {"/recorder"}
    # another node's diagnostics: no verdict
    assert writers_waiting(_array(DiagnosticStatus(name="osc_controller: loop")), rec,
                           GOAL_TOPICS) is None
    ok = {t: readers_value(["/excavator_goal_1", "/recorder"], True) for t in GOAL_TOPICS}
    assert writers_waiting(_array(_readers(ok)), rec, GOAL_TOPICS) == []
    # one writer not matched yet by DDS (listed, unconfirmed), one topic without the recorder,
    # one topic missing altogether
    partial = dict(ok)
    partial[GOAL_TOPICS[0]] = readers_value(["/recorder"], False)
    partial[GOAL_TOPICS[1]] = readers_value(["/excavator_goal_1"], True)
    del partial[GOAL_TOPICS[2]]
    assert writers_waiting(_array(_readers(partial)), rec, GOAL_TOPICS) == list(GOAL_TOPICS[:3])
    # two recorders: both must be readers
    assert writers_waiting(_array(_readers(ok)), rec | {"/lab/recorder"}, GOAL_TOPICS) == list(
        GOAL_TOPICS)
