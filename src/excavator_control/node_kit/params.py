"""ROS parameters <-> frozen parameter dataclasses (the ROS side of ``core.config``).

Each component's parameters are a frozen dataclass (SI units in field names, validated in
``__post_init__``; README 'Configuration files'). :func:`declare_dataclass` declares one ROS
parameter per field (default = the field's default), maps the rclpy values to plain Python
values and builds the dataclass with THE converter of ``core.config`` (``convert_value``, then
the dataclass's own validation): the same rules as every YAML file of the project.

Rules (``core.config`` module docstring has the full list):

- fields may be scalars (``float``, ``int``, ``bool``, ``str``), tuples of scalars (any or a
  fixed length) or ``Optional[...]`` of those (``""`` = ``None``);
- an integer is accepted for a ``float``; nothing else is converted (``"1.0"`` is not a number,
  ``1`` is not a ``bool``); non-finite and absurd (``|x| > 1e12``) values are refused;
- the node's ``--params-file`` files are re-read strictly (``core.params_file.load_params_files``):
  duplicate keys, a wrong root (no ``/**`` or node section), an empty or truncated file and
  **missing keys** stop the node: the files must together set every parameter (``-p`` overrides
  on top); without any ``--params-file`` the node runs on the dataclass defaults;
- unknown parameters stop the node (:func:`reject_unknown_parameters`).

Every error is a :class:`ParameterError` (an ``ExcavatorError``) whose message names the node,
the parameter and, when the value came from a params file, the file::

    hardware_interface: parameter 'encoder_sign': expected a list of 3 integers, got 2 values [1, 1]
    valve_sim: parameter 'sensor_rate_hz' (config/valve_sim.yaml): must be > 0 (got -1.0)

Run-time changes (``ros2 param set``): every parameter declared by :func:`declare_dataclass` is
refused read-only, with a reason, unless the node makes it live (never "successful" and
ignored; no opt-in needed). A node with live parameters calls :func:`watch_parameters` once in
its constructor: each change is then validated through the same dataclass (the new instance is
built with the changed values, so ``__post_init__`` rejects nonsense) before it is applied.
"""

from __future__ import annotations

import dataclasses
import re
import sys
import types
import typing
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from excavator_control.core.config import (
    convert_value,
    describe_type,
    from_mapping,
    read_regular_file,
    validation_key,
)
from excavator_control.core.errors import ConfigError
from excavator_control.core.params_file import load_params_files

__all__ = [
    "ParameterError",
    "check_params_files",
    "declare_dataclass",
    "field_names",
    "flat_value",
    "params_files_from_args",
    "reject_unknown_parameters",
    "watch_parameters",
]

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")

_SCALARS = (float, int, bool, str)

#: Parameters rclpy declares on every node (never ours, never unknown).
_RCLPY_OWN = ("use_sim_time", "start_type_description_service")


class ParameterError(ConfigError):
    """A ROS parameter of a node has a wrong type, shape or value, or is missing/unknown.

    Attributes:
        node: the node's name.
        parameter: the parameter's name (``None`` when the error is not about one parameter).
        file: the params file the value came from, or ``None`` (``-p``, a default, in-process).
    """

    def __init__(
        self, node: str, parameter: str | None, message: str, *, file: str | None = None
    ) -> None:
        self.node = node
        self.parameter = parameter
        where = f"{node}: parameter '{parameter}'" if parameter else f"{node}: parameters"
        if file:
            where += f" ({file})"
        ConfigError.__init__(self, f"{where}: {message}", key=parameter)
        self.file = file
        self.raw_message = message

    def __reduce__(self):
        return (_rebuild, (self.node, self.parameter, self.raw_message, self.file))


def _rebuild(node, parameter, message, file):
    return ParameterError(node, parameter, message, file=file)


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(args) < len(typing.get_args(tp)):
            return args[0], True
    return tp, False


def _check_supported(tp: Any) -> None:
    """ROS parameters are flat: scalars or tuples of scalars."""
    if tp in _SCALARS:
        return
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis and args[0] in _SCALARS:
            return
        if args and all(a == args[0] for a in args) and args[0] in _SCALARS:
            return
    raise TypeError(f"unsupported parameter field type {tp!r} (use scalars or tuples of scalars)")


def field_names(cls: type) -> list[str]:
    """Names of the init fields of dataclass ``cls`` (= its ROS parameter names)."""
    return [f.name for f in dataclasses.fields(cls) if f.init]


def flat_value(value: Any) -> Any:
    """A dataclass field value as a ROS parameter value (tuples -> lists; ``None`` stays)."""
    if isinstance(value, tuple):
        return list(value)
    return value


def plain_value(value: Any) -> Any:
    """An rclpy parameter value as a plain Python value (``array.array`` -> list)."""
    if isinstance(value, (str, bytes, bool, int, float)) or value is None:
        return value
    try:
        return list(value)
    except TypeError:
        return value


def params_files_from_args(argv: Sequence[str] | None = None) -> list[str]:
    """The ``--params-file`` arguments inside ``--ros-args`` sections of ``argv`` (default
    ``sys.argv``), in order."""
    argv = list(sys.argv if argv is None else argv)
    out, in_ros = [], False
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a == "--params-file" and i + 1 < len(argv):
            out.append(argv[i + 1])
            i += 1
        i += 1
    return out


def check_params_files(argv: Sequence[str] | None = None) -> None:
    """Refuse, before ``rclpy.init`` reads them, ``--params-file`` arguments that are not
    regular files of sane size (rcl would block forever on a FIFO, or read ``/dev/zero``
    until memory runs out). Raises ConfigError naming the file."""
    for f in params_files_from_args(argv):
        read_regular_file(f, what="parameter file")


def _cli_overrides(argv: Sequence[str] | None = None) -> set[str]:
    """Names set with ``-p name:=value`` / ``--param`` inside ``--ros-args`` (node-prefixed
    forms ``node:name:=v`` reduced to ``name``)."""
    argv = list(sys.argv if argv is None else argv)
    out, in_ros = set(), False
    for i, a in enumerate(argv):
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a in ("-p", "--param") and i + 1 < len(argv):
            name = argv[i + 1].split(":=", 1)[0]
            out.add(name.rsplit(":", 1)[-1])
    return out


def _file_values(node: Node) -> dict[str, tuple[Any, str]]:
    """The node's parameters from its ``--params-file`` files (read strictly, once per node)."""
    cached = getattr(node, "_excavator_file_values", None)
    if cached is not None:
        return cached
    files = params_files_from_args()
    values: dict[str, tuple[Any, str]] = {}
    if files and getattr(node, "_use_global_arguments", True) is not False:
        try:
            values = load_params_files(files, node.get_fully_qualified_name())
        except ConfigError as exc:
            raise ParameterError(node.get_name(), exc.key, exc.message, file=exc.file) from None
    node._excavator_file_values = values  # type: ignore[attr-defined]
    node._excavator_params_files = files if values else []  # type: ignore[attr-defined]
    return values


class _Registry:
    """Per node: the parameters declared through :func:`declare_dataclass` and which of them
    are live (:func:`watch_parameters`). Its guard callback refuses, with a reason, a run-time
    change of any declared parameter that is not live: nodes need no opt-in to never answer
    "successful" for a change they ignore."""

    def __init__(self, node: Node) -> None:
        self.node_name = node.get_name()
        self.declared: set[str] = set()
        self.live: set[str] = set()
        node.add_on_set_parameters_callback(self.guard)

    def refusal(self, params: list[Any]) -> SetParametersResult | None:
        for prm in params:
            if prm.name in self.declared and prm.name not in self.live:
                live = ", ".join(sorted(self.live)) or "none"
                return SetParametersResult(
                    successful=False,
                    reason=(
                        f"{self.node_name}: parameter '{prm.name}' is read-only while the node "
                        f"runs (live parameters: {live}); restart the node to change it"
                    ),
                )
        return None

    def guard(self, params: list[Any]) -> SetParametersResult:
        return self.refusal(params) or SetParametersResult(successful=True)


def _registry(node: Node) -> _Registry:
    reg = getattr(node, "_excavator_params_registry", None)
    if reg is None:
        reg = _Registry(node)
        node._excavator_params_registry = reg  # type: ignore[attr-defined]
    return reg


def _strip_key(exc: ConfigError, key: str | None) -> str:
    msg = exc.message
    head = f"key '{exc.key if exc.key else key}': "
    return msg[len(head):] if msg.startswith(head) else msg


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
        ParameterError: a params file is malformed or incomplete, or a value has the wrong
            type or shape, or fails the dataclass's validation; the message names the node, the
            parameter and the file the value came from.
    """
    node_name = node.get_name()
    hints = typing.get_type_hints(cls)
    descriptions = descriptions or {}
    from_files = _file_values(node)
    cli = _cli_overrides() if from_files else set()
    files = getattr(node, "_excavator_params_files", [])
    values: dict[str, Any] = {}
    sources: dict[str, str | None] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        pname = prefix + f.name
        tp, optional = _unwrap_optional(hints[f.name])
        _check_supported(tp)  # unsupported types fail here, at declaration, with the field named
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: a parameter field needs a default")
        if files and pname not in from_files and pname not in cli and default is not None:
            raise ParameterError(
                node_name, pname,
                f"missing from the parameter file(s) {', '.join(files)}: they must set every "
                f"parameter of the node (the shipped config/{node_name}.yaml lists them all)",
            )
        sources[f.name] = None if pname in cli else from_files.get(pname, (None, None))[1]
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
        value = plain_value(param.value)
        if value is None:
            values[f.name] = default
            continue
        if value == b"" or (isinstance(value, list) and not value):
            value = []  # an empty list in a params file
        if optional and value == "":
            values[f.name] = None
            continue
        try:
            values[f.name] = convert_value(tp, value, key=pname)
        except ConfigError as exc:
            msg = _strip_key(exc, pname)
            if exc.key != pname:  # an element: name the parameter's expected type
                msg = f"expected {describe_type(tp)}, got {value!r} ({exc.key}: {msg})"
            raise ParameterError(node_name, pname, msg, file=sources[f.name]) from None
    try:
        out = cls(**values)
    except (TypeError, ValueError, ArithmeticError) as exc:
        field, msg = validation_key(exc, values)
        name = prefix + field if field is not None else None
        raise ParameterError(
            node_name, name, msg, file=sources.get(field) if field else None
        ) from exc
    # run-time changes of these parameters are refused unless watch_parameters makes them live
    _registry(node).declared.update(prefix + n for n in values)
    return out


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
    overrides = dict(getattr(node, "_parameter_overrides", None) or {})
    from_files = _file_values(node)
    declared = set(node._parameters) if hasattr(node, "_parameters") else set()
    declared |= SIBLING_PARAMETERS
    names = set(overrides) | set(from_files)
    unknown = sorted(
        n for n in names
        if n not in declared and n not in _RCLPY_OWN and not n.startswith(allowed_prefixes)
    )
    if unknown:
        known = sorted(
            n for n in declared if n not in _RCLPY_OWN and not n.startswith(allowed_prefixes)
        )
        raise ParameterError(
            node.get_name(), unknown[0],
            f"unknown parameter (typo?); this node's parameters are: {', '.join(known)}",
            file=from_files.get(unknown[0], (None, None))[1],
        )


def watch_parameters(
    node: Node,
    cls: type[T],
    current: Callable[[], T],
    *,
    live: Iterable[str] = (),
    apply: Callable[[T], None] | None = None,
    prefix: str = "",
) -> None:
    """Make ``live`` fields of ``cls`` changeable at run time, validated through ``cls``.

    Without this call every parameter declared by :func:`declare_dataclass` is already
    refused read-only at run time (with a reason). This registers an on-set-parameters
    callback on ``node``; for a change to any of ``cls``'s parameters (``prefix + field``):

    - a field not in ``live`` is refused read-only with a reason (restart to change it);
    - otherwise the new dataclass is built with the changed values (the same converter as at
      start-up, then ``__post_init__``); an invalid value is refused with the message;
    - a valid change calls ``apply(new)`` (if given) before the parameters are set; the node
      then uses the new instance (e.g. new gains at the next control cycle).

    Other parameters (another dataclass's, ``use_sim_time``) are left to other callbacks.

    Args:
        node: the node.
        cls: the frozen parameter dataclass.
        current: returns the node's current instance of ``cls``.
        live: fields the node applies while running.
        apply: called with the new valid instance.
        prefix: the parameter name prefix used with :func:`declare_dataclass`.
    """
    node_name = node.get_name()
    fields = {prefix + n: n for n in field_names(cls)}
    live = tuple(live)
    unknown_live = [n for n in live if n not in fields.values()]
    if unknown_live:
        raise TypeError(f"watch_parameters: {unknown_live} are not fields of {cls.__name__}")
    hints = typing.get_type_hints(cls)
    reg = _registry(node)
    reg.declared.update(fields)
    reg.live.update(prefix + n for n in live)

    def on_set(params: list[Any]) -> SetParametersResult:
        refused = reg.refusal(params)  # a read-only one in the same request: nothing applied
        if refused is not None:
            return refused
        changes: dict[str, Any] = {}
        for prm in params:
            field = fields.get(prm.name)
            if field is None:
                continue
            changes[field] = plain_value(prm.value)
        if not changes:
            return SetParametersResult(successful=True)
        cur = current()
        data = {n: getattr(cur, n) for n in fields.values()}
        data.update(changes)
        try:
            new = from_mapping(cls, data)
        except ConfigError as exc:
            key = re.split(r"[.\[]", exc.key)[0] if exc.key else None
            key = key if key in fields.values() else None
            msg = _strip_key(exc, key) if key else exc.message
            if key and exc.key != key:  # an element: name the parameter's expected type
                msg = f"expected {describe_type(hints[key])}, got {data[key]!r} ({exc.key}: {msg})"
            return SetParametersResult(
                successful=False,
                reason=str(ParameterError(node_name, prefix + key if key else None, msg)),
            )
        if apply is not None:
            apply(new)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)

