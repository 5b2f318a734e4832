"""ROS 2 ``--params-file`` YAML read strictly: one node's parameters from one or more files.

Node-name matching and flattening as rclpy does, then :func:`.config.from_mapping` for the
frozen dataclasses (the one converter), so every node and tool refuses the same mistakes.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

from .config import _fail, _required, _short, convert_value, parse_yaml, validation_key
from .errors import ConfigError

T = TypeVar("T")

__all__ = ["RCLPY_PARAMETERS", "load_node_params", "load_params_files"]


def _match_node(pattern: str, fqn: str) -> bool:
    """rcl's node-name matching of a params-file section (``/**``, ``/*``, ``name``,
    ``/ns/name``, ``/**/name``) against the node's fully qualified name ``/ns/name``."""
    pat = [p for p in pattern.strip("/").split("/") if p]
    name = [p for p in fqn.strip("/").split("/") if p]
    if not pattern.startswith("/") and len(pat) == 1 and pat[0] not in ("*", "**"):
        return bool(name) and name[-1] == pat[0]  # a bare node name matches in any namespace

    def rec(i: int, j: int) -> bool:
        if i == len(pat):
            return j == len(name)
        if pat[i] == "**":
            return any(rec(i + 1, k) for k in range(j, len(name) + 1))
        if j == len(name):
            return False
        return (pat[i] == "*" or pat[i] == name[j]) and rec(i + 1, j + 1)

    return rec(0, 0)


def _flatten(prefix: str, value: Any, out: dict[str, Any], file: str) -> None:
    if isinstance(value, Mapping):
        if not value:
            raise _fail(file, prefix, "an empty mapping is not a parameter value")
        for k, v in value.items():
            if not isinstance(k, str) or not k:
                raise _fail(file, prefix, f"parameter names must be strings, got {k!r}")
            _flatten(f"{prefix}.{k}" if prefix else k, v, out, file)
    else:
        out[prefix] = value


def load_params_files(
    paths: Iterable[str | os.PathLike[str]], node_fqn: str
) -> dict[str, tuple[Any, str]]:
    """The parameters a node gets from ROS params files, read strictly.

    Each file must be a mapping of node-name sections (``/**``, ``/name``, ``name``, ...) to
    ``{ros__parameters: {...}}``; nested parameter mappings are flattened with ``.`` as rcl
    does. Sections that match ``node_fqn`` are merged in file order (later ones win). A file
    with no section for the node is an error (wrong root: it would silently give defaults).

    Returns:
        ``{parameter: (value, file)}``.

    Raises:
        ConfigError: naming the file and key (empty, not a mapping, wrong root, a section
            without ``ros__parameters`` or with other keys, duplicate keys, ...).
    """
    out: dict[str, tuple[Any, str]] = {}
    for path in paths:
        src = os.fspath(path)
        data = parse_yaml(src, what="parameter file")
        if data is None:
            raise ConfigError("the parameter file is empty", file=src)
        if not isinstance(data, dict):
            raise ConfigError(
                f"top level must be a mapping of node names (e.g. '/**:'), got "
                f"{type(data).__name__}",
                file=src,
            )
        found = False
        for section, body in data.items():
            if not isinstance(section, str) or not section:
                raise _fail(src, str(section), "a section must be a node name such as '/**'")
            if not _match_node(section, node_fqn):
                continue
            found = True
            if not isinstance(body, Mapping) or set(body) != {"ros__parameters"}:
                got = list(body) if isinstance(body, Mapping) else _short(body)
                raise _fail(src, section, f"expected exactly one key 'ros__parameters', got {got}")
            params = body["ros__parameters"]
            if not isinstance(params, Mapping) or not params:
                raise _fail(
                    src, f"{section}.ros__parameters",
                    f"expected a mapping of parameters, got {_short(params)}",
                )
            flat: dict[str, Any] = {}
            _flatten("", params, flat, src)
            for k, v in flat.items():
                out[k] = (v, src)
        if not found:
            raise ConfigError(
                f"no section for node '{node_fqn}' (sections: "
                f"{', '.join(map(str, data)) or 'none'}; expected '/**:' or "
                f"'{node_fqn.rsplit('/', 1)[-1]}:' with 'ros__parameters:' below)",
                file=src,
            )
    return out


#: Parameters rclpy declares on every node: allowed in any node's params file.
RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")


def load_node_params(
    paths: Iterable[str | os.PathLike[str]] | str | os.PathLike[str],
    node_fqn: str,
    classes: Iterable[type],
) -> tuple[Any, ...]:
    """A node's parameter dataclasses from its ROS params files, with the nodes' rules (module
    docstring): strict files, every parameter set, no unknown one, the one converter.

    The same rules ``nodes/params.py`` applies to a running node, without ROS: for tools,
    tests and ``excavator_launch``-style checks.

    Args:
        paths: the params file(s), in ``--params-file`` order.
        node_fqn: the node's fully qualified name, e.g. ``/osc_controller``.
        classes: the node's parameter dataclasses (e.g. ``HardwareParams``,
            ``HardwareInterfaceParams``); their fields share one flat namespace.

    Returns:
        One instance per class, in order.

    Raises:
        ConfigError: naming the file and the parameter.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    files = [os.fspath(p) for p in paths]
    values = load_params_files(files, node_fqn)
    classes = list(classes)
    known: set[str] = set()
    for cls in classes:
        known |= {f.name for f in dataclasses.fields(cls) if f.init}
    for name, (_, src) in values.items():
        if name not in known and name not in RCLPY_PARAMETERS and not name.startswith(
            "qos_overrides."
        ):
            raise _fail(
                src, name, f"unknown parameter (expected one of: {', '.join(sorted(known))})"
            )
    out = []
    last = files[-1] if files else ""
    for cls in classes:
        hints = typing.get_type_hints(cls)
        kwargs: dict[str, Any] = {}
        source: dict[str, str] = {}
        for f in dataclasses.fields(cls):
            if not f.init:
                continue
            if f.name not in values:
                if _required(f, True):
                    raise _fail(
                        last, f.name, f"missing required parameter (file(s): {', '.join(files)})"
                    )
                continue
            value, src = values[f.name]
            source[f.name] = src
            tp = hints[f.name]
            if value == "" and typing.get_origin(tp) in (typing.Union, types.UnionType):
                value = None  # "" = unset optional, as on the ROS side
            kwargs[f.name] = convert_value(tp, value, src, f.name)
        try:
            out.append(cls(**kwargs))
        except (ValueError, TypeError, ArithmeticError) as exc:
            field, rest = validation_key(exc, kwargs)
            if field is not None:
                raise _fail(source.get(field, last), field, rest) from exc
            raise _fail(last, cls.__name__, str(exc)) from exc
    return tuple(out)
