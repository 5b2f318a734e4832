"""The hardware interface's side of the lockstep protocol, ROS-free: which reading to answer when.

In lockstep the simulator waits for the valve command answering each reading. The hardware
interface publishes the reading's joint state and answers the reading (:class:`LockstepAnswers`
decides when): at once when the controller's last command still stands (its ``header.stamp``
lies after its ``state_stamp`` and after this reading: osc_controller ``lockstep_answer: due``)
or when no node publishes torque commands; otherwise once the command with ``state_stamp`` = the
reading's stamp arrives, or after ``wait_s`` of wall time. docs/controller.md section 6.

At start-up, before any node has published torque commands, the first reading is held for up
to ``controller_wait_s`` of wall time (the simulator waits with it: it steps only on an answer)
so that a graph launched together does not run its plant while its controller is still
starting; once a torque publisher appears, the usual ``wait_s`` applies. After that wait, or
once a controller has been seen, a graph without a torque publisher is answered at once.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["HOLD_TOLERANCE_NS", "MAX_HOLD_NS", "LockstepAnswers"]

#: a reading stamped within this of the controller's hold time is its next cycle's (stamps are
#: ns; the controller's due test has a 1 ns tolerance), ns
HOLD_TOLERANCE_NS = 1000
#: the longest a command may stand, ns (one cycle of osc_controller at its lowest rate_hz,
#: 1 Hz); a command stamped further ahead (a controller stamping wall time) stands for its own
#: reading only
MAX_HOLD_NS = 1_000_000_000


class LockstepAnswers:
    """Bookkeeping of the pending reading, the command's hold time and the counters.

    The node calls :meth:`reading` for each new reading (True: answer it now), :meth:`command`
    for each torque command (True: it answers the pending reading: apply it, then answer),
    :meth:`expired` from its check timer (True: the wait is over, answer with the last
    command), and :meth:`take` / :meth:`answered` around publishing the answer.
    """

    def __init__(self, wait_s: float, controller_wait_s: float = 0.0) -> None:
        self.wait_s = float(wait_s)
        self.controller_wait_s = float(controller_wait_s)
        #: the pending reading is held because no controller has been seen yet
        self.waiting_for_controller = False
        #: the start-up wait for a controller is over (one was seen, or it timed out)
        self._start_over = self.controller_wait_s <= 0
        self._start_deadline: float | None = None  # wall, s
        #: (stamp ns, wall deadline s) of the reading waiting for the controller
        self.pending: tuple[int, float] | None = None
        #: stamp of the last reading answered, ns
        self.answered_ns: int | None = None
        #: the last command stands for readings stamped before this, ns; None = wait on each
        self.hold_until_ns: int | None = None
        self.counters = {"lockstep_answers": 0, "lockstep_wait_timeouts": 0,
                         "lockstep_immediate": 0, "lockstep_unmatched": 0,
                         "lockstep_dropped": 0, "lockstep_held": 0,
                         "lockstep_controller_timeouts": 0}

    def reading(self, stamp_ns: int, wall_s: float, publishers: Callable[[], int]) -> bool:
        """A new reading at ``stamp_ns``, now pending; True = answer it at once (the last
        command stands, or ``publishers()`` = 0: no controller to wait for)."""
        c = self.counters
        if self.pending is not None:
            c["lockstep_dropped"] += 1  # the sim moved on without our answer
        self.pending = (stamp_ns, wall_s + self.wait_s)
        hold = self.hold_until_ns
        if hold is not None and stamp_ns < hold - HOLD_TOLERANCE_NS:
            c["lockstep_held"] += 1
            return True
        if publishers() == 0:
            if not self._start_over:
                if self._start_deadline is None:
                    self._start_deadline = wall_s + self.controller_wait_s
                if wall_s < self._start_deadline:
                    self.pending = (stamp_ns, self._start_deadline)
                    self.waiting_for_controller = True
                    return False
                self._start_over = True
            c["lockstep_immediate"] += 1
            return True
        self._end_start_wait()
        return False

    def _end_start_wait(self) -> None:
        """The start-up wait is over (a controller was seen, or it timed out)."""
        self._start_over = True
        self.waiting_for_controller = False

    def command(self, state_ns: int, header_ns: int) -> bool:
        """A torque command answering the state at ``state_ns``, stamped ``header_ns``; True
        = it answers the pending reading. A command for a reading already answered without it
        (a controller started meanwhile) is not applied, but its hold time is taken."""
        self._end_start_wait()
        pending = self.pending
        if pending is None or state_ns != pending[0]:
            self.counters["lockstep_unmatched"] += 1
            if state_ns == self.answered_ns:
                self._hold(state_ns, header_ns)
            return False
        self._hold(state_ns, header_ns)
        return True

    def _hold(self, state_ns: int, header_ns: int) -> None:
        self.hold_until_ns = header_ns if 0 < header_ns - state_ns <= MAX_HOLD_NS else None

    def expired(self, wall_s: float, publishers: Callable[[], int]) -> bool:
        """True (counted) when the pending reading has waited ``wait_s`` (or, held for a
        controller at start-up, ``controller_wait_s``: then readings are answered at once
        while no node publishes torque commands). A torque publisher seen during the start-up
        wait starts the usual ``wait_s`` for the pending reading."""
        pending = self.pending
        if pending is None:
            return False
        if self.waiting_for_controller:
            if publishers() > 0:
                self._end_start_wait()
                self.pending = (pending[0], min(pending[1], wall_s + self.wait_s))
                return False
            if wall_s >= pending[1]:
                self._end_start_wait()
                self.counters["lockstep_controller_timeouts"] += 1
                return True
            return False
        if wall_s >= pending[1]:
            self.counters["lockstep_wait_timeouts"] += 1
            return True
        return False

    def take(self) -> int | None:
        """The pending reading's stamp (ns), no longer pending; None if none."""
        if self.pending is None:
            return None
        stamp_ns = self.pending[0]
        self.pending = None
        return stamp_ns

    def answered(self, stamp_ns: int) -> None:
        """The answer to the reading at ``stamp_ns`` was published."""
        self.answered_ns = stamp_ns
        self.counters["lockstep_answers"] += 1
