"""Moved to :mod:`excavator_control.node_kit.qos` (the driver authors' kit); re-exported here
so that imports of ``excavator_control.nodes.qos`` keep working."""

from excavator_control.node_kit.qos import (  # noqa: F401
    COMMAND,
    LATCHED,
    SENSOR,
    STATUS,
    qos_from_bag_dict,
    qos_to_bag_dict,
)

__all__ = [
    "SENSOR",
    "COMMAND",
    "LATCHED",
    "STATUS",
    "qos_to_bag_dict",
    "qos_from_bag_dict",
]
