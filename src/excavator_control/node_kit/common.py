"""Shared helpers of the nodes: a safe ``main()`` runner, time conversions, diagnostics.

:func:`run_node` is the ``main()`` of every node (README, 'Running the graph')::

    def main(args=None) -> int:
        return run_node(HardwareInterface, args)

It works the same on Humble, Jazzy and Kilted:

1. SIGINT and SIGTERM handlers are installed *before* ``rclpy.init`` and rclpy's own signal
   handlers are disabled. rclpy's handlers shut the context down on the signal, after which
   nothing can be published; ours only set a flag, so the node can still publish its safe
   output (neutral spool) on the way out. A second signal while running escalates to
   ``KeyboardInterrupt``; signals are ignored while the safe output is published.
2. ``rclpy.init``, construct the node (a Ctrl-C at any point so far is caught), spin with a
   finite timeout until the flag is set or the context is shut down
   (``ExternalShutdownException``).
3. ``finally``: ``node.safe_stop()`` if the node has one (publishes the safe output),
   ``destroy_node``, ``rclpy.try_shutdown``.

The executor is chosen by the node's ``executor`` parameter
(:mod:`excavator_control.node_kit.realtime`; default ``events``: rclpy's EventsExecutor, about half
the CPU per message of the ``single`` SingleThreadedExecutor), always spun with a finite
timeout; ``EXCAVATOR_EXECUTOR=events|single`` overrides it. :func:`run_nodes` runs several
nodes in one process and one executor (the driver side in one process).

A domain error (:class:`~excavator_control.core.errors.ExcavatorError`, e.g. ``ConfigError`` or
:class:`~excavator_control.node_kit.params.ParameterError`) while constructing the node prints one
line naming the file/parameter and returns 1, without a traceback; any other exception (a plain
``ValueError`` included) is a bug and keeps its traceback.
"""

from __future__ import annotations

import inspect
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, NoReturn

# re-exported: the rolling figures of diagnostics are ROS-free (core.stats)
from excavator_control.core.stats import RateMeter, StatsWindow, ThrottledLog

# Light at import time on purpose (no rclpy here): a node module imports this first and calls
# early_stop_handlers() before its heavy imports (rclpy, numpy, pinocchio: ~0.5 s), so that a
# Ctrl-C during them ends the process cleanly too. ROS imports are inside the functions.
if TYPE_CHECKING:
    from builtin_interfaces.msg import Time as TimeMsg
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.node import Node

__all__ = [
    "early_stop_handlers",
    "exit_at_start_up",
    "OK",
    "WARN",
    "ERROR",
    "STALE",
    "RateMeter",
    "StallDump",
    "StatsWindow",
    "ThrottledLog",
    "diagnostic_array",
    "diagnostic_status",
    "ns_to_time",
    "run_node",
    "run_nodes",
    "time_to_ns",
    "time_to_s",
    "timer_callback",
]

#: DiagnosticStatus levels (the values of diagnostic_msgs/DiagnosticStatus.OK, ...).
OK = b"\x00"
WARN = b"\x01"
ERROR = b"\x02"
STALE = b"\x03"

#: Executor wait timeout of :func:`run_node`, s: the bound on the reaction to SIGINT/SIGTERM in
#: an otherwise idle node (Python runs signal handlers only between executor waits).
SPIN_TIMEOUT_S = 0.05


# --------------------------------------------------------------------------------------------
# time
# --------------------------------------------------------------------------------------------


def time_to_ns(t: TimeMsg) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds (exact; for equality matching)."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def time_to_s(t: TimeMsg) -> float:
    """``builtin_interfaces/Time`` -> seconds (float)."""
    return t.sec + t.nanosec * 1e-9


def ns_to_time(ns: int) -> TimeMsg:
    """Integer nanoseconds (>= 0) -> ``builtin_interfaces/Time``."""
    from builtin_interfaces.msg import Time as TimeMsg

    ns = int(ns)
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def timer_callback(fn: Callable[[], object]) -> Callable[[], None]:
    """``fn`` (a bound method, say) wrapped as a timer callback that rclpy inspects cheaply.

    rclpy's executors, the EventsExecutor included, call ``inspect.signature`` on a timer's
    callback at every call (to pass a ``TimerInfo`` to a callback that asks for one): ~10 us
    for a bound method, ~1.5 us for a function whose ``__signature__`` is set, as here (no
    parameters: called without a ``TimerInfo``). At 100 Hz that is ~0.1 % of a core saved per
    timer. No ``functools.wraps``: its ``__wrapped__`` would send ``inspect`` back to ``fn``.
    """

    def call() -> None:
        fn()

    call.__signature__ = inspect.Signature()  # type: ignore[attr-defined]
    call.__name__ = call.__qualname__ = getattr(fn, "__name__", "timer_callback")
    return call


# --------------------------------------------------------------------------------------------
# diagnostics
# --------------------------------------------------------------------------------------------


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def diagnostic_status(
    name: str,
    level: bytes | int,
    message: str,
    values: Mapping[str, Any] | None = None,
    hardware_id: str = "",
) -> DiagnosticStatus:
    """One ``diagnostic_msgs/DiagnosticStatus``; values are formatted as strings (floats %.6g).

    ``level`` is one of :data:`OK`, :data:`WARN`, :data:`ERROR`, :data:`STALE` (bytes or int).
    """
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    lvl = level if isinstance(level, bytes) else bytes([int(level)])
    return DiagnosticStatus(
        level=lvl,
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=_fmt(v)) for k, v in (values or {}).items()],
    )


def diagnostic_array(stamp: TimeMsg, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    """A ``diagnostic_msgs/DiagnosticArray`` with ``header.stamp`` = ``stamp``."""
    from diagnostic_msgs.msg import DiagnosticArray

    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    return msg


def level_int(level: Any) -> int:
    """A DiagnosticStatus level (bytes or int) as int."""
    if isinstance(level, (bytes, bytearray)):
        return level[0] if level else 0
    return int(level)


# --------------------------------------------------------------------------------------------
# main()
# --------------------------------------------------------------------------------------------


class _StopFlag:
    """Set by SIGINT/SIGTERM; a second signal while running raises KeyboardInterrupt."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal_name = ""

    def handler(self, signum: int, _frame: Any) -> None:
        if self.event.is_set():
            raise KeyboardInterrupt
        self.signal_name = signal.Signals(signum).name
        self.event.set()


#: The stop flag installed by early_stop_handlers() (run_node() takes it over).
_EARLY: _StopFlag | None = None


def early_stop_handlers(script: str) -> None:
    """Install the SIGINT/SIGTERM stop flag now, if this process runs node ``script``.

    Call it at the top of a node module, before the heavy imports: a stop signal during them
    then ends the node cleanly in :func:`run_node` (no traceback, rc 0) instead of raising
    ``KeyboardInterrupt`` in an import. Does nothing unless ``__main__`` is ``script`` (its
    console script, ``lib/<pkg>/<script>``, or ``python -m ...<script>``), so importing the
    module elsewhere (tests, other tools) leaves the process's handlers alone.
    """
    global _EARLY
    main_file = getattr(sys.modules.get("__main__"), "__file__", None) or ""
    stem = os.path.splitext(os.path.basename(main_file))[0]
    if _EARLY is not None or stem != script:
        return
    flag = _StopFlag()
    signal.signal(signal.SIGINT, flag.handler)
    signal.signal(signal.SIGTERM, flag.handler)
    _EARLY = flag


def _disable_rclpy_signal_handlers() -> dict[str, Any]:
    try:
        from rclpy.signals import SignalHandlerOptions

        return {"signal_handler_options": SignalHandlerOptions.NO}
    except ImportError:  # pragma: no cover - very old rclpy
        return {}


class StallDump:
    """Dump every thread's Python stack to stderr when the main thread has not called
    :meth:`alive` for ``seconds`` (``faulthandler.dump_traceback_later``: a C thread that
    needs no GIL, so it also reports a thread stuck inside a C call such as a DDS write).

    :meth:`alive` re-arms the timer at most every ``seconds / 4`` (a time check per call
    otherwise). 0 seconds: off."""

    def __init__(self, seconds: float) -> None:
        self.seconds = float(seconds)
        self._armed_at = -math.inf

    def alive(self) -> None:
        if self.seconds <= 0:
            return
        now = time.monotonic()
        if now - self._armed_at >= self.seconds / 4:
            import faulthandler

            # (the stall was at least seconds - seconds / 4 long when the dump appears)
            faulthandler.dump_traceback_later(self.seconds, repeat=False, exit=False)
            self._armed_at = now

    def cancel(self) -> None:
        if self.seconds > 0:
            import faulthandler

            faulthandler.cancel_dump_traceback_later()


def exit_at_start_up(rc: int) -> NoReturn:
    """End the process at once with ``rc``, for a node whose constructor failed (a missing
    parameter, a bad file: its one-line error printed, nothing published yet, nothing to make
    safe), without destroying the half-built node or shutting rclpy down.

    That teardown destroys the DDS participant created a moment before, while discovery is
    at its busiest: in a clean-clone suite (2026-12-18, four nodes failing at start-up at once)
    one ``replay`` died of SIGSEGV after printing its error (rc -11), and a repro hung for
    minutes in rmw_fastrtps' ``destroy_participant`` (Fast DDS ``DomainParticipant::
    set_listener`` waiting, the GIL held; py-spy). A process that ends here leaves its
    participant to the others' lease time, as a killed one does."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


def run_node(
    factory: Callable[[], Node],
    args: list[str] | None = None,
    *,
    name: str | None = None,
) -> int:
    """Run a node until SIGINT/SIGTERM/external shutdown; always end through its safe output.

    Args:
        factory: builds the node (called after ``rclpy.init``). If the node has a
            ``safe_stop()`` method it is called on the way out, before ``destroy_node``, while
            the context is still valid; ``safe_stop`` must not raise (errors are printed).
            If it has an ``rt_params`` attribute (a
            :class:`~excavator_control.node_kit.realtime.RealtimeParams`), its executor is used
            and its scheduling applied
            (:func:`~excavator_control.node_kit.realtime.apply_realtime`; ``rt_lockstep``
            true: the node runs on sim time, no SCHED_FIFO).
        args: command line (default ``sys.argv``), including ``--ros-args ...``.
        name: name for error messages (default: the factory's name).

    Returns:
        Process exit code: 0 on a normal stop, 1 on a configuration error or a crash.
    """
    return run_nodes([factory], args, name=name)


def run_nodes(
    factories: Sequence[Callable[[], Node]],
    args: list[str] | None = None,
    *,
    name: str | None = None,
) -> int:
    """:func:`run_node` for several nodes in one process and one executor (built in order,
    safe-stopped in reverse order). The first node's ``rt_params`` choose the executor and the
    scheduling of the process."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from excavator_control.core.errors import ExcavatorError
    from excavator_control.node_kit.realtime import apply_realtime, executor_name, make_executor

    label = name or getattr(factories[0], "__name__", "node")
    stop = _EARLY if _EARLY is not None else _StopFlag()
    old_int = old_term = None
    nodes: list[Node] = []
    executor: Any = None
    initialised = False  # rclpy.init done (a DDS participant may exist)
    rc = 0
    try:
        old_int = signal.signal(signal.SIGINT, stop.handler)
        old_term = signal.signal(signal.SIGTERM, stop.handler)
        if stop.event.is_set():  # stopped while importing
            return 0
        from excavator_control.node_kit.params import check_params_files

        check_params_files(args if args is not None else sys.argv)  # no FIFO / device: rcl blocks
        try:
            rclpy.init(args=args if args is not None else sys.argv,
                       **_disable_rclpy_signal_handlers())
        except Exception as exc:  # noqa: BLE001 - e.g. an unparsable --params-file
            print(f"{label}: cannot initialise ROS: {exc}", file=sys.stderr)
            return 1
        initialised = True
        for factory in factories:
            nodes.append(factory())
            if len(factories) == 1:
                label = nodes[0].get_name()
        rt = getattr(nodes[0], "rt_params", None)
        executor = make_executor(executor_name(rt))
        for node in nodes:
            executor.add_node(node)
        # everything built so far lives until shutdown: keep it out of the garbage
        # collector's generations, so a full collection does not stall a cycle for ms (and
        # collect before SCHED_FIFO: a CPU-bound FIFO thread holds its core against every
        # other thread of its priority)
        import gc

        gc.collect()
        gc.freeze()
        if rt is not None:
            apply_realtime(rt, nodes[0].get_logger(),
                           lockstep=bool(getattr(nodes[0], "rt_lockstep", False)))
        stall = StallDump(rt.stall_dump_s if rt is not None else 0.0)
        try:
            while not stop.event.is_set() and rclpy.ok():
                stall.alive()
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
        finally:
            stall.cancel()
        if stop.signal_name:
            nodes[0].get_logger().info(f"{stop.signal_name}: stopping")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ExcavatorError as exc:  # user error (ConfigError, ParameterError, ...): one line
        text = str(exc)
        print(text if text.startswith(f"{label}:") else f"{label}: {text}", file=sys.stderr)
        if initialised and not nodes:  # the first node's constructor failed: no teardown
            exit_at_start_up(1)
        rc = 1
    except Exception as exc:  # noqa: BLE001 - report, then still end through the safe output
        import traceback

        traceback.print_exc()
        print(f"{label}: crashed: {exc!r}", file=sys.stderr)
        rc = 1
    finally:
        # Nothing may interrupt the safe output.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        for node in reversed(nodes):
            safe_stop = getattr(node, "safe_stop", None)
            if callable(safe_stop):
                try:
                    safe_stop()
                except Exception as exc:  # noqa: BLE001
                    print(f"{label}: safe_stop failed: {exc!r}", file=sys.stderr)
                    rc = 1
        if executor is not None:
            try:
                for node in nodes:
                    executor.remove_node(node)
                executor.shutdown(timeout_sec=0.1)
            except Exception:  # noqa: BLE001
                pass
        for node in reversed(nodes):
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        try:
            rclpy.try_shutdown()
        except Exception:  # noqa: BLE001
            pass
        for sig, old in ((signal.SIGINT, old_int), (signal.SIGTERM, old_term)):
            if old is not None:
                try:
                    signal.signal(sig, old)
                except (TypeError, ValueError):
                    pass
    return rc
