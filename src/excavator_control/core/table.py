"""A feedforward table in memory ("local compensation"): validated arrays, metadata, playback.

One table per (trajectory, model, simulated controller); the file format is
:mod:`excavator_control.core.table_file`, a directory of tables :mod:`.table_library`. This
module also re-exports both, so ``from excavator_control.core.table import load_table`` works.

Playback
--------
:meth:`FeedforwardTable.effort_at` interpolates linearly between samples at any time. Before
``t = 0`` it returns the first row, after the last sample the last row: the first row is the
effort the simulation needed at the initial (held) pose and the last row the effort holding the
final pose, so holding them is the natural continuation; neither extrapolates.
"""

from __future__ import annotations

import contextlib
import contextvars
import datetime as _dt
import json
import math
import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .canonical import canonical_json, dict_hash
from .errors import TableError
from .table_file import (
    _ARRAY_NAME,
    _HEX64,
    _RESERVED,
    _TIME_ATOL_S,
    _TIME_RTOL,
    FORMAT,
    FORMAT_VERSION,
    MAX_TABLE_BYTES,
    TABLE_SUFFIX,
    load_table,
    payload_sha256,
    read_metadata,
    save_table,
)
from .table_library import TableInfo, TableLibrary, table_filename

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MAX_TABLE_BYTES",
    "TABLE_SUFFIX",
    "FeedforwardTable",
    "TableError",
    "TableInfo",
    "TableLibrary",
    "canonical_json",
    "dict_hash",
    "load_table",
    "payload_sha256",
    "read_metadata",
    "save_table",
    "table_filename",
]


def _json_copy(d: Mapping[str, Any], what: str) -> dict[str, Any]:
    if not isinstance(d, Mapping):
        raise ValueError(f"FeedforwardTable.{what}: expected a mapping, got {type(d).__name__}")
    try:
        canonical_json(d)
        out: dict[str, Any] = json.loads(json.dumps(d, default=_np_default, allow_nan=False))
        return out
    except (TypeError, ValueError) as exc:
        raise ValueError(f"FeedforwardTable.{what}: {exc}") from exc


def _np_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"{type(o).__name__} is not JSON-serialisable")


def _utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


# --------------------------------------------------------------------------- the table
@dataclass(frozen=True, eq=False)
class FeedforwardTable:
    """A cached feedforward effort table (see module docstring). Arrays are read-only.

    Build new tables with :meth:`create`; the constructor validates everything and is what
    :func:`load_table` uses.

    Attributes:
        time_s: sample times ``k / rate_hz``, s, ``(N,)``, ``N >= 2``.
        effort_nm: joint efforts, N m, ``(N, n_joints)``.
        joint_names: one name per effort column.
        rate_hz: sample rate, Hz.
        trajectory_name: name of the trajectory the table was made for.
        trajectory_hash: that trajectory's content hash (sha256 hex).
        model: parameters of the simulated model (JSON-like).
        model_hash: ``dict_hash(model)``.
        controller: parameters of the simulated controller (JSON-like).
        controller_hash: ``dict_hash(controller)``.
        created_utc: creation time, ``YYYY-MM-DDTHH:MM:SSZ``.
        creator: ``{"tool": ..., "version": ...}``.
        extras: extra arrays, each float64 with first dimension ``N``.
        units: unit per array name (must cover ``time_s``, ``effort_nm`` and every extra).
        info: free JSON-like metadata (not hashed).
        source: file the table was loaded from, or ``None``.
    """

    time_s: NDArray[np.float64]
    effort_nm: NDArray[np.float64]
    joint_names: tuple[str, ...]
    rate_hz: float
    trajectory_name: str
    trajectory_hash: str
    model: Mapping[str, Any]
    model_hash: str
    controller: Mapping[str, Any]
    controller_hash: str
    created_utc: str
    creator: Mapping[str, str]
    extras: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)
    units: Mapping[str, str] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)
    source: str | None = None

    def __post_init__(self) -> None:
        src = self.source

        def fail(msg: str, key: str | None = None) -> TableError:
            return TableError(msg, file=src, key=key)

        # scalars and names
        rate = self.rate_hz
        if (
            isinstance(rate, bool)
            or not isinstance(rate, (int, float))
            or not (math.isfinite(rate) and rate > 0)
        ):
            raise fail(f"rate_hz must be a finite number > 0, got {rate!r}", "rate_hz")
        names = tuple(self.joint_names) if isinstance(self.joint_names, (list, tuple)) else None
        if (
            not names
            or not all(isinstance(n, str) and n for n in names)
            or len(set(names)) != len(names)
        ):
            raise fail(
                f"joint_names must be distinct non-empty strings, got {self.joint_names!r}",
                "joint_names",
            )
        if not isinstance(self.trajectory_name, str) or not self.trajectory_name:
            raise fail(
                f"trajectory_name must be a non-empty string, got {self.trajectory_name!r}",
                "trajectory_name",
            )
        for key in ("trajectory_hash", "model_hash", "controller_hash"):
            v = getattr(self, key)
            if not isinstance(v, str) or not _HEX64.match(v):
                raise fail(f"{key} must be a 64-digit lowercase sha256 hex string, got {v!r}", key)
        for key in ("model", "controller", "info"):
            try:
                object.__setattr__(self, key, _json_copy(getattr(self, key), key))
            except ValueError as exc:
                raise fail(str(exc), key) from exc
        for key in ("model", "controller"):
            found = dict_hash(getattr(self, key))
            stored = getattr(self, f"{key}_hash")
            if found != stored:
                raise fail(
                    f"{key}_hash {stored} does not match the stored {key} parameters "
                    f"(their hash is {found}): the metadata was edited or is corrupt",
                    f"{key}_hash",
                )
        creator = self.creator
        if (
            not isinstance(creator, Mapping)
            or set(creator) != {"tool", "version"}
            or not all(isinstance(v, str) and v for v in creator.values())
        ):
            raise fail(
                f"creator must be {{'tool': str, 'version': str}}, got {creator!r}", "creator"
            )
        try:
            _dt.datetime.strptime(str(self.created_utc), "%Y-%m-%dT%H:%M:%SZ")
        except ValueError:
            raise fail(
                f"created_utc must be 'YYYY-MM-DDTHH:MM:SSZ', got {self.created_utc!r}",
                "created_utc",
            ) from None

        # arrays
        t = _float_array(self.time_s, "time_s", fail)
        e = _float_array(self.effort_nm, "effort_nm", fail)
        if t.ndim != 1 or t.shape[0] < 2:
            raise fail(f"time_s must have shape (N,) with N >= 2, got {t.shape}", "time_s")
        n = t.shape[0]
        if e.shape != (n, len(names)):
            raise fail(
                f"effort_nm must have shape (N, n_joints) = ({n}, {len(names)}), got {e.shape}",
                "effort_nm",
            )
        extras: dict[str, NDArray[np.float64]] = {}
        for name, arr in dict(self.extras).items():
            if not isinstance(name, str) or not _ARRAY_NAME.match(name) or name in _RESERVED:
                raise fail(
                    f"extra array name {name!r} is invalid (identifier, not one of "
                    f"{', '.join(_RESERVED)})",
                    "extras",
                )
            a = _float_array(arr, name, fail)
            if a.ndim < 1 or a.shape[0] != n:
                raise fail(
                    f"extra array '{name}' must have first dimension N = {n}, got shape {a.shape}",
                    name,
                )
            extras[name] = a
        for name, a in (("time_s", t), ("effort_nm", e), *extras.items()):
            if not np.all(np.isfinite(a)):
                idx = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
                raise fail(
                    f"array '{name}' has a non-finite value {float(a[idx])} at index {list(idx)}",
                    name,
                )
        expected = np.arange(n) / float(rate)
        dev = np.abs(t - expected)
        bad = dev > _TIME_ATOL_S + _TIME_RTOL * np.abs(expected)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise fail(
                f"time_s is not uniform at rate_hz = {rate}: time_s[{k}] = {float(t[k])!r} s, "
                f"expected {float(expected[k])!r} s (= {k} / rate_hz, starting at 0)",
                "time_s",
            )
        units = dict(self.units)
        units.setdefault("time_s", "s")
        units.setdefault("effort_nm", "N m")
        want = {"time_s", "effort_nm", *extras}
        if set(units) != want or not all(isinstance(u, str) for u in units.values()):
            raise fail(
                f"units must give a unit string for exactly {sorted(want)}, got {units!r}",
                "units",
            )
        for a in (t, e, *extras.values()):
            a.setflags(write=False)
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "effort_nm", e)
        object.__setattr__(self, "extras", extras)
        object.__setattr__(self, "units", units)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "rate_hz", float(rate))
        object.__setattr__(self, "creator", dict(creator))
        object.__setattr__(self, "created_utc", str(self.created_utc))

    # ----------------------------------------------------------------- constructors
    @classmethod
    def create(
        cls,
        effort_nm: ArrayLike,
        *,
        rate_hz: float,
        joint_names: Sequence[str],
        trajectory_name: str,
        trajectory_hash: str,
        model: Mapping[str, Any],
        controller: Mapping[str, Any],
        creator_tool: str,
        creator_version: str,
        extras: Mapping[str, ArrayLike] | None = None,
        extra_units: Mapping[str, str] | None = None,
        info: Mapping[str, Any] | None = None,
        created_utc: str | None = None,
    ) -> FeedforwardTable:
        """Build a new table: computes ``time_s``, the hashes and the creation time.

        Args:
            effort_nm: efforts at ``k / rate_hz``, N m, ``(N, n_joints)``.
            rate_hz: sample rate, Hz.
            joint_names: one per column.
            trajectory_name: trajectory name (used in the library file name).
            trajectory_hash: the trajectory's ``content_hash``.
            model: simulated-model parameters (JSON-like).
            controller: simulated-controller parameters (JSON-like).
            creator_tool: name of the producing tool.
            creator_version: its version.
            extras: extra arrays with first dimension ``N``.
            extra_units: unit of each extra array.
            info: free JSON-like metadata (not hashed).
            created_utc: override the creation time (tests); default now.

        Raises:
            TableError: invalid input.
        """
        rate = float(rate_hz)
        if not (math.isfinite(rate) and rate > 0.0):
            raise TableError(f"rate_hz must be a finite number > 0, got {rate_hz!r}", key="rate_hz")
        e = np.asarray(effort_nm, dtype=float)
        n = e.shape[0] if e.ndim >= 1 else 0
        try:
            mh, ch = dict_hash(model), dict_hash(controller)
        except ValueError as exc:
            raise TableError(f"FeedforwardTable.create: {exc}") from exc
        return cls(
            time_s=np.arange(n) / rate,
            effort_nm=e,
            joint_names=tuple(joint_names),
            rate_hz=rate,
            trajectory_name=trajectory_name,
            trajectory_hash=trajectory_hash,
            model=model,
            model_hash=mh,
            controller=controller,
            controller_hash=ch,
            created_utc=created_utc or _utc_now(),
            creator={"tool": creator_tool, "version": creator_version},
            extras={k: np.asarray(v, dtype=float) for k, v in (extras or {}).items()},
            units=dict(extra_units or {}),
            info=dict(info or {}),
        )

    # ----------------------------------------------------------------- properties
    @property
    def n_samples(self) -> int:
        """Number of samples ``N``."""
        return int(self.time_s.shape[0])

    @property
    def n_joints(self) -> int:
        """Number of effort columns."""
        return int(self.effort_nm.shape[1])

    @property
    def end_time_s(self) -> float:
        """Time of the last sample, s."""
        return float(self.time_s[-1])

    def arrays(self) -> dict[str, NDArray[np.float64]]:
        """All arrays by name (``time_s``, ``effort_nm``, extras)."""
        return {"time_s": self.time_s, "effort_nm": self.effort_nm, **self.extras}

    def payload_sha256(self) -> str:
        """:func:`payload_sha256` of :meth:`arrays`."""
        return payload_sha256(self.arrays())

    def metadata(self) -> dict[str, Any]:
        """The JSON metadata written to the file."""
        arrays = self.arrays()
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "joint_names": list(self.joint_names),
            "rate_hz": self.rate_hz,
            "n_samples": self.n_samples,
            "units": dict(self.units),
            "arrays": {k: list(v.shape) for k, v in arrays.items()},
            "trajectory_name": self.trajectory_name,
            "trajectory_hash": self.trajectory_hash,
            "model": self.model,
            "model_hash": self.model_hash,
            "controller": self.controller,
            "controller_hash": self.controller_hash,
            "info": self.info,
            "created_utc": self.created_utc,
            "creator": dict(self.creator),
            "payload_sha256": payload_sha256(arrays),
        }

    # ----------------------------------------------------------------- playback
    def _interp(self, values: NDArray[np.float64], ts: NDArray[np.float64]) -> NDArray[np.float64]:
        n = self.n_samples
        pos = np.clip(ts * self.rate_hz, 0.0, float(n - 1))
        i0 = np.minimum(np.floor(pos).astype(np.intp), n - 2)
        frac = (pos - i0).reshape((-1,) + (1,) * (values.ndim - 1))
        interp: NDArray[np.float64] = values[i0] * (1.0 - frac) + values[i0 + 1] * frac
        return interp

    def effort_at(self, t_s: float) -> NDArray[np.float64]:
        """Efforts at trajectory time ``t_s`` (s), N m, shape ``(n_joints,)``.

        Linear interpolation between samples; the first row before ``t = 0``, the last row
        after :attr:`end_time_s` (held, never extrapolated).

        Raises:
            ValueError: ``t_s`` is not finite.
        """
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"effort_at: time must be finite, got {t_s!r}")
        # once per control cycle: _interp's operations on Python floats and two rows (the same
        # IEEE operations in the same order: bit-identical, tests/test_table.py), ~10x cheaper
        n = self.n_samples
        pos = min(max(t * self.rate_hz, 0.0), float(n - 1))
        i0 = min(math.floor(pos), n - 2)
        frac = pos - i0
        e = self.effort_nm
        effort: NDArray[np.float64] = e[i0] * (1.0 - frac) + e[i0 + 1] * frac
        return effort

    def effort_many(self, ts_s: ArrayLike) -> NDArray[np.float64]:
        """Vectorised :meth:`effort_at`: times ``(M,)`` s -> efforts ``(M, n_joints)`` N m."""
        ts = _finite_times(ts_s, "effort_many")
        return self._interp(self.effort_nm, ts)

    def extra_at(self, name: str, t_s: ArrayLike) -> NDArray[np.float64]:
        """Interpolate extra array ``name`` like :meth:`effort_at`.

        Args:
            name: extra array name.
            t_s: scalar time or times ``(M,)``, s.

        Returns:
            ``values[k]``-shaped result for a scalar time, ``(M, ...)`` for an array.
        """
        if name not in self.extras:
            raise KeyError(f"table has no extra array {name!r} (has: {sorted(self.extras)})")
        scalar = np.ndim(t_s) == 0
        ts = _finite_times(np.atleast_1d(np.asarray(t_s, dtype=float)), "extra_at")
        out = self._interp(self.extras[name], ts)
        return out[0] if scalar else out

    # ----------------------------------------------------------------- file I/O
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write atomically to ``path`` (see :func:`save_table`)."""
        return save_table(self, path)


#: ids of the arrays a FeedforwardTable being built may keep as they are (see adopting)
_ADOPT: contextvars.ContextVar[frozenset[int]] = contextvars.ContextVar(
    "_ADOPT", default=frozenset())


@contextlib.contextmanager
def adopting(arrays: Iterable[NDArray[Any]]) -> Iterator[None]:
    """Within it, a :class:`FeedforwardTable` built from these arrays keeps them instead of
    copying them (and makes them read-only): for a loader whose arrays are new and nobody
    else's (``table_file.load_table``; a 10 MB table then is not copied a second time).
    Any other array given to the table is copied as always."""
    token = _ADOPT.set(frozenset(id(a) for a in arrays))
    try:
        yield
    finally:
        _ADOPT.reset(token)


def _float_array(
    value: Any, name: str, fail: Callable[[str, str], Exception]
) -> NDArray[np.float64]:
    if (type(value) is np.ndarray and id(value) in _ADOPT.get()
            and value.dtype == np.float64 and value.flags.c_contiguous):
        return value
    a = np.asarray(value)
    if a.dtype != np.float64:
        if a.dtype.kind in "iu" or a.dtype == np.float32:
            a = a.astype(np.float64)
        else:
            raise fail(f"array '{name}' must be float64, got dtype {a.dtype}", name)
    return np.array(a, dtype=np.float64, order="C", copy=True)


def _finite_times(ts_s: ArrayLike, what: str) -> NDArray[np.float64]:
    ts = np.asarray(ts_s, dtype=float)
    if ts.ndim != 1:
        raise ValueError(f"{what}: expected times of shape (M,), got {ts.shape}")
    if not np.all(np.isfinite(ts)):
        raise ValueError(f"{what}: times must be finite")
    return ts
