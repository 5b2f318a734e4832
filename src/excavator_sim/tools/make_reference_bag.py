"""excavator_make_reference_bag: record an OFFLINE closed-loop run as a rosbag2 MCAP bag.

The run is :func:`excavator_sim.core.closed_loop.run_closed_loop`, the offline, deterministic
closed loop of the live graph in lockstep order (plant of ``config/plant.yaml`` with its
sensors, the hardware-interface core, the controller core), recorded by a
:class:`~excavator_sim.core.closed_loop.LoopObserver`; the bag holds the topics, types and QoS
the live graph's recorder writes, with the same meaning:

=====================================  ==================================  ========  ==========
topic                                  type                                live rate QoS
=====================================  ==================================  ========  ==========
``/valve/sensors``                     excavator_msgs/SensorReading        500 Hz    sensor
``/joint_states``                      sensor_msgs/JointState              500 Hz    sensor
``/valve/command``                     excavator_msgs/ValveCommand         500 Hz    command
``/joint_torque_command``              excavator_msgs/JointTorqueCommand   200 Hz    command
``/osc/tracking``                      excavator_msgs/TaskSpaceTracking    200 Hz    status
``/osc/status``                        excavator_msgs/ControllerStatus     10 Hz     status
``/sim/true_state``                    excavator_msgs/TrueState            100 Hz    sensor
``/diagnostics``                       diagnostic_msgs/DiagnosticArray     2 Hz      status
``/clock``                             rosgraph_msgs/Clock                 500 Hz    sensor
``.../_action/feedback``               FollowTrajectory_FeedbackMessage    10 Hz     reliable
``.../_action/status``                 action_msgs/GoalStatusArray         events    latched
=====================================  ==================================  ========  ==========

Times are sim time as in lockstep (``/clock`` from ``start_time_s``, default 1.0 s like
``valve_sim``'s ``lockstep_start_time_s``); every MCAP ``log_time`` equals the message's stamp
(what a recorder running with ``use_sim_time:=true`` writes). ``--decimate TOPIC=N`` keeps every
N-th message of a topic (the committed reference bag decimates the bulky driver-boundary
topics; ``metadata.yaml`` ``custom_data`` records what was done). The file is a function of
its arguments only: the same command writes the same bytes.

Examples::

    excavator_make_reference_bag --out bags/reference/excavation_cached_4s --reference
    excavator_make_reference_bag --out bags/offline_none --mode none --duration-s 13.5
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from excavator_control.core.bagfile import BagWriter, DefinitionSource, default_qos_dict
from excavator_sim.core.closed_loop import LoopObserver, run_closed_loop
from excavator_sim.tools.reference_bag_msgs import BagMessages

__all__ = [
    "REFERENCE",
    "TOPICS",
    "SessionSpec",
    "main",
    "record_offline_session",
]

ACTION = "/osc/follow_trajectory/_action"


@dataclass(frozen=True)
class TopicSpec:
    """One recorded topic: type, offered QoS (rosbag2 dict) and the live graph's rate."""

    type: str
    qos: dict
    rate_hz: float | None


_SENSOR = default_qos_dict(reliability="best_effort", depth=1)
_COMMAND = default_qos_dict(reliability="reliable", depth=1)
_STATUS = default_qos_dict(reliability="reliable", depth=10)
_LATCHED = default_qos_dict(reliability="reliable", durability="transient_local", depth=1)

#: Topics the live graph records (config/recorder.yaml), as the nodes publish them.
TOPICS: dict[str, TopicSpec] = {
    "/valve/command": TopicSpec("excavator_msgs/msg/ValveCommand", _COMMAND, 500.0),
    "/valve/sensors": TopicSpec("excavator_msgs/msg/SensorReading", _SENSOR, 500.0),
    "/joint_states": TopicSpec("sensor_msgs/msg/JointState", _SENSOR, 500.0),
    "/joint_torque_command": TopicSpec("excavator_msgs/msg/JointTorqueCommand", _COMMAND, 200.0),
    "/osc/tracking": TopicSpec("excavator_msgs/msg/TaskSpaceTracking", _STATUS, 200.0),
    "/osc/status": TopicSpec("excavator_msgs/msg/ControllerStatus", _STATUS, 10.0),
    "/sim/true_state": TopicSpec("excavator_msgs/msg/TrueState", _SENSOR, 100.0),
    "/diagnostics": TopicSpec("diagnostic_msgs/msg/DiagnosticArray", _STATUS, 2.0),
    "/clock": TopicSpec("rosgraph_msgs/msg/Clock", _SENSOR, 500.0),
    f"{ACTION}/feedback": TopicSpec(
        "excavator_msgs/action/FollowTrajectory_FeedbackMessage", _STATUS, 10.0
    ),
    f"{ACTION}/status": TopicSpec("action_msgs/msg/GoalStatusArray", _LATCHED, None),
}


@dataclass(frozen=True)
class SessionSpec:
    """What to run and record.

    Attributes:
        trajectory: trajectory name (``config/trajectories/<name>.yaml``) or a YAML path.
        mode: compensation mode of the goal: ``cached`` (a cache is made first, 3 Hz compliant
            model, as compensation_cacher does by default), ``none``, ``online``.
        hold_s: controller in hold before the goal starts, s.
        duration_s: total recorded time (hold included), s; the goal may be cut off.
        start_time_s: sim time of the first sample, s.
        friction_scale: multiplies the controller model's friction (cache and online).
        decimate: ``{topic: N}`` keep every N-th message of a topic (1 = all).
        topics: topics to record (default: all of :data:`TOPICS`).
        stall_at_s / stall_for_s: if set, the controller publishes no torque command for
            ``stall_for_s`` from ``stall_at_s`` (goal time, s): the hardware interface holds the
            spools neutral after ``watchdog_timeout_s`` and, when the stall is longer than
            ``watchdog_latch_s``, latches its watchdog fault; /diagnostics reports it, as live.
        command_every_state: publish ``/joint_torque_command`` for every joint state (the last
            command repeated between control steps), as osc_controller does in lockstep;
            False = only on control steps, as in real time.
        config_dir: directory with plant.yaml, model.yaml, trajectories/ (default: package's).
    """

    trajectory: str = "excavation"
    mode: str = "cached"
    hold_s: float = 0.5
    duration_s: float = 4.0
    start_time_s: float = 1.0
    friction_scale: float = 1.0
    decimate: Mapping[str, int] = field(default_factory=dict)
    topics: tuple[str, ...] | None = None
    stall_at_s: float | None = None
    stall_for_s: float = 0.15
    command_every_state: bool = False
    config_dir: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("cached", "none", "online"):
            raise ValueError(f"mode: must be cached, none or online, got {self.mode!r}")
        if self.hold_s < 0 or self.duration_s <= 0 or self.start_time_s <= 0:
            raise ValueError("hold_s must be >= 0, duration_s and start_time_s > 0")
        for t, n in self.decimate.items():
            if t not in TOPICS:
                raise ValueError(f"decimate: unknown topic {t!r} (known: {', '.join(TOPICS)})")
            if int(n) < 1:
                raise ValueError(f"decimate: {t}={n}: N must be >= 1")
        for t in self.topics or ():
            if t not in TOPICS:
                raise ValueError(f"topics: unknown topic {t!r} (known: {', '.join(TOPICS)})")


#: The committed reference bag (bags/reference/excavation_cached_4s): 0.5 s of hold, then the
#: first 3.5 s of the excavation goal with cached compensation. /osc/tracking, /osc/status,
#: /diagnostics and the action topics at their full live rates (what analyze reads);
#: /joint_states at 250 Hz (every 2nd: resimulate and identify work at any uniform rate);
#: the bulky driver-boundary, debug and clock topics decimated, to stay well under 1 MB.
REFERENCE = SessionSpec(
    trajectory="excavation",
    mode="cached",
    hold_s=0.5,
    duration_s=4.0,
    decimate={
        "/joint_states": 2,
        "/joint_torque_command": 10,
        "/valve/sensors": 25,
        "/valve/command": 25,
        "/sim/true_state": 4,
        "/clock": 50,
    },
)


class _Recorder(LoopObserver):
    """Writes the loop's messages as the live nodes publish them (hooks of run_closed_loop:
    the driver's reading, the joint state, the controller's command and tracking, the action's
    status and feedback, the spool command, status and diagnostics)."""

    def __init__(self, bag: BagWriter, msgs: BagMessages, defs: DefinitionSource,
                 topics: Sequence[str], spec: SessionSpec, names: list[str], t0_ns: int,
                 dt_ns: int, every: Mapping[str, int], goal_uuid: np.ndarray) -> None:  # fmt: skip
        self.bag, self.msgs, self.spec, self.names = bag, msgs, spec, names
        self.t0_ns, self.dt_ns, self.every, self.goal_uuid = t0_ns, dt_ns, every, goal_uuid
        self.cids = {
            name: bag.add_topic(defs.topic_info(name, TOPICS[name].type, [TOPICS[name].qos]))
            for name in topics
        }
        self.counters: dict[str, int] = {t: 0 for t in topics}  # published (before decimation)
        self.written: dict[str, int] = {t: 0 for t in topics}
        self.plant: Any = None
        self.hw: Any = None
        self.ctrl: Any = None
        self.trajectory_name = ""
        self.control_rate = 200.0
        self.progress: Callable[[float], None] | None = None
        self.n_steps = 1
        self.period_devs: list[float] = []
        self.last_ctrl_t: float | None = None
        self.cycles = 0
        self.goal_state = "pending"  # pending -> executing -> succeeded
        self.status_events: list[tuple[int, int]] = []  # (stamp ns, GoalStatus code)
        self.goal_accept_ns = 0
        self.last_cs: Any = None
        self.goal_result: dict[str, float] | None = None

    def keep(self, topic: str) -> bool:
        """Count one published message of ``topic``; True if it is to be written."""
        if topic not in self.cids:
            return False
        k = self.counters[topic]
        self.counters[topic] = k + 1
        return k % int(self.spec.decimate.get(topic, 1)) == 0

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        self.bag.write(self.cids[topic], t_ns, self.msgs.ser(msg))
        self.written[topic] += 1

    def sensed(self, k: int, t: float, state: Any, counts: np.ndarray, pa: np.ndarray,
               pb: np.ndarray) -> None:  # fmt: skip
        # 1. /clock, then the driver's reading (and the truth every n-th)
        t_ns, m = self.t0_ns + k * self.dt_ns, self.msgs
        if self.keep("/clock"):
            self.write("/clock", t_ns, m.clock(t_ns))
        if self.keep("/valve/sensors"):
            self.write("/valve/sensors", t_ns,
                       m.sensor_reading(t_ns, k, self.names, counts, pa, pb))
        if k % self.every["/sim/true_state"] == 0 and self.keep("/sim/true_state"):
            self.write("/sim/true_state", t_ns, m.true_state(t_ns, self.names, state, self.plant))

    def decoded(self, k: int, t: float, est: Any) -> None:
        # 2. hardware interface: /joint_states
        t_ns = self.t0_ns + k * self.dt_ns
        if self.keep("/joint_states"):
            self.write("/joint_states", t_ns, self.msgs.joint_state(t_ns, self.names, est))

    def goal_started(self, k: int, t: float) -> None:
        self.goal_state = "executing"
        self.goal_accept_ns = self.t0_ns + k * self.dt_ns
        self.status_events.append((self.goal_accept_ns, 2))  # STATUS_EXECUTING

    def repeated(self, k: int, t: float, effort: np.ndarray) -> None:
        # lockstep: every joint state is answered (the last command, again)
        t_ns = self.t0_ns + k * self.dt_ns
        if self.keep("/joint_torque_command"):
            self.write("/joint_torque_command", t_ns,
                       self.msgs.torque_command(t_ns, self.names, effort))

    def controlled(self, k: int, t: float, cs: Any, commanded: bool) -> None:
        # 3. the controller's step (its command, unless it is stalled)
        t_ns = self.t0_ns + k * self.dt_ns
        self.last_cs = cs
        self.cycles += 1
        if self.last_ctrl_t is not None:
            self.period_devs.append(abs((t - self.last_ctrl_t) - 1.0 / self.control_rate))
        self.last_ctrl_t = t
        if cs.finished is not None:
            self.goal_result = {
                "rms_tip_error_m": cs.finished.rms_tip_error_m,
                "max_tip_error_m": cs.finished.max_tip_error_m,
                "duration_s": cs.finished.duration_s,
            }
            self.goal_state = "succeeded"
            self.status_events.append((t_ns, 4))  # STATUS_SUCCEEDED
        if commanded:
            if self.keep("/joint_torque_command"):
                self.write("/joint_torque_command", t_ns,
                           self.msgs.torque_command(t_ns, self.names, cs.out.effort))
            if self.keep("/osc/tracking"):
                self.write("/osc/tracking", t_ns, self.msgs.tracking(t_ns, self.names, cs))

    def spool_commanded(self, k: int, t: float, u: np.ndarray) -> None:
        t_ns, m = self.t0_ns + k * self.dt_ns, self.msgs
        # action status on change, feedback at 10 Hz while executing
        while self.status_events:
            ev_ns, code = self.status_events.pop(0)
            if self.keep(f"{ACTION}/status"):
                self.write(f"{ACTION}/status", ev_ns,
                           m.goal_status(self.goal_uuid, self.goal_accept_ns, code))
        if (self.goal_state == "executing" and k % self.every[f"{ACTION}/feedback"] == 0
                and self.last_cs is not None and self.keep(f"{ACTION}/feedback")):
            self.write(f"{ACTION}/feedback", t_ns, m.feedback(self.goal_uuid, self.last_cs))
        # 4. inner torque loop -> /valve/command
        if self.keep("/valve/command"):
            self.write("/valve/command", t_ns, m.valve_command(t_ns, self.names, u))
        # status and diagnostics
        if (k % self.every["/osc/status"] == 0 and self.last_cs is not None
                and self.keep("/osc/status")):
            self.write("/osc/status", t_ns, m.controller_status(
                t_ns, self.ctrl, self.trajectory_name, self.last_cs, self.control_rate,
                self.cycles, self.period_devs[-int(self.control_rate):]))
        if k % self.every["/diagnostics"] == 0 and self.keep("/diagnostics"):
            self.write("/diagnostics", t_ns, m.diagnostics(t_ns, self.hw, t, u))
        if self.progress is not None and k % max(1, self.n_steps // 50) == 0:
            self.progress(k / self.n_steps)


# --------------------------------------------------------------------------------------------
# The session
# --------------------------------------------------------------------------------------------


def record_offline_session(
    out: str | Path,
    spec: SessionSpec = REFERENCE,
    *,
    overwrite: bool = False,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Run the offline closed loop of ``spec`` and write it as a bag directory ``out``.

    Returns a summary: message counts per topic, bag size (bytes), the goal's tip RMS error.
    Raises BagError if ``out`` exists (unless ``overwrite``), ValueError on a bad spec.
    """
    from excavator_control.core.controller import ControllerCore
    from excavator_control.core.hardware import HardwareCore
    from excavator_control.core.paths import config_dir
    from excavator_control.core.trajectory import load_trajectory
    from excavator_sim.core.experiments import load_setup, make_cache
    from excavator_sim.core.plant import Plant

    out = Path(out)
    if out.exists() and overwrite:
        shutil.rmtree(out)
    cdir = Path(spec.config_dir) if spec.config_dir else config_dir()
    setup = load_setup(cdir)
    tpath = Path(spec.trajectory)
    if tpath.suffix not in (".yaml", ".yml"):
        tpath = cdir / "trajectories" / f"{spec.trajectory}.yaml"
    traj = load_trajectory(tpath)
    table = (
        make_cache(setup, traj, friction_scale=spec.friction_scale)
        if spec.mode == "cached"
        else None
    )

    plant = Plant(setup.plant, setup.plant_arm)
    hw = HardwareCore(setup.hardware)
    model = setup.model.with_(friction_scale=setup.model.friction_scale * spec.friction_scale)
    ctrl = ControllerCore(
        setup.model_arm,
        model,
        setup.live_gains,
        np.asarray(setup.model_arm.joint_effort_limit_nm),
        settle_s=1.0,
    )
    q0 = setup.kinematics().ik(np.asarray(traj.sample(0.0)[0]))
    names = list(hw.names)

    topics = list(spec.topics) if spec.topics is not None else list(TOPICS)
    types = sorted({TOPICS[t].type for t in topics} | {"std_msgs/msg/Header"})
    defs = DefinitionSource()
    msgs = BagMessages(types, defs)
    custom = {
        "excavator_osc.source": "offline closed loop (excavator_make_reference_bag), "
        "lockstep order",
        "excavator_osc.trajectory": traj.name,
        "excavator_osc.mode": spec.mode,
        "excavator_osc.hold_s": f"{spec.hold_s:g}",
        "excavator_osc.duration_s": f"{spec.duration_s:g}",
        "excavator_osc.friction_scale": f"{spec.friction_scale:g}",
        "excavator_osc.decimate": ",".join(
            f"{k}={int(v)}" for k, v in sorted(spec.decimate.items())
        )
        or "none",
    }
    if spec.stall_at_s is not None:
        custom["excavator_osc.stall"] = f"at {spec.stall_at_s:g} s for {spec.stall_for_s:g} s"

    sensor_rate, control_rate = setup.sensor_rate_hz, setup.control_rate_hz
    dt_ns = int(round(1e9 / sensor_rate))
    dt = dt_ns * 1e-9
    n_steps = int(round(spec.duration_s / dt))
    t0_ns = int(round(spec.start_time_s * 1e9))
    every = {
        "/sim/true_state": max(1, int(round(sensor_rate / 100.0))),
        "/osc/status": max(1, int(round(sensor_rate / 10.0))),
        "/diagnostics": max(1, int(round(sensor_rate / 2.0))),
        f"{ACTION}/feedback": max(1, int(round(sensor_rate / 10.0))),
    }
    goal_uuid = np.frombuffer(
        hashlib.sha256(f"{traj.name}/{spec.mode}".encode()).digest()[:16], dtype=np.uint8
    ).copy()
    summary: dict[str, Any] = {"goal_result": None}

    with BagWriter(out, custom_data=custom) as bag:
        rec = _Recorder(bag, msgs, defs, topics, spec, names, t0_ns, dt_ns, every, goal_uuid)
        rec.plant, rec.hw, rec.ctrl, rec.trajectory_name = plant, hw, ctrl, traj.name
        rec.control_rate, rec.progress, rec.n_steps = control_rate, progress, n_steps
        run_closed_loop(
            plant, hw, ctrl, n_steps * dt, trajectory=traj, mode=spec.mode, table=table,
            t_goal=spec.hold_s, q0=q0, sensor_rate_hz=sensor_rate, control_rate_hz=control_rate,
            observer=rec, repeat_last_command=spec.command_every_state, skip_rejected=True,
            stall=(spec.stall_at_s, spec.stall_for_s) if spec.stall_at_s is not None else None,
            stop_on_divergence=False)  # fmt: skip
        summary["goal_result"] = rec.goal_result
    if progress is not None:
        progress(1.0)
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    summary.update(
        {
            "path": str(out),
            "messages": rec.written,
            "published": rec.counters,
            "bytes": size,
            "watchdog_trips": hw.counters["watchdog_trips"],
            "fault": hw.fault,
        }
    )
    return summary


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def _parse_decimate(items: Sequence[str]) -> dict[str, int]:
    out = {}
    for it in items:
        topic, sep, n = it.rpartition("=")
        if not sep or not topic:
            raise ValueError(f"--decimate {it!r}: expected TOPIC=N")
        out[topic] = int(n)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``excavator_make_reference_bag``."""
    ap = argparse.ArgumentParser(
        prog="excavator_make_reference_bag",
        description="Write a deterministic bag of an OFFLINE closed-loop run (same topics and "
        "types as the live graph's recording).",
    )
    ap.add_argument(
        "--out", required=True, help="bag directory to create (must not exist, see --force)"
    )
    ap.add_argument(
        "--reference",
        action="store_true",
        help="the committed reference bag's settings (0.5 s hold + 3.5 s of the cached "
        "excavation goal, driver topics decimated); other options then refine it",
    )
    ap.add_argument(
        "--trajectory", default=None, help="trajectory name or YAML file (default excavation)"
    )
    ap.add_argument("--mode", choices=("cached", "none", "online"), default=None)
    ap.add_argument(
        "--hold-s", type=float, default=None, help="hold before the goal, s (default 0.5)"
    )
    ap.add_argument("--duration-s", type=float, default=None, help="recorded time, s (default 4.0)")
    ap.add_argument(
        "--friction-scale",
        type=float,
        default=None,
        help="controller model friction x this (cache and online)",
    )
    ap.add_argument(
        "--decimate",
        action="append",
        default=[],
        metavar="TOPIC=N",
        help="keep every N-th message of TOPIC (repeatable)",
    )
    ap.add_argument("--topics", nargs="+", default=None, help="record only these topics")
    ap.add_argument(
        "--stall-at-s",
        type=float,
        default=None,
        help="controller silent from this goal time (watchdog fault demo)",
    )
    ap.add_argument(
        "--stall-for-s",
        type=float,
        default=None,
        help="how long the controller is silent, s (default 0.15: latches the watchdog; "
        "between watchdog_timeout_s and watchdog_latch_s a hold)",
    )
    ap.add_argument(
        "--command-every-state",
        action="store_true",
        help="a /joint_torque_command for every joint state, as osc_controller in lockstep",
    )
    ap.add_argument("--config-dir", default=None, help="config directory (default: the package's)")
    ap.add_argument("--force", action="store_true", help="replace --out if it exists")
    a = ap.parse_args(argv)
    base = REFERENCE if a.reference else SessionSpec(decimate={})
    try:
        dec = dict(base.decimate)
        dec.update(_parse_decimate(a.decimate))
        changes = {
            k: v
            for k, v in {
                "trajectory": a.trajectory,
                "mode": a.mode,
                "hold_s": a.hold_s,
                "duration_s": a.duration_s,
                "friction_scale": a.friction_scale,
                "stall_at_s": a.stall_at_s,
                "stall_for_s": a.stall_for_s,
                "config_dir": a.config_dir,
                "command_every_state": a.command_every_state or None,
                "topics": tuple(a.topics) if a.topics else None,
            }.items()
            if v is not None
        }
        spec = SessionSpec(**{**base.__dict__, **changes, "decimate": dec})
        last = [-1]

        def prog(x: float) -> None:
            pct = int(x * 100) // 10 * 10
            if pct != last[0]:
                last[0] = pct
                print(f"\r  simulating {pct:3d} %", end="", file=sys.stderr, flush=True)

        summary = record_offline_session(a.out, spec, overwrite=a.force, progress=prog)
    except (ValueError, OSError) as exc:
        print(f"\nexcavator_make_reference_bag: error: {exc}", file=sys.stderr)
        return 1
    print("", file=sys.stderr)
    print(f"wrote {summary['path']} ({summary['bytes'] / 1024:.0f} KiB)")
    for t, n in summary["messages"].items():
        print(f"  {t:45s} {n:6d} messages")
    if summary["goal_result"]:
        rms = summary["goal_result"]["rms_tip_error_m"]
        print(f"  goal finished: RMS tip error {rms * 1000:.1f} mm")
    if summary["fault"]:
        print(f"  hardware fault latched: {summary['fault']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
