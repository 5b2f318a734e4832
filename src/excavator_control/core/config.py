"""YAML configuration files -> frozen, validated dataclasses.

Every component's parameters are a frozen dataclass (SI units in field names, validated in
``__post_init__``). This module builds such a dataclass from a parsed YAML mapping, strictly:

- an unknown key is an error naming the file and the key path, with the expected keys;
- a missing key (a field without a default) is an error naming the file and key;
- a value of the wrong type or shape (e.g. a list of 2 where 3 joints are expected) is an
  error naming the file and key;
- a ``ValueError`` raised by a dataclass's own validation is re-raised as :class:`ConfigError`
  naming the file and the key of that dataclass.

Supported field types: ``float``, ``int``, ``bool``, ``str``, ``tuple[float, ...]`` (any
length), ``tuple[T, T, T]`` (fixed length), nested ``tuple[tuple[float, ...], ...]``,
``dict[str, float]``, nested dataclasses and ``Optional[...]`` of those. ``float`` accepts YAML
integers and numbers PyYAML leaves as strings (``1e6``, YAML 1.1 wants ``1.0e+6``); ``bool`` accepts only ``true``/``false``; non-finite floats are rejected everywhere.

ROS-free: used by the nodes, the cacher, the experiments and the tests alike.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from .errors import ConfigError

T = TypeVar("T")

#: Plain decimal/scientific numbers, which PyYAML leaves as strings when written like ``1e6``.
_FLOAT_RE = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")

__all__ = [
    "ConfigError",
    "load_yaml",
    "from_mapping",
    "load_dataclass",
    "to_mapping",
    "check_joint_vector",
]


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML file whose top level is a mapping.

    Raises:
        ConfigError: the file is missing, unparsable, or its top level is not a mapping.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read config file ({exc.strerror})", file=str(p)) from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"invalid YAML: {exc}", file=str(p)) from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"top level must be a mapping, got {type(data).__name__}", file=str(p))
    return data


def _join(key: str, sub: str | int) -> str:
    if isinstance(sub, int):
        return f"{key}[{sub}]"
    return f"{key}.{sub}" if key else sub


def _fail(file: str, key: str, msg: str) -> ConfigError:
    what = f"key '{key}': " if key else ""
    return ConfigError(f"{what}{msg}", file=file or None, key=key or None)


def _convert(tp: Any, value: Any, file: str, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if value is None and len(non_none) < len(args):
            return None
        if len(non_none) == 1:
            return _convert(non_none[0], value, file, key)
        raise _fail(file, key, f"unsupported union type {tp}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise _fail(file, key, f"expected a mapping, got {type(value).__name__}")
        return from_mapping(tp, value, file=file, key=key)
    if tp is float:
        if isinstance(value, str) and _FLOAT_RE.match(value.strip()):
            value = float(value)  # PyYAML (YAML 1.1) reads `1e6` / `18.0e6` as strings
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(file, key, f"expected a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise _fail(file, key, f"must be finite, got {value!r}")
        return v
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(file, key, f"expected an integer, got {value!r}")
        return int(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise _fail(file, key, f"expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise _fail(file, key, f"expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _fail(file, key, f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, file, _join(key, i)) for i, v in enumerate(value))
        if len(value) != len(args):
            raise _fail(file, key, f"expected a list of {len(args)} values, got {len(value)}")
        return tuple(
            _convert(a, v, file, _join(key, i)) for i, (a, v) in enumerate(zip(args, value))
        )
    if origin is dict:
        if not isinstance(value, Mapping):
            raise _fail(file, key, f"expected a mapping, got {value!r}")
        kt, vt = args
        return {
            _convert(kt, k, file, key): _convert(vt, v, file, _join(key, str(k)))
            for k, v in value.items()
        }
    if tp is Any:
        return value
    raise _fail(file, key, f"unsupported field type {tp}")


def from_mapping(cls: type[T], data: Mapping[str, Any], *, file: str = "", key: str = "") -> T:
    """Build dataclass ``cls`` from ``data``, strictly (see module docstring).

    Args:
        cls: a dataclass type.
        data: the parsed YAML mapping for it.
        file: file name for error messages.
        key: dotted key path of ``data`` inside the file, for error messages.
    """
    if not isinstance(data, Mapping):
        raise _fail(file, key, f"expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise _fail(
            file,
            _join(key, str(unknown[0])),
            f"unknown key (expected one of: {', '.join(sorted(fields))})",
        )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise _fail(file, _join(key, name), "missing required key")
            continue
        kwargs[name] = _convert(hints[name], data[name], file, _join(key, name))
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise _fail(file, key or cls.__name__, str(exc)) from exc


def load_dataclass(cls: type[T], path: str | Path, *, section: str | None = None) -> T:
    """Load ``cls`` from a YAML file (optionally from one top-level ``section`` of it)."""
    data = load_yaml(path)
    if section is not None:
        if section not in data:
            raise _fail(str(path), section, "missing required key")
        extra = [k for k in data if k != section]
        if extra:
            raise _fail(str(path), extra[0], f"unknown key (expected only '{section}')")
        return from_mapping(cls, data[section], file=str(path), key=section)
    return from_mapping(cls, data, file=str(path))


def to_mapping(obj: Any) -> Any:
    """Dataclass (nested) -> plain dict/list structure, e.g. for hashing or table metadata."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_mapping(v) for k, v in obj.items()}
    return obj


def check_joint_vector(
    name: str, v: tuple, *, positive: bool = False, nonneg: bool = False, n: int = 3
) -> None:
    """Validate a per-joint parameter in a dataclass's ``__post_init__``: ``n`` values (boom,
    arm, bucket), optionally all > 0 or all >= 0. Raises ValueError naming the field."""
    if len(v) != n:
        raise ValueError(f"{name}: expected {n} values (boom, arm, bucket), got {len(v)}")
    if positive and any(x <= 0 for x in v):
        raise ValueError(f"{name}: every value must be > 0, got {list(v)}")
    if nonneg and any(x < 0 for x in v):
        raise ValueError(f"{name}: every value must be >= 0, got {list(v)}")
