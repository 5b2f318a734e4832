"""Canonical JSON and content hashes of JSON-like values (models, controllers, trajectories).

The hashes that tables, trajectories and the controller's cache settings are matched by.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["canonical_json", "dict_hash"]


def _canonical(value: Any, where: str) -> Any:
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"dict_hash: key {k!r} at {where or 'top level'} is not a string")
            out[k] = _canonical(v, f"{where}.{k}" if where else k)
        return out
    if isinstance(value, np.ndarray):
        return [_canonical(v, f"{where}[{i}]") for i, v in enumerate(value.tolist())]
    if isinstance(value, (list, tuple)):
        return [_canonical(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, float, np.integer, np.floating)):
        f = float(value)
        if not math.isfinite(f):
            raise ValueError(f"dict_hash: non-finite number {f} at {where or 'top level'}")
        return f + 0.0  # -0.0 -> 0.0
    if value is None or isinstance(value, str):
        return value
    raise ValueError(
        f"dict_hash: value of type {type(value).__name__} at {where or 'top level'} is not "
        "JSON-serialisable"
    )


def canonical_json(d: Any) -> str:
    """Canonical JSON text of a JSON-like value, the input of :func:`dict_hash`.

    Keys sorted, no whitespace, UTF-8 (not ASCII-escaped); tuples and NumPy arrays become
    lists; every non-bool number becomes a float64 (so ``1`` and ``1.0`` hash alike, and
    ``-0.0`` equals ``0.0``), written with Python's shortest round-trip ``repr``.

    Raises:
        ValueError: non-string keys, non-finite numbers or non-JSON types (naming the key path).
    """
    return json.dumps(
        _canonical(d, ""),
        sort_keys=True,
        separators=(",", ":"),
        ensure_ascii=False,
        allow_nan=False,
    )


def dict_hash(d: Any) -> str:
    """sha256 hex digest of :func:`canonical_json` of ``d`` (model / controller / trajectory)."""
    return hashlib.sha256(canonical_json(d).encode("utf-8")).hexdigest()
