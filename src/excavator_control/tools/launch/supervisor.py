"""The process supervisor: start resolved nodes, prefix their output, stop them all.

Usable on its own (see :class:`Supervisor`): the CLI runs it in the foreground with signal
handlers; a job can run it in the background and stop it when done.
"""

from __future__ import annotations

import ctypes
import datetime
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from .ament import AmentIndex
from .errors import (
    DEFAULT_SIGKILL_TIMEOUT_S,
    DEFAULT_SIGTERM_TIMEOUT_S,
    EXIT_OK,
    EXIT_RUNTIME_FAILURE,
    POLL_PERIOD_S,
)
from .evaluation import NodeProcess


def default_log_dir(environ: Mapping[str, str]) -> Path:
    """``ROS_LOG_DIR`` or ``ROS_HOME/log`` or ``~/.ros/log``, plus a unique run directory."""
    base = environ.get("ROS_LOG_DIR")
    if not base:
        home = environ.get("ROS_HOME") or os.path.join("~", ".ros")
        base = os.path.join(home, "log")
    stamp = datetime.datetime.now().strftime("%Y-%m-%d-%H-%M-%S-%f")
    return Path(os.path.expanduser(base)) / f"{stamp}-{socket.gethostname()}-{os.getpid()}"


def child_environment(
    base: Mapping[str, str], additions: Mapping[str, str], ament: AmentIndex
) -> dict[str, str]:
    """Environment of a child: inherited + the node's ``env`` entries.

    Also: ``PYTHONUNBUFFERED=1`` unless set (output goes through pipes);
    ``_ROS_WHEELS_BOOTSTRAP_COMPLETE`` removed (it breaks rclpy in another venv's interpreter);
    ``AMENT_PREFIX_PATH`` set to the searched prefix when it was unset.
    """
    env = dict(base)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env.setdefault("PYTHONUNBUFFERED", "1")
    if "AMENT_PREFIX_PATH" not in env and not ament.from_env:
        env["AMENT_PREFIX_PATH"] = os.pathsep.join(str(p) for p in ament.prefixes)
    env.update(additions)
    return env


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return str(number)


def describe_exit(returncode: int) -> str:
    if returncode < 0:
        return f"exited with code {returncode} (killed by {_signal_name(-returncode)})"
    return f"exited with code {returncode}"


def _pdeathsig_preexec() -> Callable[[], None] | None:
    """Ask Linux to SIGINT the child if the launcher dies (PR_SET_PDEATHSIG)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None

    def preexec() -> None:
        prctl(1, int(signal.SIGINT), 0, 0, 0)  # PR_SET_PDEATHSIG

    return preexec


class _Output:
    """Serialised, prefixed line output to the terminal and the launch log file."""

    def __init__(self, stdout: IO[str], stderr: IO[str], log_dir: Path | None) -> None:
        self.stdout = stdout
        self.stderr = stderr
        self.lock = threading.Lock()
        self.log_dir = log_dir
        self.log_file: IO[str] | None = None

    def open_log(self) -> Path:
        if self.log_file is None:
            assert self.log_dir is not None
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self.log_file = (self.log_dir / "launch.log").open("a", encoding="utf-8")
        assert self.log_dir is not None
        return self.log_dir / "launch.log"

    def write(self, text: str, *, screen: IO[str] | None, log: bool) -> None:
        with self.lock:
            if screen is not None:
                try:
                    screen.write(text)
                    screen.flush()
                except (OSError, ValueError):
                    pass  # closed/broken terminal: keep draining children anyway
            if log and self.log_file is not None:
                try:
                    self.log_file.write(text)
                    self.log_file.flush()
                except (OSError, ValueError):
                    pass

    def launcher(self, message: str) -> None:
        self.write(f"[launch] {message}\n", screen=self.stderr, log=True)

    def close(self) -> None:
        with self.lock:
            if self.log_file is not None:
                self.log_file.close()
                self.log_file = None


@dataclass
class _Child:
    spec: NodeProcess
    proc: subprocess.Popen | None = None
    readers: list[threading.Thread] = field(default_factory=list)
    respawns: int = 0
    restart_at: float | None = None
    stop_stage: int = 0  # 0 running, 1 SIGINT (or first signal) sent, 2 SIGTERM, 3 SIGKILL
    stage_deadline: float = 0.0
    returncode: int | None = None
    escalated: bool = False


class Supervisor:
    """Starts the nodes, prefixes their output, forwards signals and stops everything.

    Policy: the first SIGINT/SIGTERM is forwarded to every child's process group; each child
    then gets SIGTERM after its ``sigterm_timeout`` and SIGKILL after a further
    ``sigkill_timeout``. A second signal escalates at once. If a child exits on its own
    (and is not respawned), everything else is stopped the same way (starting with SIGINT)
    and the launcher exits non-zero naming it.
    """

    def __init__(
        self,
        nodes: Sequence[NodeProcess],
        *,
        environ: Mapping[str, str] | None = None,
        ament: AmentIndex | None = None,
        stdout: IO[str] | None = None,
        stderr: IO[str] | None = None,
        log_dir: Path | None = None,
        sigterm_timeout_s: float = DEFAULT_SIGTERM_TIMEOUT_S,
        sigkill_timeout_s: float = DEFAULT_SIGKILL_TIMEOUT_S,
    ) -> None:
        self.environ = dict(os.environ if environ is None else environ)
        self.ament = ament or AmentIndex.from_environ(self.environ)
        self.children = [_Child(spec) for spec in nodes]
        self.out = _Output(stdout or sys.stdout, stderr or sys.stderr, log_dir)
        self.sigterm_timeout_s = sigterm_timeout_s
        self.sigkill_timeout_s = sigkill_timeout_s
        self._pending_signals: list[int] = []
        self._shutdown_reason: str | None = None
        self._shutdown_signal: int | None = None
        self._failure: str | None = None
        self._preexec = _pdeathsig_preexec()
        self._started = False
        self._result: int | None = None
        self._thread: threading.Thread | None = None

    # -- signals ---------------------------------------------------------------------------

    def _on_signal(self, signum: int, _frame: Any) -> None:  # noqa: D401
        self._pending_signals.append(signum)  # handled by the main loop; nothing else here

    # -- processes -------------------------------------------------------------------------

    def _start(self, child: _Child) -> bool:
        spec = child.spec
        env = child_environment(self.environ, spec.env, self.ament)
        try:
            proc = subprocess.Popen(
                spec.cmd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                start_new_session=True,  # own process group: signals only from us
                preexec_fn=self._preexec,  # only calls prctl(2)
                close_fds=True,
            )
        except OSError as exc:
            self.out.launcher(f"cannot start {spec.label} ({spec.cmd[0]}): {exc}")
            return False
        child.proc = proc
        child.returncode = None
        child.stop_stage = 0
        self.out.launcher(f"started {spec.label} [pid {proc.pid}]")
        to_log = spec.output in ("log", "both")
        if to_log:
            self.out.open_log()
        streams = (
            (proc.stdout, self.out.stdout if spec.output in ("screen", "both") else None),
            (proc.stderr, self.out.stderr if spec.output in ("screen", "both", "log") else None),
        )
        child.readers = []
        for stream, screen in streams:
            thread = threading.Thread(
                target=self._pump,
                args=(stream, f"[{spec.label}] ", screen, to_log),
                name=f"launch-output-{spec.label}",
                daemon=True,
            )
            thread.start()
            child.readers.append(thread)
        return True

    def _pump(self, stream: IO[bytes], prefix: str, screen: IO[str] | None, log: bool) -> None:
        try:
            for raw in iter(lambda: stream.readline(65536), b""):
                line = raw.decode("utf-8", errors="replace")
                if not line.endswith("\n"):
                    line += "\n"
                self.out.write(prefix + line, screen=screen, log=log)
        except (OSError, ValueError):
            pass
        finally:
            try:
                stream.close()
            except OSError:
                pass

    def _signal(self, child: _Child, signum: int) -> None:
        if child.proc is None or child.returncode is not None:
            return
        try:
            os.killpg(child.proc.pid, signum)
        except ProcessLookupError:
            pass
        except PermissionError:
            try:
                child.proc.send_signal(signum)
            except ProcessLookupError:
                pass

    def _timeouts(self, child: _Child) -> tuple[float, float]:
        spec = child.spec
        term = self.sigterm_timeout_s if spec.sigterm_timeout_s is None else spec.sigterm_timeout_s
        kill = self.sigkill_timeout_s if spec.sigkill_timeout_s is None else spec.sigkill_timeout_s
        return term, kill

    def _begin_stop(self, child: _Child, signum: int, now: float) -> None:
        child.restart_at = None
        if child.proc is None or child.returncode is not None or child.stop_stage:
            return
        term, kill = self._timeouts(child)
        if signum == signal.SIGTERM:
            child.stop_stage, child.stage_deadline = 2, now + kill
        else:
            child.stop_stage, child.stage_deadline = 1, now + term
        self._signal(child, signum)

    def _escalate(self, child: _Child, now: float, *, force: bool = False) -> None:
        if child.proc is None or child.returncode is not None or not child.stop_stage:
            return
        if not force and now < child.stage_deadline:
            return
        _, kill = self._timeouts(child)
        label = child.spec.label
        if child.stop_stage == 1:
            why = "on request" if force else "within its sigterm_timeout"
            self.out.launcher(f"{label} did not stop {why} after SIGINT: sending SIGTERM")
            child.stop_stage, child.stage_deadline = 2, now + kill
            child.escalated = True
            self._signal(child, signal.SIGTERM)
        elif child.stop_stage == 2:
            why = "on request" if force else "within its sigkill_timeout"
            self.out.launcher(f"{label} did not stop {why} after SIGTERM: sending SIGKILL")
            child.stop_stage = 3
            child.stage_deadline = float("inf")
            child.escalated = True
            self._signal(child, signal.SIGKILL)

    def _shutdown(self, reason: str, signum: int, now: float) -> None:
        if self._shutdown_reason is None:
            self._shutdown_reason = reason
            self.out.launcher(f"shutting down: {reason}")
        for child in self.children:
            self._begin_stop(child, signum, now)

    def _reap(self, child: _Child) -> int | None:
        if child.proc is None or child.returncode is not None:
            return None
        rc = child.proc.poll()
        if rc is None:
            return None
        child.returncode = rc
        for thread in child.readers:
            thread.join(timeout=2.0)
        return rc

    # -- API -------------------------------------------------------------------------------

    @property
    def failure(self) -> str | None:
        """Why the graph stopped by itself (e.g. ``"valve_sim exited with code 1"``), or None."""
        return self._failure

    @property
    def exit_code(self) -> int | None:
        """The launcher's exit code once everything has stopped, else None."""
        return self._result

    def pids(self) -> dict[str, int]:
        """label -> pid of every running child."""
        return {
            c.spec.label: c.proc.pid
            for c in self.children
            if c.proc is not None and c.returncode is None
        }

    def start(self) -> None:
        """Start every node (in order). No signal handlers are installed; call :meth:`poll`
        periodically, or :meth:`wait`, or use :meth:`start_background`."""
        if self._started:
            raise RuntimeError("Supervisor.start() called twice")
        self._started = True
        if not self.children:
            self.out.launcher("nothing to launch")
            self._result = EXIT_OK
            return
        for child in self.children:
            if self._pending_signals:
                break
            if not self._start(child):
                self._failure = f"{child.spec.label} could not be started"
                self._shutdown(self._failure, signal.SIGINT, time.monotonic())
                break

    def stop(self, signum: int = signal.SIGINT) -> None:
        """Begin the shutdown (as if the launcher got ``signum``); a second call escalates.
        Thread-safe; returns at once (:meth:`wait` for the result)."""
        self._pending_signals.append(signum)

    def poll(self) -> int | None:
        """One supervision step: reap, respawn, escalate. Returns the exit code when every
        child has stopped, else None."""
        if self._result is None:
            self._result = self._step(time.monotonic())
            if self._result is not None:
                self.out.close()
        return self._result

    def wait(self, timeout: float | None = None) -> int | None:
        """:meth:`poll` until done (exit code) or ``timeout`` s have passed (None)."""
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
            return self._result
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                return None
            time.sleep(POLL_PERIOD_S)
        return self._result

    def start_background(self) -> Supervisor:
        """:meth:`start`, then supervise from a daemon thread (for a job that does other work
        meanwhile: check :attr:`failure` / :attr:`exit_code`, then :meth:`stop` + :meth:`wait`).
        """
        self.start()
        self._thread = threading.Thread(
            target=self._background, name="launch-supervisor", daemon=True
        )
        self._thread.start()
        return self

    def _background(self) -> None:
        try:
            while self.poll() is None:
                time.sleep(POLL_PERIOD_S)
        finally:
            self._kill_leftovers()

    def __enter__(self) -> Supervisor:
        return self.start_background()

    def __exit__(self, *_exc: object) -> None:
        if self._result is None:
            self.stop()
            self.wait()
        self._kill_leftovers()

    def run(self) -> int:
        """Foreground: start, supervise, return the exit code. Installs SIGINT/SIGTERM
        handlers (main thread only) that forward to the children."""
        previous = {
            sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)
        }
        try:
            self.start()
            result = self.wait()
            assert result is not None
            return result
        finally:
            self._kill_leftovers()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.out.close()

    # -- one step ----------------------------------------------------------------------------

    def _step(self, now: float) -> int | None:
        while self._pending_signals:
            signum = self._pending_signals.pop(0)
            if self._shutdown_reason is None:
                self._shutdown_signal = signum
                self._shutdown(f"received {_signal_name(signum)}", signum, now)
            else:
                self.out.launcher(f"received {_signal_name(signum)} again: escalating")
                for child in self.children:
                    self._escalate(child, now, force=True)
        for child in self.children:
            rc = self._reap(child)
            if rc is None:
                continue
            label = child.spec.label
            self.out.launcher(f"{label} {describe_exit(rc)}")
            if self._shutdown_reason is not None:
                continue
            spec = child.spec
            max_retries = spec.respawn_max_retries
            retries_left = max_retries < 0 or child.respawns < max_retries
            if spec.respawn and retries_left:
                child.respawns += 1
                child.restart_at = now + spec.respawn_delay_s
                self.out.launcher(
                    f"respawning {label} in {spec.respawn_delay_s:g} s "
                    f"(respawn {child.respawns})"
                )
                continue
            self._failure = f"{label} {describe_exit(rc)}"
            self._shutdown(self._failure, signal.SIGINT, now)
        for child in self.children:
            if child.restart_at is not None and now >= child.restart_at:
                child.restart_at = None
                if not self._start(child):
                    self._failure = f"{child.spec.label} could not be restarted"
                    self._shutdown(self._failure, signal.SIGINT, now)
        if self._shutdown_reason is not None:
            for child in self.children:
                self._escalate(child, now)
            if all(c.proc is None or c.returncode is not None for c in self.children):
                return self._exit_code()
        return None

    def _exit_code(self) -> int:
        if self._failure is not None:
            self.out.launcher(f"exiting with failure: {self._failure}")
            return EXIT_RUNTIME_FAILURE
        unclean = []
        forwarded = self._shutdown_signal or signal.SIGINT
        clean_codes = {0, -forwarded, 128 + forwarded}
        for child in self.children:
            if child.proc is None:
                continue
            rc = child.returncode
            if child.escalated:
                unclean.append(f"{child.spec.label} had to be stopped with SIGTERM/SIGKILL")
            elif rc not in clean_codes:
                unclean.append(f"{child.spec.label} {describe_exit(rc or 0)}")
        if unclean:
            self.out.launcher("unclean shutdown: " + "; ".join(unclean))
            return EXIT_RUNTIME_FAILURE
        self.out.launcher("all processes stopped cleanly")
        return EXIT_OK

    def _kill_leftovers(self) -> None:
        """Last resort (e.g. an exception in the loop): never leave children behind."""
        for child in self.children:
            if child.proc is not None and child.proc.poll() is None:
                self._signal(child, signal.SIGKILL)
                try:
                    child.proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    pass




def prepare(
    arguments: Mapping[str, str] | Sequence[str] = (),
    launch_file: str | os.PathLike | None = None,
    *,
    environ: Mapping[str, str] | None = None,
    stdout: IO[str] | None = None,
    stderr: IO[str] | None = None,
    log_dir: Path | None = None,
) -> Supervisor:
    """Load + evaluate a launch file (default: the package's) and return a :class:`Supervisor`
    for it, not started yet. ``arguments``: ``{"lockstep": "true"}`` or ``["lockstep:=true"]``.

    :raises LaunchError: as ``excavator_launch`` would exit 2, before anything starts.
    """
    from .ament import find_default_launch_file
    from .evaluation import evaluate, parse_cli_arguments
    from .frontend import load_launch_file

    env = dict(os.environ if environ is None else environ)
    ament = AmentIndex.from_environ(env)
    path = Path(launch_file) if launch_file is not None else find_default_launch_file(ament)
    if isinstance(arguments, Mapping):
        args = dict(arguments)
    else:
        args = parse_cli_arguments(arguments)
    result = evaluate(load_launch_file(path), args, environ=env, ament=ament)
    return Supervisor(
        result.nodes,
        environ=env,
        ament=ament,
        stdout=stdout,
        stderr=stderr,
        log_dir=log_dir or default_log_dir(env),
    )
