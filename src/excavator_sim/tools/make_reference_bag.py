"""excavator_make_reference_bag: record an OFFLINE closed-loop run as a rosbag2 MCAP bag.

The run is the offline, deterministic closed loop of the live graph in lockstep order (plant of
``config/plant.yaml`` with its sensors, the hardware-interface core, the controller core; the
same order as :func:`excavator_sim.core.closed_loop.run_closed_loop`), and the bag holds the
topics, types and QoS the live graph's recorder writes, with the same meaning:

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
            ``stall_for_s`` from ``stall_at_s`` (goal time, s): the hardware interface's
            watchdog latches its fault (spool neutral) and /diagnostics reports it, as live.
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
    stall_for_s: float = 0.05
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
    from excavator_control.core.hardware import CommandRejected, HardwareCore
    from excavator_control.core.paths import config_dir
    from excavator_control.core.trajectory import load_trajectory
    from excavator_sim.core.experiments import load_setup, make_cache
    from excavator_sim.core.plant import Plant
    from excavator_sim.core.sensors import SensorModel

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
    sensors = SensorModel(plant)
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
    s = plant.initial_state(q0)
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
    period = 1.0 / control_rate
    n_steps = int(round(spec.duration_s / dt))
    t0_ns = int(round(spec.start_time_s * 1e9))
    t_goal = spec.hold_s
    every = {
        "/sim/true_state": max(1, int(round(sensor_rate / 100.0))),
        "/osc/status": max(1, int(round(sensor_rate / 10.0))),
        "/diagnostics": max(1, int(round(sensor_rate / 2.0))),
        f"{ACTION}/feedback": max(1, int(round(sensor_rate / 10.0))),
    }
    goal_uuid = np.frombuffer(
        hashlib.sha256(f"{traj.name}/{spec.mode}".encode()).digest()[:16], dtype=np.uint8
    ).copy()
    counters: dict[str, int] = {t: 0 for t in topics}  # published (before decimation)
    written: dict[str, int] = {t: 0 for t in topics}
    period_devs: list[float] = []
    last_ctrl_t: float | None = None
    cycles = 0
    goal_state = "pending"  # pending -> executing -> succeeded
    status_events: list[tuple[int, int]] = []  # (stamp ns, GoalStatus code)
    goal_accept_ns = 0
    summary: dict[str, Any] = {"goal_result": None}

    with BagWriter(out, custom_data=custom) as bag:
        cids = {}
        for name in topics:
            info = defs.topic_info(name, TOPICS[name].type, [TOPICS[name].qos])
            cids[name] = bag.add_topic(info)

        def keep(topic: str) -> bool:
            """Count one published message of ``topic``; True if it is to be written."""
            if topic not in cids:
                return False
            k = counters[topic]
            counters[topic] = k + 1
            return k % int(spec.decimate.get(topic, 1)) == 0

        def write(topic: str, t_ns: int, msg: Any) -> None:
            bag.write(cids[topic], t_ns, msgs.ser(msg))
            written[topic] += 1

        next_ctrl = 0.0
        started = False
        pstep = max(1, n_steps // 50)
        last_cs = None
        for k in range(n_steps):
            t = k * dt  # offline time from the start (s); stamps are t0 + t
            t_ns = t0_ns + k * dt_ns
            # 1. /clock, then the driver's reading (and the truth every n-th)
            if keep("/clock"):
                write("/clock", t_ns, msgs.clock(t_ns))
            counts, pa, pb = sensors.read(s)
            if keep("/valve/sensors"):
                write("/valve/sensors", t_ns, msgs.sensor_reading(t_ns, k, names, counts, pa, pb))
            if k % every["/sim/true_state"] == 0 and keep("/sim/true_state"):
                write("/sim/true_state", t_ns, msgs.true_state(t_ns, names, s, plant))
            # 2. hardware interface: /joint_states
            est = hw.update_sensors(t, counts, pa, pb)
            if keep("/joint_states"):
                write("/joint_states", t_ns, msgs.joint_state(t_ns, names, est))
            # 3. controller, when a control period is due
            control_step = t >= next_ctrl - 1e-9
            if control_step and not started and t >= t_goal - 1e-9:
                ctrl.start_goal(traj, spec.mode, t, table)
                started = True
                goal_state = "executing"
                goal_accept_ns = t_ns
                status_events.append((t_ns, 2))  # STATUS_EXECUTING
            stalled = (
                spec.stall_at_s is not None
                and started
                and spec.stall_at_s <= t - t_goal < spec.stall_at_s + spec.stall_for_s
            )
            if (
                not control_step
                and spec.command_every_state
                and last_cs is not None
                and not stalled
            ):
                # lockstep: every joint state is answered (the last command, again)
                hw.set_command(t, names, last_cs.out.effort)
                if keep("/joint_torque_command"):
                    write("/joint_torque_command", t_ns,
                          msgs.torque_command(t_ns, names, last_cs.out.effort))
            if control_step:
                next_ctrl += period
                cs = ctrl.step(t, est.position, est.velocity)
                last_cs = cs
                cycles += 1
                if last_ctrl_t is not None:
                    period_devs.append(abs((t - last_ctrl_t) - period))
                last_ctrl_t = t
                if cs.finished is not None:
                    summary["goal_result"] = {
                        "rms_tip_error_m": cs.finished.rms_tip_error_m,
                        "max_tip_error_m": cs.finished.max_tip_error_m,
                        "duration_s": cs.finished.duration_s,
                    }
                    goal_state = "succeeded"
                    status_events.append((t_ns, 4))  # STATUS_SUCCEEDED
                if not stalled:
                    try:
                        hw.set_command(t, names, cs.out.effort)
                    except CommandRejected:
                        pass
                    if keep("/joint_torque_command"):
                        write("/joint_torque_command", t_ns,
                              msgs.torque_command(t_ns, names, cs.out.effort))
                    if keep("/osc/tracking"):
                        write("/osc/tracking", t_ns, msgs.tracking(t_ns, names, cs))
            # action status on change, feedback at 10 Hz while executing
            while status_events:
                ev_ns, code = status_events.pop(0)
                if keep(f"{ACTION}/status"):
                    write(f"{ACTION}/status", ev_ns,
                          msgs.goal_status(goal_uuid, goal_accept_ns, code))
            if (
                goal_state == "executing"
                and k % every[f"{ACTION}/feedback"] == 0
                and last_cs is not None
            ):
                if keep(f"{ACTION}/feedback"):
                    write(f"{ACTION}/feedback", t_ns, msgs.feedback(goal_uuid, last_cs))
            # 4. inner torque loop -> /valve/command
            u = hw.compute_spool(t)
            if keep("/valve/command"):
                write("/valve/command", t_ns, msgs.valve_command(t_ns, names, u))
            # status and diagnostics
            if k % every["/osc/status"] == 0 and last_cs is not None and keep("/osc/status"):
                write("/osc/status", t_ns, msgs.controller_status(
                    t_ns, ctrl, traj.name, last_cs, control_rate, cycles,
                    period_devs[-int(control_rate):]))
            if k % every["/diagnostics"] == 0 and keep("/diagnostics"):
                write("/diagnostics", t_ns, msgs.diagnostics(t_ns, hw, t, u))
            # 5. the plant integrates one sensor period
            s = plant.step(s, u, dt)
            if progress is not None and k % pstep == 0:
                progress(k / n_steps)
    if progress is not None:
        progress(1.0)
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    summary.update(
        {
            "path": str(out),
            "messages": written,
            "published": counters,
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
