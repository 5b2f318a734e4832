"""Real-time deployment options of the time-critical nodes: executor, SCHED_FIFO, mlockall, CPUs.

As ros2_control's controller manager offers them (``thread_priority``, ``lock_memory``, CPU
affinity), ``valve_sim``, ``hardware_interface`` and ``osc_controller`` declare the fields of
:class:`RealtimeParams` as ROS parameters (``--ros-args -p thread_priority:=80``; launch
arguments of the same names) and :func:`apply_realtime` applies them once the node is built:

- ``thread_priority`` > 0: every thread of the process (the executor thread that runs the
  callbacks, the DDS receive threads, a driver's tick thread) gets ``SCHED_FIFO`` at that
  priority; threads created later inherit it. 0 = normal scheduling (the default: at
  SCHED_FIFO these nodes starve a valve driver that runs at normal priority, see
  docs/deployment.md). **Not applied in lockstep**
  (a node whose ``rt_lockstep`` is true): sim time has no deadlines, a lockstep graph runs as
  fast as it can, and at SCHED_FIFO it would starve every normal process on the machine, the
  recorder included.
- ``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)``, so no page fault stalls a cycle.
- ``cpu_affinity``: the process's threads run only on these CPUs (empty = any).
- ``gil_switch_interval_s``: Python's GIL switch interval in the process
  (``sys.setswitchinterval``; Python's default 5 ms): a thread that waits for the GIL gets it
  after at most about this long, so the callback thread does not wait behind another thread's
  Python work (the controller's action thread validating a goal, loading tables) for 5 ms at
  every GIL hand-over. Always applied (it needs no privilege).

When the process may not do one of these (no ``CAP_SYS_NICE`` / ``RLIMIT_RTPRIO``, no
``CAP_IPC_LOCK`` / ``RLIMIT_MEMLOCK``, a CPU that does not exist), it logs ONE warning naming
what was refused and why, and runs with normal scheduling: a node never fails to start for a
scheduling option. docs/deployment.md says what a PREEMPT_RT kernel adds.

``executor``: ``events`` (rclpy's EventsExecutor, where this rclpy has it; about half the CPU
per message of the SingleThreadedExecutor and a lower, tighter latency: bench/bench_graph.py)
or ``single`` (rclpy's SingleThreadedExecutor). The environment variable
``EXCAVATOR_EXECUTOR`` overrides the parameter (benchmarks compare both).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
from dataclasses import dataclass, replace
from typing import Any

__all__ = ["EXECUTORS", "RealtimeParams", "apply_realtime", "make_executor", "executor_name"]

EXECUTORS = ("events", "single")
_MCL_CURRENT, _MCL_FUTURE = 1, 2


@dataclass(frozen=True)
class RealtimeParams:
    """Scheduling of a time-critical node (see module docstring).

    Attributes:
        executor: ``events`` or ``single`` (rclpy executor of the node's callbacks).
        thread_priority: SCHED_FIFO priority 1-99 of the process's threads in real time; 0 =
            normal.
        lock_memory: lock the process's memory (mlockall) against paging.
        cpu_affinity: CPUs the process may run on (empty = any).
        gil_switch_interval_s: ``sys.setswitchinterval`` of the process, s.
        stall_dump_s: when the main thread has not come back from the executor (a callback
            or a wait) for this long, every thread's Python stack is written to stderr
            (``faulthandler``), once per stall, so a stuck node says where it is stuck;
            0 = off, s.
    """

    executor: str = "events"
    thread_priority: int = 0
    lock_memory: bool = False
    cpu_affinity: tuple[int, ...] = ()
    gil_switch_interval_s: float = 0.0005
    stall_dump_s: float = 5.0

    def __post_init__(self) -> None:
        if not (self.stall_dump_s == 0 or 0.5 <= self.stall_dump_s <= 3600):
            raise ValueError(
                f"stall_dump_s: must be 0 (off) or within [0.5, 3600] s, got {self.stall_dump_s}"
            )
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor: must be one of {list(EXECUTORS)}, got {self.executor!r}")
        if not 0 <= self.thread_priority <= 99:
            raise ValueError(
                f"thread_priority: must be 0 (normal) or a SCHED_FIFO priority 1-99, "
                f"got {self.thread_priority}"
            )
        if not 1e-5 <= self.gil_switch_interval_s <= 0.1:
            raise ValueError(
                f"gil_switch_interval_s: must be within [1e-05, 0.1] s, "
                f"got {self.gil_switch_interval_s}"
            )
        if any(c < 0 for c in self.cpu_affinity) or len(set(self.cpu_affinity)) != len(
            self.cpu_affinity
        ):
            raise ValueError(
                f"cpu_affinity: distinct CPU numbers >= 0, got {list(self.cpu_affinity)}"
            )


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def apply_realtime(p: RealtimeParams, logger: Any | None = None,
                   lockstep: bool = False) -> list[str]:
    """Apply ``p`` to every thread of this process; returns what was refused (also logged
    once as one warning). Call after the node (and its threads) exist. ``lockstep``: the node
    runs on sim time; ``thread_priority`` is not applied (logged once)."""
    refused: list[str] = []
    done: list[str] = []
    if lockstep and p.thread_priority > 0:
        if logger is not None:
            logger.info(f"lockstep: thread_priority {p.thread_priority} not applied (sim time "
                        "has no deadlines; normal scheduling)")
        p = replace(p, thread_priority=0)
    sys.setswitchinterval(p.gil_switch_interval_s)
    if p.cpu_affinity:
        cpus = set(p.cpu_affinity)
        try:
            for tid in _threads():
                os.sched_setaffinity(tid, cpus)
            done.append(f"CPUs {sorted(cpus)}")
        except OSError as exc:
            refused.append(f"cpu_affinity {sorted(cpus)} ({exc.strerror or exc})")
    if p.lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            refused.append(f"lock_memory ({os.strerror(ctypes.get_errno())})")
        else:
            done.append("memory locked")
    if p.thread_priority > 0:
        try:
            param = os.sched_param(p.thread_priority)
            for tid in _threads():
                os.sched_setscheduler(tid, os.SCHED_FIFO, param)
            done.append(f"SCHED_FIFO {p.thread_priority}")
        except (OSError, AttributeError) as exc:
            refused.append(
                f"thread_priority {p.thread_priority} "
                f"({getattr(exc, 'strerror', None) or exc}; needs CAP_SYS_NICE or RLIMIT_RTPRIO)"
            )
    if logger is not None:
        if refused:
            logger.warning(
                "real-time scheduling refused: " + "; ".join(refused)
                + (f" (applied: {', '.join(done)})" if done else "")
                + ": running with normal scheduling"
            )
        elif done:
            logger.info("real-time scheduling: " + ", ".join(done))
    return refused


def executor_name(p: RealtimeParams | None) -> str:
    """The executor to use: ``EXCAVATOR_EXECUTOR`` if set, else the parameter's."""
    env = os.environ.get("EXCAVATOR_EXECUTOR", "")
    if env in EXECUTORS:
        return env
    return p.executor if p is not None else "events"


def make_executor(name: str, context: Any = None) -> Any:
    """An rclpy executor by name; ``events`` falls back to ``single`` where rclpy lacks it."""
    from rclpy.executors import SingleThreadedExecutor

    if name == "events":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor(context=context) if context is not None else EventsExecutor()
        except ImportError:
            pass
    return SingleThreadedExecutor(context=context) if context is not None else (
        SingleThreadedExecutor()
    )
