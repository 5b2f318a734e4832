"""YAML configuration files and ROS parameters -> frozen, validated dataclasses.

Every component's parameters are a frozen dataclass (SI units in field names, validated in
``__post_init__``). This module is THE converter from parsed YAML / plain parameter values to
such a dataclass, for every file the project reads (machine, plant and model files, the nodes'
ROS parameter files, the tools) and for the nodes' ROS parameters (``nodes/params.py`` only maps
rclpy values to plain Python values and calls :func:`from_mapping`). One rule set:

- the file must be a regular file (no FIFO, device, ``/dev/zero`` link) of at most
  :data:`MAX_CONFIG_BYTES`; it is never blocked on;
- a duplicate key at any level is an error naming the file, the key and both lines;
- an unknown key is an error naming the file and the key path, with the expected keys;
- **files are complete**: every field must be in the file, except optional fields whose
  default is ``None`` (an omitted optional section, e.g. ``friction.cylinder``, means "none").
  A node's ROS parameter files (``--params-file``, several are merged in order, later ones
  win) must together set every parameter of the node; ``-p name:=value`` overrides on top.
  A node started without any ``--params-file`` runs on its dataclass defaults, which equal the
  shipped ``config/*.yaml`` (tests check it). Inline mappings (``from_mapping`` without
  ``complete``) may omit fields that have defaults;
- a value of the wrong type or shape (e.g. a list of 2 where 3 joints are expected) is an
  error naming the file and key;
- non-finite floats and absurd magnitudes (``|x| > MAX_ABS_FLOAT``, e.g. ``1e308``) are
  rejected everywhere; field-specific ranges are the dataclass's ``__post_init__``;
- a ``ValueError`` raised by a dataclass's own validation is re-raised as :class:`ConfigError`
  naming the file and the key (the field its message starts with, else the section).

Supported field types: ``float``, ``int``, ``bool``, ``str``, ``tuple[float, ...]`` (any
length), ``tuple[T, T, T]`` (fixed length), nested ``tuple[tuple[float, ...], ...]``,
``dict[str, float]``, nested dataclasses and ``Optional[...]`` of those. ``float`` accepts
integers and numbers PyYAML leaves as strings (``1e6``, YAML 1.1 wants ``1.0e+6``); ``bool``
accepts only ``true``/``false``; ``int`` accepts no float; ``str`` accepts no number.

ROS-free: used by the nodes, the cacher, the experiments, the tools and the tests alike.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import re
import stat
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import yaml

from .errors import ConfigError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")

#: Plain decimal/scientific numbers, which PyYAML leaves as strings when written like ``1e6``.
_FLOAT_RE = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")

#: Largest config / trajectory file read, bytes (the shipped ones are < 10 kB).
MAX_CONFIG_BYTES = 4 * 1024 * 1024
#: Largest magnitude of any float parameter; beyond it a value is nonsense (e.g. ``1e308``,
#: which overflows downstream). The largest shipped value is 1.8e7 (supply pressure, Pa).
MAX_ABS_FLOAT = 1.0e12
#: Largest magnitude of any integer parameter.
MAX_ABS_INT = 2**53

__all__ = [
    "ConfigError",
    "MAX_ABS_FLOAT",
    "MAX_CONFIG_BYTES",
    "UniqueKeyLoader",
    "check_joint_vector",
    "convert_value",
    "describe_type",
    "from_mapping",
    "load_dataclass",
    "load_yaml",
    "parse_yaml",
    "read_regular_file",
    "to_mapping",
]


# --------------------------------------------------------------------------- reading files
def read_regular_file(
    path: str | os.PathLike[str],
    *,
    max_bytes: int = MAX_CONFIG_BYTES,
    what: str = "config file",
    error: type[ConfigError] = ConfigError,
) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``, without ever blocking.

    Refuses (with ``error`` naming the file) a missing or unreadable file, anything that is
    not a regular file after following symlinks (a FIFO, ``/dev/zero``, a device, a
    directory) and a file larger than ``max_bytes``. The file is opened ``O_NONBLOCK`` and
    checked again with ``fstat`` (no race with a file swapped for a FIFO).
    """
    src = os.fspath(path)

    def refuse(st: os.stat_result) -> None:
        if not stat.S_ISREG(st.st_mode):
            kind = (
                "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a character device" if stat.S_ISCHR(st.st_mode)
                else "a block device" if stat.S_ISBLK(st.st_mode)
                else "a directory" if stat.S_ISDIR(st.st_mode)
                else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "not a regular file"
            )
            raise error(f"cannot read {what}: {kind}, not a regular file", file=src)
        if st.st_size > max_bytes:
            raise error(
                f"cannot read {what}: {st.st_size} bytes, more than the limit of {max_bytes}",
                file=src,
            )

    try:
        refuse(os.stat(src))
        fd = os.open(src, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise error(f"cannot read {what} ({exc.strerror})", file=src) from exc
    try:
        refuse(os.fstat(fd))
        chunks, n = [], 0
        while True:
            b = os.read(fd, min(1 << 20, max_bytes + 1 - n))
            if not b:
                break
            chunks.append(b)
            n += len(b)
            if n > max_bytes:
                raise error(f"cannot read {what}: more than {max_bytes} bytes", file=src)
        return b"".join(chunks)
    except OSError as exc:
        raise error(f"cannot read {what} ({exc.strerror})", file=src) from exc
    finally:
        os.close(fd)


class DuplicateKeyError(yaml.YAMLError):
    """A mapping has the same key twice (line numbers from 1)."""

    def __init__(self, key: Any, line: int, first_line: int) -> None:
        self.key, self.line, self.first_line = key, line, first_line
        super().__init__(f"duplicate key {key!r} on line {line} (first on line {first_line})")


#: libyaml's parser when PyYAML was built with it (5-10x faster on trajectory files: a goal's
#: validation parses one while the controller runs), else the pure-Python one
_BaseSafeLoader: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class UniqueKeyLoader(_BaseSafeLoader):  # type: ignore[valid-type,misc]
    """SafeLoader that refuses duplicate mapping keys (PyYAML silently keeps the last one)."""


def _construct_mapping(
    loader: UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False
) -> dict[Any, Any]:
    seen: dict[Any, Any] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            first = seen.get(key)
        except TypeError:  # unhashable key: SafeLoader reports it
            break
        if first is not None:
            raise DuplicateKeyError(key, key_node.start_mark.line + 1, first.line + 1)
        seen[key] = key_node.start_mark
    return yaml.constructor.SafeConstructor.construct_mapping(loader, node, deep)


UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def parse_yaml(
    path: str | os.PathLike[str],
    *,
    what: str = "config file",
    error: type[ConfigError] = ConfigError,
    max_bytes: int = MAX_CONFIG_BYTES,
) -> Any:
    """Read and parse a YAML file strictly (regular file, size bound, UTF-8, no duplicate
    keys). Returns whatever the document is (``None`` for an empty file).

    Raises:
        ``error`` (a :class:`ConfigError`) naming the file (and the line for syntax errors).
    """
    src = os.fspath(path)
    raw = read_regular_file(src, max_bytes=max_bytes, what=what, error=error)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"cannot read {what}: not UTF-8 text ({exc})", file=src) from exc
    try:
        stream = io.StringIO(text)
        stream.name = src  # YAML marks name the file (both parsers)
        loader = UniqueKeyLoader(stream)
        try:
            return loader.get_single_data()
        finally:
            loader.dispose()
    except DuplicateKeyError as exc:
        raise error(
            f"duplicate key '{exc.key}' on line {exc.line} (first on line {exc.first_line}); "
            f"a YAML mapping must not repeat a key",
            file=src,
            key=str(exc.key),
        ) from None
    except yaml.YAMLError as exc:
        text = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        raise error(f"invalid YAML: {text}", file=src) from exc
    except RecursionError:
        raise error("invalid YAML: nested too deeply", file=src) from None


def load_yaml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a YAML file whose top level is a mapping (see :func:`parse_yaml`).

    Raises:
        ConfigError: the file is missing, not a regular file, too large, unparsable, has a
            duplicate key, is empty, or its top level is not a mapping.
    """
    src = os.fspath(path)
    data = parse_yaml(src)
    if data is None:
        raise ConfigError("the file is empty (expected a mapping of keys)", file=src)
    if not isinstance(data, dict):
        raise ConfigError(f"top level must be a mapping, got {type(data).__name__}", file=src)
    return data


def _join(key: str, sub: str | int) -> str:
    if isinstance(sub, int):
        return f"{key}[{sub}]"
    return f"{key}.{sub}" if key else sub


def _fail(file: str, key: str, msg: str) -> ConfigError:
    what = f"key '{key}': " if key else ""
    return ConfigError(f"{what}{msg}", file=file or None, key=key or None)


_NAMES = {float: "number", int: "integer", bool: "boolean (true or false)", str: "string"}
_PLURAL = {float: "numbers", int: "integers", bool: "booleans", str: "strings"}


def describe_type(tp: Any) -> str:
    """``a number``, ``a list of 3 integers``, ... (for error messages)."""
    if tp in _NAMES:
        return f"a {_NAMES[tp]}"
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        elem = args[0] if args else Any
        n = "" if (len(args) == 2 and args[1] is Ellipsis) else f"{len(args)} "
        return f"a list of {n}{_PLURAL.get(elem, 'values')}"
    return f"a {getattr(tp, '__name__', str(tp))}"


def _short(value: Any) -> str:
    r = repr(value)
    return r if len(r) <= 80 else r[:77] + "..."


def convert_value(
    tp: Any, value: Any, file: str = "", key: str = "", *, complete: bool = False
) -> Any:
    """Convert one plain value (parsed YAML, or a ROS parameter's Python value) to field type
    ``tp``, strictly (see module docstring). Raises :class:`ConfigError` naming file and key."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if value is None and len(non_none) < len(args):
            return None
        if len(non_none) == 1:
            return convert_value(non_none[0], value, file, key, complete=complete)
        raise _fail(file, key, f"unsupported union type {tp}")
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise _fail(file, key, f"expected a mapping, got {_short(value)}")
        return from_mapping(tp, value, file=file, key=key, complete=complete)
    if tp is float:
        if isinstance(value, str) and _FLOAT_RE.match(value.strip()):
            value = float(value)  # PyYAML (YAML 1.1) reads `1e6` / `18.0e6` as strings
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(file, key, f"expected a number, got {_short(value)}")
        try:
            v = float(value)
        except OverflowError:
            v = math.inf
        if not math.isfinite(v):
            raise _fail(file, key, f"must be finite, got {_short(value)}")
        if abs(v) > MAX_ABS_FLOAT:
            raise _fail(file, key, f"absurd magnitude {v:g} (|value| must be <= {MAX_ABS_FLOAT:g})")
        return v
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(file, key, f"expected an integer, got {_short(value)}")
        if abs(value) > MAX_ABS_INT:
            raise _fail(file, key, f"absurd magnitude {value} (|value| must be <= 2**53)")
        return int(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise _fail(file, key, f"expected a boolean (true or false), got {_short(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise _fail(file, key, f"expected a string, got {_short(value)}")
        if "\x00" in value:
            raise _fail(file, key, "a string must not contain NUL characters")
        return value
    if origin is tuple:
        if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Iterable):
            raise _fail(file, key, f"expected {describe_type(tp)}, got {_short(value)}")
        value = list(value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(
                convert_value(args[0], v, file, _join(key, i)) for i, v in enumerate(value)
            )
        if len(value) != len(args):
            raise _fail(
                file, key, f"expected {describe_type(tp)}, got {len(value)} values {_short(value)}"
            )
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(convert_value(a, v, file, _join(key, i)) for i, (a, v) in pairs)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise _fail(file, key, f"expected a mapping, got {_short(value)}")
        kt, vt = args
        return {
            convert_value(kt, k, file, key): convert_value(vt, v, file, _join(key, str(k)))
            for k, v in value.items()
        }
    if tp is Any:
        return value
    raise _fail(file, key, f"unsupported field type {tp}")


def _required(f: dataclasses.Field[Any], complete: bool) -> bool:
    """Must a file / mapping name this field? (module docstring: files are complete)"""
    no_default = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    if no_default:
        return True
    return complete and f.default is not None


def validation_key(exc: BaseException, fields: Iterable[str]) -> tuple[str | None, str]:
    """(field, message) of a dataclass's validation error whose message starts with a field
    name: ``"rate_hz: must be > 0"`` -> ``("rate_hz", "must be > 0")``; ``"rate_hz must be >
    0"`` -> ``("rate_hz", "rate_hz must be > 0")``; otherwise ``(None, message)``."""
    msg = str(exc)
    m = re.match(r"^([A-Za-z_][A-Za-z0-9_]*)(:?)", msg)
    if m and m.group(1) in set(fields):
        if m.group(2):
            return m.group(1), msg[m.end():].strip() or msg
        if msg[m.end():m.end() + 1] in (" ", "["):
            return m.group(1), msg
    return None, msg


def from_mapping(
    cls: type[T],
    data: Mapping[str, Any],
    *,
    file: str = "",
    key: str = "",
    complete: bool = False,
) -> T:
    """Build dataclass ``cls`` from ``data``, strictly (see module docstring).

    Args:
        cls: a dataclass type.
        data: the parsed YAML mapping for it (or plain parameter values).
        file: file name for error messages.
        key: dotted key path of ``data`` inside the file, for error messages.
        complete: every field must be given except those defaulting to ``None`` (files);
            otherwise fields with defaults may be omitted (inline data).

    Raises:
        ConfigError: naming the file and the key.
    """
    if not isinstance(data, Mapping):
        raise _fail(file, key, f"expected a mapping, got {_short(data)}")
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
            if _required(f, complete):
                raise _fail(file, _join(key, name), "missing required key")
            continue
        kwargs[name] = convert_value(
            hints[name], data[name], file, _join(key, name), complete=complete
        )
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError, ArithmeticError) as exc:
        field, rest = validation_key(exc, fields)
        if field is not None:
            raise _fail(file, _join(key, field), rest) from exc
        raise _fail(file, key or cls.__name__, str(exc)) from exc


def load_dataclass(
    cls: type[T], path: str | Path, *, section: str | None = None, complete: bool = True
) -> T:
    """Load ``cls`` from a YAML file (optionally from one top-level ``section`` of it); the
    file must be complete (module docstring) unless ``complete=False``."""
    data = load_yaml(path)
    if section is not None:
        if section not in data:
            raise _fail(str(path), section, "missing required key")
        extra = [k for k in data if k != section]
        if extra:
            raise _fail(str(path), extra[0], f"unknown key (expected only '{section}')")
        return from_mapping(cls, data[section], file=str(path), key=section, complete=complete)
    return from_mapping(cls, data, file=str(path), complete=complete)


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
    name: str, v: tuple[float, ...], *, positive: bool = False, nonneg: bool = False, n: int = 3
) -> None:
    """Validate a per-joint parameter in a dataclass's ``__post_init__``: ``n`` values (boom,
    arm, bucket), optionally all > 0 or all >= 0. Raises ValueError naming the field."""
    if len(v) != n:
        raise ValueError(f"{name}: expected {n} values (boom, arm, bucket), got {len(v)}")
    if positive and any(x <= 0 for x in v):
        raise ValueError(f"{name}: every value must be > 0, got {list(v)}")
    if nonneg and any(x < 0 for x in v):
        raise ValueError(f"{name}: every value must be >= 0, got {list(v)}")
