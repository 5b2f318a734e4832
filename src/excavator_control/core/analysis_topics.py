"""Decoding a recorded session for the analysis: the topics it reads, decoded in one pass.

Messages are decoded with ``rosbags`` from the definitions embedded in the bag (core.bagfile).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .bagfile import BagError, BagReader, DefinitionSource, MessageDefinitionError
from .errors import ExcavatorError

__all__ = [
    "ACTION_FEEDBACK",
    "ACTION_STATUS",
    "DIAGNOSTICS",
    "JOINT_STATES",
    "RECORDER_STATUS",
    "STATUS",
    "TORQUE_CMD",
    "TRACKING",
    "TRUE_STATE",
    "AnalysisError",
    "BagTopics",
    "load_topics",
    "stamp_ns",
]

TRACKING = "/osc/tracking"
TORQUE_CMD = "/joint_torque_command"
STATUS = "/osc/status"
DIAGNOSTICS = "/diagnostics"
TRUE_STATE = "/sim/true_state"
JOINT_STATES = "/joint_states"
ACTION_STATUS = "/osc/follow_trajectory/_action/status"
ACTION_FEEDBACK = "/osc/follow_trajectory/_action/feedback"
RECORDER_STATUS = "/recorder/status"


class AnalysisError(ExcavatorError):
    """A bag cannot be analysed: missing, not a bag, or lacking a topic. The message names the
    file and, where it applies, the topic."""



# --------------------------------------------------------------------------------------------
# Decoding
# --------------------------------------------------------------------------------------------


def stamp_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` -> integer ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@dataclass
class BagTopics:
    """Decoded messages of some topics of one bag.

    Attributes:
        path: the bag as given.
        topics: every topic of the bag -> its type.
        messages: requested topic -> list of ``(log_time_ns, message)`` in bag order.
        custom_data: ``metadata.yaml`` ``custom_data`` (e.g. what an offline bag decimated).
    """

    path: str
    topics: dict[str, str]
    messages: dict[str, list[tuple[int, Any]]]
    custom_data: dict[str, str] = field(default_factory=dict)

    def get(self, topic: str) -> list[tuple[int, Any]]:
        return self.messages.get(topic, [])

    def decimation(self, topic: str) -> int:
        """N if the bag's ``custom_data`` says the topic kept every N-th message, else 1."""
        spec = self.custom_data.get("excavator_osc.decimate", "")
        for item in spec.split(","):
            t, _, n = item.rpartition("=")
            if t == topic:
                try:
                    return max(1, int(n))
                except ValueError:
                    return 1
        return 1


def load_topics(
    path: str | Path,
    topics: Iterable[str],
    *,
    required: Iterable[str] = (),
) -> BagTopics:
    """Decode ``topics`` of the bag at ``path`` (directory or ``.mcap`` file).

    Raises:
        AnalysisError: no such path, not a bag / not MCAP, a ``required`` topic missing or
            empty, a definition that cannot be parsed. The message names the file and topic.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    p = Path(path)
    if not p.exists():
        raise AnalysisError(f"{p}: no such bag directory or file")
    want = list(dict.fromkeys(list(topics) + list(required)))
    try:
        reader = BagReader(p)
    except BagError as exc:
        raise AnalysisError(f"{p}: not a rosbag2 MCAP bag ({exc})") from exc
    except OSError as exc:
        raise AnalysisError(f"{p}: cannot read ({exc})") from exc
    all_topics = {name: info.type for name, info in reader.topics.items()}
    for t in required:
        if t not in all_topics:
            have = ", ".join(sorted(all_topics)) or "none"
            raise AnalysisError(f"{p}: no {t} topic in this bag (topics: {have})")
    store = get_typestore(Stores.EMPTY)
    defs: DefinitionSource | None = None
    registered: set[str] = set()
    for t in want:
        info = reader.topics.get(t)
        if info is None or info.type in registered:
            continue
        text = info.msgdef
        if not text:
            defs = defs or DefinitionSource()
            try:
                text = defs.full_text(info.type)
            except MessageDefinitionError as exc:
                raise AnalysisError(
                    f"{p}: topic {t}: no message definition in the bag and none installed ({exc})"
                ) from exc
        try:
            store.register(get_types_from_msg(text, info.type))
        except Exception as exc:  # noqa: BLE001 - rosbags raises various parse errors
            raise AnalysisError(
                f"{p}: topic {t}: cannot parse the definition of {info.type}: {exc}"
            ) from exc
        registered.add(info.type)
    out: dict[str, list[tuple[int, Any]]] = {t: [] for t in want if t in all_topics}
    try:
        for m in reader.messages(topics=list(out)):
            out[m.topic].append(
                (m.timestamp_ns, store.deserialize_cdr(m.data, all_topics[m.topic]))
            )
    except BagError as exc:
        raise AnalysisError(f"{p}: not a readable MCAP bag ({exc})") from exc
    except Exception as exc:  # noqa: BLE001 - a CDR payload that does not match its type
        raise AnalysisError(f"{p}: cannot decode messages ({type(exc).__name__}: {exc})") from exc
    for t in required:
        if not out.get(t):
            raise AnalysisError(f"{p}: topic {t} has no messages")
    custom = {str(k): str(v) for k, v in (reader.metadata.get("custom_data") or {}).items()}
    return BagTopics(str(path), all_topics, out, custom)
