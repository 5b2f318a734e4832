"""Feedforward table files ("local compensations") and a library of them.

A feedforward table holds the joint efforts that the forward simulation of a simple model under
the operational-space controller needed along one reference trajectory (paper section IV). The
real controller plays them back open loop, interpolated at its own rate. One file per
(trajectory, model, simulated controller).

File format
-----------
A NumPy ``.npz`` archive (a ZIP file, members stored uncompressed), version 1:

- ``metadata_json.npy``: 0-d unicode array holding the metadata as JSON (below);
- ``time_s.npy``: float64 ``(N,)``, ``time_s[k] = k / rate_hz`` (s, trajectory time: 0 at the
  start of the trajectory), ``N >= 2``;
- ``effort_nm.npy``: float64 ``(N, n_joints)``, joint efforts (N m for revolute joints);
- optional extra float64 arrays with first dimension ``N`` (e.g. ``sim_joint_position_rad``
  ``(N, n_joints)``, ``sim_tip_pose`` ``(N, 3)``), listed with units in the metadata.

Why ``.npz``: it is readable anywhere with ``numpy.load(path)`` (``allow_pickle=False`` is
enough), needs no extra dependency, and ZIP gives a CRC-32 per member and a central directory
at the end, so bit flips and truncation are detected by the container itself. On top of that
the metadata carries a sha256 of the array payload, so any edit of the arrays that keeps the
ZIP valid is still caught. Files are written atomically (temporary file in the same directory,
``fsync``, ``os.replace``, directory ``fsync``): a reader sees the old file or the complete new
one, never a partial write.

Metadata (JSON object, every key required, no others allowed)::

    format: "excavator-feedforward-table"   format_version: 1
    joint_names: [str, ...]                  rate_hz: float > 0      n_samples: int N
    units: {array name: unit string}         (time_s: "s", effort_nm: "N m", extras ...)
    arrays: {array name: shape list}         (time_s, effort_nm and every extra)
    trajectory_name: str                     trajectory_hash: sha256 hex (trajectory content)
    model: {..}      model_hash: dict_hash(model)            (model parameters simulated)
    controller: {..} controller_hash: dict_hash(controller)  (simulated controller gains etc.)
    info: {..}                               (free JSON: e.g. elbow, integration step; unhashed)
    created_utc: ISO 8601 "YYYY-MM-DDTHH:MM:SSZ"
    creator: {tool: str, version: str}
    payload_sha256: sha256 hex of the arrays (see :func:`payload_sha256`)

``model_hash`` and ``controller_hash`` are re-computed on load and must match the stored dicts.

Playback
--------
:meth:`FeedforwardTable.effort_at` interpolates linearly between samples at any time. Before
``t = 0`` it returns the first row, after the last sample the last row: the first row is the
effort the simulation needed at the initial (held) pose and the last row the effort holding the
final pose, so holding them is the natural continuation; neither extrapolates.

Library
-------
:class:`TableLibrary` indexes a directory of ``*.fftable.npz`` files by their metadata and finds
the one made for a (trajectory, model, controller) triple of hashes. Files are named
``<trajectory_name>__<model_hash[:8]>__<controller_hash[:8]>.fftable.npz``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import io
import json
import math
import os
import re
import stat
import tempfile
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import TableError

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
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

FORMAT = "excavator-feedforward-table"
FORMAT_VERSION = 1
TABLE_SUFFIX = ".fftable.npz"
_META_MEMBER = "metadata_json"
_RESERVED = ("time_s", "effort_nm", _META_MEMBER)
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_ARRAY_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_META_KEYS = (
    "format",
    "format_version",
    "joint_names",
    "rate_hz",
    "n_samples",
    "units",
    "arrays",
    "trajectory_name",
    "trajectory_hash",
    "model",
    "model_hash",
    "controller",
    "controller_hash",
    "info",
    "created_utc",
    "creator",
    "payload_sha256",
)
#: Largest table file read, bytes (1 h at 10 kHz of 3 joints plus two 3-column extras is
#: 0.8 GB). A bigger file, or an array whose header claims more than the file holds, is
#: refused before anything is allocated.
MAX_TABLE_BYTES = 1 << 30
#: Deflate cannot expand data by more than about this ratio (a member claiming more is a lie).
_MAX_DEFLATE_RATIO = 1032
#: Allowed deviation of ``time_s[k]`` from ``k / rate_hz``, s (absolute + relative to ``t``).
_TIME_ATOL_S = 1e-9
_TIME_RTOL = 1e-12


# --------------------------------------------------------------------------- hashing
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


def payload_sha256(arrays: Mapping[str, NDArray[np.float64]]) -> str:
    """sha256 hex digest of a set of arrays.

    For each array in name order: ``name`` UTF-8, ``b"\\0"``, dtype string (``"<f8"``),
    ``b"\\0"``, the shape as comma-separated decimal, ``b"\\0"``, the C-order bytes.
    """
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode("utf-8") + b"\0")
        h.update(a.dtype.str.encode("ascii") + b"\0")
        h.update(",".join(str(n) for n in a.shape).encode("ascii") + b"\0")
        h.update(a.tobytes(order="C"))
    return h.hexdigest()


def _json_copy(d: Mapping[str, Any], what: str) -> dict[str, Any]:
    if not isinstance(d, Mapping):
        raise ValueError(f"FeedforwardTable.{what}: expected a mapping, got {type(d).__name__}")
    try:
        canonical_json(d)
        return json.loads(json.dumps(d, default=_np_default, allow_nan=False))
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
        return values[i0] * (1.0 - frac) + values[i0 + 1] * frac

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
        return self._interp(self.effort_nm, np.array([t]))[0]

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


def _float_array(value: Any, name: str, fail) -> NDArray[np.float64]:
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


# --------------------------------------------------------------------------- writing
def _npy_bytes(a: NDArray[Any]) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asanyarray(a), allow_pickle=False)
    return buf.getvalue()


def _write_payload(
    f: IO[bytes], metadata: Mapping[str, Any], arrays: Mapping[str, NDArray]
) -> None:
    """Write the ZIP archive to an open binary file (split out so tests can inject failures)."""
    meta = np.array(json.dumps(metadata, sort_keys=True, ensure_ascii=False, allow_nan=False))
    with zipfile.ZipFile(f, mode="w", compression=zipfile.ZIP_STORED) as zf:
        zf.writestr(f"{_META_MEMBER}.npy", _npy_bytes(meta))
        for name in ("time_s", "effort_nm", *sorted(k for k in arrays if k not in _RESERVED)):
            zf.writestr(f"{name}.npy", _npy_bytes(arrays[name]))


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save_table(table: FeedforwardTable, path: str | os.PathLike[str]) -> Path:
    """Write ``table`` to ``path`` atomically.

    The archive is written to a temporary file ``.<name>.<random>.tmp`` in the same directory,
    flushed and fsync'ed, then renamed over ``path`` with :func:`os.replace` and the directory
    fsync'ed. On any error the temporary file is removed and an existing ``path`` is untouched.

    Args:
        table: the table.
        path: destination; its directory must exist. Conventionally ends in ``.fftable.npz``.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        TableError: the directory is missing or the write failed (naming the file).
    """
    dest = Path(path)
    directory = dest.parent
    if not directory.is_dir():
        raise TableError(
            f"cannot write table: directory {str(directory)!r} does not exist", file=dest
        )
    metadata = table.metadata()
    arrays = table.arrays()
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise TableError(f"cannot write table: {exc}", file=dest) from exc
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as f:
            _write_payload(f, metadata, arrays)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, dest)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError):
            raise TableError(f"cannot write table: {exc}", file=dest) from exc
        raise
    _fsync_dir(directory)
    return dest


# --------------------------------------------------------------------------- reading
def _read_member(zf: zipfile.ZipFile, name: str, src: str) -> NDArray[Any]:
    """One ``.npy`` member, with its size checked against the archive and its header checked
    against its size BEFORE anything is allocated (a header claiming shape (1e11, 3) in a
    small file is refused, not allocated)."""
    member = f"{name}.npy"
    try:
        info = zf.getinfo(member)
    except KeyError:
        raise TableError(
            f"missing array '{name}' (no member {member})", file=src, key=name
        ) from None
    archive = getattr(zf, "archive_size", MAX_TABLE_BYTES)
    bound = archive if info.compress_type == zipfile.ZIP_STORED else (
        _MAX_DEFLATE_RATIO * max(1, info.compress_size)
    )
    if info.file_size > min(bound, MAX_TABLE_BYTES):
        raise TableError(
            f"corrupt array '{name}': the archive says {info.file_size} bytes, more than the "
            f"file can hold ({archive} bytes) or the limit of {MAX_TABLE_BYTES}",
            file=src,
            key=name,
        )
    try:
        with zf.open(info) as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
            else:
                raise ValueError(f"unsupported .npy format version {version}")
            if dtype.hasobject:
                raise ValueError("object arrays are not allowed")
            count = 1
            for d in shape:
                count *= int(d)
            nbytes = count * dtype.itemsize
            header_len = fh.tell()
            if header_len + nbytes != info.file_size:
                raise ValueError(
                    f"its header claims shape {list(shape)} of {dtype} ({nbytes} bytes) but the "
                    f"member holds {info.file_size - header_len} data bytes"
                )
            data = fh.read(nbytes + 1)  # to the end: checks the member's CRC-32
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, zlib.error) as exc:
        raise TableError(f"corrupt array '{name}': {exc}", file=src, key=name) from exc
    if len(data) != nbytes:
        raise TableError(
            f"corrupt array '{name}': {len(data)} data bytes, header says {nbytes}",
            file=src,
            key=name,
        )
    arr = np.frombuffer(data, dtype=dtype, count=count)
    return arr.reshape(shape, order="F" if fortran else "C").copy()


class _TableZip(zipfile.ZipFile):
    """A ZipFile over a file this module opened (closed with it); knows the file's size."""

    archive_size: int = 0
    _own: IO[bytes] | None = None

    def close(self) -> None:
        try:
            super().close()
        finally:
            if self._own is not None:
                self._own.close()
                self._own = None


def _open_zip(path: str | os.PathLike[str]) -> tuple[zipfile.ZipFile, str]:
    """Open a table archive: a regular file (no FIFO, device, ``/dev/zero`` link: refused
    without blocking) of at most :data:`MAX_TABLE_BYTES`."""
    src = os.fspath(path)

    def check(st: os.stat_result) -> None:
        if not stat.S_ISREG(st.st_mode):
            kind = (
                "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                else "a directory" if stat.S_ISDIR(st.st_mode)
                else "a special file"
            )
            raise TableError(f"not a table file: {kind}, not a regular file", file=src)
        if st.st_size > MAX_TABLE_BYTES:
            raise TableError(
                f"not a table file: {st.st_size} bytes, more than the limit of "
                f"{MAX_TABLE_BYTES}",
                file=src,
            )

    try:
        check(os.stat(src))
        fd = os.open(src, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise TableError("table file does not exist", file=src) from None
    except OSError as exc:
        raise TableError(f"cannot read table file ({exc.strerror})", file=src) from exc
    f = os.fdopen(fd, "rb")
    try:
        st = os.fstat(fd)
        check(st)
        zf = _TableZip(f, mode="r")
    except TableError:
        f.close()
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        f.close()
        raise TableError(
            f"not a readable feedforward table (truncated or corrupt ZIP archive: {exc})", file=src
        ) from exc
    zf.archive_size = st.st_size
    zf._own = f
    return zf, src


def _parse_metadata(zf: zipfile.ZipFile, src: str) -> dict[str, Any]:
    arr = _read_member(zf, _META_MEMBER, src)
    if arr.shape != () or arr.dtype.kind != "U":
        raise TableError(
            f"metadata_json must be a 0-d unicode array, got dtype {arr.dtype} shape {arr.shape}",
            file=src,
            key="metadata_json",
        )
    try:
        meta = json.loads(str(arr[()]))
    except json.JSONDecodeError as exc:
        raise TableError(
            f"metadata_json is not valid JSON: {exc}", file=src, key="metadata_json"
        ) from exc
    if not isinstance(meta, dict):
        raise TableError("metadata_json must be a JSON object", file=src, key="metadata_json")
    if meta.get("format") != FORMAT:
        raise TableError(
            f"metadata format: expected {FORMAT!r}, found {meta.get('format')!r}",
            file=src,
            key="format",
        )
    if meta.get("format_version") != FORMAT_VERSION or isinstance(meta.get("format_version"), bool):
        raise TableError(
            f"metadata format_version: this software reads version {FORMAT_VERSION}, found "
            f"{meta.get('format_version')!r}",
            file=src,
            key="format_version",
        )
    unknown = sorted(set(meta) - set(_META_KEYS))
    if unknown:
        raise TableError(f"metadata: unknown key(s) {unknown}", file=src, key=unknown[0])
    missing = [k for k in _META_KEYS if k not in meta]
    if missing:
        raise TableError(f"metadata: missing key(s) {missing}", file=src, key=missing[0])
    for key in ("units", "arrays", "model", "controller", "info", "creator"):
        if not isinstance(meta[key], dict):
            raise TableError(f"metadata {key}: must be a JSON object", file=src, key=key)
    return meta


def read_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check only a table's metadata (cheap; used to index a library).

    Raises:
        TableError: not a table, unreadable, wrong format or version, malformed metadata.
    """
    zf, src = _open_zip(path)
    with zf:
        return _parse_metadata(zf, src)


def load_table(
    path: str | os.PathLike[str],
    *,
    expect_trajectory_hash: str | None = None,
    expect_joint_names: Sequence[str] | None = None,
    expect_model_hash: str | None = None,
    expect_controller_hash: str | None = None,
    expect_min_end_time_s: float | None = None,
) -> FeedforwardTable:
    """Load and fully validate a table file.

    Checks the ZIP container (CRC, truncation), the metadata (format, version, keys, types),
    the array shapes against the metadata, dtype float64, finite values, uniform time at
    ``rate_hz`` from 0, the payload sha256, the model/controller hashes against their stored
    dicts, and then any expectations given.

    Args:
        path: table file; error messages name it as given.
        expect_trajectory_hash: required ``trajectory_hash``.
        expect_joint_names: required joint names, in order.
        expect_model_hash: required ``model_hash``.
        expect_controller_hash: required ``controller_hash``.
        expect_min_end_time_s: the last sample must be at or after this time (s), e.g. the
            trajectory's end time (half a sample period of slack).

    Raises:
        TableError: naming the file and what is wrong or mismatched (expected vs found).
    """
    zf, src = _open_zip(path)
    with zf:
        meta = _parse_metadata(zf, src)
        shapes = meta["arrays"]
        for required in ("time_s", "effort_nm"):
            if required not in shapes:
                raise TableError(f"metadata arrays: missing '{required}'", file=src, key="arrays")
        members = set(zf.namelist())
        expected_members = {f"{n}.npy" for n in (*shapes, _META_MEMBER)}
        if members != expected_members:
            extra = sorted(members - expected_members)
            missing = sorted(expected_members - members)
            raise TableError(
                f"archive members do not match the metadata: unexpected {extra}, missing {missing}",
                file=src,
                key="arrays",
            )
        arrays: dict[str, NDArray[Any]] = {}
        for name, shape in shapes.items():
            a = _read_member(zf, name, src)
            if a.dtype != np.float64:
                raise TableError(
                    f"array '{name}' must be float64, found dtype {a.dtype}", file=src, key=name
                )
            if list(a.shape) != shape:
                raise TableError(
                    f"array '{name}' has shape {list(a.shape)}, metadata says {shape}",
                    file=src,
                    key=name,
                )
            arrays[name] = a
    found_hash = payload_sha256(arrays)
    if found_hash != meta["payload_sha256"]:
        raise TableError(
            f"payload sha256 mismatch: metadata says {meta['payload_sha256']}, arrays hash to "
            f"{found_hash} (the arrays were modified or are corrupt)",
            file=src,
            key="payload_sha256",
        )
    n = meta["n_samples"]
    if arrays["time_s"].shape[:1] != (n,):
        raise TableError(
            f"n_samples is {n} but time_s has shape {list(arrays['time_s'].shape)}",
            file=src,
            key="n_samples",
        )
    extras = {k: v for k, v in arrays.items() if k not in _RESERVED}
    table = FeedforwardTable(
        time_s=arrays["time_s"],
        effort_nm=arrays["effort_nm"],
        joint_names=meta["joint_names"],
        rate_hz=meta["rate_hz"],
        trajectory_name=meta["trajectory_name"],
        trajectory_hash=meta["trajectory_hash"],
        model=meta["model"],
        model_hash=meta["model_hash"],
        controller=meta["controller"],
        controller_hash=meta["controller_hash"],
        created_utc=meta["created_utc"],
        creator=meta["creator"],
        extras=extras,
        units=meta["units"],
        info=meta["info"],
        source=src,
    )
    for key, want in (
        ("trajectory_hash", expect_trajectory_hash),
        ("model_hash", expect_model_hash),
        ("controller_hash", expect_controller_hash),
    ):
        if want is not None and getattr(table, key) != want:
            what = key.removesuffix("_hash")
            extra = (
                f" (table made for trajectory '{table.trajectory_name}')"
                if what == "trajectory"
                else ""
            )
            raise TableError(
                f"{key} mismatch: expected {want}, found {getattr(table, key)}{extra}; this table "
                f"was computed for a different {what}",
                file=src,
                key=key,
            )
    if expect_joint_names is not None and tuple(expect_joint_names) != table.joint_names:
        raise TableError(
            f"joint_names mismatch: expected {list(expect_joint_names)}, found "
            f"{list(table.joint_names)}",
            file=src,
            key="joint_names",
        )
    if expect_min_end_time_s is not None and (
        table.end_time_s < float(expect_min_end_time_s) - 0.5 / table.rate_hz
    ):
        raise TableError(
            f"table too short: ends at {table.end_time_s:.4f} s, expected at least "
            f"{float(expect_min_end_time_s):.4f} s",
            file=src,
            key="time_s",
        )
    return table


# --------------------------------------------------------------------------- library
_SAFE_NAME = re.compile(r"[^A-Za-z0-9_.-]")


def table_filename(trajectory_name: str, model_hash: str, controller_hash: str) -> str:
    """Deterministic file name ``<name>__<model_hash[:8]>__<controller_hash[:8]>.fftable.npz``.

    Characters of ``trajectory_name`` outside ``[A-Za-z0-9_.-]`` become ``_``.
    """
    safe = _SAFE_NAME.sub("_", trajectory_name).strip(".") or "trajectory"
    for key, h in (("model_hash", model_hash), ("controller_hash", controller_hash)):
        if not _HEX64.match(h):
            raise ValueError(f"table_filename: {key} must be a sha256 hex string, got {h!r}")
    return f"{safe}__{model_hash[:8]}__{controller_hash[:8]}{TABLE_SUFFIX}"


@dataclass(frozen=True)
class TableInfo:
    """Index entry of a table file (from its metadata only).

    Attributes:
        path: the file.
        trajectory_name: trajectory name.
        trajectory_hash: trajectory content hash.
        model_hash: model hash.
        controller_hash: controller hash.
        created_utc: creation time.
        joint_names: effort columns.
        rate_hz: sample rate, Hz.
    """

    path: Path
    trajectory_name: str
    trajectory_hash: str
    model_hash: str
    controller_hash: str
    created_utc: str
    joint_names: tuple[str, ...]
    rate_hz: float

    def describe(self) -> str:
        """One line: file, model and controller hash prefixes, creation time."""
        return (
            f"{self.path.name} (model {self.model_hash[:12]}, controller "
            f"{self.controller_hash[:12]}, created {self.created_utc})"
        )


class TableLibrary:
    """A directory of feedforward tables, indexed by (trajectory, model, controller) hash.

    The index is built from each file's metadata at construction and by :meth:`refresh`; files
    that cannot be indexed are listed in :attr:`broken` (and in lookup errors), not fatal.

    Args:
        directory: the table directory (need not exist until :meth:`save`).
    """

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        self.entries: tuple[TableInfo, ...] = ()
        self.broken: tuple[tuple[Path, str], ...] = ()
        self.refresh()

    def refresh(self) -> None:
        """Re-scan the directory for ``*.fftable.npz`` files."""
        entries: list[TableInfo] = []
        broken: list[tuple[Path, str]] = []
        if self.directory.is_dir():
            for p in sorted(self.directory.glob(f"*{TABLE_SUFFIX}")):
                try:
                    m = read_metadata(p)
                    entries.append(
                        TableInfo(
                            path=p,
                            trajectory_name=str(m["trajectory_name"]),
                            trajectory_hash=str(m["trajectory_hash"]),
                            model_hash=str(m["model_hash"]),
                            controller_hash=str(m["controller_hash"]),
                            created_utc=str(m["created_utc"]),
                            joint_names=tuple(m["joint_names"]),
                            rate_hz=float(m["rate_hz"]),
                        )
                    )
                except (TableError, TypeError, ValueError) as exc:
                    broken.append((p, str(exc)))
        self.entries = tuple(entries)
        self.broken = tuple(broken)

    def path_for(self, trajectory_name: str, model_hash: str, controller_hash: str) -> Path:
        """Where a table for this triple is (or would be) stored."""
        return self.directory / table_filename(trajectory_name, model_hash, controller_hash)

    def for_trajectory(self, trajectory_hash: str) -> list[TableInfo]:
        """Entries made for ``trajectory_hash``."""
        return [e for e in self.entries if e.trajectory_hash == trajectory_hash]

    def find(self, trajectory_hash: str, model_hash: str, controller_hash: str) -> Path:
        """Path of the table for exactly this (trajectory, model, controller).

        Raises:
            TableError: none or several match; the message lists the tables that exist for
                the trajectory (or, if none, which trajectories the library covers) and any
                files that could not be indexed.
        """
        src = str(self.directory)
        matches = [
            e
            for e in self.for_trajectory(trajectory_hash)
            if e.model_hash == model_hash and e.controller_hash == controller_hash
        ]
        if len(matches) == 1:
            return matches[0].path
        if len(matches) > 1:
            raise TableError(
                "several tables match trajectory "
                f"{trajectory_hash[:12]}, model {model_hash[:12]}, controller "
                f"{controller_hash[:12]}: {', '.join(e.path.name for e in matches)}; "
                "remove all but one",
                file=src,
            )
        same = self.for_trajectory(trajectory_hash)
        want = (
            f"no feedforward table for trajectory {trajectory_hash[:12]} with model "
            f"{model_hash[:12]} and controller {controller_hash[:12]}"
        )
        if same:
            have = (
                "; tables for this trajectory ('"
                + same[0].trajectory_name
                + "'): "
                + "; ".join(e.describe() for e in same)
            )
        elif self.entries:
            names = sorted(
                {f"'{e.trajectory_name}' ({e.trajectory_hash[:12]})" for e in self.entries}
            )
            have = (
                f"; no table for this trajectory at all (library has tables for {', '.join(names)})"
            )
        elif not self.directory.is_dir():
            have = "; the table directory does not exist"
        else:
            have = "; the library is empty"
        if self.broken:
            have += "; unreadable files: " + "; ".join(f"{p.name}: {why}" for p, why in self.broken)
        raise TableError(want + have + " (run the compensation cacher to create it)", file=src)

    def load(
        self,
        trajectory_hash: str,
        model_hash: str,
        controller_hash: str,
        **expect: Any,
    ) -> FeedforwardTable:
        """:meth:`find` then :func:`load_table` with the three hashes expected.

        Extra keyword arguments (``expect_joint_names``, ``expect_min_end_time_s``) are
        passed to :func:`load_table`.
        """
        path = self.find(trajectory_hash, model_hash, controller_hash)
        return load_table(
            path,
            expect_trajectory_hash=trajectory_hash,
            expect_model_hash=model_hash,
            expect_controller_hash=controller_hash,
            **expect,
        )

    def save(self, table: FeedforwardTable) -> Path:
        """Write ``table`` under its deterministic name (creating the directory) and re-index."""
        self.directory.mkdir(parents=True, exist_ok=True)
        path = save_table(
            table, self.path_for(table.trajectory_name, table.model_hash, table.controller_hash)
        )
        self.refresh()
        return path
