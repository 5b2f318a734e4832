"""excavator_goal: send a FollowTrajectory goal to osc_controller and report how it went.

    excavator_goal excavation --mode cached [--table PATH] [--timeout 60] [--json]
    excavator_goal --waypoints '0,1.90,-0.40,-120; 2,1.95,-0.40,-120' --mode online

Prints feedback lines while the goal runs (progress, time, tip error) and the result (RMS / max
tip error, per axis, final error, duration). osc_controller accepts every goal and aborts
invalid ones at once with ``result.message = "rejected: <reason>"`` (docs/controller.md); this
tool prints that reason.

Exit status: 0 the goal succeeded; 1 rejected, aborted or canceled by the controller (the
reason is printed); 2 usage error (bad arguments or waypoints); 3 no action server, or
``--timeout`` expired (the goal is then canceled); 130 interrupted by Ctrl-C (the goal is
canceled first).

With ``--wait-recorder`` the goal is sent only once the recorder's ``/recorder/status`` says
"recording" for the goal's topics (``/osc/tracking``, ``/osc/status`` and the action's feedback
and status: the recorder's readers have matched the controller's writers) and the controller's
``osc_controller: readers`` diagnostics list the recorder's node for each (the writers have
matched the readers: DDS matches the two sides separately), so the bag holds the goal from its
first sample; exit 3 if that does not happen within ``--recorder-timeout``.

With ``--json`` every feedback line is a JSON object ``{"feedback": {...}}`` and the last line
is ``{"status": "succeeded"|"aborted"|"canceled"|"rejected"|"timeout", "result": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from excavator_control.core.errors import ExcavatorError

__all__ = ["main", "parse_args", "parse_waypoints"]

ACTION = "/osc/follow_trajectory"
MODES = ("none", "online", "cached")
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_TIMEOUT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class UsageError(ExcavatorError):
    """Bad command-line input; ``str()`` says what."""


#: The controller's rejection while it has no joint state yet (transient: retried).
NOT_READY = "no joint state received yet"


def parse_waypoints(text: str) -> list[tuple[float, float, float, float]]:
    """``'t,x,y,theta_deg; ...'`` -> ``[(t_s, x_m, y_m, theta_rad), ...]``.

    Raises:
        UsageError: naming the waypoint (1-based) and what is wrong.
    """
    out = []
    items = [s for s in (p.strip() for p in text.split(";")) if s]
    if not items:
        raise UsageError("--waypoints: no waypoints given (format 't,x,y,theta_deg;...')")
    for i, item in enumerate(items, 1):
        fields = [f.strip() for f in item.split(",")]
        if len(fields) != 4:
            raise UsageError(
                f"--waypoints: waypoint {i} '{item}': expected 4 values t,x,y,theta_deg, "
                f"got {len(fields)}"
            )
        try:
            t, x, y, th = (float(f) for f in fields)
        except ValueError:
            raise UsageError(f"--waypoints: waypoint {i} '{item}': not a number") from None
        if not all(math.isfinite(v) for v in (t, x, y, th)):
            raise UsageError(f"--waypoints: waypoint {i} '{item}': values must be finite")
        out.append((t, x, y, math.radians(th)))
    return out


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="excavator_goal",
        description="Send a FollowTrajectory goal to osc_controller; print feedback and result.",
        epilog="Exit status: 0 succeeded, 1 rejected/aborted/canceled, 2 usage, 3 no server or "
        "timeout, 130 Ctrl-C.",
    )
    ap.add_argument(
        "trajectory",
        nargs="?",
        default="",
        help="name of a trajectory in the controller's trajectory_dir (e.g. excavation)",
    )
    ap.add_argument(
        "--mode",
        required=True,
        choices=MODES,
        help="compensation: none (feedback only), online (model, eq. 2), cached (table)",
    )
    ap.add_argument("--table", default="", help="explicit feedforward table file (mode cached)")
    ap.add_argument(
        "--waypoints",
        default="",
        help="inline trajectory 't,x,y,theta_deg;...' (s, m, m, deg) instead of a name",
    )
    ap.add_argument(
        "--timeout",
        type=float,
        default=0.0,
        help="give up (and cancel the goal) after this many seconds; 0 = wait forever",
    )
    ap.add_argument(
        "--server-timeout",
        type=float,
        default=60.0,
        help="wait this long for the action server, s (default 60: a controller starting "
        "on a loaded machine loads its compiled kernels first)",
    )
    ap.add_argument(
        "--wait-recorder",
        action="store_true",
        help="send the goal only once the recorder reports 'recording' on /recorder/status for "
        "the goal's topics (tracking, status, action feedback and status) and the "
        "controller's writers of them have matched the recorder",
    )
    ap.add_argument(
        "--recorder-timeout",
        type=float,
        default=30.0,
        help="with --wait-recorder: give up after this long, s (default 30)",
    )
    ap.add_argument(
        "--approach",
        action="store_true",
        help="first move the tip, slowly and with the feedback controller (mode none), from "
        "where it is to the trajectory's first pose (the way back after a fault and reset, "
        "when the arm has moved away from where the goal can start), then send the goal",
    )
    ap.add_argument("--approach-speed", type=float, default=0.05,
                    help="mean tip speed of the approach move, m/s (default 0.05)")
    ap.add_argument("--trajectory-dir", default="",
                    help="where named trajectories are (for --approach; default: the package's "
                    "config/trajectories, the controller's default)")
    ap.add_argument("--json", action="store_true", help="JSON lines instead of text")
    ap.add_argument("--quiet", action="store_true", help="no feedback lines")
    ns = ap.parse_args(argv)
    if bool(ns.trajectory) == bool(ns.waypoints):
        ap.error("give a trajectory name or --waypoints (exactly one)")
    if not 0 < ns.approach_speed <= 0.5:
        ap.error("--approach-speed must be in (0, 0.5] m/s")
    if ns.timeout < 0 or ns.server_timeout <= 0 or ns.recorder_timeout <= 0:
        ap.error("--timeout must be >= 0, --server-timeout and --recorder-timeout > 0")
    try:
        ns.waypoint_list = parse_waypoints(ns.waypoints) if ns.waypoints else []
    except UsageError as exc:
        ap.error(str(exc))
    return ns


def _result_dict(res: Any) -> dict[str, Any]:
    return {
        "success": bool(res.success),
        "message": res.message,
        "rms_tip_error_m": res.rms_tip_error_m,
        "max_tip_error_m": res.max_tip_error_m,
        "rms_error": [float(v) for v in res.rms_error],
        "max_abs_error": [float(v) for v in res.max_abs_error],
        "final_error": [float(v) for v in res.final_error],
        "duration_s": res.duration_s,
    }


def _axes(e: Any, scale_mm: bool = True) -> str:
    return (
        f"x {e[0] * 1e3:+.1f} mm, y {e[1] * 1e3:+.1f} mm, theta {math.degrees(e[2]):+.2f} deg"
        if scale_mm
        else str(list(e))
    )


def _print_feedback(fb: Any, as_json: bool) -> None:
    if as_json:
        print(
            json.dumps(
                {
                    "feedback": {
                        "progress": fb.progress,
                        "time_from_start_s": fb.time_from_start_s,
                        "error": [float(v) for v in fb.error],
                        "tip_error_m": fb.tip_error_m,
                    }
                }
            ),
            flush=True,
        )
    else:
        print(
            f"feedback: {fb.progress * 100:5.1f} %  t {fb.time_from_start_s:6.2f} s  tip error "
            f"{fb.tip_error_m * 1e3:6.1f} mm  ({_axes(fb.error)})",
            flush=True,
        )


def _print_result(status: str, res: Any, as_json: bool) -> None:
    if as_json:
        print(
            json.dumps(
                {"status": status, "result": _result_dict(res) if res is not None else None}
            ),
            flush=True,
        )
        return
    if res is None:
        print(f"result: {status.upper()}", flush=True)
        return
    print(f"result: {status.upper()}: {res.message}", flush=True)
    if res.message.startswith("rejected:"):
        return
    print(
        f"  tip error RMS {res.rms_tip_error_m * 1e3:.1f} mm, "
        f"max {res.max_tip_error_m * 1e3:.1f} mm, "
        f"final {math.hypot(res.final_error[0], res.final_error[1]) * 1e3:.1f} mm\n"
        f"  RMS   {_axes(res.rms_error)}\n  max   {_axes(res.max_abs_error)}\n"
        f"  final {_axes(res.final_error)}\n  duration {res.duration_s:.2f} s",
        flush=True,
    )


def recorder_waiting(status_msg: Any, topics: tuple[str, ...]) -> list[str]:
    """Topics of ``topics`` a ``/recorder/status`` DiagnosticArray does not report as
    "recording" (all of them if ``status_msg`` is None)."""
    if status_msg is None:
        return list(topics)
    rec = {s.name for s in status_msg.status if s.message == "recording"}
    return [t for t in topics if t not in rec]


def writers_waiting(
    diag_msg: Any, recorders: set[str], topics: tuple[str, ...]
) -> list[str] | None:
    """Topics of ``topics`` whose writers do not yet deliver to every node of ``recorders``,
    by the controller's ``osc_controller: readers`` status in a ``/diagnostics``
    DiagnosticArray (node_kit/matching.py); None if the array has no such status (it is
    another node's)."""
    from excavator_control.node_kit.matching import READERS_STATUS, delivered_to

    for s in diag_msg.status:
        if s.name == READERS_STATUS:
            values = {kv.key: kv.value for kv in s.values}
            return [t for t in topics if not recorders <= delivered_to(values.get(t, ""))]
    return None


#: /diagnostics arrays of the controller without a readers status after which the goal tool
#: takes the recorder's word alone (a controller older than that status)
_NO_READERS_STATUS_AFTER = 4


def _wait_for_recorder(ns: argparse.Namespace, node: Any, spin_until: Any) -> int | None:
    """``--wait-recorder``: wait until the recorder reports "recording" for the goal's topics
    (its readers have matched the controller's writers) and the controller reports the
    recorder among the readers of each (the writers have matched the recorder's readers: DDS
    matches the two sides separately, node_kit/matching.py). Exit code on failure, else
    None."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from excavator_control.core.recorder_config import GOAL_TOPICS, STATUS_TOPIC
    from excavator_control.node_kit.matching import READERS_STATUS, node_fq_name

    deadline = time.monotonic() + ns.recorder_timeout

    def left() -> float:
        return max(0.0, deadline - time.monotonic())

    last: list[Any] = [None]
    sub = node.create_subscription(
        DiagnosticArray,
        STATUS_TOPIC,
        lambda m: last.__setitem__(0, m),
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL),
    )
    try:
        if not spin_until(lambda: not recorder_waiting(last[0], GOAL_TOPICS), left()):
            missing = recorder_waiting(last[0], GOAL_TOPICS)
            print(
                f"excavator_goal: the recorder does not report 'recording' on {STATUS_TOPIC} "
                f"for {', '.join(missing)} after {ns.recorder_timeout:g} s "
                + ("(no recorder status at all: is the recorder running?)"
                   if last[0] is None else ""),
                file=sys.stderr,
            )
            return EXIT_TIMEOUT
    finally:
        node.destroy_subscription(sub)

    def recorder_nodes() -> set[str]:
        # the node(s) publishing the recorder's status, once the graph knows their names
        names = {node_fq_name(i.node_namespace, i.node_name)
                 for i in node.get_publishers_info_by_topic(STATUS_TOPIC)}
        return set() if any("_NODE_NAME_UNKNOWN_" in n for n in names) else names

    recorders: set[str] = set()

    def found() -> bool:
        recorders.update(recorder_nodes())
        return bool(recorders)

    if not spin_until(found, left()):
        print(f"excavator_goal: the ROS graph names no node publishing {STATUS_TOPIC} after "
              f"{ns.recorder_timeout:g} s", file=sys.stderr)
        return EXIT_TIMEOUT
    waiting: list[list[str] | None] = [None]
    without = [0]

    def on_diag(m: Any) -> None:
        w = writers_waiting(m, recorders, GOAL_TOPICS)
        if w is not None:
            waiting[0] = w
        elif any(s.name.startswith("osc_controller:") for s in m.status):
            without[0] += 1

    dsub = node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    try:
        ok = spin_until(lambda: waiting[0] == [] or (
            waiting[0] is None and without[0] >= _NO_READERS_STATUS_AFTER), left())
    finally:
        node.destroy_subscription(dsub)
    if waiting[0] is None and without[0] >= _NO_READERS_STATUS_AFTER:
        print(f"excavator_goal: warning: the controller's /diagnostics have no "
              f"'{READERS_STATUS}' status (an older controller?): sending the goal on the "
              "recorder's 'recording' alone", file=sys.stderr)
    elif not ok:
        which = ", ".join(waiting[0]) if waiting[0] else "every goal topic (no " \
            f"'{READERS_STATUS}' on /diagnostics: is osc_controller running?)"
        print(f"excavator_goal: the controller's writers of {which} have not matched the "
              f"recorder ({' '.join(sorted(recorders))}) after {ns.recorder_timeout:g} s",
              file=sys.stderr)
        return EXIT_TIMEOUT
    return None


def _approach(ns: argparse.Namespace, node: Any, spin_until: Any, follow: Any) -> int | None:
    """``--approach``: move from the measured tip pose to the goal's first pose with a slow
    feedback-only goal. None when done (or not needed), else the exit code."""
    import numpy as np
    from action_msgs.msg import GoalStatus

    from excavator_control.core.goals import GoalRejected, approach_waypoints
    from excavator_control.core.paths import trajectory_dir
    from excavator_control.core.trajectory import load_trajectory
    from excavator_control.node_kit.qos import STATUS
    from excavator_msgs.action import FollowTrajectory
    from excavator_msgs.msg import TaskSpaceTracking, TaskSpaceWaypoint

    try:
        if ns.trajectory:
            tdir = Path(ns.trajectory_dir).expanduser() if ns.trajectory_dir else trajectory_dir()
            target = np.asarray(load_trajectory(tdir / f"{ns.trajectory}.yaml").sample(0.0)[0])
        else:
            target = np.asarray(ns.waypoint_list[0][1:], dtype=float)
    except (ExcavatorError, OSError) as exc:
        print(f"excavator_goal: --approach: {exc}", file=sys.stderr)
        return EXIT_USAGE
    last: list[Any] = [None]
    sub = node.create_subscription(TaskSpaceTracking, "/osc/tracking",
                                   lambda m: last.__setitem__(0, m), STATUS)
    ok = spin_until(lambda: last[0] is not None, ns.server_timeout)
    node.destroy_subscription(sub)
    if not ok:
        print("excavator_goal: --approach: no /osc/tracking from the controller (is it "
              "commanding?)", file=sys.stderr)
        return EXIT_TIMEOUT
    x_now = np.asarray(last[0].actual_pose, dtype=float)
    if float(np.hypot(*(target[:2] - x_now[:2]))) < 0.01 and abs(target[2] - x_now[2]) < 0.02:
        return None  # already there
    try:
        wps = approach_waypoints(x_now, target, speed_m_s=ns.approach_speed)
    except GoalRejected as exc:
        print(f"excavator_goal: --approach: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not ns.quiet:
        print(f"approach: {wps[1][0]:.1f} s from ({x_now[0]:.3f}, {x_now[1]:.3f} m) to "
              f"({target[0]:.3f}, {target[1]:.3f} m), mode none", flush=True)
    goal = FollowTrajectory.Goal(compensation_mode="none", waypoints=[
        TaskSpaceWaypoint(time_from_start_s=t, x_m=x, y_m=y, theta_rad=th) for t, x, y, th in wps])
    code, wrapped = follow(goal, True)
    if code is not None:
        return code
    if wrapped.status != GoalStatus.STATUS_SUCCEEDED:
        print(f"excavator_goal: --approach: the approach move ended: {wrapped.result.message}",
              file=sys.stderr)
        return EXIT_FAILED
    return None


#: re-send a goal request unanswered for this long (s), with the same goal id
RESEND_S = 2.0


def send_goal_resending(client: Any, goal: Any, feedback_cb: Any, spin_until: Any,
                        timeout_s: float, resend_s: float = RESEND_S) -> Any:
    """Send ``goal`` and wait up to ``timeout_s`` for the answer: the goal handle (accepted or
    not), or None when nothing answered.

    A request unanswered for ``resend_s`` is sent again with the SAME goal id. Why: right
    after a controller restart the dead server's endpoints linger in discovery, so the client
    sees a server, but the new one may not have matched the client yet and a volatile
    request is lost; re-sending is safe, because an action server accepts a goal id once
    (rclpy refuses a duplicate id while that goal is known). If a re-send is refused while an
    earlier request is still unanswered, that refusal can be the duplicate's (the first
    request arrived, its answer was lost): the goal's feedback then shows it running, and a
    handle for it is built; no feedback within ``resend_s`` means a real refusal.
    """
    import uuid

    from rclpy.action.client import ClientGoalHandle
    from unique_identifier_msgs.msg import UUID

    goal_id = UUID(uuid=list(uuid.uuid4().bytes))
    seen_feedback: list[bool] = [False]

    def on_feedback(m: Any) -> None:
        seen_feedback[0] = True
        if feedback_cb is not None:
            feedback_cb(m)

    deadline = time.monotonic() + timeout_s
    sends = [client.send_goal_async(goal, feedback_callback=on_feedback, goal_uuid=goal_id)]
    next_send = time.monotonic() + resend_s
    refused_at: float | None = None
    while True:
        answers = [f.result() for f in sends if f.done()]
        accepted = [h for h in answers if h is not None and h.accepted]
        if accepted:
            return accepted[0]
        now = time.monotonic()
        if answers and len(answers) == len(sends):
            return answers[0]  # every request answered: refused
        if answers:  # a re-send refused, an earlier request unanswered: the duplicate's?
            refused_at = refused_at if refused_at is not None else now
            if seen_feedback[0]:
                response = client._action_type.Impl.SendGoalService.Response(accepted=True)
                return ClientGoalHandle(client, goal_id, response)
            if now - refused_at >= resend_s:
                return answers[0]
        if now >= deadline:
            return None
        if refused_at is None and now >= next_send:
            sends.append(client.send_goal_async(goal, feedback_callback=on_feedback,
                                                goal_uuid=goal_id))
            next_send = now + resend_s
        n_done = len(answers)

        def progressed(n: int = n_done) -> bool:
            return sum(f.done() for f in sends) > n or seen_feedback[0]

        wake = next_send if refused_at is None else refused_at + resend_s
        spin_until(progressed, max(0.01, min(wake, deadline) - time.monotonic()))


def main(argv: list[str] | None = None) -> int:
    """Console script ``excavator_goal``."""
    ns = parse_args(sys.argv[1:] if argv is None else argv)
    import rclpy
    from action_msgs.msg import GoalStatus
    from rclpy.action import ActionClient

    from excavator_msgs.action import FollowTrajectory
    from excavator_msgs.msg import TaskSpaceWaypoint

    kwargs: dict[str, Any] = {}
    try:
        from rclpy.signals import SignalHandlerOptions

        kwargs["signal_handler_options"] = SignalHandlerOptions.NO  # Ctrl-C -> KeyboardInterrupt
    except ImportError:  # pragma: no cover
        pass
    rclpy.init(args=None, **kwargs)
    node = rclpy.create_node(f"excavator_goal_{os.getpid()}", start_parameter_services=False)
    client: ActionClient[Any, Any, Any] = ActionClient(node, FollowTrajectory, ACTION)
    goal_handle = None

    def spin_until(cond, timeout: float | None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not cond():
            if deadline is not None and time.monotonic() >= deadline:
                return bool(cond())
            rclpy.spin_once(node, timeout_sec=0.05)
        return True

    def cancel_and_report(status: str, code: int) -> int:
        if goal_handle is not None:
            fut = goal_handle.cancel_goal_async()
            spin_until(fut.done, 5.0)
            res_fut = goal_handle.get_result_async()
            spin_until(res_fut.done, 5.0)
            res = res_fut.result().result if res_fut.done() else None
            _print_result(status, res, ns.json)
        else:
            _print_result(status, None, ns.json)
        return code

    try:
        if not client.wait_for_server(timeout_sec=ns.server_timeout):
            print(
                f"excavator_goal: no action server {ACTION} after {ns.server_timeout:g} s "
                "(is osc_controller running, on this ROS_DOMAIN_ID?)",
                file=sys.stderr,
            )
            return EXIT_TIMEOUT
        if ns.wait_recorder:
            code = _wait_for_recorder(ns, node, spin_until)
            if code is not None:
                return code
        def follow(goal: Any, quiet: bool) -> tuple[int | None, Any]:
            """Send ``goal``, wait for its result: (exit code if it ended early, wrapped result)."""
            nonlocal goal_handle
            # A controller that has just started may not have its first joint state yet: that
            # rejection is transient, so retry it until --server-timeout (any other is final).
            ready_deadline = time.monotonic() + ns.server_timeout
            while True:
                t0 = time.monotonic()
                goal_handle = send_goal_resending(
                    client,
                    goal,
                    None if quiet else (lambda m: _print_feedback(m.feedback, ns.json)),
                    spin_until,
                    ns.server_timeout,
                )
                if goal_handle is None:
                    print("excavator_goal: no answer to the goal request (re-sent every "
                          f"{RESEND_S:g} s for --server-timeout {ns.server_timeout:g} s)",
                          file=sys.stderr)
                    return EXIT_TIMEOUT, None
                if not goal_handle.accepted:
                    _print_result("rejected", None, ns.json)
                    print("excavator_goal: goal rejected by the controller (see its log / "
                          "/osc/status)", file=sys.stderr)
                    return EXIT_FAILED, None
                res_fut = goal_handle.get_result_async()
                left = (None if ns.timeout == 0
                        else max(0.0, ns.timeout - (time.monotonic() - t0)))
                if not spin_until(res_fut.done, left):
                    print(f"excavator_goal: no result within --timeout {ns.timeout:g} s: "
                          "canceling", file=sys.stderr)
                    return cancel_and_report("timeout", EXIT_TIMEOUT), None
                answer = res_fut.result()
                assert answer is not None  # done, and this future is never canceled
                msg = answer.result.message
                if NOT_READY in msg and time.monotonic() < ready_deadline:
                    goal_handle = None
                    spin_until(lambda: False, 0.2)
                    continue
                return None, answer

        goal = FollowTrajectory.Goal()
        goal.trajectory_name = ns.trajectory
        goal.waypoints = [
            TaskSpaceWaypoint(time_from_start_s=t, x_m=x, y_m=y, theta_rad=th)
            for t, x, y, th in ns.waypoint_list
        ]
        goal.compensation_mode = ns.mode
        goal.table_path = os.path.abspath(ns.table) if ns.table else ""
        if ns.approach:
            code = _approach(ns, node, spin_until, follow)
            if code is not None:
                return code
            goal_handle = None
        code, wrapped = follow(goal, ns.quiet)
        if code is not None:
            return code
        res = wrapped.result
        status = {
            GoalStatus.STATUS_SUCCEEDED: "succeeded",
            GoalStatus.STATUS_CANCELED: "canceled",
            GoalStatus.STATUS_ABORTED: "aborted",
        }.get(wrapped.status, f"status {wrapped.status}")
        if status == "aborted" and res.message.startswith("rejected:"):
            status = "rejected"
        _print_result(status, res, ns.json)
        if status != "succeeded":
            why = res.message.removeprefix("rejected: ") if status == "rejected" else res.message
            print(f"excavator_goal: goal {status}: {why}", file=sys.stderr)
            return EXIT_FAILED
        return EXIT_OK
    except KeyboardInterrupt:
        print("excavator_goal: interrupted: canceling the goal", file=sys.stderr)
        try:
            return cancel_and_report("canceled", EXIT_INTERRUPTED)
        except KeyboardInterrupt:
            return EXIT_INTERRUPTED
    finally:
        try:
            client.destroy()
            node.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
