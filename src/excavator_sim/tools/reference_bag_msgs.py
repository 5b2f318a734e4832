"""The messages of the offline reference bag, built and serialized with rosbags (no ROS
needed) as the live nodes would publish them; used by excavator_make_reference_bag.

:class:`BagMessages` holds the typestore made from the installed ``.msg`` definitions; each
builder returns one message with the fields the live node fills (values as float64 arrays,
stamps from integer nanoseconds).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from excavator_control.core.bagfile import DefinitionSource

__all__ = ["BagMessages", "percentiles"]




class BagMessages:
    """Builds and serializes the messages with rosbags (no ROS needed)."""

    def __init__(self, types: Sequence[str], defs: DefinitionSource) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.store = get_typestore(Stores.EMPTY)
        for t in types:
            self.store.register(get_types_from_msg(defs.full_text(t), t))
        self.T = self.store.types

    def time(self, ns: int) -> Any:
        return self.T["builtin_interfaces/msg/Time"](sec=int(ns // 10**9), nanosec=int(ns % 10**9))

    def header(self, ns: int) -> Any:
        return self.T["std_msgs/msg/Header"](stamp=self.time(ns), frame_id="")

    def ser(self, msg: Any) -> bytes:
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))

    # -- one builder per topic (the fields the live node fills)
    def clock(self, t_ns: int) -> Any:
        return self.T["rosgraph_msgs/msg/Clock"](clock=self.time(t_ns))

    def sensor_reading(self, t_ns: int, seq: int, names: list[str], counts: Any, pa: Any,
                       pb: Any) -> Any:  # fmt: skip
        return self.T["excavator_msgs/msg/SensorReading"](
            header=self.header(t_ns), sequence=seq, joint_names=names,
            encoder_counts=np.asarray(counts, dtype=np.int32), pressure_a_pa=_f64(pa),
            pressure_b_pa=_f64(pb))  # fmt: skip

    def true_state(self, t_ns: int, names: list[str], s: Any, plant: Any) -> Any:
        return self.T["excavator_msgs/msg/TrueState"](
            header=self.header(t_ns), joint_names=names, position_rad=_f64(s.q),
            velocity_rad_s=_f64(s.qd), actuator_position_rad=_f64(s.theta_a),
            actuator_velocity_rad_s=_f64(s.omega_a), hydraulic_torque_nm=_f64(s.tau_h),
            spring_torque_nm=_f64(plant.spring_torque(s)), spool=_f64(s.spool),
            tip_pose=_f64(plant.arm.tip_pose(s.q)))  # fmt: skip

    def joint_state(self, t_ns: int, names: list[str], est: Any) -> Any:
        return self.T["sensor_msgs/msg/JointState"](
            header=self.header(t_ns), name=names, position=_f64(est.position),
            velocity=_f64(est.velocity), effort=_f64(est.effort))  # fmt: skip

    def torque_command(self, t_ns: int, names: list[str], effort: Any) -> Any:
        return self.T["excavator_msgs/msg/JointTorqueCommand"](
            header=self.header(t_ns), state_stamp=self.time(t_ns), joint_names=names,
            effort=_f64(effort))  # fmt: skip

    def tracking(self, t_ns: int, names: list[str], cs: Any) -> Any:
        return self.T["excavator_msgs/msg/TaskSpaceTracking"](
            header=self.header(t_ns), mode=cs.mode,
            time_from_start_s=float(cs.time_from_start_s), desired_pose=_f64(cs.x_d),
            desired_velocity=_f64(cs.xd_d), actual_pose=_f64(cs.out.pose),
            actual_velocity=_f64(cs.out.velocity), error=_f64(cs.out.error), joint_names=names,
            effort_feedforward=_f64(cs.out.effort_ff), effort_feedback=_f64(cs.out.effort_fb),
            effort_total=_f64(cs.out.effort))  # fmt: skip

    def goal_status(self, goal_uuid: np.ndarray, accept_ns: int, code: int) -> Any:
        T = self.T
        info = T["action_msgs/msg/GoalInfo"](
            goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=goal_uuid),
            stamp=self.time(accept_ns))  # fmt: skip
        return T["action_msgs/msg/GoalStatusArray"](
            status_list=[T["action_msgs/msg/GoalStatus"](goal_info=info, status=code)])

    def feedback(self, goal_uuid: np.ndarray, cs: Any) -> Any:
        T = self.T
        return T["excavator_msgs/action/FollowTrajectory_FeedbackMessage"](
            goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=goal_uuid),
            feedback=T["excavator_msgs/action/FollowTrajectory_Feedback"](
                progress=float(cs.progress), time_from_start_s=float(cs.time_from_start_s),
                error=_f64(cs.out.error), tip_error_m=float(math.hypot(*cs.out.error[:2]))))

    def valve_command(self, t_ns: int, names: list[str], u: Any) -> Any:
        return self.T["excavator_msgs/msg/ValveCommand"](
            header=self.header(t_ns), sensor_stamp=self.time(t_ns), joint_names=names,
            spool=_f64(u))  # fmt: skip

    def controller_status(self, t_ns: int, ctrl: Any, trajectory: str, cs: Any,
                          rate_hz: float, cycles: int, devs: list[float]) -> Any:  # fmt: skip
        p50, p99, pmax = percentiles(devs)
        active = ctrl.active
        return self.T["excavator_msgs/msg/ControllerStatus"](
            header=self.header(t_ns), state=1 if active else 0, mode=ctrl.mode,
            trajectory=trajectory if active else "",
            progress=float(cs.progress) if active else 0.0, rate_hz=float(rate_hz),
            cycles=cycles, overruns=0, period_dev_p50_s=p50, period_dev_p99_s=p99,
            period_dev_max_s=pmax, message="following" if active else "holding")

    def diagnostics(self, t_ns: int, hw: Any, t: float, u: np.ndarray) -> Any:
        """/diagnostics as hardware_interface (watchdog, sensors, commands) and valve_sim
        publish them."""
        return _diagnostics(self.T, self, t_ns, hw, t, u)


def _f64(v: Any) -> np.ndarray:
    return np.asarray(v, dtype=np.float64).copy()


def _fmt(v: Any) -> str:
    """DiagnosticStatus value text as nodes.common formats it (floats %.6g)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def percentiles(devs: list[float]) -> tuple[float, float, float]:
    if not devs:
        return 0.0, 0.0, 0.0
    a = np.asarray(devs)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())


def _diagnostics(
    T: Mapping[str, Any], msgs: BagMessages, t_ns: int, hw: Any, t: float, u: np.ndarray
) -> Any:
    """/diagnostics as hardware_interface (watchdog, sensors, commands) and valve_sim publish."""
    OK, WARN, ERROR = 0, 1, 2
    S, KV = T["diagnostic_msgs/msg/DiagnosticStatus"], T["diagnostic_msgs/msg/KeyValue"]

    def status(
        name: str, level: int, message: str, values: Mapping[str, Any], hw_id: str = ""
    ) -> Any:
        return S(
            level=level,
            name=name,
            message=message,
            hardware_id=hw_id,
            values=[KV(key=str(k), value=_fmt(v)) for k, v in values.items()],
        )

    age = hw.command_age(t)
    wd_vals = {
        "command_age_s": -1.0 if age is None else float(age),
        "watchdog_timeout_s": hw.p.watchdog_timeout_s,
        "watchdog_latch_s": hw.p.watchdog_latch_s,
        "watchdog_holds": hw.counters["watchdog_holds"],
        "watchdog_trips": hw.counters["watchdog_trips"],
    }
    if hw.fault:
        wd = status("hardware_interface: watchdog", ERROR, hw.fault, wd_vals)
    else:
        wd = status(
            "hardware_interface: watchdog",
            OK,
            "no torque command yet: neutral" if age is None else "commands fresh",
            wd_vals,
        )
    sens = status(
        "hardware_interface: sensors",
        OK,
        "ok",
        {
            "reading_rate_hz": 500.0,
            "sensor_timeouts": hw.counters["sensor_timeouts"],
            "sensor_timeout_s": hw.p.sensor_timeout_s,
        },
    )
    rej = hw.counters["rejected"]
    cmds = status(
        "hardware_interface: commands",
        WARN if rej else OK,
        f"last rejected: {hw.last_reject_reason}" if rej else "ok",
        {
            "mode": "lockstep",
            "spool": [float(x) for x in u],
            "torque_rejected": rej,
            "torque_saturated": hw.counters["saturated"],
            "soft_limited": hw.counters["soft_limited"],
        },
    )
    sim = status(
        "valve_sim: driver",
        OK,
        "ok",
        {"time_mode": "lockstep", "sim_time_s": t_ns * 1e-9},
        hw_id="valve_sim",
    )
    return T["diagnostic_msgs/msg/DiagnosticArray"](
        header=msgs.header(t_ns), status=[wd, sens, cmds, sim]
    )
