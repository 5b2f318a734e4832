"""Moved to :mod:`excavator_control.node_kit.realtime` (the driver authors' kit); re-exported here
so that imports of ``excavator_control.nodes.realtime`` keep working."""

from excavator_control.node_kit.realtime import (  # noqa: F401
    EXECUTORS,
    RealtimeParams,
    apply_realtime,
    executor_name,
    make_executor,
)

__all__ = [
    "EXECUTORS",
    "RealtimeParams",
    "apply_realtime",
    "executor_name",
    "make_executor",
]
