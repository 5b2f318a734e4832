"""The committed reference bag opens in third-party readers with the same topics and counts:
``rosbags`` (rosbag2 reader, every message deserialised), Foxglove's ``mcap`` reader with
``mcap-ros2-support`` (decoded, action types aside: docs/bags.md), its ``metadata.yaml``, and
our own reader. (A freshly recorded bag gets the same check in test_recording_start.py.)"""

from __future__ import annotations

from pathlib import Path

import bag_readers
from excavator_control.core.bagfile import BagReader

REF_BAG = Path(__file__).resolve().parents[1] / "bags" / "reference" / "excavation_cached_4s"

#: the reference bag's counts per topic (2264 messages), as written when it was made
REF_COUNTS = {
    "/valve/command": 80,
    "/valve/sensors": 80,
    "/joint_states": 1000,
    "/joint_torque_command": 80,
    "/osc/tracking": 800,
    "/osc/status": 40,
    "/sim/true_state": 100,
    "/diagnostics": 8,
    "/clock": 40,
    "/osc/follow_trajectory/_action/feedback": 35,
    "/osc/follow_trajectory/_action/status": 1,
}


def test_reference_bag_counts_agree_in_every_reader() -> None:
    ours: dict[str, int] = {}
    for m in BagReader(REF_BAG).messages():
        ours[m.topic] = ours.get(m.topic, 0) + 1
    assert bag_readers.metadata_counts(REF_BAG) == REF_COUNTS
    assert bag_readers.rosbags_counts(REF_BAG) == REF_COUNTS
    assert bag_readers.mcap_counts(REF_BAG) == REF_COUNTS
    assert ours == REF_COUNTS
