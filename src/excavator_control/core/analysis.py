"""Recorded sessions -> metrics. ROS-free (bags decoded with ``rosbags`` from the definitions
embedded in the bag itself).

What a session is made of (the topics the recorder writes, docs/bags.md):

- ``/osc/tracking`` (``excavator_msgs/TaskSpaceTracking``, every control cycle): reference and
  measured tip pose, the error, the torque parts. A **goal** is a contiguous stretch of samples
  with ``mode != "hold"``; a new goal starts where ``time_from_start_s`` resets (goes back) or
  the mode changes.
- ``/joint_torque_command`` / ``/osc/tracking`` header stamps: the controller's cycle times, for
  period statistics (deviation from the nominal period ``1 / rate_hz`` of ``/osc/status``).
- ``/osc/status`` (``ControllerStatus``): configured rate, cycles, overruns, the controller's own
  period-deviation figures.
- ``/diagnostics``: level changes of every status (``hardware_interface: watchdog`` ERROR is the
  latched watchdog fault, ``hardware_interface: sensors`` ERROR a sensor timeout, ...).
- ``/sim/true_state`` (simulator only): the true tip pose, for the true tracking error.
- ``/osc/follow_trajectory/_action/status`` and ``.../feedback``: each goal's acceptance stamp
  (``goal_info.stamp``) and feedback. :func:`goal_start_check` flags a goal whose start was
  not recorded: recording of ``/osc/tracking``, the feedback or the status began after the goal
  was accepted, or its first tracking sample is late in the goal (``time_from_start_s``). Such
  a goal's metrics cover a part of it only (``start_recorded`` False in the metrics).

Times in results are seconds from the first ``/osc/tracking`` header stamp (``t_s``) unless
named otherwise; tip errors are ``desired - actual`` as the controller measured them (from the
quantised encoders), in m and rad.

Main entry points: :func:`load_topics` (decode topics of a bag), :func:`analyze_bag`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .analysis_topics import (
    ACTION_FEEDBACK,
    ACTION_STATUS,
    DIAGNOSTICS,
    JOINT_STATES,
    RECORDER_STATUS,
    STATUS,
    TORQUE_CMD,
    TRACKING,
    TRUE_STATE,
    AnalysisError,
    BagTopics,
    load_topics,
    stamp_ns,
)
from .goal_start import FEEDBACK_LATE_S, START_TOLERANCE_PERIODS, goal_start_check

__all__ = [
    "FEEDBACK_LATE_S",
    "START_TOLERANCE_PERIODS",
    "AnalysisError",
    "BagAnalysis",
    "BagTopics",
    "Goal",
    "JOINT_STATES",
    "JointStates",
    "TORQUE_CMD",
    "TRACKING",
    "Tracking",
    "analyze_bag",
    "cycle_timing",
    "diagnostics_events",
    "goal_metrics",
    "goal_start_check",
    "load_topics",
    "period_stats",
    "read_joint_states",
    "read_tracking",
    "split_goals",
    "stamp_ns",
]


LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}



# --------------------------------------------------------------------------------------------
# Tracking and goals
# --------------------------------------------------------------------------------------------


@dataclass
class Tracking:
    """``/osc/tracking`` as arrays (N samples, sorted by header stamp).

    Attributes:
        stamp_ns: header stamps, int ns, (N,).
        t_s: seconds from the first stamp, (N,).
        mode: control mode per sample, list of N str.
        time_from_start_s: (N,).
        desired, actual, error: task-space poses (x m, y m, theta rad), (N, 3).
        effort_ff, effort_fb, effort_total: joint torques N m, (N, J).
        joint_names: J names.
    """

    stamp_ns: np.ndarray
    t_s: np.ndarray
    mode: list[str]
    time_from_start_s: np.ndarray
    desired: np.ndarray
    actual: np.ndarray
    error: np.ndarray
    effort_ff: np.ndarray
    effort_fb: np.ndarray
    effort_total: np.ndarray
    joint_names: list[str]

    @property
    def t0_ns(self) -> int:
        return int(self.stamp_ns[0])

    def __len__(self) -> int:
        return len(self.mode)


def _rows(msgs: Sequence[Any], field_name: str, width: int | None = None) -> np.ndarray:
    rows = [np.asarray(getattr(m, field_name), dtype=float) for m in msgs]
    if width is None:
        width = max((r.size for r in rows), default=0)
    out = np.full((len(rows), width), np.nan)
    for i, r in enumerate(rows):
        n = min(r.size, width)
        out[i, :n] = r[:n]
    return out


def read_tracking(bt: BagTopics) -> Tracking:
    """``/osc/tracking`` of a decoded bag (must be among its topics)."""
    items = bt.get(TRACKING)
    if not items:
        raise AnalysisError(f"{bt.path}: topic {TRACKING} has no messages")
    msgs = [m for _, m in items]
    st = np.array([stamp_ns(m.header.stamp) for m in msgs], dtype=np.int64)
    order = np.argsort(st, kind="stable")
    msgs = [msgs[i] for i in order]
    st = st[order]
    names = list(msgs[-1].joint_names) or ["boom", "arm", "bucket"]
    J = len(names)
    return Tracking(
        stamp_ns=st,
        t_s=(st - st[0]) * 1e-9,
        mode=[str(m.mode) for m in msgs],
        time_from_start_s=np.array([float(m.time_from_start_s) for m in msgs]),
        desired=_rows(msgs, "desired_pose", 3),
        actual=_rows(msgs, "actual_pose", 3),
        error=_rows(msgs, "error", 3),
        effort_ff=_rows(msgs, "effort_feedforward", J),
        effort_fb=_rows(msgs, "effort_feedback", J),
        effort_total=_rows(msgs, "effort_total", J),
        joint_names=names,
    )


@dataclass(frozen=True)
class Goal:
    """One goal: samples ``[start, stop)`` of the tracking arrays; ``ended_by`` is ``hold``
    (the controller went back to hold: finished or canceled), ``reset`` (a new goal started
    directly), ``mode change`` or ``end of bag`` (cut off: the metrics cover a part only)."""

    index: int
    start: int
    stop: int
    mode: str
    ended_by: str


def split_goals(tr: Tracking) -> list[Goal]:
    """Contiguous stretches with ``mode != "hold"``, split where ``time_from_start_s`` goes back
    or the mode changes."""
    goals: list[Goal] = []
    start: int | None = None
    for i in range(len(tr) + 1):
        end_here = i == len(tr)
        if not end_here:
            active = tr.mode[i] != "hold"
            new = (
                start is not None
                and active
                and (
                    tr.mode[i] != tr.mode[start]
                    or tr.time_from_start_s[i] < tr.time_from_start_s[i - 1] - 1e-9
                )
            )
        if start is not None and (end_here or not active or new):
            if end_here:
                why = "end of bag"
            elif not active:
                why = "hold"
            elif tr.mode[i] != tr.mode[start]:
                why = "mode change"
            else:
                why = "reset"
            goals.append(Goal(len(goals), start, i, tr.mode[start], why))
            start = None
        if not end_here and active and start is None:
            start = i
    return goals


def _rms(a: np.ndarray, axis: int = 0) -> np.ndarray:
    rms: np.ndarray = np.sqrt(np.mean(np.square(a), axis=axis))
    return rms


def goal_metrics(
    tr: Tracking, g: Goal, true_state: Sequence[tuple[int, Any]] = ()
) -> dict[str, Any]:
    """Metrics of one goal (JSON-able). Tip error = norm of the (x, y) error, m; per axis x, y
    (m) and theta (rad); torques RMS per joint, N m. With ``true_state`` (the simulator's
    ``/sim/true_state`` messages) also the error against the TRUE tip pose, with the reference
    interpolated at the truth's stamps."""
    sl = slice(g.start, g.stop)
    e = tr.error[sl]
    n = np.hypot(e[:, 0], e[:, 1])
    tfs = tr.time_from_start_s[sl]
    out: dict[str, Any] = {
        "index": g.index,
        "mode": g.mode,
        "ended_by": g.ended_by,
        "complete": g.ended_by != "end of bag",
        "samples": int(g.stop - g.start),
        "start_s": float(tr.t_s[g.start]),
        "end_s": float(tr.t_s[g.stop - 1]),
        "duration_s": float(tfs[-1] - tfs[0]) if len(tfs) else 0.0,
        "time_from_start_first_s": float(tfs[0]),
        "rms_tip_error_m": float(math.sqrt(np.mean(n**2))),
        "max_tip_error_m": float(n.max()),
        "rms_error": [float(v) for v in _rms(e)],
        "max_abs_error": [float(v) for v in np.abs(e).max(axis=0)],
        "final_error": [float(v) for v in e[-1]],
        "rms_effort_feedforward_nm": [float(v) for v in _rms(tr.effort_ff[sl])],
        "rms_effort_feedback_nm": [float(v) for v in _rms(tr.effort_fb[sl])],
        "max_abs_effort_total_nm": [float(v) for v in np.abs(tr.effort_total[sl]).max(axis=0)],
    }
    if true_state:
        a, b = int(tr.stamp_ns[g.start]), int(tr.stamp_ns[g.stop - 1])
        ts = [(stamp_ns(m.header.stamp), m) for _, m in true_state]
        ts = [(s, m) for s, m in ts if a <= s <= b]
        if len(ts) >= 2:
            s_arr = np.array([s for s, _ in ts], dtype=np.int64)
            tip = np.array([np.asarray(m.tip_pose, dtype=float) for _, m in ts])
            xs = (tr.stamp_ns[sl] - a) * 1e-9
            xq = (s_arr - a) * 1e-9
            des = np.column_stack([np.interp(xq, xs, tr.desired[sl, k]) for k in range(3)])
            et = des - tip
            et[:, 2] = (et[:, 2] + math.pi) % (2 * math.pi) - math.pi
            nt = np.hypot(et[:, 0], et[:, 1])
            out["true_tip"] = {
                "samples": len(ts),
                "rms_tip_error_m": float(math.sqrt(np.mean(nt**2))),
                "max_tip_error_m": float(nt.max()),
                "rms_error": [float(v) for v in _rms(et)],
            }
    return out


# --------------------------------------------------------------------------------------------
# Controller timing and status
# --------------------------------------------------------------------------------------------


def period_stats(stamps_ns: np.ndarray, nominal_s: float | None) -> dict[str, Any]:
    """Deviation of consecutive stamp differences from the nominal period.

    Returns ``nominal_s`` (given, or the median period if None), ``samples``, ``mean_period_s``,
    ``dev_p50_s``, ``dev_p99_s``, ``dev_max_s`` (|dt - nominal|), ``late`` (dt > 1.5 nominal:
    at least one cycle missed or badly late), ``non_increasing`` (dt <= 0).
    """
    st = np.asarray(stamps_ns, dtype=np.int64)
    if st.size < 3:
        return {"samples": int(max(st.size - 1, 0)), "nominal_s": nominal_s}
    d = np.diff(st) * 1e-9
    nom = float(np.median(d)) if nominal_s is None else float(nominal_s)
    dev = np.abs(d - nom)
    return {
        "nominal_s": nom,
        "samples": int(d.size),
        "mean_period_s": float(d.mean()),
        "dev_p50_s": float(np.percentile(dev, 50)),
        "dev_p99_s": float(np.percentile(dev, 99)),
        "dev_max_s": float(dev.max()),
        "late": int(np.sum(d > 1.5 * nom)),
        "non_increasing": int(np.sum(d <= 0)),
    }


def cycle_timing(stamps_ns: np.ndarray, nominal_s: float | None) -> dict[str, Any]:
    """:func:`period_stats` of a per-cycle topic against the control period ``nominal_s``.

    A topic published clearly FASTER than the control rate (median period < 0.75 nominal: in
    lockstep osc_controller answers every 500 Hz joint state with a torque command) is timed
    against its own median period instead, with a ``note``; a slower one is late, and stays
    timed against the nominal period.
    """
    st = np.asarray(stamps_ns, dtype=np.int64)
    if st.size >= 3 and nominal_s:
        med = float(np.median(np.diff(st))) * 1e-9
        if med < 0.75 * nominal_s:
            out = period_stats(st, med)
            out["note"] = (
                f"published every {med * 1000:.3g} ms, faster than the control rate "
                f"({1000 * nominal_s:.3g} ms): timed against its own median period"
            )
            return out
    return period_stats(st, nominal_s)


def status_summary(bt: BagTopics, t0_ns: int) -> dict[str, Any]:
    """``/osc/status``: rate, cycles, overruns (and when they increased), the controller's own
    period-deviation figures (max over the session)."""
    items = bt.get(STATUS)
    if not items:
        return {"messages": 0}
    msgs = [m for _, m in items]
    last = msgs[-1]
    events = []
    prev = int(msgs[0].overruns)
    for m in msgs[1:]:
        o = int(m.overruns)
        if o > prev:
            events.append(
                {"t_s": (stamp_ns(m.header.stamp) - t0_ns) * 1e-9, "overruns": o, "new": o - prev}
            )
        prev = o
    return {
        "messages": len(msgs),
        "rate_hz": float(last.rate_hz),
        "cycles": int(last.cycles),
        "overruns": int(last.overruns),
        "overruns_at_start": int(msgs[0].overruns),
        "overrun_events": events,
        "reported_period_dev_p50_s_max": float(max(m.period_dev_p50_s for m in msgs)),
        "reported_period_dev_p99_s_max": float(max(m.period_dev_p99_s for m in msgs)),
        "reported_period_dev_max_s": float(max(m.period_dev_max_s for m in msgs)),
        "fault_states": int(sum(1 for m in msgs if int(m.state) == 2)),
        "last_message": str(last.message),
    }


def _level(v: Any) -> int:
    if isinstance(v, (bytes, bytearray)):
        return v[0] if v else 0
    return int(v)


def diagnostics_events(items: Sequence[tuple[int, Any]], t0_ns: int) -> list[dict[str, Any]]:
    """Level changes of every ``/diagnostics`` status (by name), in time order.

    An event is the first report of a status at a level other than OK, or any later level
    change (back to OK included: the fault was cleared). Each event: ``t_s`` (from the array's
    header stamp, relative to ``t0_ns``), ``name``, ``level`` (OK/WARN/ERROR/STALE),
    ``previous`` (level before, or None), ``message``, ``values`` (the status's key/values).
    """
    last: dict[str, int] = {}
    out = []
    for log_ns, arr in items:
        st = stamp_ns(arr.header.stamp) or log_ns
        for s in arr.status:
            lvl = _level(s.level)
            prev = last.get(s.name)
            last[s.name] = lvl
            if (prev is None and lvl != 0) or (prev is not None and lvl != prev):
                out.append(
                    {
                        "t_s": (st - t0_ns) * 1e-9,
                        "name": str(s.name),
                        "level": LEVELS.get(lvl, str(lvl)),
                        "previous": None if prev is None else LEVELS.get(prev, str(prev)),
                        "message": str(s.message),
                        "values": {str(kv.key): str(kv.value) for kv in s.values},
                    }
                )
    return out


def diagnostics_counter(items: Sequence[tuple[int, Any]], name: str, key: str) -> int | None:
    """How much the counter ``key`` of status ``name`` rose over the bag (its last report minus
    its first; a restart of the node, the counter falling, starts the count again); None when
    no report of it carries the key as an integer."""
    values: list[int] = []
    for _, arr in items:
        for s in arr.status:
            if s.name != name:
                continue
            v = next((str(kv.value) for kv in s.values if kv.key == key), "")
            try:
                values.append(int(v))
            except ValueError:  # missing or not an integer
                continue
    if not values:
        return None
    # the rises between consecutive reports; a fall is a restarted node counting from 0 again
    return sum(b - a if b >= a else b for a, b in zip(values[:-1], values[1:], strict=True))


# --------------------------------------------------------------------------------------------
# Joint states (shared with identification and re-simulation)
# --------------------------------------------------------------------------------------------


@dataclass
class JointStates:
    """``/joint_states`` as arrays, sorted by header stamp (duplicates dropped).

    Attributes:
        stamp_ns: (N,) int ns; ``t_s`` seconds from the first.
        position (rad), velocity (rad/s, the hardware interface's filtered estimate),
        effort (N m, hydraulic torque from the chamber pressures): (N, J), in ``names`` order.
    """

    stamp_ns: np.ndarray
    t_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    names: list[str]


def read_joint_states(bt: BagTopics, names: Sequence[str] | None = None) -> JointStates:
    """``/joint_states`` of a decoded bag, columns reordered to ``names`` (default: as recorded)."""
    items = bt.get(JOINT_STATES)
    if not items:
        raise AnalysisError(f"{bt.path}: topic {JOINT_STATES} has no messages")
    first = list(items[0][1].name)
    names = list(names) if names is not None else first
    rows_p, rows_v, rows_e, st = [], [], [], []
    for _, m in items:
        nm = list(m.name)
        try:
            idx = [nm.index(n) for n in names]
        except ValueError:
            raise AnalysisError(
                f"{bt.path}: {JOINT_STATES}: joint names {nm} do not contain {list(names)}"
            ) from None
        p, v, e = (np.asarray(x, dtype=float) for x in (m.position, m.velocity, m.effort))
        if p.size != len(nm) or v.size != len(nm) or e.size != len(nm):
            raise AnalysisError(
                f"{bt.path}: {JOINT_STATES}: position, velocity and effort must all "
                f"have one value per joint (got {p.size}/{v.size}/{e.size} for {len(nm)})"
            )
        rows_p.append(p[idx])
        rows_v.append(v[idx])
        rows_e.append(e[idx])
        st.append(stamp_ns(m.header.stamp))
    stamps = np.asarray(st, dtype=np.int64)
    order = np.argsort(stamps, kind="stable")
    stamps = stamps[order]
    keep = np.concatenate([[True], np.diff(stamps) > 0])
    sel = order[keep]
    stamps = stamps[keep]
    return JointStates(
        stamps,
        (stamps - stamps[0]) * 1e-9,
        np.asarray(rows_p)[sel],
        np.asarray(rows_v)[sel],
        np.asarray(rows_e)[sel],
        names,
    )


# --------------------------------------------------------------------------------------------
# One bag
# --------------------------------------------------------------------------------------------


@dataclass
class BagAnalysis:
    """Everything :func:`analyze_bag` found: ``metrics`` (JSON-able) and the arrays for plots."""

    path: str
    label: str
    tracking: Tracking
    goals: list[Goal]
    metrics: dict[str, Any]


def analyze_bag(path: str | Path, label: str | None = None) -> BagAnalysis:
    """Metrics of one recorded session (see module docstring). Raises AnalysisError."""
    bt = load_topics(
        path,
        [
            TORQUE_CMD,
            STATUS,
            DIAGNOSTICS,
            TRUE_STATE,
            ACTION_STATUS,
            ACTION_FEEDBACK,
            RECORDER_STATUS,
        ],
        required=[TRACKING],
    )
    tr = read_tracking(bt)
    goals = split_goals(tr)
    truth = bt.get(TRUE_STATE)
    status = status_summary(bt, tr.t0_ns)
    nominal = 1.0 / status["rate_hz"] if status.get("rate_hz", 0) > 0 else None
    timing: dict[str, Any] = {}
    for topic, stamps in (
        (TRACKING, tr.stamp_ns),
        (
            TORQUE_CMD,
            np.sort(
                np.array([stamp_ns(m.header.stamp) for _, m in bt.get(TORQUE_CMD)], dtype=np.int64)
            ),
        ),
    ):
        if topic not in bt.topics:
            continue
        n = bt.decimation(topic)
        if n > 1:
            timing[topic] = {"skipped": f"topic decimated (every {n}th message kept) in this bag"}
            continue
        timing[topic] = cycle_timing(stamps, nominal)
    events = diagnostics_events(bt.get(DIAGNOSTICS), tr.t0_ns)
    goal_list = [goal_metrics(tr, g, truth) for g in goals]
    for gm, start in zip(goal_list, goal_start_check(bt, tr, goals, nominal), strict=True):
        gm["start"] = start
        gm["start_recorded"] = not start["missing"]
        if start["missing"]:
            gm["complete"] = False
    name = label or Path(path).name
    metrics: dict[str, Any] = {
        "path": str(path),
        "label": name,
        "topics": dict(sorted(bt.topics.items())),
        "custom_data": bt.custom_data,
        "t0_stamp_ns": tr.t0_ns,
        "tracking_samples": len(tr),
        "span_s": float(tr.t_s[-1]),
        "joint_names": tr.joint_names,
        "goals": goal_list,
        "controller_period": timing,
        "controller_status": status,
        "diagnostics_messages": len(bt.get(DIAGNOSTICS)),
        "events": events,
        "watchdog_faults": [
            e for e in events if e["name"].endswith("watchdog") and e["level"] == "ERROR"
        ],
        # neutral stretches on a late torque command (a fresh one resumed): a machine that did
        # not keep the controller's rate, not a fault (None: no such counter in the bag)
        "watchdog_holds": diagnostics_counter(bt.get(DIAGNOSTICS),
                                              "hardware_interface: watchdog", "watchdog_holds"),
    }
    return BagAnalysis(str(path), name, tr, goals, metrics)

