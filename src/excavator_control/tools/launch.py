"""``excavator_launch``: run a ROS 2 YAML launch file without ``ros2 launch``.

``launch`` / ``launch_ros`` are not on PyPI, so this module implements a strict subset of the
ROS 2 YAML launch frontend (``launch_yaml`` + ``launch_ros``) and a small process supervisor.
The same file runs unchanged under ``ros2 launch`` on a full ROS 2 install. Anything outside the
subset is an error naming the file, line and element; nothing is silently ignored. The subset
and the CLI are documented in ``docs/launch.md``.

Pipeline: :func:`load_launch_file` (YAML -> :class:`LaunchDescription`, structure and
substitution syntax checked) -> :func:`evaluate` (arguments, conditions, substitutions,
executables and parameter files resolved -> :class:`NodeProcess` list, nothing started yet) ->
:class:`Supervisor` (start, prefix output, forward signals, stop everything when one exits).
"""

from __future__ import annotations

import argparse
import ctypes
import datetime
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import threading
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

PACKAGE = "excavator_osc"
DEFAULT_LAUNCH_FILE = "excavator.launch.yaml"

#: Default escalation delays (s), as in ``ros2 launch``: SIGINT, then SIGTERM after
#: ``sigterm_timeout``, then SIGKILL after a further ``sigkill_timeout``.
DEFAULT_SIGTERM_TIMEOUT_S = 5.0
DEFAULT_SIGKILL_TIMEOUT_S = 5.0

EXIT_OK = 0
EXIT_RUNTIME_FAILURE = 1
EXIT_LAUNCH_FILE_ERROR = 2

_POLL_PERIOD_S = 0.02


# --------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------


class LaunchError(ValueError):
    """A launch problem the user must fix (bad file, argument, missing executable...)."""


class LaunchFileError(LaunchError):
    """An error located in a launch file: ``<file>:<line>: <element>: <message>``."""

    def __init__(self, where: Where, message: str) -> None:
        self.where = where
        self.message = message
        super().__init__(f"{where}: {message}")


class SubstitutionSyntaxError(LaunchError):
    """Malformed or unsupported ``$(...)`` substitution (raised without a location)."""


@dataclass(frozen=True)
class Where:
    """Location of an element in a launch file, for error messages."""

    file: str
    line: int
    element: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.element}"

    def child(self, element: str, line: int | None = None) -> Where:
        return Where(self.file, self.line if line is None else line, f"{self.element} > {element}")


# --------------------------------------------------------------------------------------------
# YAML loading with line numbers
# --------------------------------------------------------------------------------------------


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


def _line_of(value: Any, default: int) -> int:
    return value.line if isinstance(value, _Map) else default


# --------------------------------------------------------------------------------------------
# Substitutions: $(name arg ...)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Substitution:
    """One parsed ``$(kind arg ...)``; each argument is itself a sequence of parts."""

    kind: str
    args: tuple[tuple[Part, ...], ...]


Part = str | Substitution
Parts = tuple[Part, ...]

#: Supported substitutions and their (min, max) argument counts. Same meaning as in ROS 2.
SUPPORTED_SUBSTITUTIONS: dict[str, tuple[int, int]] = {
    "var": (1, 2),
    "env": (1, 2),
    "find-pkg-share": (1, 1),
    "find-pkg-prefix": (1, 1),
    "dirname": (0, 0),
    "filename": (0, 0),
}

_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_-]*")


class _SubstitutionParser:
    """Recursive-descent parser for the ``launch`` frontend substitution grammar (subset).

    Top level: text with ``\\x`` escapes and ``$(...)``. Inside ``$(kind a b)``: arguments
    separated by single spaces; each is unquoted (no spaces, quotes or parentheses unless
    escaped) or a '...'/"..." quoted string; both may contain nested substitutions.
    """

    def __init__(self, text: str) -> None:
        self.s = text
        self.i = 0

    def error(self, message: str) -> SubstitutionSyntaxError:
        return SubstitutionSyntaxError(f"{message} at column {self.i + 1} in {self.s!r}")

    def template(self) -> Parts:
        parts: list[Part] = []
        buf: list[str] = []
        s = self.s
        while self.i < len(s):
            c = s[self.i]
            if c == "\\" and self.i + 1 < len(s):
                buf.append(s[self.i + 1])
                self.i += 2
            elif s.startswith("$(", self.i):
                if buf:
                    parts.append("".join(buf))
                    buf = []
                parts.append(self.substitution())
            else:
                buf.append(c)
                self.i += 1
        if buf:
            parts.append("".join(buf))
        return tuple(parts)

    def substitution(self) -> Substitution:
        s = self.s
        self.i += 2  # "$("
        match = _IDENTIFIER.match(s, self.i)
        if match is None:
            raise self.error("expected a substitution name after '$('")
        kind = match.group()
        self.i = match.end()
        args: list[Parts] = []
        if self.i >= len(s):
            raise self.error(f"unterminated substitution '$({kind}'")
        if s[self.i] == " ":
            while True:
                self.i += 1
                args.append(self.argument())
                if self.i >= len(s):
                    raise self.error(f"unterminated substitution '$({kind} ...'")
                if s[self.i] == ")":
                    break
                if s[self.i] != " ":
                    raise self.error(f"unexpected {s[self.i]!r} in substitution '$({kind} ...'")
        elif s[self.i] != ")":
            raise self.error(f"unexpected {s[self.i]!r} after '$({kind}'")
        self.i += 1  # ")"
        if kind not in SUPPORTED_SUBSTITUTIONS:
            raise SubstitutionSyntaxError(
                f"unsupported substitution '$({kind} ...)' in {s!r} "
                f"(supported: {', '.join(SUPPORTED_SUBSTITUTIONS)})"
            )
        low, high = SUPPORTED_SUBSTITUTIONS[kind]
        if not low <= len(args) <= high:
            expected = str(low) if low == high else f"{low} or {high}"
            raise SubstitutionSyntaxError(
                f"substitution '$({kind} ...)' expects {expected} argument(s), "
                f"got {len(args)} in {s!r}"
            )
        return Substitution(kind, tuple(args))

    def argument(self) -> Parts:
        s = self.s
        if self.i >= len(s):
            raise self.error("missing substitution argument")
        parts: list[Part] = []
        buf: list[str] = []
        quote = s[self.i] if s[self.i] in "'\"" else None
        if quote:
            self.i += 1
        while True:
            if self.i >= len(s):
                if quote:
                    raise self.error(f"unterminated {quote} quote")
                break
            c = s[self.i]
            if quote and c == quote:
                self.i += 1
                if self.i < len(s) and s[self.i] not in " )":
                    raise self.error("a quoted argument must be followed by ' ' or ')'")
                break
            if not quote and c in " )":
                break
            if c == "\\" and self.i + 1 < len(s):
                buf.append(s[self.i + 1])
                self.i += 2
            elif s.startswith("$(", self.i):
                if buf:
                    parts.append("".join(buf))
                    buf = []
                parts.append(self.substitution())
            elif not quote and c in "'\"(":
                raise self.error(f"unexpected {c!r} in unquoted substitution argument")
            else:
                buf.append(c)
                self.i += 1
        if buf:
            parts.append("".join(buf))
        if not parts and not quote:
            raise self.error("empty substitution argument (use a single space between arguments)")
        return tuple(parts)


def parse_substitutions(text: str) -> Parts:
    """Parse a launch-file string into literal text and :class:`Substitution` parts."""
    return _SubstitutionParser(text).template()


def has_substitution(parts: Parts) -> bool:
    return any(isinstance(p, Substitution) for p in parts)


def unescape(text: str) -> str:
    """Launch's ``escape_characters`` (used for names/descriptions): ``\\x`` -> ``x``."""
    return re.sub(r"\\(.)", r"\1", text)


# --------------------------------------------------------------------------------------------
# Ament index
# --------------------------------------------------------------------------------------------


class AmentIndex:
    """Package look-ups the way ``ament_index_python`` / ``ros2 run`` do them.

    A package ``P`` is in prefix ``X`` iff ``X/share/ament_index/resource_index/packages/P``
    exists; the first such prefix in ``AMENT_PREFIX_PATH`` wins. If ``AMENT_PREFIX_PATH`` is
    unset, the launcher's own interpreter prefix (the venv) is searched instead.
    """

    def __init__(self, prefixes: Sequence[Path], *, from_env: bool = True) -> None:
        self.prefixes = [Path(p) for p in prefixes]
        self.from_env = from_env

    @classmethod
    def from_environ(cls, environ: Mapping[str, str]) -> AmentIndex:
        value = environ.get("AMENT_PREFIX_PATH")
        if value is None:
            return cls([Path(sys.prefix)], from_env=False)
        return cls([Path(p) for p in value.split(os.pathsep) if p])

    def describe(self) -> str:
        joined = os.pathsep.join(str(p) for p in self.prefixes)
        if self.from_env:
            return f"AMENT_PREFIX_PATH={joined}"
        return f"AMENT_PREFIX_PATH unset; searched the interpreter prefix {joined}"

    def package_prefix(self, package: str) -> Path | None:
        for prefix in self.prefixes:
            marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
            if marker.is_file():
                return prefix
        return None

    def package_share(self, package: str) -> Path | None:
        prefix = self.package_prefix(package)
        return None if prefix is None else prefix / "share" / package


def _package_name_of(directory: Path) -> str | None:
    """``<name>`` from ``directory/package.xml``, or None."""
    try:
        root = ET.parse(directory / "package.xml").getroot()
    except (OSError, ET.ParseError):
        return None
    name = root.findtext("name")
    return name.strip() if name else None


def own_package_dir(launch_file: Path) -> tuple[str, Path] | None:
    """(package, dir) if ``launch_file`` is ``<dir>/launch/<f>`` and ``<dir>/package.xml`` exists.

    Installed: ``<prefix>/share/<pkg>/launch/f`` with ``share/<pkg>/package.xml``. Checkout:
    ``<repo>/launch/f`` with ``<repo>/package.xml``. Either way ``<dir>`` is the package's
    share directory as far as this launch file is concerned.
    """
    launch_dir = Path(os.path.abspath(launch_file)).parent  # no resolve(): keep symlinked installs
    if launch_dir.name != "launch":
        return None
    pkg_dir = launch_dir.parent
    name = _package_name_of(pkg_dir)
    return None if name is None else (name, pkg_dir)


def _checkout_root() -> Path | None:
    """The source checkout this module runs from (editable install / PYTHONPATH=src), if any."""
    root = Path(__file__).resolve().parents[3]
    if _package_name_of(root) == PACKAGE and (root / "launch" / DEFAULT_LAUNCH_FILE).is_file():
        return root
    return None


def find_default_launch_file(ament: AmentIndex) -> Path:
    """The package's launch file: the running checkout's, else the ament index's."""
    root = _checkout_root()
    if root is not None:
        return root / "launch" / DEFAULT_LAUNCH_FILE
    share = ament.package_share(PACKAGE)
    if share is not None and (share / "launch" / DEFAULT_LAUNCH_FILE).is_file():
        return share / "launch" / DEFAULT_LAUNCH_FILE
    raise LaunchError(
        f"cannot find {DEFAULT_LAUNCH_FILE}: not running from a checkout and package "
        f"'{PACKAGE}' has no launch/{DEFAULT_LAUNCH_FILE} in the ament index "
        f"({ament.describe()}); pass the file explicitly"
    )


def find_package_launch_file(ament: AmentIndex, package: str, name: str) -> Path:
    """``ros2 launch <pkg> <file>`` look-up: ``share/<pkg>/launch/<file>``, else any depth."""
    share = ament.package_share(package)
    if share is None:
        raise LaunchError(f"package '{package}' not found in the ament index ({ament.describe()})")
    direct = share / "launch" / name
    if direct.is_file():
        return direct
    matches = sorted(p for p in share.rglob(name) if p.is_file())
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise LaunchError(f"file '{name}' not found in the share directory {share}")
    raise LaunchError(f"file '{name}' is ambiguous in {share}: {', '.join(map(str, matches))}")


def find_executable(
    package: str, executable: str, ament: AmentIndex, path: str | None
) -> tuple[Path | None, str]:
    """Resolve a node's executable like ``ros2 run``, with a console-script fallback.

    1. ``<prefix>/lib/<package>/<executable>`` of the package's ament prefix (``ros2 run``).
    2. ``<executable>`` on ``path`` (PATH), then in the launcher interpreter's scripts dir
       (where pip puts console scripts, e.g. ``.venv/bin``).

    Returns (path or None, explanation of where it was searched).
    """
    searched: list[str] = []
    prefix = ament.package_prefix(package)
    if prefix is None:
        searched.append(f"package '{package}' is not in the ament index ({ament.describe()})")
    else:
        candidate = prefix / "lib" / package / executable
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate, f"ament index ({prefix})"
        searched.append(f"no executable {candidate}")
    found = shutil.which(executable, path=path) if path else None
    if found:
        return Path(found), "PATH"
    searched.append(f"'{executable}' not on PATH")
    scripts = Path(sysconfig.get_path("scripts"))
    candidate = scripts / executable
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return candidate, f"interpreter scripts dir ({scripts})"
    searched.append(f"not in {scripts}")
    return None, "; ".join(searched)


# --------------------------------------------------------------------------------------------
# Launch description model (parsed, unevaluated)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Condition:
    """``if`` / ``unless`` attribute."""

    kind: str  # "if" | "unless"
    expression: Parts
    source: str


@dataclass(frozen=True)
class ArgAction:
    name: str
    default: Parts | None
    default_source: str | None
    description: str
    choices: tuple[str, ...] | None
    condition: Condition | None
    where: Where


@dataclass(frozen=True)
class LetAction:
    name: Parts
    value: Parts
    condition: Condition | None
    where: Where


@dataclass(frozen=True)
class ParamFile:
    path: Parts
    source: str
    where: Where


@dataclass(frozen=True)
class ParamValue:
    name: tuple[Parts, ...]  # nested names, joined with "."
    value: Any  # bool | int | float | Parts (a YAML string) | list of those
    type: str | None  # a PARAM_TYPES key, or None (YAML rules)
    where: Where


#: ``type`` attribute of ``<param>``: (scalar type, is list). "yaml" = no type = YAML rules.
PARAM_TYPES: dict[str, tuple[type | None, bool]] = {
    "str": (str, False),
    "bool": (bool, False),
    "int": (int, False),
    "float": (float, False),
    "list_of_str": (str, True),
    "list_of_bool": (bool, True),
    "list_of_int": (int, True),
    "list_of_float": (float, True),
    "yaml": (None, False),
}


@dataclass(frozen=True)
class NodeAction:
    pkg: Parts
    exec: Parts
    name: Parts | None
    namespace: Parts | None
    exec_name: Parts | None
    args: Parts | None
    ros_args: Parts | None
    output: Parts | None
    respawn: Parts | None
    respawn_delay: float | None
    respawn_max_retries: int | None
    on_exit: str | None
    sigterm_timeout: float | None
    sigkill_timeout: float | None
    params: tuple[ParamFile | ParamValue, ...]
    remaps: tuple[tuple[Parts, Parts], ...]
    env: tuple[tuple[Parts, Parts], ...]
    condition: Condition | None
    where: Where


Action = ArgAction | LetAction | NodeAction


@dataclass(frozen=True)
class LaunchDescription:
    path: Path
    actions: tuple[Action, ...]

    @property
    def arguments(self) -> list[ArgAction]:
        return [a for a in self.actions if isinstance(a, ArgAction)]


# Elements/attributes the real frontends accept but this subset does not, to tell "valid ROS 2,
# unsupported here" from a typo in error messages.
_ROS_ONLY_ELEMENTS = {
    "include",
    "group",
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
_SUPPORTED_ELEMENTS = ("arg", "let", "node")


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
    actions: list[Action] = []
    for index, item in enumerate(body):
        line = _line_of(item, 1)
        where = Where(shown, line, f"launch[{index}]")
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
        element = f"{kind} {label!r}" if label else f"launch[{index}] {kind}"
        where = Where(shown, line, element)
        if kind == "arg":
            actions.append(_parse_arg(attrs, where))
        elif kind == "let":
            actions.append(_parse_let(attrs, where))
        else:
            actions.append(_parse_node(attrs, where))
    return LaunchDescription(path=path, actions=tuple(actions))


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


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------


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


def _yaml_plain(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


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
        text = ctx.perform(raw, where)
        loaded = load_yaml(text) if text else None
        if not (isinstance(loaded, list) and uniform(loaded)) or not all(
            isinstance(x, scalar_type) and (scalar_type is bool or not isinstance(x, bool))
            for x in loaded
        ):
            raise fail(text, f"is not a YAML list of {scalar_type.__name__}")  # type: ignore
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
    for action in desc.actions:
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
        else:
            nodes.append(
                _evaluate_node(action, ctx, check_files, sigterm_timeout_s, sigkill_timeout_s)
            )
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


# --------------------------------------------------------------------------------------------
# Supervision
# --------------------------------------------------------------------------------------------


def child_environment(
    base: Mapping[str, str], additions: Mapping[str, str], ament: AmentIndex
) -> dict[str, str]:
    """Environment of a child: inherited + the node's ``env`` entries.

    Also: ``PYTHONUNBUFFERED=1`` unless set (output goes through pipes);
    ``_ROS_WHEELS_BOOTSTRAP_COMPLETE`` removed (it breaks rclpy in another venv's interpreter);
    ``AMENT_PREFIX_PATH`` set to the searched prefix when it was unset.
    """
    env = dict(base)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env.setdefault("PYTHONUNBUFFERED", "1")
    if "AMENT_PREFIX_PATH" not in env and not ament.from_env:
        env["AMENT_PREFIX_PATH"] = os.pathsep.join(str(p) for p in ament.prefixes)
    env.update(additions)
    return env


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return str(number)


def describe_exit(returncode: int) -> str:
    if returncode < 0:
        return f"exited with code {returncode} (killed by {_signal_name(-returncode)})"
    return f"exited with code {returncode}"


def _pdeathsig_preexec() -> Callable[[], None] | None:
    """Ask Linux to SIGINT the child if the launcher dies (PR_SET_PDEATHSIG)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None

    def preexec() -> None:
        prctl(1, int(signal.SIGINT), 0, 0, 0)  # PR_SET_PDEATHSIG

    return preexec


class _Output:
    """Serialised, prefixed line output to the terminal and the launch log file."""

    def __init__(self, stdout: IO[str], stderr: IO[str], log_dir: Path | None) -> None:
        self.stdout = stdout
        self.stderr = stderr
        self.lock = threading.Lock()
        self.log_dir = log_dir
        self.log_file: IO[str] | None = None

    def open_log(self) -> Path:
        if self.log_file is None:
            assert self.log_dir is not None
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self.log_file = (self.log_dir / "launch.log").open("a", encoding="utf-8")
        return self.log_dir / "launch.log"

    def write(self, text: str, *, screen: IO[str] | None, log: bool) -> None:
        with self.lock:
            if screen is not None:
                try:
                    screen.write(text)
                    screen.flush()
                except (OSError, ValueError):
                    pass  # closed/broken terminal: keep draining children anyway
            if log and self.log_file is not None:
                try:
                    self.log_file.write(text)
                    self.log_file.flush()
                except (OSError, ValueError):
                    pass

    def launcher(self, message: str) -> None:
        self.write(f"[launch] {message}\n", screen=self.stderr, log=True)

    def close(self) -> None:
        with self.lock:
            if self.log_file is not None:
                self.log_file.close()
                self.log_file = None


@dataclass
class _Child:
    spec: NodeProcess
    proc: subprocess.Popen | None = None
    readers: list[threading.Thread] = field(default_factory=list)
    respawns: int = 0
    restart_at: float | None = None
    stop_stage: int = 0  # 0 running, 1 SIGINT (or first signal) sent, 2 SIGTERM, 3 SIGKILL
    stage_deadline: float = 0.0
    returncode: int | None = None
    escalated: bool = False


class Supervisor:
    """Starts the nodes, prefixes their output, forwards signals and stops everything.

    Policy: the first SIGINT/SIGTERM is forwarded to every child's process group; each child
    then gets SIGTERM after its ``sigterm_timeout`` and SIGKILL after a further
    ``sigkill_timeout``. A second signal escalates at once. If a child exits on its own
    (and is not respawned), everything else is stopped the same way (starting with SIGINT)
    and the launcher exits non-zero naming it.
    """

    def __init__(
        self,
        nodes: Sequence[NodeProcess],
        *,
        environ: Mapping[str, str] | None = None,
        ament: AmentIndex | None = None,
        stdout: IO[str] | None = None,
        stderr: IO[str] | None = None,
        log_dir: Path | None = None,
        sigterm_timeout_s: float = DEFAULT_SIGTERM_TIMEOUT_S,
        sigkill_timeout_s: float = DEFAULT_SIGKILL_TIMEOUT_S,
    ) -> None:
        self.environ = dict(os.environ if environ is None else environ)
        self.ament = ament or AmentIndex.from_environ(self.environ)
        self.children = [_Child(spec) for spec in nodes]
        self.out = _Output(stdout or sys.stdout, stderr or sys.stderr, log_dir)
        self.sigterm_timeout_s = sigterm_timeout_s
        self.sigkill_timeout_s = sigkill_timeout_s
        self._pending_signals: list[int] = []
        self._shutdown_reason: str | None = None
        self._shutdown_signal: int | None = None
        self._failure: str | None = None
        self._preexec = _pdeathsig_preexec()

    # -- signals ---------------------------------------------------------------------------

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._pending_signals.append(signum)  # handled by the main loop; nothing else here

    # -- processes -------------------------------------------------------------------------

    def _start(self, child: _Child) -> bool:
        spec = child.spec
        env = child_environment(self.environ, spec.env, self.ament)
        try:
            proc = subprocess.Popen(
                spec.cmd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                start_new_session=True,  # own process group: signals only from us
                preexec_fn=self._preexec,  # only calls prctl(2)
                close_fds=True,
            )
        except OSError as exc:
            self.out.launcher(f"cannot start {spec.label} ({spec.cmd[0]}): {exc}")
            return False
        child.proc = proc
        child.returncode = None
        child.stop_stage = 0
        self.out.launcher(f"started {spec.label} [pid {proc.pid}]")
        to_log = spec.output in ("log", "both")
        if to_log:
            self.out.open_log()
        streams = (
            (proc.stdout, self.out.stdout if spec.output in ("screen", "both") else None),
            (proc.stderr, self.out.stderr if spec.output in ("screen", "both", "log") else None),
        )
        child.readers = []
        for stream, screen in streams:
            thread = threading.Thread(
                target=self._pump,
                args=(stream, f"[{spec.label}] ", screen, to_log),
                name=f"launch-output-{spec.label}",
                daemon=True,
            )
            thread.start()
            child.readers.append(thread)
        return True

    def _pump(self, stream: IO[bytes], prefix: str, screen: IO[str] | None, log: bool) -> None:
        try:
            for raw in iter(lambda: stream.readline(65536), b""):
                line = raw.decode("utf-8", errors="replace")
                if not line.endswith("\n"):
                    line += "\n"
                self.out.write(prefix + line, screen=screen, log=log)
        except (OSError, ValueError):
            pass
        finally:
            try:
                stream.close()
            except OSError:
                pass

    def _signal(self, child: _Child, signum: int) -> None:
        if child.proc is None or child.returncode is not None:
            return
        try:
            os.killpg(child.proc.pid, signum)
        except ProcessLookupError:
            pass
        except PermissionError:
            try:
                child.proc.send_signal(signum)
            except ProcessLookupError:
                pass

    def _timeouts(self, child: _Child) -> tuple[float, float]:
        spec = child.spec
        term = self.sigterm_timeout_s if spec.sigterm_timeout_s is None else spec.sigterm_timeout_s
        kill = self.sigkill_timeout_s if spec.sigkill_timeout_s is None else spec.sigkill_timeout_s
        return term, kill

    def _begin_stop(self, child: _Child, signum: int, now: float) -> None:
        child.restart_at = None
        if child.proc is None or child.returncode is not None or child.stop_stage:
            return
        term, kill = self._timeouts(child)
        if signum == signal.SIGTERM:
            child.stop_stage, child.stage_deadline = 2, now + kill
        else:
            child.stop_stage, child.stage_deadline = 1, now + term
        self._signal(child, signum)

    def _escalate(self, child: _Child, now: float, *, force: bool = False) -> None:
        if child.proc is None or child.returncode is not None or not child.stop_stage:
            return
        if not force and now < child.stage_deadline:
            return
        _, kill = self._timeouts(child)
        label = child.spec.label
        if child.stop_stage == 1:
            why = "on request" if force else "within its sigterm_timeout"
            self.out.launcher(f"{label} did not stop {why} after SIGINT: sending SIGTERM")
            child.stop_stage, child.stage_deadline = 2, now + kill
            child.escalated = True
            self._signal(child, signal.SIGTERM)
        elif child.stop_stage == 2:
            why = "on request" if force else "within its sigkill_timeout"
            self.out.launcher(f"{label} did not stop {why} after SIGTERM: sending SIGKILL")
            child.stop_stage = 3
            child.stage_deadline = float("inf")
            child.escalated = True
            self._signal(child, signal.SIGKILL)

    def _shutdown(self, reason: str, signum: int, now: float) -> None:
        if self._shutdown_reason is None:
            self._shutdown_reason = reason
            self.out.launcher(f"shutting down: {reason}")
        for child in self.children:
            self._begin_stop(child, signum, now)

    def _reap(self, child: _Child) -> int | None:
        if child.proc is None or child.returncode is not None:
            return None
        rc = child.proc.poll()
        if rc is None:
            return None
        child.returncode = rc
        for thread in child.readers:
            thread.join(timeout=2.0)
        return rc

    # -- main loop -------------------------------------------------------------------------

    def run(self) -> int:
        """Run until shutdown; returns the launcher's exit code (main thread only)."""
        previous = {
            sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)
        }
        try:
            return self._run()
        finally:
            self._kill_leftovers()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.out.close()

    def _run(self) -> int:
        if not self.children:
            self.out.launcher("nothing to launch")
            return EXIT_OK
        for child in self.children:
            if self._pending_signals:
                break
            if not self._start(child):
                self._failure = f"{child.spec.label} could not be started"
                self._shutdown(self._failure, signal.SIGINT, time.monotonic())
                break
        while True:
            now = time.monotonic()
            while self._pending_signals:
                signum = self._pending_signals.pop(0)
                if self._shutdown_reason is None:
                    self._shutdown_signal = signum
                    self._shutdown(f"received {_signal_name(signum)}", signum, now)
                else:
                    self.out.launcher(f"received {_signal_name(signum)} again: escalating")
                    for child in self.children:
                        self._escalate(child, now, force=True)
            for child in self.children:
                rc = self._reap(child)
                if rc is None:
                    continue
                label = child.spec.label
                self.out.launcher(f"{label} {describe_exit(rc)}")
                if self._shutdown_reason is not None:
                    continue
                spec = child.spec
                max_retries = spec.respawn_max_retries
                retries_left = max_retries < 0 or child.respawns < max_retries
                if spec.respawn and retries_left:
                    child.respawns += 1
                    child.restart_at = now + spec.respawn_delay_s
                    self.out.launcher(
                        f"respawning {label} in {spec.respawn_delay_s:g} s "
                        f"(respawn {child.respawns})"
                    )
                    continue
                self._failure = f"{label} {describe_exit(rc)}"
                self._shutdown(self._failure, signal.SIGINT, now)
            for child in self.children:
                if child.restart_at is not None and now >= child.restart_at:
                    child.restart_at = None
                    if not self._start(child):
                        self._failure = f"{child.spec.label} could not be restarted"
                        self._shutdown(self._failure, signal.SIGINT, now)
            if self._shutdown_reason is not None:
                for child in self.children:
                    self._escalate(child, now)
                if all(c.proc is None or c.returncode is not None for c in self.children):
                    break
            time.sleep(_POLL_PERIOD_S)
        return self._exit_code()

    def _exit_code(self) -> int:
        if self._failure is not None:
            self.out.launcher(f"exiting with failure: {self._failure}")
            return EXIT_RUNTIME_FAILURE
        unclean = []
        forwarded = self._shutdown_signal or signal.SIGINT
        clean_codes = {0, -forwarded, 128 + forwarded}
        for child in self.children:
            if child.proc is None:
                continue
            rc = child.returncode
            if child.escalated:
                unclean.append(f"{child.spec.label} had to be stopped with SIGTERM/SIGKILL")
            elif rc not in clean_codes:
                unclean.append(f"{child.spec.label} {describe_exit(rc or 0)}")
        if unclean:
            self.out.launcher("unclean shutdown: " + "; ".join(unclean))
            return EXIT_RUNTIME_FAILURE
        self.out.launcher("all processes stopped cleanly")
        return EXIT_OK

    def _kill_leftovers(self) -> None:
        """Last resort (e.g. an exception in the loop): never leave children behind."""
        for child in self.children:
            if child.proc is not None and child.proc.poll() is None:
                self._signal(child, signal.SIGKILL)
                try:
                    child.proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    pass


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def default_log_dir(environ: Mapping[str, str]) -> Path:
    """``ROS_LOG_DIR`` or ``ROS_HOME/log`` or ``~/.ros/log``, plus a unique run directory."""
    base = environ.get("ROS_LOG_DIR")
    if not base:
        home = environ.get("ROS_HOME") or os.path.join("~", ".ros")
        base = os.path.join(home, "log")
    stamp = datetime.datetime.now().strftime("%Y-%m-%d-%H-%M-%S-%f")
    return Path(os.path.expanduser(base)) / f"{stamp}-{socket.gethostname()}-{os.getpid()}"


def format_arguments(desc: LaunchDescription) -> str:
    """``--list-args`` text, in the style of ``ros2 launch --show-args``."""
    lines = ["Arguments (pass arguments as '<name>:=<value>'):"]
    args = desc.arguments
    if not args:
        lines.append("\n  No arguments.")
    for arg in args:
        lines.append("")
        lines.append(f"    '{arg.name}':")
        lines.append(f"        {arg.description or 'no description given'}")
        if arg.choices is not None:
            lines.append(f"        Valid choices are: {list(arg.choices)}")
        if arg.default_source is None:
            lines.append("        (required)")
        else:
            lines.append(f"        (default: '{arg.default_source}')")
    return "\n".join(lines) + "\n"


def format_dry_run(result: EvaluationResult) -> str:
    lines = []
    for node in result.nodes:
        env = "".join(f"{k}={shlex.quote(v)} " for k, v in node.env.items())
        env = f"env {env}" if env else ""
        lines.append(f"[{node.label}] {env}{shlex.join(node.cmd)}")
    if not lines:
        lines.append("(no nodes to start)")
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="excavator_launch",
        description=(
            "Run a ROS 2 YAML launch file (a strict subset of the format; see docs/launch.md). "
            f"Default file: {PACKAGE}'s launch/{DEFAULT_LAUNCH_FILE}."
        ),
        epilog="Examples: excavator_launch record:=false | excavator_launch --dry-run "
        "time_mode:=lockstep use_sim_time:=true | excavator_launch path/to/x.launch.yaml",
    )
    parser.add_argument(
        "items",
        nargs="*",
        metavar="[file | package file] [name:=value ...]",
        help="launch file (path, or package + file name as in ros2 launch) and arguments",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="print the resolved command lines and exit"
    )
    parser.add_argument(
        "--list-args",
        "--show-args",
        "-s",
        action="store_true",
        dest="list_args",
        help="list the file's arguments and exit",
    )
    parser.add_argument(
        "--sigterm-timeout",
        type=float,
        default=DEFAULT_SIGTERM_TIMEOUT_S,
        metavar="S",
        help="seconds from SIGINT to SIGTERM on shutdown "
        "(default %(default)s; a node's sigterm_timeout wins)",
    )
    parser.add_argument(
        "--sigkill-timeout",
        type=float,
        default=DEFAULT_SIGKILL_TIMEOUT_S,
        metavar="S",
        help="seconds from SIGTERM to SIGKILL on shutdown "
        "(default %(default)s; a node's sigkill_timeout wins)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point of ``excavator_launch``."""
    parser = build_parser()
    options = parser.parse_args(argv)
    positional = [i for i in options.items if ":=" not in i]
    arguments = [i for i in options.items if ":=" in i]
    environ = dict(os.environ)
    ament = AmentIndex.from_environ(environ)
    try:
        if len(positional) == 0:
            path = find_default_launch_file(ament)
        elif len(positional) == 1:
            path = Path(positional[0])
        elif len(positional) == 2:
            path = find_package_launch_file(ament, positional[0], positional[1])
        else:
            parser.error(f"too many positional arguments: {positional}")
        desc = load_launch_file(path)
        if options.list_args:
            sys.stdout.write(format_arguments(desc))
            return EXIT_OK
        result = evaluate(
            desc,
            parse_cli_arguments(arguments),
            environ=environ,
            ament=ament,
            sigterm_timeout_s=options.sigterm_timeout,
            sigkill_timeout_s=options.sigkill_timeout,
        )
    except LaunchError as exc:
        sys.stderr.write(f"excavator_launch: error: {exc}\n")
        return EXIT_LAUNCH_FILE_ERROR
    if options.dry_run:
        sys.stdout.write(format_dry_run(result))
        return EXIT_OK
    supervisor = Supervisor(
        result.nodes,
        environ=environ,
        ament=ament,
        log_dir=default_log_dir(environ),
        sigterm_timeout_s=options.sigterm_timeout,
        sigkill_timeout_s=options.sigkill_timeout,
    )
    supervisor.out.launcher(f"launch file {desc.path}")
    return supervisor.run()


if __name__ == "__main__":
    sys.exit(main())
