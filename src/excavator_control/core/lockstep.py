"""The hardware interface's side of the lockstep protocol, ROS-free: which reading to answer when.

In lockstep the simulator waits for the valve command answering each reading. The hardware
interface publishes the reading's joint state and answers the reading (:class:`LockstepAnswers`
decides when): at once when the controller's last command still stands (its ``header.stamp``
lies after its ``state_stamp`` and after this reading: osc_controller ``lockstep_answer: due``)
or when no node publishes torque commands; otherwise once the command with ``state_stamp`` = the
reading's stamp arrives, or after ``wait_s`` of wall time. docs/controller.md section 6.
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

    def __init__(self, wait_s: float) -> None:
        self.wait_s = float(wait_s)
        #: (stamp ns, wall deadline s) of the reading waiting for the controller
        self.pending: tuple[int, float] | None = None
        #: stamp of the last reading answered, ns
        self.answered_ns: int | None = None
        #: the last command stands for readings stamped before this, ns; None = wait on each
        self.hold_until_ns: int | None = None
        self.counters = {"lockstep_answers": 0, "lockstep_wait_timeouts": 0,
                         "lockstep_immediate": 0, "lockstep_unmatched": 0,
                         "lockstep_dropped": 0, "lockstep_held": 0}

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
            c["lockstep_immediate"] += 1
            return True
        return False

    def command(self, state_ns: int, header_ns: int) -> bool:
        """A torque command answering the state at ``state_ns``, stamped ``header_ns``; True
        = it answers the pending reading. A command for a reading already answered without it
        (a controller started meanwhile) is not applied, but its hold time is taken."""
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

    def expired(self, wall_s: float) -> bool:
        """True (counted) when the pending reading has waited ``wait_s``."""
        if self.pending is not None and wall_s >= self.pending[1]:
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
