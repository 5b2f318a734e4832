"""Evaluation: a :class:`LaunchDescription` + arguments -> resolved :class:`NodeProcess` list.

Arguments, conditions, substitutions, executables and parameter files are resolved; nothing
is started.
"""

from __future__ import annotations

import math
import os
import re
import shlex
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .ament import AmentIndex, find_executable, own_package_dir
from .errors import LaunchError, LaunchFileError, SubstitutionSyntaxError, Where
from .frontend import (
    PARAM_TYPES,
    ArgAction,
    Condition,
    GroupAction,
    LaunchDescription,
    LetAction,
    NodeAction,
    ParamFile,
    ParamValue,
)
from .substitutions import Part, Parts, Substitution, has_substitution


@dataclass
class NodeProcess:
    """A fully resolved node, ready to start."""

    label: str
    package: str
    executable: str
    node_name: str | None
    namespace: str | None
    cmd: list[str]
    env: dict[str, str]  # additions from the launch file
    output: str  # screen | log | both
    respawn: bool
    respawn_delay_s: float
    respawn_max_retries: int
    sigterm_timeout_s: float | None
    sigkill_timeout_s: float | None
    param_files: list[Path]
    resolved_from: str
    where: Where


@dataclass
class EvaluationResult:
    nodes: list[NodeProcess]
    configurations: dict[str, str]


class _Context:
    def __init__(
        self,
        desc: LaunchDescription,
        configurations: dict[str, str],
        environ: Mapping[str, str],
        ament: AmentIndex,
    ) -> None:
        self.desc = desc
        self.launch_file = Path(os.path.abspath(desc.path))
        self.configs = configurations
        self.environ = environ
        self.ament = ament
        self.own = own_package_dir(desc.path)

    def perform(self, parts: Parts, where: Where) -> str:
        return "".join(p if isinstance(p, str) else self._perform_one(p, where) for p in parts)

    def _perform_one(self, sub: Substitution, where: Where) -> str:
        kind = sub.kind
        if kind == "var":
            name = self.perform(sub.args[0], where)
            if name in self.configs:
                return self.configs[name]
            if len(sub.args) == 2:
                return self.perform(sub.args[1], where)
            raise LaunchFileError(
                where,
                f"launch configuration {name!r} does not exist (declare it with 'arg' or 'let' "
                "before use, or pass it as name:=value)",
            )
        if kind == "env":
            name = self.perform(sub.args[0], where)
            if name in self.environ:
                return self.environ[name]
            if len(sub.args) == 2:
                return self.perform(sub.args[1], where)
            raise LaunchFileError(where, f"environment variable {name!r} does not exist")
        if kind in ("find-pkg-share", "find-pkg-prefix"):
            package = self.perform(sub.args[0], where)
            if kind == "find-pkg-share" and self.own is not None and self.own[0] == package:
                return str(self.own[1])
            prefix = self.ament.package_prefix(package)
            if prefix is None:
                raise LaunchFileError(
                    where,
                    f"$({kind} {package}): package {package!r} not found ({self.ament.describe()})",
                )
            return str(prefix / "share" / package if kind == "find-pkg-share" else prefix)
        if kind in ("equals", "not-equals"):
            same = equals(self.perform(sub.args[0], where), self.perform(sub.args[1], where))
            return "true" if same == (kind == "equals") else "false"
        if kind == "dirname":
            return str(self.launch_file.parent)
        if kind == "filename":
            return str(self.launch_file)
        raise AssertionError(kind)  # parse-time checks make this unreachable

    def condition(self, cond: Condition | None, where: Where) -> bool:
        if cond is None:
            return True
        value = _as_bool(self.perform(cond.expression, where))
        if value is None:
            raise LaunchFileError(
                where,
                f"{cond.kind}={cond.source!r} evaluates to "
                f"{self.perform(cond.expression, where)!r}; expected true/false/1/0",
            )
        return value if cond.kind == "if" else not value


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def equals(left: str, right: str) -> bool:
    """``$(equals a b)`` as launch's ``EqualsSubstitution``: two booleans (true/false/1/0, any
    case) compare as booleans, two numbers with ``math.isclose``, anything else as strings."""
    bools = ("true", "false", "1", "0")
    if left.lower() in bools and right.lower() in bools:
        return (left.lower() in ("true", "1")) == (right.lower() in ("true", "1"))
    if _is_float(left) and _is_float(right):
        return math.isclose(float(left), float(right))
    return left == right


def _as_bool(text: str) -> bool | None:
    text = text.strip().lower()
    if text in ("true", "1"):
        return True
    if text in ("false", "0"):
        return False
    return None


def split_cmdline(parts: Parts) -> list[Parts]:
    """Split ``args``/``ros_args`` like ``ExecuteProcess._parse_cmdline``.

    Literal text is split with shell rules; a substitution's value is never split and sticks
    to adjacent text without whitespace (``$(var d)/x.yaml`` is one argument).
    """
    result: list[list[Part]] = []
    arg: list[Part] = []
    for part in parts:
        if isinstance(part, str):
            try:
                tokens = shlex.split(part)
            except ValueError as exc:  # e.g. a quote opened before a $(...) and closed after
                raise SubstitutionSyntaxError(
                    f"cannot split {part!r} into arguments: {exc} (quotes cannot span a "
                    "substitution; a substitution's value is never split anyway)"
                ) from None
            if not tokens:
                if arg:
                    result.append(arg)
                arg = []
                continue
            if part[0].isspace() and arg:
                result.append(arg)
                arg = []
            arg.append(tokens[0])
            if len(tokens) > 1:
                result.append(arg)
                result.extend([t] for t in tokens[1:-1])
                arg = [tokens[-1]]
            if part[-1].isspace():
                result.append(arg)
                arg = []
        else:
            arg.append(part)
    if arg:
        result.append(arg)
    return [tuple(a) for a in result]


_NODE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NAMESPACE = re.compile(r"/|(/[A-Za-z_][A-Za-z0-9_]*)+")


def render_param_value(value: Any) -> str:
    """Render a parameter value for ``-p name:=<value>`` (rcl parses it as YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value:
            return ".nan"
        if value in (float("inf"), float("-inf")):
            return ".inf" if value > 0 else "-.inf"
        return repr(value)
    if isinstance(value, str):
        try:
            plain = yaml.safe_load(value) == value
        except yaml.YAMLError:
            plain = False
        if plain and value == value.strip() and "\n" not in value:
            return value
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, list):
        items = []
        for v in value:
            items.append(
                "'" + v.replace("'", "''") + "'" if isinstance(v, str) else render_param_value(v)
            )
        return "[" + ", ".join(items) + "]"
    raise TypeError(f"unsupported parameter value {value!r}")


def _evaluate_param_value(param: ParamValue, ctx: _Context, name: str) -> Any:
    """Value semantics of launch_ros (``perform_typed_substitution``).

    Native YAML scalars stay as they are; strings without substitutions stay strings; the
    text of a substituted string is converted by YAML rules, or by ``type`` if given.
    """
    where = param.where
    type_id = None if param.type == "yaml" else param.type
    scalar_type, is_list = PARAM_TYPES[type_id] if type_id else (None, False)

    def fail(text: str, what: str) -> LaunchFileError:
        return LaunchFileError(where, f"parameter {name!r}: value {text!r} {what}")

    def load_yaml(text: str) -> Any:
        try:
            return yaml.safe_load(text)
        except yaml.YAMLError:
            raise fail(text, "is not valid YAML") from None

    def uniform(values: list) -> bool:
        return bool(values) and len({type(v) for v in values}) == 1

    def coerce(text: str, expected: type | None, allow_list: bool) -> Any:
        if expected is str:
            return text
        if expected is None:
            if text == "":
                return ""
            loaded = load_yaml(text)
            if isinstance(loaded, (bool, int, float, str)):
                return loaded
            if allow_list and isinstance(loaded, list) and uniform(loaded):
                if all(isinstance(x, (bool, int, float, str)) for x in loaded):
                    return loaded
            raise fail(text, "is not a bool, int, float, string or uniform non-empty list")
        if expected in (int, float):
            try:
                return expected(text)
            except ValueError:
                raise fail(text, f"is not a valid {expected.__name__}") from None
        loaded = load_yaml(text)
        if isinstance(loaded, bool):
            return loaded
        raise fail(text, "is not a valid bool (true/false)")

    def evaluate_item(v: Any, expected: type | None, allow_list: bool) -> Any:
        if not isinstance(v, tuple):
            return float(v) if expected is float and isinstance(v, int) else v
        if not has_substitution(v):
            return "".join(v)  # a plain string stays a string  # type: ignore[arg-type]
        return coerce(ctx.perform(v, where), expected, allow_list)

    raw = param.value
    if isinstance(raw, list):
        values = [evaluate_item(v, scalar_type, False) for v in raw]
        if not uniform(values):
            raise LaunchFileError(where, f"parameter {name!r}: list items differ in type: {values}")
        return values
    if is_list:
        assert scalar_type is not None  # every list type of PARAM_TYPES names its item type
        text = ctx.perform(raw, where)
        loaded = load_yaml(text) if text else None
        if not (isinstance(loaded, list) and uniform(loaded)) or not all(
            isinstance(x, scalar_type) and (scalar_type is bool or not isinstance(x, bool))
            for x in loaded
        ):
            raise fail(text, f"is not a YAML list of {scalar_type.__name__}")
        return loaded
    return evaluate_item(raw, scalar_type, True)


def parse_cli_arguments(items: Iterable[str]) -> dict[str, str]:
    """``name:=value`` items -> dict (later items win, as in ros2 launch)."""
    result: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition(":=")
        if not sep or not name:
            raise LaunchError(f"malformed launch argument {item!r}; expected name:=value")
        result[name] = value
    return result


def evaluate(
    desc: LaunchDescription,
    cli_arguments: Mapping[str, str] | None = None,
    *,
    environ: Mapping[str, str] | None = None,
    ament: AmentIndex | None = None,
    check_files: bool = True,
    sigterm_timeout_s: float | None = None,
    sigkill_timeout_s: float | None = None,
) -> EvaluationResult:
    """Resolve arguments, conditions, substitutions, executables and parameter files.

    Nothing is started. Raises :class:`LaunchError` for an unknown or missing argument, a
    value outside an argument's choices, an unresolvable substitution, a missing executable or
    a missing/invalid parameter file (when ``check_files``).
    """
    environ = dict(os.environ if environ is None else environ)
    ament = ament or AmentIndex.from_environ(environ)
    cli_arguments = dict(cli_arguments or {})
    declared = [a.name for a in desc.arguments]
    unknown = sorted(set(cli_arguments) - set(declared))
    if unknown:
        raise LaunchError(
            f"{desc.path}: unknown launch argument(s) {', '.join(unknown)} "
            f"(declared: {', '.join(declared) or 'none'})"
        )
    ctx = _Context(desc, dict(cli_arguments), environ, ament)
    nodes: list[NodeProcess] = []
    _run_actions(desc.actions, ctx, nodes, check_files, sigterm_timeout_s, sigkill_timeout_s)
    seen: dict[str, NodeProcess] = {}
    for node in nodes:
        if node.node_name is None:
            continue
        fqn = (node.namespace or "").rstrip("/") + "/" + node.node_name
        if fqn in seen:
            raise LaunchFileError(
                node.where, f"node name {fqn} is already used by {seen[fqn].where}"
            )
        seen[fqn] = node
    labels: dict[str, int] = {}
    for node in nodes:
        count = labels.get(node.label, 0)
        labels[node.label] = count + 1
        if count:
            node.label = f"{node.label}-{count + 1}"
    return EvaluationResult(nodes=nodes, configurations=ctx.configs)


def _run_actions(
    actions: tuple,
    ctx: _Context,
    nodes: list[NodeProcess],
    check_files: bool,
    sigterm_timeout_s: float | None,
    sigkill_timeout_s: float | None,
) -> None:
    """Evaluate ``actions`` in order, appending the nodes to start to ``nodes``."""
    for action in actions:
        if not ctx.condition(action.condition, action.where):
            continue
        if isinstance(action, ArgAction):
            if action.name not in ctx.configs:
                if action.default is None:
                    raise LaunchFileError(
                        action.where,
                        f"required launch argument {action.name!r} was not provided "
                        f"(pass {action.name}:=<value>)"
                        + (f": {action.description}" if action.description else ""),
                    )
                ctx.configs[action.name] = ctx.perform(action.default, action.where)
            value = ctx.configs[action.name]
            if action.choices is not None and value not in action.choices:
                raise LaunchFileError(
                    action.where,
                    f"argument {action.name!r} = {value!r} is not one of the valid choices: "
                    f"{', '.join(action.choices)}",
                )
        elif isinstance(action, LetAction):
            ctx.configs[ctx.perform(action.name, action.where)] = ctx.perform(
                action.value, action.where
            )
        elif isinstance(action, GroupAction):
            saved = dict(ctx.configs)
            _run_actions(
                action.actions, ctx, nodes, check_files, sigterm_timeout_s, sigkill_timeout_s
            )
            if action.scoped:
                ctx.configs.clear()
                ctx.configs.update(saved)
        else:
            nodes.append(
                _evaluate_node(action, ctx, check_files, sigterm_timeout_s, sigkill_timeout_s)
            )


def _evaluate_node(
    action: NodeAction,
    ctx: _Context,
    check_files: bool,
    sigterm_timeout_s: float | None,
    sigkill_timeout_s: float | None,
) -> NodeProcess:
    where = action.where

    def perform(parts: Parts | None) -> str | None:
        return None if parts is None else ctx.perform(parts, where)

    package = perform(action.pkg) or ""
    executable = perform(action.exec) or ""
    if not package or not executable:
        raise LaunchFileError(where, "'pkg' and 'exec' must not be empty")
    node_name = perform(action.name)
    if node_name is not None and not _NODE_NAME.fullmatch(node_name):
        raise LaunchFileError(where, f"invalid node name {node_name!r}")
    namespace = perform(action.namespace)
    if namespace is not None:
        namespace = "/" + namespace.strip("/") if namespace.strip("/") else "/"
        if not _NAMESPACE.fullmatch(namespace):
            raise LaunchFileError(where, f"invalid namespace {namespace!r}")
    output = perform(action.output) or "log"
    if output not in ("screen", "log", "both"):
        raise LaunchFileError(where, f"output must be screen, log or both, got {output!r}")
    respawn = False
    if action.respawn is not None:
        value = _as_bool(ctx.perform(action.respawn, where))
        if value is None:
            raise LaunchFileError(where, "respawn must evaluate to true/false/1/0")
        respawn = value

    try:
        cmd_args = [ctx.perform(a, where) for a in split_cmdline(action.args or ())]
        ros_args = [ctx.perform(a, where) for a in split_cmdline(action.ros_args or ())]
    except SubstitutionSyntaxError as exc:
        raise LaunchFileError(where, str(exc)) from None
    env = {ctx.perform(k, where): ctx.perform(v, where) for k, v in action.env}

    ros_specific: list[str] = []
    if node_name is not None:
        ros_specific += ["-r", f"__node:={node_name}"]
    if namespace is not None:
        ros_specific += ["-r", f"__ns:={namespace}"]
    param_files: list[Path] = []
    for param in action.params:
        if isinstance(param, ParamFile):
            text = ctx.perform(param.path, param.where)
            path = Path(text)
            if not path.is_absolute():
                path = Path.cwd() / path
            if check_files:
                _check_param_file(path, param)
            param_files.append(path)
            ros_specific += ["--params-file", str(path)]
        else:
            name = ".".join(ctx.perform(n, param.where) for n in param.name)
            if not name or any(not t for t in name.split(".")):
                raise LaunchFileError(param.where, f"invalid parameter name {name!r}")
            value = _evaluate_param_value(param, ctx, name)
            ros_specific += ["-p", f"{name}:={render_param_value(value)}"]
    for src, dst in action.remaps:
        ros_specific += ["-r", f"{ctx.perform(src, where)}:={ctx.perform(dst, where)}"]

    search_path = env.get("PATH", ctx.environ.get("PATH"))
    exe_path, how = find_executable(package, executable, ctx.ament, search_path)
    if exe_path is None:
        if check_files:
            raise LaunchFileError(
                where, f"executable {executable!r} of package {package!r} not found: {how}"
            )
        exe_path = Path(executable)
        how = "NOT FOUND"
    cmd = [str(exe_path), *cmd_args]
    if ros_args:
        cmd += ["--ros-args", *ros_args]
    if ros_specific:
        cmd += ["--ros-args", *ros_specific]
    label = perform(action.exec_name) or node_name or executable
    return NodeProcess(
        label=label,
        package=package,
        executable=executable,
        node_name=node_name,
        namespace=namespace,
        cmd=cmd,
        env=env,
        output=output,
        respawn=respawn,
        respawn_delay_s=action.respawn_delay or 0.0,
        respawn_max_retries=(
            -1 if action.respawn_max_retries is None else action.respawn_max_retries
        ),
        sigterm_timeout_s=(
            action.sigterm_timeout if action.sigterm_timeout is not None else sigterm_timeout_s
        ),
        sigkill_timeout_s=(
            action.sigkill_timeout if action.sigkill_timeout is not None else sigkill_timeout_s
        ),
        param_files=param_files,
        resolved_from=how,
        where=where,
    )


def _check_param_file(path: Path, param: ParamFile) -> None:
    if not path.is_file():
        raise LaunchFileError(
            param.where,
            f"parameter file not found: {path} (from {param.source!r})",
        )
    try:
        with path.open(encoding="utf-8") as handle:
            yaml.safe_load(handle)
    except OSError as exc:
        raise LaunchFileError(param.where, f"cannot read parameter file {path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise LaunchFileError(
            param.where, f"parameter file {path} is not valid YAML: {exc}"
        ) from None


