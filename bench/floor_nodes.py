#!/usr/bin/env python3
"""The DDS floor of the graph: its topology and message types with no work in the callbacks.

Three roles, each one process, on the same topics, types and QoS as the real nodes:

- ``sim`` (valve_sim's place): a thread sleeping to absolute 2 ms deadlines publishes a
  ``SensorReading`` (3 joints, counts and pressures) at ``--rate``; ``/valve/command`` is
  received and its answer latency (receive time - ``sensor_stamp``) kept; every second the
  latencies of the last second go out on ``/floor/report`` (as a ``DiagnosticArray``);
- ``hi`` (hardware_interface's place): each ``SensorReading`` is answered at once by a
  ``ValveCommand`` (``sensor_stamp`` = the reading's stamp) and a ``JointState``;
  ``/joint_torque_command`` is received and dropped;
- ``ctrl`` (osc_controller's place): on the first ``JointState`` at or after each control due
  time (``--ctrl-rate``, the real controller's sensor-synchronised cycle) a
  ``JointTorqueCommand`` with ``state_stamp`` = the joint state's stamp goes out.

``--lockstep``: the lockstep protocol instead (valve_sim ``time_mode: lockstep``): ``sim``
publishes reading k (stamp k x 2 ms, sim time) and the next one only when the ValveCommand
answering it (``sensor_stamp``) has arrived; ``hi`` sends the JointState, waits for the
JointTorqueCommand answering it, then the ValveCommand; ``ctrl`` answers every JointState. Its
``/floor/report`` carries the steps per wall second (``bench/bench_lockstep.py``).

``bench/bench_graph.py`` starts them (and the real graph) in the same invocation so that its
figures are ratios to this floor. Run alone: ``python bench/floor_nodes.py sim`` etc.
``--executor single|events`` picks rclpy's executor, as ``EXCAVATOR_EXECUTOR`` does for the
nodes; ``--wire raw`` (real-time roles) takes and sends the messages as CDR bytes with the
nodes' own ``node_kit/wire.py`` (their default; ``typed``, the default here, is rclpy's message
objects, as ``EXCAVATOR_WIRE=typed`` makes the nodes do).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState

from excavator_control.nodes.qos import COMMAND, SENSOR, STATUS
from excavator_msgs.msg import JointTorqueCommand, SensorReading, ValveCommand

NAMES = ["boom", "arm", "bucket"]


def _ns(t: TimeMsg) -> int:
    return t.sec * 1_000_000_000 + t.nanosec


def _msg(ns: int) -> TimeMsg:
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _fill_reading(msg: SensorReading, t_ns: int, seq: int) -> None:
    """A plausible reading stamped ``t_ns`` (the floor's content: fixed, counts dithered)."""
    msg.header.stamp = _msg(t_ns)
    msg.sequence = seq
    msg.encoder_counts = [100 + seq % 3, -300, -480]
    msg.pressure_a_pa = [5.0e6, 3.0e6, 1.0e6]
    msg.pressure_b_pa = [1.0e5, 1.0e5, 1.0e5]


def role_sim(node, args, stop: threading.Event) -> None:
    pub = node.create_publisher(SensorReading, "/valve/sensors", SENSOR)
    rep = node.create_publisher(DiagnosticArray, "/floor/report", STATUS)
    lat: list[int] = []
    lock = threading.Lock()
    raw = args.wire == "raw"
    if raw:
        from excavator_control.node_kit.wire import Decoder, Encoder

        dec = Decoder(ValveCommand, ["sensor_stamp.sec", "sensor_stamp.nanosec"])
        enc = Encoder(SensorReading, SensorReading(
            joint_names=NAMES, encoder_counts=[0] * 3, pressure_a_pa=[0.0] * 3,
            pressure_b_pa=[0.0] * 3), ["header.stamp.sec", "header.stamp.nanosec", "sequence",
                                      "encoder_counts", "pressure_a_pa", "pressure_b_pa"])

        def sensor_stamp(m: bytes) -> int:
            sec, nsec = dec.decode(m)
            return sec * 1_000_000_000 + nsec

        def reading(t: int, seq: int):
            sec, nsec = divmod(t, 1_000_000_000)
            return enc.encode(sec, nsec, seq, [100 + seq % 3, -300, -480],
                              [5.0e6, 3.0e6, 1.0e6], [1.0e5, 1.0e5, 1.0e5])
    else:
        msg = SensorReading()
        msg.joint_names = NAMES

        def sensor_stamp(m: ValveCommand) -> int:
            return _ns(m.sensor_stamp)

        def reading(t: int, seq: int):
            _fill_reading(msg, t, seq)
            return msg

    def on_cmd(m) -> None:
        now = time.clock_gettime_ns(time.CLOCK_REALTIME)
        with lock:
            lat.append(now - sensor_stamp(m))

    node.create_subscription(ValveCommand, "/valve/command", on_cmd, COMMAND, raw=raw)

    def loop() -> None:
        dt = int(1e9 / args.rate)
        t = time.clock_gettime_ns(time.CLOCK_REALTIME)
        seq = 0
        next_report = t + 1_000_000_000
        while not stop.is_set():
            t += dt
            delay = (t + 100_000 - time.clock_gettime_ns(time.CLOCK_REALTIME)) * 1e-9
            if delay > 0 and stop.wait(delay):
                break
            pub.publish(reading(t, seq))
            seq += 1
            if t >= next_report:
                next_report += 1_000_000_000
                with lock:
                    vals, lat[:] = list(lat), []
                st = DiagnosticStatus(name="floor: sim", message="answer latency ns")
                st.values = [KeyValue(key="answer_latency_ns", value=",".join(map(str, vals)))]
                arr = DiagnosticArray(status=[st])
                arr.header.stamp = _msg(t)
                rep.publish(arr)

    threading.Thread(target=loop, daemon=True).start()


def role_sim_lockstep(node, args, stop: threading.Event) -> None:
    pub = node.create_publisher(SensorReading, "/valve/sensors", SENSOR)
    rep = node.create_publisher(DiagnosticArray, "/floor/report", STATUS)
    answered = threading.Event()
    want = [0]

    def on_cmd(m: ValveCommand) -> None:
        if _ns(m.sensor_stamp) == want[0]:
            answered.set()

    node.create_subscription(ValveCommand, "/valve/command", on_cmd, COMMAND)

    def loop() -> None:
        dt = int(1e9 / args.rate)
        msg = SensorReading()
        msg.joint_names = NAMES
        seq, t = 0, dt
        w_rep, n_rep = time.monotonic(), 0
        while not stop.is_set():
            want[0] = t
            answered.clear()
            _fill_reading(msg, t, seq)
            pub.publish(msg)
            while not answered.wait(0.5):  # a peer not up yet: send the reading again
                if stop.is_set():
                    return
                pub.publish(msg)
            seq += 1
            n_rep += 1
            t += dt
            w = time.monotonic()
            if w - w_rep >= 1.0:
                st = DiagnosticStatus(name="floor: sim", message="lockstep steps")
                st.values = [KeyValue(key="steps", value=str(n_rep)),
                             KeyValue(key="wall_s", value=f"{w - w_rep:.6f}"),
                             KeyValue(key="step_s", value=f"{dt * 1e-9:.6f}")]
                arr = DiagnosticArray(status=[st])
                arr.header.stamp = _msg(time.time_ns())
                rep.publish(arr)
                w_rep, n_rep = w, 0

    threading.Thread(target=loop, daemon=True).start()


def role_hi_lockstep(node, args, stop: threading.Event) -> None:
    pub_cmd = node.create_publisher(ValveCommand, "/valve/command", COMMAND)
    pub_js = node.create_publisher(JointState, "/joint_states", SENSOR)
    cmd = ValveCommand()
    cmd.joint_names = NAMES
    cmd.spool = [0.0, 0.0, 0.0]
    js = JointState()
    js.name = NAMES
    pending = [None]

    def on_reading(m: SensorReading) -> None:
        pending[0] = m.header.stamp
        js.header.stamp = m.header.stamp
        js.position = [0.1, -0.9, -1.4]
        js.velocity = [0.0, 0.0, 0.0]
        js.effort = [1.0e3, 5.0e2, 1.0e2]
        pub_js.publish(js)

    def on_torque(m: JointTorqueCommand) -> None:
        if pending[0] is None or _ns(m.state_stamp) != _ns(pending[0]):
            return
        cmd.header.stamp = pending[0]
        cmd.sensor_stamp = pending[0]
        pending[0] = None
        pub_cmd.publish(cmd)

    node.create_subscription(SensorReading, "/valve/sensors", on_reading, SENSOR)
    node.create_subscription(JointTorqueCommand, "/joint_torque_command", on_torque, COMMAND)


def role_ctrl_lockstep(node, args, stop: threading.Event) -> None:
    pub = node.create_publisher(JointTorqueCommand, "/joint_torque_command", COMMAND)
    out = JointTorqueCommand()
    out.joint_names = NAMES
    out.effort = [1.0e3, 5.0e2, 1.0e2]

    def on_js(m: JointState) -> None:
        out.header.stamp = m.header.stamp
        out.state_stamp = m.header.stamp
        pub.publish(out)

    node.create_subscription(JointState, "/joint_states", on_js, SENSOR)


def role_hi(node, args, stop: threading.Event) -> None:
    pub_cmd = node.create_publisher(ValveCommand, "/valve/command", COMMAND)
    pub_js = node.create_publisher(JointState, "/joint_states", SENSOR)
    cmd = ValveCommand()
    cmd.joint_names = NAMES
    js = JointState()
    js.name = NAMES

    def on_reading(m: SensorReading) -> None:
        cmd.header.stamp = _msg(time.time_ns())
        cmd.sensor_stamp = m.header.stamp
        cmd.spool = [0.0, 0.0, 0.0]
        pub_cmd.publish(cmd)
        js.header.stamp = m.header.stamp
        js.position = [0.1, -0.9, -1.4]
        js.velocity = [0.0, 0.0, 0.0]
        js.effort = [1.0e3, 5.0e2, 1.0e2]
        pub_js.publish(js)

    node.create_subscription(SensorReading, "/valve/sensors", on_reading, SENSOR)
    node.create_subscription(JointTorqueCommand, "/joint_torque_command", lambda m: None, COMMAND)


def role_ctrl(node, args, stop: threading.Event) -> None:
    pub = node.create_publisher(JointTorqueCommand, "/joint_torque_command", COMMAND)
    period = int(1e9 / args.ctrl_rate)
    due = [0]
    out = JointTorqueCommand()
    out.joint_names = NAMES

    def on_js(m: JointState) -> None:
        t = _ns(m.header.stamp)
        if t + 1000 < due[0]:
            return
        due[0] = max(due[0] + period, t - period // 2)
        out.header.stamp = _msg(time.time_ns())
        out.state_stamp = m.header.stamp
        out.effort = [1.0e3, 5.0e2, 1.0e2]
        pub.publish(out)

    node.create_subscription(JointState, "/joint_states", on_js, SENSOR)


def role_hi_raw(node, args, stop: threading.Event) -> None:
    from excavator_control.node_kit.wire import Decoder, Encoder

    pub_cmd = node.create_publisher(ValveCommand, "/valve/command", COMMAND)
    pub_js = node.create_publisher(JointState, "/joint_states", SENSOR)
    dec = Decoder(SensorReading, ["header.stamp.sec", "header.stamp.nanosec"])
    cmd = Encoder(ValveCommand, ValveCommand(joint_names=NAMES, spool=[0.0] * 3),
                  ["header.stamp.sec", "header.stamp.nanosec", "sensor_stamp.sec",
                   "sensor_stamp.nanosec", "spool"])
    js = Encoder(JointState, JointState(name=NAMES, position=[0.0] * 3, velocity=[0.0] * 3,
                                        effort=[0.0] * 3),
                 ["header.stamp.sec", "header.stamp.nanosec", "position", "velocity", "effort"])
    torque = Decoder(JointTorqueCommand, ["state_stamp.sec", "state_stamp.nanosec"])

    def on_reading(raw: bytes) -> None:
        sec, nsec = dec.decode(raw)
        now_s, now_ns = divmod(time.time_ns(), 1_000_000_000)
        pub_cmd.publish(cmd.encode(now_s, now_ns, sec, nsec, [0.0, 0.0, 0.0]))
        pub_js.publish(js.encode(sec, nsec, [0.1, -0.9, -1.4], [0.0, 0.0, 0.0],
                                 [1.0e3, 5.0e2, 1.0e2]))

    node.create_subscription(SensorReading, "/valve/sensors", on_reading, SENSOR, raw=True)
    node.create_subscription(JointTorqueCommand, "/joint_torque_command", torque.decode,
                             COMMAND, raw=True)


def role_ctrl_raw(node, args, stop: threading.Event) -> None:
    from excavator_control.node_kit.wire import Decoder, Encoder

    pub = node.create_publisher(JointTorqueCommand, "/joint_torque_command", COMMAND)
    period = int(1e9 / args.ctrl_rate)
    due = [0]
    dec = Decoder(JointState, ["header.stamp.sec", "header.stamp.nanosec"])
    out = Encoder(JointTorqueCommand, JointTorqueCommand(joint_names=NAMES, effort=[0.0] * 3),
                  ["header.stamp.sec", "header.stamp.nanosec", "state_stamp.sec",
                   "state_stamp.nanosec", "effort"])

    def on_js(raw: bytes) -> None:
        sec, nsec = dec.decode(raw)
        t = sec * 1_000_000_000 + nsec
        if t + 1000 < due[0]:
            return
        due[0] = max(due[0] + period, t - period // 2)
        now_s, now_ns = divmod(time.time_ns(), 1_000_000_000)
        pub.publish(out.encode(now_s, now_ns, sec, nsec, [1.0e3, 5.0e2, 1.0e2]))

    node.create_subscription(JointState, "/joint_states", on_js, SENSOR, raw=True)


ROLES = {"sim": role_sim, "hi": role_hi, "ctrl": role_ctrl}
RAW_ROLES = {"sim": role_sim, "hi": role_hi_raw, "ctrl": role_ctrl_raw}
LOCKSTEP_ROLES = {"sim": role_sim_lockstep, "hi": role_hi_lockstep, "ctrl": role_ctrl_lockstep}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("role", choices=sorted(ROLES))
    ap.add_argument("--rate", type=float, default=500.0, help="sensor rate, Hz")
    ap.add_argument("--ctrl-rate", type=float, default=200.0, help="controller rate, Hz")
    ap.add_argument("--executor", choices=("single", "events"), default="events")
    ap.add_argument("--lockstep", action="store_true", help="the lockstep protocol")
    ap.add_argument("--wire", choices=("typed", "raw"), default="typed",
                    help="rclpy's message objects or CDR bytes (node_kit/wire.py); real time")
    args, rest = ap.parse_known_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=rest, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"floor_{args.role}")
    roles = LOCKSTEP_ROLES if args.lockstep else RAW_ROLES if args.wire == "raw" else ROLES
    roles[args.role](node, args, stop)
    if args.executor == "events":
        from rclpy.experimental import EventsExecutor

        ex = EventsExecutor()
    else:
        from rclpy.executors import SingleThreadedExecutor

        ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.1)
    finally:
        stop.set()
        ex.shutdown(timeout_sec=0.1)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
