"""The YAML launch frontend: file -> :class:`LaunchDescription` (parsed, not evaluated).

Structure, attribute types and substitution syntax are checked here, with the file and line
of every error; anything outside the supported subset (docs/launch.md) is an error.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from .errors import LaunchError, LaunchFileError, SubstitutionSyntaxError, Where
from .model import (
    PARAM_TYPES,
    Action,
    ArgAction,
    Condition,
    GroupAction,
    LaunchDescription,
    LetAction,
    NodeAction,
    ParamFile,
    ParamValue,
    walk,
)
from .substitutions import Parts, has_substitution, parse_substitutions, unescape

__all__ = [
    "PARAM_TYPES",
    "ArgAction",
    "Condition",
    "GroupAction",
    "LaunchDescription",
    "LetAction",
    "NodeAction",
    "ParamFile",
    "ParamValue",
    "load_launch_file",
    "walk",
]

class _Map(dict):
    """A YAML mapping that remembers its line and the line of each key (1-based)."""

    line: int = 0
    key_lines: dict[Any, int]


class _LineLoader(yaml.SafeLoader):
    """SafeLoader building :class:`_Map` mappings and rejecting duplicate keys."""


def _construct_map(loader: _LineLoader, node: yaml.MappingNode) -> _Map:
    loader.flatten_mapping(node)
    result = _Map()
    result.line = node.start_mark.line + 1
    result.key_lines = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            duplicate = key in result
        except TypeError as exc:
            raise yaml.constructor.ConstructorError(
                None, None, f"unhashable key {key!r}", key_node.start_mark
            ) from exc
        if duplicate:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        result[key] = loader.construct_object(value_node, deep=True)
        result.key_lines[key] = key_node.start_mark.line + 1
    return result


_LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_map)


def _yaml_plain(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def _line_of(value: Any, default: int) -> int:
    return value.line if isinstance(value, _Map) else default




# Elements/attributes the real frontends accept but this subset does not, to tell "valid ROS 2,
# unsupported here" from a typo in error messages.
_ROS_ONLY_ELEMENTS = {
    "include",
    "executable",
    "set_env",
    "unset_env",
    "append_env",
    "prepend_env",
    "set_remap",
    "set_parameter",
    "set_parameters_from_file",
    "push_ros_namespace",
    "push-ros-namespace",
    "pop-ros-namespace",
    "set_use_sim_time",
    "log",
    "timer",
    "node_container",
    "composable_node",
    "load_composable_node",
    "lifecycle_node",
    "reset",
    "shutdown",
    "ros_timer",
    "set_ros_log_dir",
}
_ROS_ONLY_ATTRS = {
    "node": {"cwd", "launch-prefix", "shell", "emulate_tty", "node-name"},
    "param": {"allow_substs", "value-sep"},
}
_NODE_ATTRS = {
    "pkg",
    "exec",
    "name",
    "namespace",
    "exec_name",
    "args",
    "ros_args",
    "output",
    "respawn",
    "respawn_delay",
    "respawn_max_retries",
    "on_exit",
    "sigterm_timeout",
    "sigkill_timeout",
    "param",
    "remap",
    "env",
    "if",
    "unless",
}
_ARG_ATTRS = {"name", "default", "description", "choice", "if", "unless"}
_LET_ATTRS = {"name", "value", "if", "unless"}
_GROUP_ATTRS = {"scoped", "children", "if", "unless"}
_ROS_ONLY_ATTRS["group"] = {"forwarding", "keep"}
_SUPPORTED_ELEMENTS = ("arg", "let", "node", "group")


class _Entity:
    """Attribute access on one YAML element with strict type/unknown-key checks."""

    def __init__(self, data: Mapping, kind: str, where: Where, allowed: set[str]) -> None:
        self.data = data
        self.kind = kind
        self.where = where
        key_lines = data.key_lines if isinstance(data, _Map) else {}
        for key in data:
            if key not in allowed:
                line = key_lines.get(key, where.line)
                if key in _ROS_ONLY_ATTRS.get(kind, ()):
                    what = "is valid ROS 2 launch but not supported by excavator_launch"
                else:
                    what = "is not a known attribute"
                raise LaunchFileError(
                    Where(where.file, line, where.element),
                    f"attribute {key!r} of <{kind}> {what} "
                    f"(supported: {', '.join(sorted(allowed))})",
                )

    def line_of(self, key: str) -> int:
        key_lines = self.data.key_lines if isinstance(self.data, _Map) else {}
        return key_lines.get(key, self.where.line)

    def at(self, key: str) -> Where:
        return Where(self.where.file, self.line_of(key), self.where.element)

    def has(self, key: str) -> bool:
        return key in self.data

    def string(self, key: str, *, required: bool = False) -> str | None:
        if key not in self.data:
            if required:
                raise LaunchFileError(self.where, f"<{self.kind}> requires attribute {key!r}")
            return None
        value = self.data[key]
        if not isinstance(value, str):
            hint = ""
            if isinstance(value, (bool, int, float)):
                hint = (
                    f"; quote it ({key}: '{_yaml_plain(value)}'): ROS 2's launch_yaml does not "
                    "convert types and rejects a bare YAML "
                    f"{type(value).__name__} here"
                )
            raise LaunchFileError(
                self.at(key),
                f"attribute {key!r} must be a string, got {type(value).__name__}{hint}",
            )
        return value

    def subst(self, key: str, *, required: bool = False) -> Parts | None:
        text = self.string(key, required=required)
        if text is None:
            return None
        try:
            return parse_substitutions(text)
        except SubstitutionSyntaxError as exc:
            raise LaunchFileError(self.at(key), f"attribute {key!r}: {exc}") from None

    def number(self, key: str, kind: type) -> Any:
        if key not in self.data:
            return None
        value = self.data[key]
        if kind is float:
            ok = isinstance(value, float)
            hint = " (write e.g. 5.0, not 5 or '5': ROS 2's launch_yaml requires a YAML float)"
        else:
            ok = isinstance(value, int) and not isinstance(value, bool)
            hint = " (a YAML integer)"
        if not ok:
            raise LaunchFileError(
                self.at(key),
                f"attribute {key!r} must be a {kind.__name__}, got {value!r}{hint}",
            )
        if value < 0 and key != "respawn_max_retries":
            raise LaunchFileError(self.at(key), f"attribute {key!r} must be >= 0, got {value}")
        return value

    def entity_list(self, key: str) -> list[tuple[Mapping, int]]:
        if key not in self.data:
            return []
        value = self.data[key]
        if not (isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value)):
            raise LaunchFileError(
                self.at(key),
                f"attribute {key!r} must be a non-empty list of mappings, got {value!r}",
            )
        return [(v, _line_of(v, self.line_of(key))) for v in value]

    def condition(self) -> Condition | None:
        if_text = self.string("if")
        unless_text = self.string("unless")
        if if_text is not None and unless_text is not None:
            raise LaunchFileError(self.where, "'if' and 'unless' cannot be used together")
        for kind, text in (("if", if_text), ("unless", unless_text)):
            if text is not None:
                parts = self.subst(kind)
                assert parts is not None
                return Condition(kind, parts, text)
        return None


def load_launch_file(path: str | os.PathLike) -> LaunchDescription:
    """Parse and check a YAML launch file (nothing is evaluated or started).

    :raises LaunchFileError: on anything outside the supported subset, with file and line.
    """
    path = Path(path)
    shown = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise LaunchError(f"cannot read launch file {shown}: {exc.strerror or exc}") from None
    if not path.name.endswith((".launch.yaml", ".launch.yml", ".yaml", ".yml")):
        raise LaunchError(
            f"{shown}: only YAML launch files (*.launch.yaml) are supported by excavator_launch"
        )
    try:
        tree = yaml.load(text, Loader=_LineLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else 0
        problem = getattr(exc, "problem", None) or str(exc)
        raise LaunchFileError(Where(shown, line, "yaml"), f"invalid YAML: {problem}") from None
    root_where = Where(shown, 1, "launch")
    if not isinstance(tree, Mapping) or list(tree) != ["launch"]:
        raise LaunchFileError(
            root_where, "the document must be a mapping with the single key 'launch'"
        )
    body = tree["launch"]
    if not isinstance(body, list):
        raise LaunchFileError(
            root_where,
            "'launch' must be a list of elements ('- arg: ...', '- node: ...'); the "
            "mapping form with 'children'/'deprecated' is not supported",
        )
    return LaunchDescription(path=path, actions=_parse_body(body, shown, "launch"))


def _parse_body(body: list, shown: str, context: str) -> tuple[Action, ...]:
    """The elements of ``launch`` or of a group's ``children``."""
    actions: list[Action] = []
    for index, item in enumerate(body):
        line = _line_of(item, 1)
        where = Where(shown, line, f"{context}[{index}]")
        if not isinstance(item, Mapping) or len(item) != 1:
            raise LaunchFileError(
                where, "each element must be a mapping with exactly one key, the element type"
            )
        kind = next(iter(item))
        attrs = item[kind]
        if kind not in _SUPPORTED_ELEMENTS:
            what = (
                "is valid ROS 2 launch but not supported by excavator_launch"
                if kind in _ROS_ONLY_ELEMENTS
                else "is not a known element"
            )
            raise LaunchFileError(
                where,
                f"element {kind!r} {what} (supported: {', '.join(_SUPPORTED_ELEMENTS)})",
            )
        if not isinstance(attrs, Mapping):
            raise LaunchFileError(where, f"<{kind}> must be a mapping of attributes")
        label = attrs.get("name") if isinstance(attrs.get("name"), str) else None
        element = f"{kind} {label!r}" if label else f"{context}[{index}] {kind}"
        where = Where(shown, line, element)
        if kind == "arg":
            actions.append(_parse_arg(attrs, where))
        elif kind == "let":
            actions.append(_parse_let(attrs, where))
        elif kind == "group":
            actions.append(_parse_group(attrs, where, shown))
        else:
            actions.append(_parse_node(attrs, where))
    return tuple(actions)


def _parse_group(attrs: Mapping, where: Where, shown: str) -> GroupAction:
    e = _Entity(attrs, "group", where, _GROUP_ATTRS)
    scoped = attrs.get("scoped", True)
    if not isinstance(scoped, bool):
        # launch_yaml passes a string through unconverted, and GroupAction would take the
        # string 'false' as true: only a YAML bool means what it says.
        raise LaunchFileError(
            e.at("scoped"), f"'scoped' must be a YAML bool (scoped: false), got {scoped!r}"
        )
    children = attrs.get("children")
    if not isinstance(children, list) or not children:
        raise LaunchFileError(
            where, "<group> needs 'children': a non-empty list of elements ('- node: ...')"
        )
    inner = _parse_body(children, shown, f"{where.element} > children")
    return GroupAction(actions=inner, scoped=scoped, condition=e.condition(), where=where)


def _parse_arg(attrs: Mapping, where: Where) -> ArgAction:
    e = _Entity(attrs, "arg", where, _ARG_ATTRS)
    name = unescape(e.string("name", required=True) or "")
    if not name:
        raise LaunchFileError(e.at("name"), "argument name must not be empty")
    choices = None
    if e.has("choice"):
        values = []
        for data, line in e.entity_list("choice"):
            c = _Entity(data, "choice", where.child("choice", line), {"value"})
            values.append(unescape(c.string("value", required=True) or ""))
        choices = tuple(values)
    default_source = e.string("default")
    return ArgAction(
        name=name,
        default=e.subst("default"),
        default_source=default_source,
        description=unescape(e.string("description") or ""),
        choices=choices,
        condition=e.condition(),
        where=where,
    )


def _parse_let(attrs: Mapping, where: Where) -> LetAction:
    e = _Entity(attrs, "let", where, _LET_ATTRS)
    name = e.subst("name", required=True)
    value = e.subst("value", required=True)
    assert name is not None and value is not None
    return LetAction(name=name, value=value, condition=e.condition(), where=where)


def _parse_param_list(
    entries: list[tuple[Mapping, int]], where: Where, prefix: tuple[Parts, ...], nested: bool
) -> list[ParamFile | ParamValue]:
    params: list[ParamFile | ParamValue] = []
    for index, (data, line) in enumerate(entries):
        pwhere = where.child(f"param[{index}]", line)
        if "from" in data and not nested:
            e = _Entity(data, "param", pwhere, {"from"})
            source = e.string("from", required=True)
            path = e.subst("from")
            assert path is not None and source is not None
            params.append(ParamFile(path=path, source=source, where=e.at("from")))
            continue
        e = _Entity(data, "param", pwhere, {"name", "value", "param", "type"})
        name = e.subst("name", required=True)
        assert name is not None
        full = (*prefix, name)
        if e.has("value") and e.has("param"):
            raise LaunchFileError(pwhere, "'value' and nested 'param' are mutually exclusive")
        type_id = e.string("type")
        if type_id is not None and type_id not in PARAM_TYPES:
            raise LaunchFileError(
                e.at("type"),
                f"invalid parameter type {type_id!r} (valid: {', '.join(PARAM_TYPES)})",
            )
        if e.has("param"):
            if type_id is not None:
                raise LaunchFileError(pwhere, "'type' and nested 'param' are mutually exclusive")
            params.extend(_parse_param_list(e.entity_list("param"), pwhere, full, True))
        elif e.has("value"):
            value = _parse_param_value(e, None if type_id == "yaml" else type_id)
            params.append(ParamValue(full, value, type_id, e.at("value")))
        else:
            raise LaunchFileError(pwhere, "<param> needs 'from', 'value' or nested 'param'")
    return params


def _parse_param_value(e: _Entity, type_id: str | None) -> Any:
    """Check a ``value`` as launch_ros does; strings become parsed :data:`Parts`."""
    raw = e.data["value"]
    where = e.at("value")
    scalar_type, is_list = PARAM_TYPES[type_id] if type_id else (None, False)

    def item(v: Any, expected: type | None) -> Any:
        if isinstance(v, str):
            try:
                parts = parse_substitutions(v)
            except SubstitutionSyntaxError as exc:
                raise LaunchFileError(where, f"attribute 'value': {exc}") from None
            if expected not in (None, str) and not has_substitution(parts):
                raise LaunchFileError(
                    where,
                    f"value {v!r} is a string but type is {type_id!r}: write it as a YAML "
                    f"{expected.__name__} (unquoted), as ROS 2's launch_ros requires",
                )
            return parts
        if not isinstance(v, (bool, int, float)):
            raise LaunchFileError(
                where,
                "parameter value must be a bool, int, float, string or a non-empty list of "
                f"one of those, got {v!r}",
            )
        if expected is not None and not (
            isinstance(v, expected) and (expected is bool or not isinstance(v, bool))
        ):
            raise LaunchFileError(where, f"value {v!r} is not of type {type_id!r}")
        return v

    if isinstance(raw, list):
        if type_id is not None and not is_list:
            raise LaunchFileError(where, f"value is a list but type is {type_id!r}")
        if not raw:
            raise LaunchFileError(where, "parameter value must not be an empty list")
        if len({type(v) for v in raw}) != 1:
            raise LaunchFileError(where, f"list items must all have one type: {raw!r}")
        return [item(v, scalar_type) for v in raw]
    if is_list and not isinstance(raw, str):
        raise LaunchFileError(where, f"type is {type_id!r} but the value is not a list")
    value = item(raw, None if is_list else scalar_type)
    if is_list and not has_substitution(value):
        raise LaunchFileError(
            where, f"type is {type_id!r}: write the value as a YAML list or a substitution"
        )
    return value


def _parse_node(attrs: Mapping, where: Where) -> NodeAction:
    e = _Entity(attrs, "node", where, _NODE_ATTRS)
    pkg = e.subst("pkg")
    if pkg is None:
        raise LaunchFileError(
            where, "<node> requires 'pkg' (excavator_launch resolves executables by package)"
        )
    exe = e.subst("exec", required=True)
    assert exe is not None
    on_exit = e.string("on_exit")
    if on_exit is not None and on_exit != "shutdown":
        raise LaunchFileError(
            e.at("on_exit"),
            f"on_exit must be 'shutdown' (the only value ROS 2 accepts), got {on_exit!r}",
        )
    remaps = []
    for index, (data, line) in enumerate(e.entity_list("remap")):
        r = _Entity(data, "remap", where.child(f"remap[{index}]", line), {"from", "to"})
        src, dst = r.subst("from", required=True), r.subst("to", required=True)
        assert src is not None and dst is not None
        remaps.append((src, dst))
    env = []
    for index, (data, line) in enumerate(e.entity_list("env")):
        v = _Entity(data, "env", where.child(f"env[{index}]", line), {"name", "value"})
        name, value = v.subst("name", required=True), v.subst("value", required=True)
        assert name is not None and value is not None
        env.append((name, value))
    params = _parse_param_list(e.entity_list("param"), where, (), False)
    return NodeAction(
        pkg=pkg,
        exec=exe,
        name=e.subst("name"),
        namespace=e.subst("namespace"),
        exec_name=e.subst("exec_name"),
        args=e.subst("args"),
        ros_args=e.subst("ros_args"),
        output=e.subst("output"),
        respawn=e.subst("respawn"),
        respawn_delay=e.number("respawn_delay", float),
        respawn_max_retries=e.number("respawn_max_retries", int),
        on_exit=on_exit,
        sigterm_timeout=e.number("sigterm_timeout", float),
        sigkill_timeout=e.number("sigkill_timeout", float),
        params=tuple(params),
        remaps=tuple(remaps),
        env=tuple(env),
        condition=e.condition(),
        where=where,
    )


