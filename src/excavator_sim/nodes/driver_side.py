"""driver_side: valve_sim and hardware_interface in one process and one executor.

``driver_side --ros-args --params-file config/valve_sim.yaml --params-file
config/hardware_interface.yaml [-p time_mode:=lockstep -p lockstep:=true]``

A deployment choice beside the two separate processes (docs/deployment.md): the driver and
the inner torque loop share one executor thread, so a reading reaches the inner loop without
a process wake-up (Fast DDS delivers within a process without the network stack). Topics,
types, QoS and the driver contract are exactly those of the two nodes; the controller, the
recorder and every tool see no difference. Both nodes take their parameters from the same
``--params-file`` arguments (each declares its own and tolerates the other's); the first
node's real-time parameters (``executor``, ``thread_priority``, ...) apply to the process.
On the way out, the hardware interface publishes neutral first, then the driver stops.
"""

from __future__ import annotations

# ruff: noqa: E402  (the stop-signal handlers go in before the heavy imports)
from excavator_control.node_kit.common import early_stop_handlers

early_stop_handlers("driver_side")

import sys

from excavator_control.core.hardware import HardwareParams
from excavator_control.core.safety import SafetyParams
from excavator_control.node_kit.common import run_nodes
from excavator_control.node_kit.realtime import RealtimeParams
from excavator_control.nodes import params as _params
from excavator_control.nodes.hardware_interface import HardwareInterface, HardwareInterfaceParams
from excavator_sim.nodes.valve_sim import ValveSim, ValveSimParams

__all__ = ["main"]


def main(args: list[str] | None = None) -> int:
    """Console script ``driver_side``."""
    for cls in (ValveSimParams, HardwareParams, HardwareInterfaceParams, SafetyParams,
                RealtimeParams):
        _params.SIBLING_PARAMETERS.update(_params.field_names(cls))
    return run_nodes([ValveSim, HardwareInterface], args, name="driver_side")


if __name__ == "__main__":
    sys.exit(main())
