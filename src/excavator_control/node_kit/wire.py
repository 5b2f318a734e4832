"""Hot-path messages to and from their CDR bytes, without rclpy's per-message conversion.

rclpy turns every message it takes into a Python object (the C struct's fields copied into a
new instance whose ``__init__`` and property setters check each field) and every message it
publishes back into a C struct. For the graph's 500 Hz messages that conversion is a third of
what the node spends per message (``bench/floor.py``: the floor's echo node 20 -> 14 % of a
core with raw subscriptions and prepared bytes, the same topics and types). This module does
the same work the middleware's own serializer does, for messages whose shape is known:

- :class:`Encoder`: a message of a fixed shape (its strings and sequence lengths taken from a
  prototype message) whose named numeric fields change per message. ``encode(*values)`` packs
  them with one precompiled :class:`struct.Struct` into the message's CDR bytes (little-endian
  plain CDR, the encapsulation ROS 2's DDS middlewares write), which
  ``Publisher.publish`` sends as they are.
- :class:`Decoder`: the fields a callback needs out of a raw subscription's bytes. It learns
  the shape (strings, sequence lengths) of the messages it receives from the first one, which
  goes through rclpy's own ``deserialize_message``; later messages of the same shape are read
  with one ``unpack_from`` and a comparison of every length and string against the learned
  ones. A message of another shape (a driver that renames its joints, another byte order or
  encoding) takes the rclpy path again, and the shape is learned anew (at most every
  ``Decoder.LEARN_INTERVAL_S``: a stream of odd messages costs rclpy's path, never more).

Correctness rests on two checks, not on the layout code alone: an encoder is verified at
construction by decoding its bytes with rclpy's ``deserialize_message`` (values and constant
fields must come back equal); when they do not (another middleware's encoding) it falls back
to typed messages (``fallback`` says why) and publishing works as before. A decoder adopts a
learned shape only when its fast read of that message equals rclpy's decoding of it.
``tests/test_wire.py`` compares both against rclpy on random values and shapes.

``EXCAVATOR_WIRE=typed`` in a node's environment turns this off (typed subscriptions and
messages, rclpy's conversion as before): the A/B of ``bench/bench_graph.py`` and a way out
should a middleware need it.
"""

from __future__ import annotations

import copy
import math
import operator
import os
import re
import struct
import time
from collections.abc import Callable, Sequence
from typing import Any

from excavator_control.core.errors import ConfigError, ExcavatorError

__all__ = ["Decoder", "Encoder", "UnsupportedLayout", "compile_layout", "node_encoder",
           "wire_enabled"]

#: environment variable: ``typed`` = rclpy's typed messages instead of this module
WIRE_ENV = "EXCAVATOR_WIRE"


def wire_enabled() -> bool:
    """False when ``EXCAVATOR_WIRE`` asks for typed messages; ConfigError for a value that is
    neither ``typed`` nor ``raw`` (naming the variable)."""
    value = os.environ.get(WIRE_ENV, "raw").strip().lower() or "raw"
    if value not in ("raw", "typed"):
        raise ConfigError(f"environment {WIRE_ENV}={value!r}: expected 'raw' or 'typed'")
    return value == "raw"


#: plain CDR, little-endian: the first two bytes of the encapsulation header
CDR_LE = b"\x00\x01"

_PRIMITIVES: dict[str, tuple[str, int]] = {
    "double": ("d", 8), "float": ("f", 4),
    "int8": ("b", 1), "uint8": ("B", 1), "int16": ("h", 2), "uint16": ("H", 2),
    "int32": ("i", 4), "uint32": ("I", 4), "int64": ("q", 8), "uint64": ("Q", 8),
    "boolean": ("?", 1),
}
_SEQUENCE = re.compile(r"^sequence<([^,>]+)(?:, *\d+)?>$")
_ARRAY = re.compile(r"^(.+)\[(\d+)\]$")
_STRING = re.compile(r"^string(?:<=\d+)?$")

#: a field of the layout: (kind, first value index, end index, the Python value on decode)
#: kinds: "num" (one number), "nums" (a numeric sequence / array), "str", "strs"
_Field = tuple[str, int, int, Any]


class UnsupportedLayout(ExcavatorError):
    """The message has a field this module does not lay out (wstring, byte arrays, ...), or a
    field named as variable is not numeric."""


class _Builder:
    """Walks a message instance and lays out its CDR bytes as one struct format."""

    def __init__(self) -> None:
        self.fmt: list[str] = ["<2s2x"]  # encapsulation: kind, options (the padding count)
        self.values: list[Any] = [CDR_LE]
        self.structural: list[int] = [0]  # lengths, counts and string bytes
        self.fields: dict[str, _Field] = {}
        self.pos = 0  # offset in the payload (alignment is relative to it)

    def _align(self, n: int) -> None:
        pad = -self.pos % n
        if pad:
            self.fmt.append(f"{pad}x")
            self.pos += pad

    def _item(self, code: str, size: int, value: Any, structural: bool = False) -> int:
        self.fmt.append(code)
        self.pos += size
        self.values.append(value)
        if structural:
            self.structural.append(len(self.values) - 1)
        return len(self.values) - 1

    def _string(self, s: str) -> None:
        b = s.encode("utf-8") + b"\0"
        self._align(4)
        self._item("I", 4, len(b), structural=True)
        self._item(f"{len(b)}s", len(b), b, structural=True)

    def _numbers(self, code: str, size: int, values: Sequence[Any]) -> tuple[int, int]:
        first = len(self.values)
        if len(values):
            self._align(size)
            self.fmt.append(f"{len(values)}{code}")
            self.pos += size * len(values)
            self.values.extend(values)
        return first, len(self.values)

    def message(self, msg: Any, prefix: str = "") -> None:
        for name, typ in msg.get_fields_and_field_types().items():
            self._field(prefix + name, typ, getattr(msg, name))

    def _field(self, path: str, typ: str, value: Any) -> None:
        if typ in _PRIMITIVES:
            code, size = _PRIMITIVES[typ]
            self._align(size)
            i = self._item(code, size, value)
            self.fields[path] = ("num", i, i + 1, None)
            return
        if _STRING.match(typ):
            self._string(value)
            self.fields[path] = ("str", len(self.values) - 1, len(self.values), value)
            return
        seq = _SEQUENCE.match(typ)
        arr = None if seq else _ARRAY.match(typ)
        if seq or arr:
            inner = (seq or arr).group(1)  # type: ignore[union-attr]
            n = len(value)
            if arr and n != int(arr.group(2)):
                raise UnsupportedLayout(f"{path}: {n} values for {typ}")
            if seq:
                self._align(4)
                self._item("I", 4, n, structural=True)
            if inner in _PRIMITIVES:
                code, size = _PRIMITIVES[inner]
                if code == "?" or (code in "bB" and isinstance(value, (bytes, bytearray))):
                    raise UnsupportedLayout(f"{path}: {typ}")
                a, b = self._numbers(code, size, list(value))
                self.fields[path] = ("nums", a, b, None)
                return
            if _STRING.match(inner):
                first = len(self.values)
                for s in value:
                    self._string(s)
                self.fields[path] = ("strs", first, len(self.values), tuple(value))
                return
            if "/" in inner:
                for k, v in enumerate(value):
                    self.message(v, f"{path}[{k}].")
                return
            raise UnsupportedLayout(f"{path}: {typ}")
        if "/" in typ:
            self.message(value, path + ".")
            return
        raise UnsupportedLayout(f"{path}: {typ}")


class _Layout:
    """One message shape: its struct, the prototype's values per item, the fields' items."""

    __slots__ = ("struct", "values", "structural", "fields", "signature", "_sig_get")

    def __init__(self, b: _Builder) -> None:
        self.struct = struct.Struct("".join(b.fmt))
        self.values = b.values
        self.structural = tuple(b.structural)
        self.fields = b.fields
        self._sig_get: Callable[[Sequence[Any]], tuple[Any, ...]] = operator.itemgetter(
            *self.structural)
        self.signature = self._sig_get(self.values)

    def matches(self, vals: Sequence[Any]) -> bool:
        """True if the unpacked ``vals`` have this shape (every length and string equal)."""
        return self._sig_get(vals) == self.signature


def compile_layout(msg: Any) -> _Layout:
    """The CDR layout of ``msg`` (little-endian plain CDR: the shape of this instance)."""
    b = _Builder()
    b.message(msg)
    # the payload is padded to 4 bytes by the middleware; the struct ends at the last field
    return _Layout(b)


def _one_tuple(v: tuple[Any, ...]) -> tuple[Any, ...]:
    return v


def _get_path(msg: Any, path: str) -> Any:
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


def _set_path(msg: Any, path: str, value: Any) -> None:
    *head, last = path.split(".")
    for part in head:
        msg = getattr(msg, part)
    setattr(msg, last, value)


def _plain(value: Any) -> Any:
    """A field's value as the decoders return it (sequences as tuples)."""
    if isinstance(value, (str, int, float, bool)):
        return value
    return tuple(value)


class Encoder:
    """CDR bytes of ``msg_type`` messages shaped like ``prototype``, ``variable`` fields set
    per message (numeric scalars and fixed-length numeric sequences).

    ``encode(*values)`` (one value per ``variable`` path, in order; a sequence as a list or
    tuple of its prototype's length) returns the bytes, or a typed message when the
    verification at construction failed (``fallback`` then says why): both publish alike.
    """

    def __init__(self, msg_type: type, prototype: Any, variable: Sequence[str],
                 typed: bool = False) -> None:
        self.msg_type = msg_type
        self.variable = tuple(variable)
        self._proto = copy.deepcopy(prototype)
        self.fallback = ""
        layout = compile_layout(self._proto)
        slots = []
        for path in self.variable:
            f = layout.fields.get(path)
            if f is None or f[0] not in ("num", "nums"):
                raise UnsupportedLayout(f"{msg_type.__name__}.{path}: not a numeric field")
            slots.append((f[1], f[2], f[0] == "num"))
        self._slots = tuple(slots)
        self._struct = layout.struct
        self._args = list(layout.values)
        if typed:
            self.fallback = f"{msg_type.__name__}: typed messages ({WIRE_ENV}=typed)"
        else:
            self._check(layout)

    def _check(self, layout: _Layout) -> None:
        """Decode test bytes with rclpy: on any difference fall back to typed messages."""
        try:
            from rclpy.serialization import deserialize_message

            values = []
            for k, (a, b, scalar) in enumerate(self._slots):
                proto = self._args[a]
                if isinstance(proto, float):
                    test: list[Any] = [1.5 + 0.25 * (k + j) for j in range(b - a)]
                else:
                    test = [int(k + j + 1) for j in range(b - a)]
                values.append(test[0] if scalar else test)
            want = copy.deepcopy(self._proto)
            for path, v in zip(self.variable, values, strict=True):
                _set_path(want, path, v)
            got: Any = deserialize_message(self._pack(values), self.msg_type)
            if got != want:
                raise ValueError("rclpy decodes the packed bytes to another message")
        except Exception as exc:  # noqa: BLE001 - any failure: the typed path, said once
            self.fallback = f"{self.msg_type.__name__}: typed messages ({exc})"

    def _pack(self, values: Sequence[Any]) -> bytes:
        args = self._args
        for (a, b, scalar), v in zip(self._slots, values, strict=True):
            if scalar:
                args[a] = v
            else:
                if len(v) != b - a:
                    raise ValueError(f"{self.msg_type.__name__}: {len(v)} values for a field "
                                     f"of {b - a}")
                args[a:b] = v
        try:
            return self._struct.pack(*args)
        except struct.error as exc:
            raise ValueError(f"{self.msg_type.__name__}: {exc}") from None

    def encode(self, *values: Any) -> Any:
        """The message with ``values`` (bytes; a typed message on the fallback path)."""
        if not self.fallback:
            return self._pack(values)
        msg = self._proto  # (prepared once, overwritten: as the nodes' typed messages were)
        for path, v in zip(self.variable, values, strict=True):
            _set_path(msg, path, v if isinstance(v, (int, float)) else list(v))
        return msg


def node_encoder(node: Any, msg_type: type, prototype: Any, variable: Sequence[str]) -> Encoder:
    """An :class:`Encoder` for ``node``'s publisher: typed messages when ``EXCAVATOR_WIRE``
    says so; one warning on the node's log when the check against rclpy fell back to them."""
    raw = wire_enabled()
    enc = Encoder(msg_type, prototype, variable, typed=not raw)
    if enc.fallback and raw:
        node.get_logger().warning(f"wire: {enc.fallback}")
    return enc


class Decoder:
    """``fields`` (paths such as ``header.stamp.sec``) out of ``msg_type``'s CDR bytes.

    ``decode(raw)`` returns one value per field: numbers as Python numbers, numeric sequences
    and string sequences as tuples, strings as str. Raises ValueError for bytes the
    middleware's own deserializer refuses. ``fast`` / ``slow`` count the two paths,
    ``learned`` the shapes adopted.
    """

    #: a new shape is learned at most this often (s, monotonic clock); in between, messages
    #: of other shapes take rclpy's path
    LEARN_INTERVAL_S = 0.05

    def __init__(self, msg_type: type, fields: Sequence[str]) -> None:
        self.msg_type = msg_type
        self.paths = tuple(fields)
        self._layout: _Layout | None = None
        #: the learned shape's reader: unpacked values + constants -> the fields
        self._pick: Callable[[tuple[Any, ...]], tuple[Any, ...]] = _one_tuple
        self._consts: tuple[Any, ...] = ()
        self._next_learn = -math.inf
        self._learnable = True  # False: a field this module does not lay out
        self.learned = 0
        self.fast = 0
        self.slow = 0

    def decode(self, raw: bytes) -> tuple[Any, ...]:
        lay = self._layout
        if lay is not None and len(raw) >= lay.struct.size:
            vals = lay.struct.unpack_from(raw)
            if lay.matches(vals):
                self.fast += 1
                return self._pick(vals + self._consts)
        return self._slow(raw)

    def _slow(self, raw: bytes) -> tuple[Any, ...]:
        from rclpy.serialization import deserialize_message

        self.slow += 1
        try:
            msg: Any = deserialize_message(raw, self.msg_type)
        except Exception as exc:  # noqa: BLE001 - the middleware's reason, as a ValueError
            raise ValueError(f"undecodable {self.msg_type.__name__} ({len(raw)} bytes): "
                             f"{exc}") from None
        out = tuple(_plain(_get_path(msg, p)) for p in self.paths)
        if self._learnable and raw[:2] == CDR_LE:
            now = time.monotonic()
            if now >= self._next_learn:
                self._next_learn = now + self.LEARN_INTERVAL_S
                self._learn(msg, raw, out)
        return out

    def _learn(self, msg: Any, raw: bytes, out: tuple[Any, ...]) -> None:
        try:
            lay = compile_layout(msg)
        except UnsupportedLayout:
            self._learnable = False  # this type cannot be read fast: stop trying
            return
        # one itemgetter over the unpacked values followed by the shape's constants (its
        # strings: part of the shape, so the learned values)
        keys: list[Any] = []
        consts: list[Any] = []
        for p in self.paths:
            f = lay.fields.get(p)
            if f is None:
                raise KeyError(f"{self.msg_type.__name__} has no field {p!r}")
            kind, a, b, const = f
            if kind in ("str", "strs"):
                keys.append(len(lay.values) + len(consts))
                consts.append(const if kind == "str" else tuple(const))
            else:
                keys.append(a if kind == "num" else slice(a, b))
        get = operator.itemgetter(*keys)
        pick: Callable[[tuple[Any, ...]], tuple[Any, ...]] = get
        if len(keys) == 1:  # (an itemgetter of one key returns the item, not a tuple)
            pick = lambda v: (get(v),)  # noqa: E731
        if len(raw) < lay.struct.size:
            return
        vals = lay.struct.unpack_from(raw)
        if lay.matches(vals) and pick(vals + tuple(consts)) == out:
            self._layout, self._pick, self._consts = lay, pick, tuple(consts)
            self.learned += 1
