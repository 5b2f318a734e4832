"""The hardware_interface node's own parameters (besides the core's HardwareParams, SafetyParams).

``config/hardware_interface.yaml`` holds them with the others; ``excavator_control.nodes.
hardware_interface`` declares them (and re-exports this class).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["HardwareInterfaceParams"]


@dataclass(frozen=True)
class HardwareInterfaceParams:
    """Node-level parameters of ``hardware_interface`` (besides :class:`HardwareParams`).

    Attributes:
        lockstep: answer each reading only once the controller has answered its joint state
            (use with valve_sim ``time_mode: lockstep`` and ``use_sim_time: true``).
        lockstep_wait_s: lockstep: wall time to wait for the controller's answer, s.
        lockstep_controller_wait_s: lockstep, at start-up: while no node has published torque
            commands yet, hold the first reading (the simulator waits with it) up to this much
            wall time for a controller, s; then, or once one has been seen, readings are
            answered at once while none publishes. 0 = answer at once from the start.
        lockstep_sensor_timeout_s: lockstep: no reading for this much wall time = sensor
            timeout (sim time stops with the sim, so ``sensor_timeout_s`` cannot see it), s.
        check_rate_hz: rate of the watchdog / sensor-timeout check (wall clock), Hz; also the
            rate of the neutral ValveCommands sent while the sensors are stale. In real time
            while readings arrive the check runs every ``sensor_timeout_s`` instead (the
            reading path runs the watchdog on every reading).
        diagnostics_rate_hz: ``/diagnostics`` rate (wall clock), Hz.
    """

    lockstep: bool = False
    lockstep_wait_s: float = 0.5
    lockstep_controller_wait_s: float = 10.0
    lockstep_sensor_timeout_s: float = 2.0
    check_rate_hz: float = 100.0
    diagnostics_rate_hz: float = 2.0

    def __post_init__(self) -> None:
        for name in ("lockstep_wait_s", "check_rate_hz", "diagnostics_rate_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if not self.lockstep_controller_wait_s >= 0:
            raise ValueError("lockstep_controller_wait_s: must be >= 0, got "
                             f"{self.lockstep_controller_wait_s}")
        if not self.lockstep_sensor_timeout_s > self.lockstep_wait_s:
            raise ValueError(
                f"lockstep_sensor_timeout_s: must be > lockstep_wait_s = {self.lockstep_wait_s}, "
                f"got {self.lockstep_sensor_timeout_s}"
            )
