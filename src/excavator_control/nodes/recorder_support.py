"""Support of the recorder node: ROS parameters from a frozen dataclass, message types and QoS
matching, the writer thread that does all of the bag's file I/O, and the recorder's main().

Split from :mod:`excavator_control.nodes.recorder` (which re-exports these names; its
parameters and topic list are in :mod:`excavator_control.core.recorder_config`); replay uses
:func:`declare_dataclass_params` and :func:`import_message_type` too.
"""

from __future__ import annotations

import importlib
import threading
import time
import typing
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from excavator_control.core.bagfile import BagError, BagWriter, TopicInfo, normalize_type
from excavator_control.core.errors import ExcavatorError
from excavator_control.node_kit.common import exit_at_start_up

__all__ = [
    "BagThread",
    "declare_dataclass_params",
    "import_message_type",
    "subscription_qos",
    "type_hash_str",
]


# --------------------------------------------------------------------------------------------
# ROS parameters <-> frozen dataclass
# --------------------------------------------------------------------------------------------

_PARAM_TYPES = {
    str: ParameterType.PARAMETER_STRING,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    bool: ParameterType.PARAMETER_BOOL,
}
_ARRAY_TYPES = {
    str: ParameterType.PARAMETER_STRING_ARRAY,
    int: ParameterType.PARAMETER_INTEGER_ARRAY,
    float: ParameterType.PARAMETER_DOUBLE_ARRAY,
    bool: ParameterType.PARAMETER_BOOL_ARRAY,
}

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = typing.TypeVar("T", bound="DataclassInstance")


def declare_dataclass_params(node: Node, cls: type[T]) -> T:
    """Declare one ROS parameter per field of frozen dataclass ``cls``; return the instance.

    The one converter of the project (``nodes.params.declare_dataclass``: strict types, params
    files complete, unknown parameters refused); also used by ``replay``.

    Raises:
        ParameterError: naming the node, the parameter and the params file.
    """
    from excavator_control.node_kit.params import declare_dataclass, reject_unknown_parameters

    out = declare_dataclass(node, cls)
    reject_unknown_parameters(node)
    return out


# --------------------------------------------------------------------------------------------
# Types and QoS
# --------------------------------------------------------------------------------------------


def import_message_type(type_name: str) -> Any:
    """The Python class of a ROS message type (``pkg/msg/T``, ``pkg/action/A_FeedbackMessage``).

    Raises:
        ImportError: package or type not importable.
    """
    full = normalize_type(type_name)
    pkg, ns, name = full.split("/")
    mod = importlib.import_module(f"{pkg}.{ns}")
    if hasattr(mod, name):
        return getattr(mod, name)
    if ns == "action":
        for suffix in ("_FeedbackMessage", "_Feedback", "_Goal", "_Result"):
            if name.endswith(suffix):
                action = getattr(mod, name[: -len(suffix)], None)
                if action is None:
                    break
                if suffix == "_FeedbackMessage":
                    return action.Impl.FeedbackMessage
                return getattr(action, suffix[1:])
    raise ImportError(f"no message type {full}")


def subscription_qos(offers: list[QoSProfile], depth: int) -> QoSProfile:
    """QoS that matches every offer (rosbag2's rule): reliable only if all publishers are,
    transient local only if all are; keep last ``depth``."""
    reliable = bool(offers) and all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def type_hash_str(th: Any) -> str:
    """rclpy TypeHash -> ``RIHS01_<hex>`` ("" if unset)."""
    try:
        version = int(th.version)
        value = bytes(th.value)
    except (AttributeError, TypeError, ValueError):
        return ""
    if version != 1 or not any(value):
        return ""
    return "RIHS01_" + value.hex()


# --------------------------------------------------------------------------------------------
# Writer thread
# --------------------------------------------------------------------------------------------


class BagThread:
    """Owns a :class:`BagWriter` (not thread-safe) and does all its file I/O in one thread.

    Callers (the executor thread) only append to a queue: :meth:`add_topic` and :meth:`write`
    never block on the disk. The thread drains the queue every ``poll_s``, writes stale chunks
    (:meth:`BagWriter.flush_if_stale`) and rewrites ``metadata.yaml`` every ``metadata_period_s``.
    :meth:`close` writes what is queued, finalises the bag and joins the thread. A writer error
    stops the thread; it is kept in :attr:`error` (and raised again by :meth:`check`).

    Args:
        writer: an open writer; owned by the thread from now on.
        metadata_period_s: ``metadata.yaml`` rewrite period (crash safety), s.
        poll_s: queue drain / stale-chunk check period, s.
    """

    def __init__(self, writer: BagWriter, metadata_period_s: float, poll_s: float = 0.02) -> None:
        self._writer = writer
        self._metadata_period_s = float(metadata_period_s)
        self._poll_s = float(poll_s)
        self._queue: deque[tuple[int, int, bytes] | tuple[int, TopicInfo]] = deque()
        self._slots = 0
        self._channels: dict[int, int] = {}  # slot -> channel id (writer thread only)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        #: per-topic message counts written so far (a snapshot, replaced after each drain)
        self.counts: dict[str, int] = {}
        #: the largest queue length seen (messages waiting for the disk)
        self.max_backlog = 0
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()

    @property
    def files(self) -> list[str]:
        return self._writer.files

    @property
    def backlog(self) -> int:
        return len(self._queue)

    def add_topic(self, info: TopicInfo) -> int:
        """Queue a new topic; the slot to pass to :meth:`write` for its messages."""
        slot = self._slots
        self._slots += 1
        self._queue.append((slot, info))
        return slot

    def write(self, slot: int, timestamp_ns: int, data: bytes) -> None:
        """Queue one message (receive time ``timestamp_ns``) of topic ``slot``."""
        self._queue.append((slot, timestamp_ns, data))

    def check(self) -> None:
        """Raise the writer thread's error, if it had one."""
        if self.error is not None:
            raise BagError(f"recorder writer thread stopped: {self.error}") from self.error

    def close(self) -> None:
        """Write everything queued, finalise the bag, join the thread."""
        self._stop.set()
        self._thread.join()

    # -- the thread
    def _drain(self) -> None:
        w = self._writer
        q = self._queue
        n = len(q)
        if n > self.max_backlog:
            self.max_backlog = n
        while q:
            item = q.popleft()
            if len(item) == 3:
                w.write(self._channels[item[0]], item[1], item[2])
            else:
                self._channels[item[0]] = w.add_topic(item[1])
        self.counts = dict(w.counts)

    def _run(self) -> None:
        w = self._writer
        next_meta = time.monotonic() + self._metadata_period_s
        try:
            while not self._stop.wait(self._poll_s):
                self._drain()
                w.flush_if_stale()
                if time.monotonic() >= next_meta:
                    next_meta = time.monotonic() + self._metadata_period_s
                    w.write_metadata()
            self._drain()
        except BaseException as exc:  # noqa: BLE001 - handed to the executor thread
            self.error = exc
        finally:
            try:
                w.close()
            except BaseException as exc:  # noqa: BLE001
                self.error = self.error or exc
            self.counts = dict(w.counts)


def _spin_events(node: Any, stop_signals: list[int]) -> None:
    """Spin ``node`` on rclpy's EventsExecutor with a finite timeout until a stop signal is
    recorded (the recorder's own handlers stay installed: its callbacks run in C++, so the
    Python-level handler costs nothing per message) or the context is shut down."""
    import rclpy

    from excavator_control.node_kit.common import SPIN_TIMEOUT_S
    from excavator_control.node_kit.realtime import make_executor

    executor = make_executor("events")
    executor.add_node(node)
    try:
        while not stop_signals and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
    finally:
        try:
            executor.remove_node(node)
            executor.shutdown(timeout_sec=0.1)
        except Exception:  # noqa: BLE001 - the context may be gone already
            pass


def run_recorder(node_cls: Callable[[], Any], args: list[str] | None,
                 stop_signals: list[int]) -> int:
    """The recorder's ``main()``: spin until SIGINT/SIGTERM, then finalise the bag.

    Until the node exists, a stop signal is only recorded (in ``stop_signals``, by the
    recorder's own handlers, installed before the imports when run as a program; rclpy's
    handlers are off), and ends the recording right after the bag is created, so the bag is
    always valid (maybe empty). Then, with ``executor: events`` (the default), the node spins
    on rclpy's EventsExecutor and the recorder's handlers stay; with ``single``, rclpy's own
    handlers take over for ``rclpy.spin``. A user error
    (:class:`~excavator_control.core.errors.ExcavatorError`) is one line and exit 1; else 0.
    """
    import signal
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions, install_signal_handlers

    try:
        from excavator_control.node_kit.params import check_params_files

        check_params_files(args if args is not None else sys.argv)  # no FIFO for rcl to block on
        rclpy.init(
            args=args if args is not None else sys.argv,
            signal_handler_options=SignalHandlerOptions.NO,
        )
    except Exception as exc:  # noqa: BLE001 - e.g. a params file rcl cannot parse
        print(f"recorder: cannot initialise ROS: {exc}", file=sys.stderr)
        return 1
    node: Any = None
    rc = 0
    try:
        node = node_cls()
        params = getattr(node, "params", None)
        if getattr(params, "executor", "single") == "events" and not stop_signals:
            _spin_events(node, stop_signals)
        elif not stop_signals:
            # spin under rclpy's own handlers (measured: with a Python-level handler during the
            # spin the recorder took messages ~2x late and lost best-effort ones)
            install_signal_handlers(SignalHandlerOptions.ALL)
            if not stop_signals:
                try:
                    rclpy.spin(node)
                except Exception:  # noqa: BLE001
                    # rclpy's SIGINT handler shuts the context down; the executor may then
                    # fail to build its wait set (RCLError) instead of raising
                    # ExternalShutdownException: a normal stop, not a crash
                    if rclpy.ok():
                        raise
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ExcavatorError as exc:  # a user error (ParameterError, BagError, ...): one line
        print(str(exc) if str(exc).startswith("recorder:") else f"recorder: {exc}", file=sys.stderr)
        if node is None:  # the constructor failed: no teardown (node_kit/common.py)
            exit_at_start_up(1)
        rc = 1
    finally:
        # A second Ctrl-C must not interrupt finalising the bag.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return rc
