"""Moved to :mod:`excavator_control.node_kit.common` (the driver authors' kit); re-exported here
so that imports of ``excavator_control.nodes.common`` keep working."""

from excavator_control.node_kit.common import (  # noqa: F401
    ERROR,
    OK,
    SPIN_TIMEOUT_S,
    STALE,
    WARN,
    RateMeter,
    StatsWindow,
    ThrottledLog,
    diagnostic_array,
    diagnostic_status,
    early_stop_handlers,
    level_int,
    ns_to_time,
    run_node,
    run_nodes,
    time_to_ns,
    time_to_s,
)

__all__ = [
    "RateMeter",
    "StatsWindow",
    "ThrottledLog",
    "OK",
    "WARN",
    "ERROR",
    "STALE",
    "SPIN_TIMEOUT_S",
    "time_to_ns",
    "time_to_s",
    "ns_to_time",
    "diagnostic_status",
    "diagnostic_array",
    "level_int",
    "early_stop_handlers",
    "run_node",
    "run_nodes",
]
