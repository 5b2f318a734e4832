"""excavator_goal's goal request re-send (tools/goal.py ``send_goal_resending``), with a fake
action client: a request lost after a controller restart is re-sent with the same goal id; a
refusal stays a refusal; a duplicate's refusal while the goal runs is recognised by its
feedback. No ROS graph (the goal handle and UUID types are rclpy's)."""

from __future__ import annotations

import time
from typing import Any

from excavator_control.tools.goal import send_goal_resending
from excavator_msgs.action import FollowTrajectory

RESEND = 0.05


class _Future:
    def __init__(self) -> None:
        self._result: Any = None
        self._done = False

    def done(self) -> bool:
        return self._done

    def result(self) -> Any:
        return self._result

    def set(self, value: Any) -> None:
        self._result, self._done = value, True


class _Handle:
    def __init__(self, accepted: bool) -> None:
        self.accepted = accepted


class _Client:
    """``plan[i]``: what happens to the i-th request: "lost", "accept", "refuse", or
    "arrive_lost_answer" (the server runs it, its answer never comes: feedback flows)."""

    _action_type = FollowTrajectory

    def __init__(self, plan: list[str]) -> None:
        self.plan = plan
        self.sent: list[tuple[Any, _Future]] = []
        self.feedback_cb: Any = None
        self.running = False

    def send_goal_async(self, goal: Any, feedback_callback: Any, goal_uuid: Any) -> _Future:
        fut = _Future()
        what = self.plan[len(self.sent)] if len(self.sent) < len(self.plan) else "lost"
        self.sent.append((bytes(goal_uuid.uuid), fut))
        self.feedback_cb = feedback_callback
        if what == "accept":
            fut.set(_Handle(True))
        elif what == "refuse" or (what == "duplicate" and self.running):
            fut.set(_Handle(False))
        elif what == "arrive_lost_answer":
            self.running = True
        return fut

    def spin(self, cond: Any, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not cond() and time.monotonic() < end:
            if self.running and self.feedback_cb is not None:
                self.feedback_cb(object())
            time.sleep(0.005)
        return bool(cond())


def _send(client: _Client, timeout: float = 1.0) -> Any:
    return send_goal_resending(client, object(), None, client.spin, timeout, resend_s=RESEND)


def test_a_lost_request_is_sent_again_with_the_same_goal_id() -> None:
    c = _Client(["lost", "lost", "accept"])
    h = _send(c)
    assert h is not None and h.accepted
    assert len(c.sent) == 3 and len({uid for uid, _ in c.sent}) == 1


def test_a_refusal_is_final_and_not_resent() -> None:
    c = _Client(["refuse"])
    h = _send(c)
    assert h is not None and not h.accepted and len(c.sent) == 1


def test_nothing_answers_within_the_timeout() -> None:
    c = _Client([])
    t0 = time.monotonic()
    assert _send(c, timeout=0.3) is None
    assert 0.25 < time.monotonic() - t0 < 2.0 and len(c.sent) >= 3


def test_a_duplicates_refusal_while_the_goal_runs_gives_its_handle() -> None:
    # the first request reached the server (it runs the goal), its answer was lost; the
    # re-send is refused as a duplicate id: the goal's feedback says it runs
    c = _Client(["arrive_lost_answer", "duplicate"])
    h = _send(c)
    assert h is not None and h.accepted
    assert bytes(h.goal_id.uuid) == c.sent[0][0]


def test_a_resends_refusal_without_feedback_is_a_refusal() -> None:
    c = _Client(["lost", "refuse"])
    h = _send(c)
    assert h is not None and not h.accepted
