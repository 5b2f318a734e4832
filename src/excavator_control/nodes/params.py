"""Moved to :mod:`excavator_control.node_kit.params` (the driver authors' kit); re-exported here
so that imports of ``excavator_control.nodes.params`` keep working."""

from excavator_control.node_kit.params import (  # noqa: F401
    SIBLING_PARAMETERS,
    ParameterError,
    check_params_files,
    declare_dataclass,
    field_names,
    flat_value,
    params_files_from_args,
    plain_value,
    reject_unknown_parameters,
    watch_parameters,
)

__all__ = [
    "ParameterError",
    "field_names",
    "flat_value",
    "plain_value",
    "params_files_from_args",
    "check_params_files",
    "declare_dataclass",
    "SIBLING_PARAMETERS",
    "reject_unknown_parameters",
    "watch_parameters",
]
