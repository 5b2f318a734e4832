"""A deliberately broken valve driver for tests/test_conformance.py.

``python tests/broken_valve_driver.py [--ros-args ...]``: valve_sim, except that it ignores the
command timeout: it keeps the last valid spool command forever when commands stop (the most
dangerous driver bug the contract guards against). Everything else is valve_sim's.
"""

from __future__ import annotations

import sys

import numpy as np

from excavator_control.nodes.common import run_node
from excavator_sim.nodes.valve_sim import SimDriver, ValveSim


class HoldLastCommandDriver(SimDriver):
    """Keeps the last valid command in force, however old (violates the contract)."""

    def commanded_spool(self, t: float) -> np.ndarray:
        return self.u


class BrokenValveSim(ValveSim):
    def make_driver(self, plant, joint_names, timeout_s):  # type: ignore[no-untyped-def]
        self.get_logger().warning("BROKEN DRIVER: ignores the command timeout (test only)")
        return HoldLastCommandDriver(plant, joint_names, timeout_s)


def main(args: list[str] | None = None) -> int:
    return run_node(BrokenValveSim, args, name="broken_valve_driver")


if __name__ == "__main__":
    sys.exit(main())
