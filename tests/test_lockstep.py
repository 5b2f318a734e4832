"""core/lockstep.py: the hardware interface's lockstep answers, without ROS."""

from __future__ import annotations

from excavator_control.core.lockstep import MAX_HOLD_NS, LockstepAnswers

MS = 1_000_000


def _one() -> int:
    return 1


def _none() -> int:
    return 0


def test_waits_for_the_controller_then_holds_until_its_next_cycle() -> None:
    la = LockstepAnswers(wait_s=0.5)
    t0 = 1000 * MS
    assert la.reading(t0, 0.0, _one) is False  # no hold yet: wait
    assert la.command(t0 + 2 * MS, t0 + 5 * MS) is False  # not the pending stamp
    assert la.counters["lockstep_unmatched"] == 1
    assert la.command(t0, t0 + 5 * MS) is True  # answers it; stands until t0 + 5 ms
    assert la.take() == t0 and la.take() is None
    la.answered(t0)
    # readings at +2, +4 ms: held (answered at once); +6 ms: the next cycle, wait
    assert la.reading(t0 + 2 * MS, 0.0, _one) is True
    la.answered(la.take())
    assert la.reading(t0 + 4 * MS, 0.0, _one) is True
    la.answered(la.take())
    assert la.reading(t0 + 6 * MS, 0.0, _one) is False
    assert la.counters["lockstep_held"] == 2 and la.counters["lockstep_answers"] == 3


def test_a_reading_at_the_hold_time_waits() -> None:
    la = LockstepAnswers(wait_s=0.5)
    la.reading(0, 0.0, _one)
    la.command(0, 10 * MS)
    la.answered(la.take())
    assert la.reading(10 * MS, 0.0, _one) is False  # exactly the next cycle
    assert la.reading(10 * MS - 999, 0.0, _one) is False  # within the tolerance: waits too


def test_header_stamp_at_or_far_from_the_state_is_no_hold() -> None:
    for header in (0, -5 * MS, MAX_HOLD_NS + 1, 1_797_000_000 * 10**9):  # same, past, >1 s, wall
        la = LockstepAnswers(wait_s=0.5)
        la.reading(0, 0.0, _one)
        assert la.command(0, header) is True
        la.answered(la.take())
        assert la.hold_until_ns is None
        assert la.reading(2 * MS, 0.0, _one) is False  # waits on every reading


def test_no_controller_answers_at_once_and_a_wait_expires() -> None:
    la = LockstepAnswers(wait_s=0.5)
    assert la.reading(0, 10.0, _none) is True and la.counters["lockstep_immediate"] == 1
    la.answered(la.take())
    assert la.reading(2 * MS, 10.0, _one) is False
    assert la.expired(10.4, _one) is False
    assert la.expired(10.5, _one) is True and la.counters["lockstep_wait_timeouts"] == 1
    # a reading replacing an unanswered one counts as dropped
    assert la.reading(4 * MS, 11.0, _one) is False and la.counters["lockstep_dropped"] == 1


def test_a_late_command_for_a_reading_answered_without_it_sets_the_hold() -> None:
    la = LockstepAnswers(wait_s=0.5)
    assert la.reading(0, 0.0, _none) is True  # (no controller yet)
    la.answered(la.take())
    assert la.command(0, 5 * MS) is False  # not applied: that reading is answered
    assert la.hold_until_ns == 5 * MS
    assert la.reading(2 * MS, 0.0, _one) is True  # but its schedule counts


def test_start_up_holds_the_first_reading_until_a_controller_appears() -> None:
    la = LockstepAnswers(wait_s=0.5, controller_wait_s=10.0)
    assert la.reading(0, 100.0, _none) is False and la.waiting_for_controller
    assert la.expired(105.0, _none) is False  # still waiting for a controller
    # a torque publisher appears: the usual wait_s from now on
    assert la.expired(106.0, _one) is False and not la.waiting_for_controller
    assert la.pending == (0, 106.5)
    assert la.command(0, 0) is True  # its answer
    la.answered(la.take())
    # the controller gone later: answered at once, no start-up wait again
    assert la.reading(2 * MS, 107.0, _none) is True and la.counters["lockstep_immediate"] == 1
    assert la.counters["lockstep_controller_timeouts"] == 0


def test_start_up_wait_ends_then_readings_are_answered_at_once() -> None:
    la = LockstepAnswers(wait_s=0.5, controller_wait_s=2.0)
    assert la.reading(0, 100.0, _none) is False
    assert la.expired(101.9, _none) is False
    assert la.expired(102.0, _none) is True  # the wait is over: answer (neutral)
    assert la.counters["lockstep_controller_timeouts"] == 1
    assert la.counters["lockstep_wait_timeouts"] == 0 and not la.waiting_for_controller
    la.answered(la.take())
    assert la.reading(2 * MS, 102.1, _none) is True  # at once from now on
    # a command arriving during the wait ends it too (its publisher not yet counted)
    lb = LockstepAnswers(wait_s=0.5, controller_wait_s=2.0)
    assert lb.reading(0, 100.0, _none) is False
    assert lb.command(0, 0) is True and not lb.waiting_for_controller
    lb.answered(lb.take())
    assert lb.reading(2 * MS, 100.1, _none) is True  # (no controller now: at once)
    # with no start-up wait: at once from the first reading (the previous behaviour)
    assert LockstepAnswers(wait_s=0.5).reading(0, 100.0, _none) is True
