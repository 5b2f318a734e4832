"""Helpers for tests that run the real nodes as processes and talk to them over ROS 2 topics.

Use it from a test module (``tests/`` is on ``sys.path`` under pytest)::

    import ros_helpers
    from ros_helpers import RosGraph

    ros_graph = ros_helpers.ros_graph  # the fixture (an assignment: no ruff F401/F811)

    def test_something(ros_graph):
        sim = ros_graph.start("valve_sim", params={"time_mode": "lockstep"})
        probe = ros_graph.probe()
        readings = probe.subscribe("/valve/sensors", SensorReading, SENSOR)
        assert probe.spin_until(lambda: len(readings) >= 10, timeout=10), sim.output()

What it guarantees (README "Tests"):

- **Isolation.** Each :class:`RosGraph` gets its own ``ROS_DOMAIN_ID`` in 1..120, derived from
  the pid and a counter and then reserved with a lock file (so concurrent test processes on the
  machine that use these helpers never share one), ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
  and ``ROS_LOG_DIR`` in the test's tmp dir. ``_ROS_WHEELS_BOOTSTRAP_COMPLETE`` is removed from
  the children's environment (another interpreter inheriting it cannot import rclpy).
- **Processes.** :meth:`RosGraph.start` runs a console script of this venv with
  ``--ros-args``; each child gets its own process group (a Ctrl-C on the terminal reaches only
  pytest) and its output goes to ``<tmp>/<name>.log`` (:meth:`NodeProcess.output`). At teardown
  every process still running gets SIGINT, a bounded wait, then SIGKILL (by PID, then its own
  process group), so nothing outlives the test.
- **Probe nodes.** :meth:`RosGraph.probe` makes the test's own node in a *private* rclpy
  ``Context`` (initialised with the graph's domain id, rclpy's signal handlers off), with its
  own executor; closed at teardown.
- **No fixed sleeps.** :func:`wait_until` and :meth:`RosProbe.spin_until` poll a condition until
  a timeout and return whether it became true; :meth:`RosProbe.spin_for` spins for a duration
  when a test needs to observe a stream for a while.

Also: :func:`cpu_seconds` (user + system CPU of a pid from ``/proc``) for CPU figures,
:func:`stamp_ns` for message stamps, :func:`set_autogroup_nice` to raise a process's priority
against other sessions' jobs.
"""

from __future__ import annotations

import atexit
import fcntl
import itertools
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest

__all__ = [
    "DOMAIN_ID_RANGE",
    "MessageLog",
    "NodeProcess",
    "RosGraph",
    "RosProbe",
    "console_script",
    "cpu_seconds",
    "format_param",
    "machine_overloaded",
    "ros_args",
    "ros_env",
    "ros_graph",
    "set_autogroup_nice",
    "stamp_ns",
    "unique_domain_id",
    "wait_until",
]

#: ROS_DOMAIN_IDs the helpers use (ids above ~150 fail with Fast DDS: "port number too high").
DOMAIN_ID_RANGE = range(1, 121)

_counter = itertools.count()
_LOCK_DIR = Path(tempfile.gettempdir()) / "excavator_osc_test_domains"

# The test process's own rclpy (probes): localhost discovery, logs out of ~/.ros.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_LOG_DIR",
                      str(Path(tempfile.gettempdir()) / "excavator_osc_test_ros_log"))


# --------------------------------------------------------------------------------------------
# environment
# --------------------------------------------------------------------------------------------


def unique_domain_id() -> int:
    """A ROS_DOMAIN_ID in :data:`DOMAIN_ID_RANGE`, different for each call in this process and
    (with high probability) across processes: derived from the pid and a counter. Not reserved;
    :class:`RosGraph` reserves its id with :func:`reserve_domain_id`."""
    n = len(DOMAIN_ID_RANGE)
    return DOMAIN_ID_RANGE[(os.getpid() * 7 + next(_counter) * 37) % n]


def reserve_domain_id() -> tuple[int, Any]:
    """A domain id no other user of these helpers on the machine holds, and its lock (an open
    file; close it to release). Starts at :func:`unique_domain_id` and walks the range."""
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    start = unique_domain_id()
    ids = list(DOMAIN_ID_RANGE)
    i0 = ids.index(start)
    for k in range(len(ids)):
        d = ids[(i0 + k) % len(ids)]
        f = open(_LOCK_DIR / f"{d}.lock", "w")  # noqa: SIM115 - held until release
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        return d, f
    raise RuntimeError(f"all ROS domain ids {ids[0]}..{ids[-1]} are in use by other tests")


def ros_env(log_dir: Path, domain_id: int, **extra: str) -> dict[str, str]:
    """Environment for a child node: this one plus isolation (domain id, localhost discovery,
    ``ROS_LOG_DIR``), unbuffered output, ``AMENT_PREFIX_PATH`` defaulting to this venv, and
    without ``_ROS_WHEELS_BOOTSTRAP_COMPLETE``. ``extra`` overrides."""
    env = dict(os.environ)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env.update(
        ROS_DOMAIN_ID=str(domain_id),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_LOG_DIR=str(log_dir),
        PYTHONUNBUFFERED="1",
    )
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env.update(extra)
    return env


def console_script(name: str) -> str:
    """Path of console script ``name`` of the running interpreter's venv (else on PATH)."""
    here = Path(sys.executable).parent
    for cand in (here / name, Path(sys.prefix) / "bin" / name):
        if cand.is_file() and os.access(cand, os.X_OK):
            return str(cand)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"console script {name!r} not found in {here} or on PATH")
    return found


def format_param(value: Any) -> str:
    """A Python value as the text of ``-p name:=value`` (YAML: true/false, [1.0, 2.0], ...)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_param(v) for v in value) + "]"
    return str(value)


def ros_args(
    params_files: Sequence[str | os.PathLike[str]] = (),
    params: Mapping[str, Any] | None = None,
    remaps: Mapping[str, str] | None = None,
    log_level: str | None = None,
) -> list[str]:
    """``--ros-args`` command-line tail: params files, then ``-p`` values, remaps, log level."""
    out = ["--ros-args"]
    for f in params_files:
        out += ["--params-file", os.fspath(f)]
    for k, v in (params or {}).items():
        out += ["-p", f"{k}:={format_param(v)}"]
    for a, b in (remaps or {}).items():
        out += ["-r", f"{a}:={b}"]
    if log_level:
        out += ["--log-level", log_level]
    return out


def wait_until(cond: Callable[[], Any], timeout: float, interval: float = 0.01) -> bool:
    """Poll ``cond()`` until it is truthy (True) or ``timeout`` s pass (False)."""
    deadline = time.monotonic() + timeout
    while True:
        if cond():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval)


def machine_overloaded(factor: float = 1.5) -> tuple[bool, str]:
    """(True, note) when the 1-minute load average exceeds ``factor`` x the CPU count.

    Real-time figures (rates, latencies) of Python nodes are not meaningful then: tests keep
    their structural assertions and relax or skip the timing ones, saying so in the note.
    """
    load = os.getloadavg()[0]
    cpus = os.cpu_count() or 1
    over = load > factor * cpus
    return over, f"load average {load:.1f} on {cpus} CPUs" + (" (overloaded)" if over else "")


def set_autogroup_nice(pid: int, nice: int) -> str:
    """Give the session of ``pid`` (a :class:`NodeProcess` leads its own) the niceness ``nice``
    against other sessions; '' when done (or not needed), else why not.

    With ``kernel.sched_autogroup_enabled`` (on here) the scheduler first shares the CPUs
    between autogroups (sessions) and only then between the tasks of a group: ``nice -n -5``
    on a process in a session of its own ranks it only against itself. The autogroup's own
    niceness (``/proc/<pid>/autogroup``) is what ranks it against the other sessions' jobs.
    """
    try:
        with open("/proc/sys/kernel/sched_autogroup_enabled") as f:
            if f.read().strip() != "1":
                return ""
        with open(f"/proc/{pid}/autogroup", "w") as f:
            f.write(str(int(nice)))
    except OSError as exc:
        return f"autogroup nice {nice} not set for pid {pid} ({exc})"
    return ""


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far, s (Linux ``/proc/<pid>/stat``)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


def stamp_ns(stamp: Any) -> int:
    """A ``builtin_interfaces/Time`` (or a ``header``-carrying message) as integer ns."""
    if hasattr(stamp, "header"):
        stamp = stamp.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# --------------------------------------------------------------------------------------------
# processes
# --------------------------------------------------------------------------------------------


#: process groups of every NodeProcess started and not yet reaped: ended at interpreter exit
#: (pytest stopped by a signal or a crash must not leave nodes running; see conftest.py)
_LIVE_GROUPS: set[int] = set()


def children(pid: int) -> list[int]:
    """The child processes of ``pid`` (Linux ``/proc/<pid>/task/*/children``; [] once gone)."""
    out: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return out


def descendants(pid: int) -> list[int]:
    """PIDs of every living descendant of ``pid`` (its children, their children, ...). A
    launcher starts each node in a session of its own, so killing the launcher's process
    group does not reach them."""
    out: list[int] = []
    todo = [pid]
    while todo:
        below = children(todo.pop())
        out += below
        todo += below
    return out


@atexit.register
def _end_live_groups() -> None:
    for pgid in list(_LIVE_GROUPS):
        try:
            os.killpg(pgid, signal.SIGKILL)
        except OSError:
            pass
        _LIVE_GROUPS.discard(pgid)


class NodeProcess:
    """A node (or any command) running as a child process in its own process group.

    Output (stdout + stderr) goes to ``log_path``. Use :meth:`stop` (SIGINT, wait, SIGKILL) or
    :meth:`kill`; :class:`RosGraph` stops every process it started at teardown.
    """

    def __init__(self, name: str, argv: list[str], env: Mapping[str, str], cwd: Path,
                 log_path: Path) -> None:
        self.name = name
        self.argv = argv
        self.log_path = log_path
        self._log = open(log_path, "wb")  # noqa: SIM115 - closed in stop()/kill()
        self.popen = subprocess.Popen(
            argv,
            env=dict(env),
            cwd=cwd,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        self.pid = self.popen.pid
        _LIVE_GROUPS.add(self.pid)

    def output(self) -> str:
        """Everything the process printed so far."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_for_output(self, pattern: str, timeout: float) -> re.Match[str] | None:
        """Wait until ``pattern`` (regex) appears in the output; the match, or None."""
        rx = re.compile(pattern)
        found: list[re.Match[str]] = []

        def check() -> bool:
            m = rx.search(self.output())
            if m:
                found.append(m)
            return bool(m) or not self.running

        wait_until(check, timeout, 0.02)
        if not found:  # the process may have printed it just before exiting
            m = rx.search(self.output())
            return m
        return found[0]

    @property
    def running(self) -> bool:
        return self.popen.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` to the process (by PID) if it is still running."""
        if self.running:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float) -> int | None:
        """Wait up to ``timeout`` s for the exit; the return code, or None if still running."""
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def kill(self) -> int:
        """SIGKILL the process (by PID), its descendants (by PID: a launcher's nodes run in
        sessions of their own and would outlive it) and whatever is left in its own process
        group."""
        below = descendants(self.pid) if self.running else []
        self.send_signal(signal.SIGKILL)
        rc = self.wait(10.0)
        for pid in below:
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        try:
            os.killpg(self.pid, signal.SIGKILL)  # our child's own group (start_new_session)
        except (ProcessLookupError, PermissionError):
            pass
        self._close_log()
        return rc if rc is not None else -signal.SIGKILL

    def stop(self, timeout: float = 5.0, sig: int = signal.SIGINT) -> int:
        """``sig`` (SIGINT), wait up to ``timeout`` s, then SIGKILL; the return code."""
        if self.running:
            self.send_signal(sig)
            rc = self.wait(timeout)
            if rc is None:
                return self.kill()
        else:
            rc = self.popen.returncode
        try:
            os.killpg(self.pid, signal.SIGKILL)  # stragglers of its group, if any
        except (ProcessLookupError, PermissionError):
            pass
        self._close_log()
        return rc

    def _close_log(self) -> None:
        _LIVE_GROUPS.discard(self.pid)  # reaped and its group killed: nothing left to end
        try:
            self._log.close()
        except OSError:
            pass


# --------------------------------------------------------------------------------------------
# probe node in a private context
# --------------------------------------------------------------------------------------------


class MessageLog(list):
    """Messages received by a probe subscription, in order; ``times_ns`` holds the receive
    times (probe node clock, ns) of the same index. ``received`` counts every message ever
    received (a log with ``maxlen`` drops the oldest, so ``len`` stops growing):
    ``n = log.received`` now, ``log.since(n)`` later = the messages received in between."""

    def __init__(self) -> None:
        super().__init__()
        self.times_ns: list[int] = []
        self.received = 0

    @property
    def last(self) -> Any:
        return self[-1] if self else None

    def since(self, n: int) -> list:
        """The messages still held that were received after the first ``n`` (``n``: an
        earlier value of :attr:`received`)."""
        first = self.received - len(self)  # the count of messages received before self[0]
        return list(self)[max(0, n - first):]

    def clear(self) -> None:  # type: ignore[override]
        super().clear()
        self.times_ns.clear()


class RosProbe:
    """The test's own node, in a private rclpy ``Context`` on the graph's domain.

    Args:
        domain_id: ROS domain of the graph under test.
        name: node name.
        use_sim_time: run the probe's clock on ``/clock``.
    """

    def __init__(self, domain_id: int, name: str = "test_probe",
                 use_sim_time: bool = False) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter

        kwargs: dict[str, Any] = {}
        try:
            from rclpy.signals import SignalHandlerOptions

            kwargs["signal_handler_options"] = SignalHandlerOptions.NO
        except ImportError:  # pragma: no cover
            pass
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id, **kwargs)
        overrides = [Parameter("use_sim_time", Parameter.Type.BOOL, use_sim_time)]
        self.node = rclpy.create_node(name, context=self.context, parameter_overrides=overrides,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._closed = False

    # -- topics --------------------------------------------------------------------------
    def subscribe(self, topic: str, msg_type: Any, qos: Any, maxlen: int | None = None,
                  callback: Callable[[Any], None] | None = None) -> MessageLog:
        """Subscribe and collect messages in a :class:`MessageLog` (the newest ``maxlen`` if
        given). ``callback(msg)`` is called too, after the message is stored."""
        log = MessageLog()
        clock = self.node.get_clock()

        def on_msg(msg: Any) -> None:
            log.append(msg)
            log.times_ns.append(clock.now().nanoseconds)
            log.received += 1
            if maxlen is not None and len(log) > maxlen:
                del log[0]
                del log.times_ns[0]
            if callback is not None:
                callback(msg)

        self.node.create_subscription(msg_type, topic, on_msg, qos)
        return log

    def publisher(self, topic: str, msg_type: Any, qos: Any) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    # -- spinning ------------------------------------------------------------------------
    def spin_once(self, timeout: float = 0.01) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def spin_until(self, cond: Callable[[], Any], timeout: float) -> bool:
        """Spin until ``cond()`` is truthy (True) or ``timeout`` s of wall time pass (False)."""
        deadline = time.monotonic() + timeout
        while not cond():
            left = deadline - time.monotonic()
            if left <= 0:
                return bool(cond())
            self.executor.spin_once(timeout_sec=min(0.01, left))
        return True

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds`` of wall time (to observe a stream; not a wait for a condition)."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(0.01, left))

    def wait_for_publishers(self, topic: str, n: int = 1, timeout: float = 10.0) -> bool:
        return self.spin_until(lambda: self.node.count_publishers(topic) >= n, timeout)

    def wait_for_subscribers(self, topic: str, n: int = 1, timeout: float = 10.0) -> bool:
        """Graph discovery only: the subscription exists. Before publishing something that
        must arrive, use :meth:`wait_matched` on the publisher."""
        return self.spin_until(lambda: self.node.count_subscribers(topic) >= n, timeout)

    def wait_matched(self, publisher: Any, n: int = 1, timeout: float = 10.0) -> bool:
        """Wait until ``publisher`` is matched with ``n`` subscriptions (so a reliable message
        published now is delivered to them). The wait is at least 60 s: discovery includes the
        peer's start-up (imports, compiled kernels), which takes 20-40 s on a loaded 2-core
        machine; a passing run never waits it out."""
        return self.spin_until(lambda: publisher.get_subscription_count() >= n,
                               max(timeout, 60.0))

    def publish_until(self, publisher: Any, msg: Any, cond: Callable[[], Any], timeout: float,
                      period: float = 0.05) -> bool:
        """Publish ``msg`` every ``period`` s (spinning in between) until ``cond()`` is truthy
        (True) or ``timeout`` s pass (False). For a message whose delivery must be certain:
        right after discovery a keep-last-1 writer can lose its first sample to a reader that
        has not matched it yet, even when the writer already counts the reader as matched."""
        deadline = time.monotonic() + timeout
        while True:
            publisher.publish(msg)
            if self.spin_until(cond, min(period, max(0.0, deadline - time.monotonic()))):
                return True
            if time.monotonic() >= deadline:
                return bool(cond())

    def call_service(self, srv_type: Any, name: str, request: Any, timeout: float = 10.0) -> Any:
        """Call a service and spin until the answer (None on timeout)."""
        client = self.node.create_client(srv_type, name)
        try:
            if not self.spin_until(client.service_is_ready, timeout):
                return None
            future = client.call_async(request)
            self.spin_until(future.done, timeout)
            return future.result() if future.done() else None
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        import rclpy

        try:
            self.executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001
            pass
        try:
            self.node.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        try:
            rclpy.try_shutdown(context=self.context)
        except Exception:  # noqa: BLE001
            pass


# --------------------------------------------------------------------------------------------
# the per-test graph
# --------------------------------------------------------------------------------------------


class RosGraph:
    """Processes and probe nodes of one test, on one reserved ROS domain (see module doc).

    Args:
        tmp_path: the test's tmp dir (logs go to ``tmp_path/ros_log`` and ``tmp_path/*.log``).
        cwd: working directory of the children (default: the repository root).
    """

    def __init__(self, tmp_path: Path, cwd: Path | None = None) -> None:
        self.tmp_path = Path(tmp_path)
        self.cwd = cwd or Path(__file__).resolve().parents[1]
        self.domain_id, self._lock = reserve_domain_id()
        self.log_dir = self.tmp_path / "ros_log"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = ros_env(self.log_dir, self.domain_id)
        self.processes: list[NodeProcess] = []
        self.probes: list[RosProbe] = []
        self._names: dict[str, int] = {}

    def start(
        self,
        script: str | Sequence[str],
        *args: str,
        params_files: Sequence[str | os.PathLike[str]] = (),
        params: Mapping[str, Any] | None = None,
        remaps: Mapping[str, str] | None = None,
        log_level: str | None = None,
        name: str | None = None,
        env: Mapping[str, str] | None = None,
    ) -> NodeProcess:
        """Start a console script (a name of this venv's scripts, or a full argv list such as
        ``[sys.executable, "tests/broken_driver.py"]``) with ``args`` and a ``--ros-args``
        tail built from the keywords (omitted when none are given)."""
        argv = [console_script(script)] if isinstance(script, str) else list(script)
        argv += list(args)
        if params_files or params or remaps or log_level:
            argv += ros_args(params_files, params, remaps, log_level)
        base = name or Path(argv[0] if isinstance(script, str) else argv[-1]).stem
        k = self._names.get(base, 0)
        self._names[base] = k + 1
        label = base if k == 0 else f"{base}_{k}"
        child_env = dict(self.env)
        if env:
            child_env.update(env)
        proc = NodeProcess(label, argv, child_env, self.cwd, self.tmp_path / f"{label}.log")
        self.processes.append(proc)
        return proc

    def probe(self, name: str = "test_probe", use_sim_time: bool = False) -> RosProbe:
        """A probe node in a private context on this graph's domain (closed at teardown)."""
        p = RosProbe(self.domain_id, name=name, use_sim_time=use_sim_time)
        self.probes.append(p)
        return p

    def outputs(self) -> str:
        """All processes' output, labelled (for assertion messages)."""
        parts = []
        for p in self.processes:
            parts.append(f"----- {p.name} (pid {p.pid}, rc {p.returncode}) -----\n{p.output()}")
        return "\n".join(parts)

    def close(self) -> None:
        """Stop every process (reverse start order: SIGINT, wait, SIGKILL), close the probes,
        release the domain id."""
        for p in reversed(self.processes):
            p.stop(timeout=5.0)
        for pr in self.probes:
            pr.close()
        try:
            self._lock.close()
        except OSError:
            pass


@pytest.fixture
def ros_graph(tmp_path: Path) -> Iterator[RosGraph]:
    """A :class:`RosGraph` for this test; everything it started is ended at teardown."""
    g = RosGraph(tmp_path)
    try:
        yield g
    finally:
        g.close()
