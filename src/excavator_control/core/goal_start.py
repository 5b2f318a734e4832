"""Was a goal's start recorded? (:func:`goal_start_check`, used by
:func:`~excavator_control.core.analysis.analyze_bag`.) ROS-free.

The measured failure this catches: a recorder that discovered ``/osc/tracking``, ``/osc/status``
and the action's feedback and status after a goal had begun, so the "goal" in the bag was its
last 12.0 of 13 s. Such a goal is flagged instead of being reported as the goal.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from .analysis_topics import (
    ACTION_FEEDBACK,
    ACTION_STATUS,
    RECORDER_STATUS,
    TRACKING,
    BagTopics,
    stamp_ns,
)

if TYPE_CHECKING:  # (analysis imports this module: no import of it at run time)
    from .analysis import Goal, Tracking

__all__ = ["FEEDBACK_LATE_S", "START_TOLERANCE_PERIODS", "goal_start_check"]

#: without the recorder's status in the bag: a goal's first feedback later than this in the
#: goal (s; 5 periods of the 10 Hz feedback) means the feedback's start was not recorded
FEEDBACK_LATE_S = 0.5
#: a goal's first tracking sample may be this late in the goal (control periods) and still
#: count as its first: in real time on a loaded machine the goal's first cycle came 14 ms
#: (2.8 periods at 200 Hz) after its start (measured in the main job); a recorder that
#: joined late misses >= 1 s (the failure this check is for)
START_TOLERANCE_PERIODS = 10.0
#: a goal stamped this long before a tracking sample can be that sample's goal (a goal's stamp
#: on the controller's clock lies within a few control periods of its first sample; a stamp
#: further off is on another clock and the goal is matched by receive times), ns
STAMP_MATCH_NS = 60 * 1_000_000_000
#: matching by receive times, a goal's first status may have been received this long after
#: its first tracking sample (s): the recorder does not keep the order of two topics from two
#: writers (in lockstep a recorder starved at load 5.5 received the ACCEPTED status 0.2 s of
#: sim time after the goal's first samples)
RECEIVE_SLACK_S = 1.0


def _uuid(goal_id: Any) -> bytes:
    return bytes(bytearray(int(v) for v in goal_id.uuid))


def goal_start_check(
    bt: BagTopics, tr: Tracking, goals: Sequence[Goal], nominal_s: float | None
) -> list[dict[str, Any]]:
    """For each goal: was its start recorded? (JSON-able, one dict per goal, in order).

    A tracking goal's action goal is the one with the latest ``goal_info.stamp`` no later than
    the goal's first tracking sample's ``header.stamp`` (+ the start tolerance), when the goals
    are stamped on the tracking's clock (real time). In a bag whose goal stamps are on another
    clock (lockstep: the action server's are system time; none within ``STAMP_MATCH_NS``
    before the sample), it is the latest goal whose first status the recorder received no
    later than ``RECEIVE_SLACK_S`` after that sample. The goal's acceptance is the receive
    time of the first action status showing it ACCEPTED or EXECUTING; the recording checks
    below compare receive times (the recorder's clock: sim time in lockstep).
    ``missing`` lists what was not recorded from the goal's start:

    - ``/osc/tracking``: the first sample's ``time_from_start_s`` exceeds
      ``START_TOLERANCE_PERIODS`` control periods, or recording of the topic began after the
      acceptance (from ``/recorder/status``). (That the first tracking sample was *received*
      after the acceptance is not evidence: a busy recorder receives it late, and in lockstep
      its receive time is sim time that went on meanwhile: +50 ms measured, with the sample at
      ``time_from_start`` 6 ms.)
    - the action feedback: its recording began after the acceptance (from ``/recorder/status``
      in the bag: when the recorder first reported the topic "recording"; in a bag without
      it, the goal's first feedback is later than ``FEEDBACK_LATE_S`` in the goal);
    - the action status: the goal's first recorded status is already past EXECUTING (its
      acceptance was not recorded), or the bag has a status topic but no status of the goal.

    Offsets: seconds from the acceptance to the goal's first recorded tracking sample,
    feedback and status (receive times), and ``first_tracking_stamp_offset_s``: from the
    goal's ``goal_info.stamp`` (the action server's clock when it accepted the goal) to the
    first tracking sample's ``header.stamp``, when both are on one clock (else None).
    """
    period = nominal_s if nominal_s else 0.01
    tol_s = START_TOLERANCE_PERIODS * period
    log_of_stamp = {stamp_ns(m.header.stamp): t for t, m in bt.get(TRACKING)}
    first_status: dict[bytes, tuple[int, int]] = {}  # uuid -> (log time, status)
    started: dict[bytes, int] = {}  # uuid -> log time of the first ACCEPTED/EXECUTING
    goal_stamp: dict[bytes, int] = {}  # uuid -> its goal_info.stamp (the server's clock), ns
    for log_ns, arr in bt.get(ACTION_STATUS):
        for gs in arr.status_list:
            u = _uuid(gs.goal_info.goal_id)
            first_status.setdefault(u, (log_ns, int(gs.status)))
            goal_stamp.setdefault(u, stamp_ns(gs.goal_info.stamp))
            if int(gs.status) in (1, 2):  # STATUS_ACCEPTED, STATUS_EXECUTING
                started.setdefault(u, log_ns)
    first_fb_of: dict[bytes, int] = {}
    for log_ns, fb in bt.get(ACTION_FEEDBACK):
        first_fb_of.setdefault(_uuid(fb.goal_id), log_ns)
    first_fb_tfs: dict[bytes, float] = {}
    for _log_ns, fb in bt.get(ACTION_FEEDBACK):
        first_fb_tfs.setdefault(_uuid(fb.goal_id), float(fb.feedback.time_from_start_s))
    recording_since: dict[str, int] = {}  # topic -> first "recording" in /recorder/status
    for log_ns, arr in bt.get(RECORDER_STATUS):
        for st in arr.status:
            if st.message == "recording":
                recording_since.setdefault(str(st.name), log_ns)
    have_rec_status = RECORDER_STATUS in bt.topics
    have_status = ACTION_STATUS in bt.topics
    have_fb = ACTION_FEEDBACK in bt.topics
    out = []
    for g in goals:
        first_stamp = int(tr.stamp_ns[g.start])
        first_log = log_of_stamp.get(first_stamp, first_stamp)
        tfs0 = float(tr.time_from_start_s[g.start])
        missing: list[str] = []
        entry: dict[str, Any] = {
            "index": g.index,
            "time_from_start_first_s": tfs0,
            "accepted_log_ns": None,
            "first_tracking_offset_s": None,
            "first_tracking_stamp_offset_s": None,
            "first_feedback_offset_s": None,
            "first_status_offset_s": None,
            "missing": missing,
        }
        if tfs0 > tol_s:
            missing.append(TRACKING)
        # the goal's action goal: the one accepted latest before its first sample, by the
        # controller's stamps when the goals' stamps are on the tracking's clock
        # (goal_info.stamp against the sample's header.stamp: real time, where both are the
        # system clock; the order does not depend on when the recorder received the two
        # topics); otherwise (lockstep: rclpy's action server stamps with the system clock,
        # the tracking is sim time) by receive times, with RECEIVE_SLACK_S
        tol_ns = int(tol_s * 1e9)
        by_stamp = [(gs, u) for u, gs in goal_stamp.items()
                    if u in first_status and first_stamp - STAMP_MATCH_NS <= gs
                    <= first_stamp + tol_ns]
        if by_stamp:
            u = max(by_stamp)[1]
            cands = [(started.get(u, first_status[u][0]), u)]
        else:
            limit = first_log + max(tol_ns, int(RECEIVE_SLACK_S * 1e9))
            cands = [(started.get(u, t0), u) for u, (t0, _st) in first_status.items()
                     if t0 <= limit]
        if cands:
            acc, u = max(cands)
            entry["accepted_log_ns"] = acc
            entry["first_tracking_offset_s"] = (first_log - acc) * 1e-9
            if by_stamp:
                entry["first_tracking_stamp_offset_s"] = (first_stamp - goal_stamp[u]) * 1e-9
            entry["first_status_offset_s"] = (first_status[u][0] - acc) * 1e-9
            if u not in started:
                missing.append(ACTION_STATUS)
            if u in first_fb_of:
                entry["first_feedback_offset_s"] = (first_fb_of[u] - acc) * 1e-9
            if have_rec_status:
                late = {
                    t
                    for t in (TRACKING, ACTION_FEEDBACK, ACTION_STATUS)
                    if t in bt.topics and recording_since.get(t, acc + 1) > acc
                }
                missing.extend(t for t in sorted(late) if t not in missing)
            elif have_fb and first_fb_tfs.get(u, 0.0) > FEEDBACK_LATE_S:
                missing.append(ACTION_FEEDBACK)
        elif have_status:
            missing.append(ACTION_STATUS)
        out.append(entry)
    return out
