"""ROS parameters <-> frozen parameter dataclasses.

Each component's parameters are a frozen dataclass (SI units in field names, validated in
``__post_init__``; DESIGN.md §7). :func:`declare_dataclass` declares one ROS parameter per field
(default = the field's default) and reads the values back into a new instance of the dataclass.

ROS parameters are flat: a field may be

- a scalar: ``float``, ``int``, ``bool``, ``str``;
- a tuple of scalars: ``tuple[float, ...]`` (any length) or ``tuple[float, float, float]``
  (fixed length), same for ``int``/``bool``/``str``;
- ``Optional[...]`` of those (an unset parameter gives the dataclass default).

Conversions are strict but forgiving where a params file is ambiguous: an integer is accepted for
a ``float`` (``-p rate:=500``, ``[1, 2, 3]``), nothing else is converted (``"1.0"`` is not a
number, ``1`` is not a ``bool``). Every error is a :class:`ParameterError` whose message names
the node and the parameter, e.g.::

    hardware_interface: parameter 'encoder_sign': expected a list of 3 integers, got [1, 1]
    valve_sim: parameter 'sensor_rate_hz': must be > 0 (got -1.0)

A ``ValueError`` raised by the dataclass's own validation is re-raised the same way; the
parameter named is the field its message starts with when there is one.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

__all__ = [
    "ParameterError",
    "declare_dataclass",
    "field_names",
    "flat_value",
    "reject_unknown_parameters",
]

T = TypeVar("T")

_SCALARS = (float, int, bool, str)
_SCALAR_NAMES = {float: "number", int: "integer", bool: "boolean (true/false)", str: "string"}
_PLURAL = {float: "numbers", int: "integers", bool: "booleans", str: "strings"}


class ParameterError(ValueError):
    """A ROS parameter of a node has a wrong type, shape or value.

    Attributes:
        node: the node's name.
        parameter: the parameter's name (``None`` when the error is not about one parameter).
    """

    def __init__(self, node: str, parameter: str | None, message: str) -> None:
        self.node = node
        self.parameter = parameter
        where = f"{node}: parameter '{parameter}'" if parameter else f"{node}: parameters"
        super().__init__(f"{where}: {message}")


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(args) < len(typing.get_args(tp)):
            return args[0], True
    return tp, False


def _shape(tp: Any) -> tuple[type, int | None, bool]:
    """(element type, fixed length or None, is_array) of a supported field type."""
    if tp in _SCALARS:
        return tp, None, False
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis and args[0] in _SCALARS:
            return args[0], None, True
        if args and all(a == args[0] for a in args) and args[0] in _SCALARS:
            return args[0], len(args), True
    raise TypeError(f"unsupported parameter field type {tp!r} (use scalars or tuples of scalars)")


def field_names(cls: type) -> list[str]:
    """Names of the init fields of dataclass ``cls`` (= its ROS parameter names)."""
    return [f.name for f in dataclasses.fields(cls) if f.init]


def flat_value(value: Any) -> Any:
    """A dataclass field value as a ROS parameter value (tuples -> lists; ``None`` stays)."""
    if isinstance(value, tuple):
        return list(value)
    return value


def _convert_scalar(elem: type, v: Any) -> Any:
    if elem is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TypeError
        f = float(v)
        if not math.isfinite(f):
            raise OverflowError
        return f
    if elem is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise TypeError
        return int(v)
    if elem is bool:
        if not isinstance(v, bool):
            raise TypeError
        return v
    if not isinstance(v, str):
        raise TypeError
    return v


def _describe(elem: type, length: int | None, is_array: bool) -> str:
    if not is_array:
        return f"a {_SCALAR_NAMES[elem]}"
    n = f"{length} " if length is not None else ""
    return f"a list of {n}{_PLURAL[elem]}"


def _convert(node: str, name: str, tp: Any, value: Any) -> Any:
    elem, length, is_array = _shape(tp)
    want = _describe(elem, length, is_array)
    try:
        if not is_array:
            if isinstance(value, (list, tuple)):
                raise TypeError
            return _convert_scalar(elem, value)
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise TypeError
        out = tuple(_convert_scalar(elem, v) for v in value)
    except OverflowError:
        raise ParameterError(node, name, f"must be finite, got {value!r}") from None
    except TypeError:
        raise ParameterError(node, name, f"expected {want}, got {value!r}") from None
    if length is not None and len(out) != length:
        raise ParameterError(node, name, f"expected {want}, got {len(out)} values {list(out)}")
    return out


def declare_dataclass(
    node: Node,
    cls: type[T],
    *,
    prefix: str = "",
    descriptions: dict[str, str] | None = None,
) -> T:
    """Declare one ROS parameter per init field of frozen dataclass ``cls`` and build it.

    Args:
        node: the node to declare the parameters on.
        cls: a dataclass whose fields are scalars or tuples of scalars (see module docstring).
            Every field needs a default (it is the parameter's default).
        prefix: prepended to each parameter name (``"hw."`` -> ``hw.watchdog_timeout_s``).
        descriptions: optional per-field descriptions shown by ``ros2 param describe``.

    Returns:
        ``cls(**values)``.

    Raises:
        ParameterError: a value has the wrong type or shape, or fails the dataclass's
            validation; the message names the node and the parameter.
    """
    node_name = node.get_name()
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    descriptions = descriptions or {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        pname = prefix + f.name
        tp, optional = _unwrap_optional(hints[f.name])
        _shape(tp)  # unsupported types fail here, at declaration, with the field named
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: a parameter field needs a default")
        # dynamic typing: we check types ourselves (an int for a float, clear messages);
        # an empty list or None default is declared unset (rclpy cannot type an empty list).
        descriptor = ParameterDescriptor(
            name=pname,
            dynamic_typing=True,
            description=descriptions.get(f.name, ""),
        )
        ros_default = flat_value(default)
        if ros_default is None or ros_default == []:
            ros_default = None
        try:
            param = node.declare_parameter(pname, ros_default, descriptor)
        except Exception as exc:  # rclpy raises several exception types for bad overrides
            raise ParameterError(node_name, pname, f"cannot declare: {exc}") from exc
        value = param.value
        if value is None:
            values[f.name] = default
            continue
        if optional and value == "":
            values[f.name] = None
            continue
        values[f.name] = _convert(node_name, pname, tp, value)
    try:
        return cls(**values)
    except ParameterError:
        raise
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        first = msg.split(":", 1)[0].strip().split(" ")[0]
        name = prefix + first if first in values else None
        if name is not None and msg.startswith(first + ":"):
            msg = msg[len(first) + 1:].strip()  # the parameter is named once, in front
        raise ParameterError(node_name, name, msg) from exc


#: Parameters that a node in the same process declares (several nodes in one process share
#: its global ``--params-file`` / ``-p`` arguments): not unknown to a sibling. Set by the
#: runner of a multi-node process (e.g. ``driver_side``) before the nodes are built.
SIBLING_PARAMETERS: set[str] = set()


def reject_unknown_parameters(
    node: Node, *, allowed_prefixes: tuple[str, ...] = ("qos_overrides.",)
) -> None:
    """Raise :class:`ParameterError` for a parameter given to the node (``--params-file``,
    ``-p``) that it never declared: a typo such as ``watchdog_timout_s`` would otherwise be
    ignored silently and the default used. Call after every ``declare_*``. Parameters of
    :data:`SIBLING_PARAMETERS` (declared by another node of the same process) pass.
    """
    overrides = getattr(node, "_parameter_overrides", None) or {}
    declared = set(node._parameters) if hasattr(node, "_parameters") else set()
    declared |= SIBLING_PARAMETERS
    unknown = sorted(
        n for n in overrides if n not in declared and not n.startswith(allowed_prefixes)
    )
    if unknown:
        known = sorted(n for n in declared if not n.startswith(allowed_prefixes))
        raise ParameterError(
            node.get_name(), unknown[0],
            f"unknown parameter (typo?); this node's parameters are: {', '.join(known)}",
        )
