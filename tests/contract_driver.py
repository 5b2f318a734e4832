"""A third-party valve driver written from docs/driver_contract.md alone (test helper).

    python tests/contract_driver.py [--lockstep] [--ros-args ...]

It is a simulator (lockstep is for simulators only, contract section 8) with its own simple
hydraulic arm model, NOT valve_sim's: per joint an ideal flow-controlled cylinder (actuator
angle rate = flow gain x applied spool, first-order valve, ~160 Hz), coupled to the link by the
oil column as a spring; the link is the rigid arm of config/machine.yaml (the controller side's
``ArmModel``) with the controller model's actuator inertia and viscous friction. Chamber
pressures are those that produce the spring's torque (cap side when pushing, rod side when
pulling, the other chamber at a back pressure). Sensors as the contract wants them: raw counts
(572.96 counts/rad, sign +1, offset 0), Pa, sequence +1, joints boom arm bucket.

Lockstep (contract section 8): publish /clock = t_k, then the reading stamped t_k with
sequence k; wait for the ValveCommand whose sensor_stamp == t_k; step; before the first answer
re-send every 0.1 s forever; later, without an answer within 1.0 s of wall time, step neutral.
Real time (no --lockstep): a 500 Hz wall-clock loop stamped with the system time.
Command timeout 0.05 s (own clock at receipt), bad commands rejected and counted, neutral on
shutdown, /diagnostics at 1 Hz named "contract_driver: driver".
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

SRC = Path(__file__).resolve().parents[1] / "src"
if str(SRC) not in sys.path:
    sys.path.insert(0, str(SRC))

NAMES = ["boom", "arm", "bucket"]
RATE_HZ = 500.0
DT = 1.0 / RATE_HZ
SUBSTEPS = 8
COUNTS_PER_RAD = 572.96
Q0_DEG = (16.4, -39.4, -67.0)  # the contract's start pose
FLOW_GAIN = np.array([1.4, 1.85, 4.7])  # rad/s at full spool (this machine's valves)
VALVE_TAU_S = 0.001  # first-order valve, ~160 Hz
STIFFNESS = np.array([1.0e5, 5.0e4, 1.2e4])  # oil column, N m/rad at the joint
AREA_CAP = np.array([2.827e-3, 2.376e-3, 1.963e-3])  # m^2
AREA_ROD = np.array([1.865e-3, 1.414e-3, 1.257e-3])
ARM_M = np.array([0.21, 0.19, 0.09])  # cylinder moment arm, m
BACK_PRESSURE_PA = 2.0e6
COMMAND_TIMEOUT_S = 0.05


def calibrated_config(cfg: Path) -> Path:
    """A copy of config/ at ``cfg`` calibrated to this driver's machine, as
    docs/driver_contract.md section 5 asks of a machine's integrator: the hardware interface's
    valve-robust loop (hardware_interface_realtime.yaml, applied with driver:=external) keeps
    its bandwidth k_h k_t with this machine's oil columns (k_t scaled by valve_sim's k_h over
    ours), and declares our oil stiffness. Returns ``cfg`` (made once)."""
    import re
    import shutil

    import yaml

    if cfg.exists():
        return cfg
    root = Path(__file__).resolve().parents[1]
    shutil.copytree(root / "config", cfg)
    hi = yaml.safe_load((root / "config" / "hardware_interface.yaml").read_text())
    k_h_sim = np.asarray(hi["/**"]["ros__parameters"]["oil_stiffness_nm_rad"], dtype=float)
    rt_file = cfg / "hardware_interface_realtime.yaml"
    rt = rt_file.read_text()
    m = re.search(r"torque_loop_gain_rad_s_per_nm: \[([^\]]+)\]", rt)
    if m is None:
        raise ValueError(f"no torque_loop_gain_rad_s_per_nm in {rt_file}")
    k_t = np.array([float(v) for v in m.group(1).split(",")])
    k_h = np.asarray(STIFFNESS, dtype=float)
    k_t_new = k_t * k_h_sim / k_h
    rt = rt.replace(m.group(0), "torque_loop_gain_rad_s_per_nm: ["
                    + ", ".join(f"{v:.4g}" for v in k_t_new) + "]")
    rt += "    oil_stiffness_nm_rad: [" + ", ".join(f"{v:.4g}" for v in k_h) + "]\n"
    rt_file.write_text(rt)
    return cfg


class Arm:
    """Link + cylinder state of the three joints; :meth:`step` integrates DT."""

    def __init__(self) -> None:
        from excavator_control.core.arm import ArmModel
        from excavator_control.core.fastdyn import arm_consts, rigid_body, solve3
        from excavator_control.core.model import load_model_params
        from excavator_control.core.paths import config_dir

        model, arm = load_model_params(config_dir() / "model.yaml")
        self.rigid = ArmModel(arm)
        # the same rigid-body terms in the project's compiled closed form (fastdyn, equal to
        # pinocchio's to rounding): the step costs ~1/10 of pinocchio + numpy's, so this
        # Python driver keeps 500 Hz on a loaded 2-core machine (its cost is a test artefact;
        # a real driver reads hardware)
        self._consts, self._inertia, self._g0 = arm_consts(arm)
        self._M = np.zeros((3, 3))
        self._bias = np.zeros(3)
        self._grav = np.zeros(3)
        self._qdd = np.zeros(3)
        self._rigid_body, self._solve3 = rigid_body, solve3
        self.act_inertia = np.asarray(model.actuator_inertia_kgm2, dtype=float)
        self.viscous = np.asarray(model.viscous_nm_s_rad, dtype=float) * model.friction_scale
        self.q = np.radians(Q0_DEG)
        self.qd = np.zeros(3)
        # the spring holds the arm up at rest: actuator angle = link + g / K
        self.qa = self.q + self.rigid.gravity(self.q) / STIFFNESS
        self.u = np.zeros(3)  # applied (physical) spool

    def torque(self) -> np.ndarray:
        return STIFFNESS * (self.qa - self.q)

    #: the valve: ("first", Hz, 0) or ("second", Hz, damping ratio); the command's delay, s
    valve: tuple[str, float, float] = ("first", 1.0 / (2 * math.pi * VALVE_TAU_S), 0.0)
    latency_s: float = 0.0

    def set_valve(self, spec: str, latency_ms: float) -> None:
        """``first:HZ`` or ``second:HZ:ZETA``; the spool command applied ``latency_ms`` late
        (whole steps of DT)."""
        parts = spec.split(":")
        if parts[0] == "first" and len(parts) == 2:
            self.valve = ("first", float(parts[1]), 0.0)
        elif parts[0] == "second" and len(parts) == 3:
            self.valve = ("second", float(parts[1]), float(parts[2]))
        else:
            raise SystemExit(f"contract_driver: --valve {spec!r}: first:HZ or second:HZ:ZETA")
        self.latency_s = latency_ms * 1e-3
        self._delay = [np.zeros(3) for _ in range(int(round(self.latency_s / DT)))]
        self.ud = np.zeros(3)  # second-order valve: spool velocity

    def step(self, spool_cmd: np.ndarray) -> None:
        rigid_body, solve3 = self._rigid_body, self._solve3
        h = DT / SUBSTEPS
        delay = getattr(self, "_delay", [])
        if delay:  # the command reaches the valve whole steps late
            delay.append(np.array(spool_cmd, dtype=float))
            spool_cmd = delay.pop(0)
        kind, hz, zeta = self.valve
        w = 2 * math.pi * hz
        a = 1.0 - math.exp(-h * w)
        M, bias, qdd = self._M, self._bias, self._qdd
        act = self.act_inertia
        for _ in range(SUBSTEPS):
            if kind == "first":
                self.u += a * (spool_cmd - self.u)
            else:  # semi-implicit: velocity first
                self.ud += h * (w * w * (spool_cmd - self.u) - 2 * zeta * w * self.ud)
                self.u += h * self.ud
            self.qa += FLOW_GAIN * np.clip(self.u, -1.0, 1.0) * h
            rigid_body(self.q, self.qd, self._consts, self._inertia, self._g0, M, bias,
                       self._grav, False)
            M[0, 0] += act[0]
            M[1, 1] += act[1]
            M[2, 2] += act[2]
            solve3(M, STIFFNESS * (self.qa - self.q) - bias - self.viscous * self.qd, qdd)
            self.qd += qdd * h
            self.q += self.qd * h

    def pressures(self) -> tuple[list[float], list[float]]:
        force = self.torque() / ARM_M
        p_a = np.where(force >= 0, (force + BACK_PRESSURE_PA * AREA_ROD) / AREA_CAP,
                       BACK_PRESSURE_PA)
        p_b = np.where(force >= 0, BACK_PRESSURE_PA,
                       (BACK_PRESSURE_PA * AREA_CAP - force) / AREA_ROD)
        return [float(x) for x in p_a], [float(x) for x in p_b]

    def counts(self) -> list[int]:
        return [int(round(x * COUNTS_PER_RAD)) for x in self.q]


def main() -> int:
    argv = sys.argv[1:]
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    own = argv[: argv.index("--ros-args")] if ros_args else argv
    ap = argparse.ArgumentParser()
    ap.add_argument("--lockstep", action="store_true")
    ap.add_argument("--valve", default="first:160", help="first:HZ or second:HZ:ZETA")
    ap.add_argument("--latency-ms", type=float, default=0.0,
                    help="the spool command reaches the valve this late (whole 2 ms steps)")
    a = ap.parse_args(own)

    import rclpy
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock

    from excavator_msgs.msg import SensorReading, ValveCommand

    # the contract's QoS (section 1), spelled out here
    sensor_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                            reliability=ReliabilityPolicy.BEST_EFFORT,
                            durability=DurabilityPolicy.VOLATILE)
    command_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
    status_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)

    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(flag=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    rclpy.init(args=["contract_driver", *ros_args],
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("contract_driver")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    arm = Arm()
    arm.set_valve(a.valve, a.latency_ms)
    state = {"spool": np.zeros(3), "t_cmd": None, "stamp": None, "accepted": 0, "rejected": 0,
             "reason": "", "timeouts": 0, "answers": 0}

    def on_command(msg: ValveCommand) -> None:
        names, spool = list(msg.joint_names), list(msg.spool)
        reason = ""
        if len(names) != len(spool):
            reason = "len(spool) != len(joint_names)"
        elif sorted(names) != sorted(NAMES):
            reason = f"joint names {names} are not each of {NAMES} once"
        elif not all(math.isfinite(x) for x in spool):
            reason = "non-finite spool"
        if reason:
            state["rejected"] += 1
            state["reason"] = reason
            return
        u = np.array([spool[names.index(n)] for n in NAMES])
        state["spool"] = np.clip(u, -1.0, 1.0)
        state["t_cmd"] = time.monotonic()
        state["stamp"] = (msg.sensor_stamp.sec, msg.sensor_stamp.nanosec)
        state["accepted"] += 1

    node.create_subscription(ValveCommand, "/valve/command", on_command, command_qos)
    pub = node.create_publisher(SensorReading, "/valve/sensors", sensor_qos)
    clock_pub = node.create_publisher(Clock, "/clock", sensor_qos) if a.lockstep else None
    diag_pub = node.create_publisher(DiagnosticArray, "/diagnostics", status_qos)

    def spool_in_force() -> np.ndarray:
        t = state["t_cmd"]
        if t is None or time.monotonic() - t > COMMAND_TIMEOUT_S:
            return np.zeros(3)
        return state["spool"]

    def publish(seq: int, stamp: Time) -> None:
        if clock_pub is not None:
            clock_pub.publish(Clock(clock=stamp))
        m = SensorReading()
        m.header.stamp = stamp
        m.sequence = seq
        m.joint_names = NAMES
        m.encoder_counts = arm.counts()
        m.pressure_a_pa, m.pressure_b_pa = arm.pressures()
        pub.publish(m)

    def diagnostics(next_diag: float) -> float:
        now = time.monotonic()
        if now < next_diag:
            return next_diag
        s = DiagnosticStatus(name="contract_driver: driver", hardware_id="contract_driver",
                             level=DiagnosticStatus.OK, message="ok")
        s.values = [KeyValue(key=k, value=str(state[k]))
                    for k in ("accepted", "rejected", "reason", "timeouts")]
        d = DiagnosticArray(status=[s])
        d.header.stamp = node.get_clock().now().to_msg()
        diag_pub.publish(d)
        return now + 1.0

    k = 0
    next_diag = 0.0
    try:
        if a.lockstep:
            t_ns = 1_000_000_000  # t_0 = 1.0 s
            answered_once = False
            while not stop["flag"]:
                stamp = Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
                want = (stamp.sec, stamp.nanosec)
                publish(k, stamp)
                sent = time.monotonic()
                first = time.monotonic()
                while not stop["flag"] and state["stamp"] != want:
                    ex.spin_once(timeout_sec=0.005)
                    next_diag = diagnostics(next_diag)
                    now = time.monotonic()
                    if answered_once and now - first > 1.0:
                        break
                    if now - sent > 0.1:
                        publish(k, stamp)  # re-send: same stamp, same sequence
                        sent = now
                if stop["flag"]:
                    break
                if state["stamp"] == want:
                    answered_once = True
                    state["answers"] += 1
                    arm.step(state["spool"])
                else:
                    state["timeouts"] += 1
                    arm.step(np.zeros(3))
                k += 1
                t_ns += int(round(DT * 1e9))
        else:
            deadline = time.monotonic()
            while not stop["flag"]:
                deadline += DT
                while (left := deadline - time.monotonic()) > 0:
                    ex.spin_once(timeout_sec=left)
                arm.step(spool_in_force())
                publish(k, node.get_clock().now().to_msg())
                k += 1
                next_diag = diagnostics(next_diag)
    finally:
        arm.u[:] = 0.0  # neutral on shutdown
        ex.shutdown(timeout_sec=0.5)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
