"""The feedforward table file format: writing (atomic) and reading (fully validated).

A feedforward table holds the joint efforts that the forward simulation of a simple model under
the operational-space controller needed along one reference trajectory (paper section IV); the
in-memory table is :class:`excavator_control.core.table.FeedforwardTable`.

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
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import stat
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .errors import TableError

if TYPE_CHECKING:
    from .table import FeedforwardTable

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MAX_TABLE_BYTES",
    "TABLE_SUFFIX",
    "load_table",
    "payload_sha256",
    "read_metadata",
    "save_table",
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
        h.update(a.data)  # the C-order bytes (a is C-contiguous: hashed in place, no copy)
    return h.hexdigest()


# --------------------------------------------------------------------------- writing
def _npy_bytes(a: NDArray[Any]) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asanyarray(a), allow_pickle=False)
    return buf.getvalue()


def _write_payload(
    f: IO[bytes], metadata: Mapping[str, Any], arrays: Mapping[str, NDArray[Any]]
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
def _read_member(zf: zipfile.ZipFile, name: str, src: str,
                 deferred: list[Callable[[], None]] | None = None) -> NDArray[Any]:
    """One ``.npy`` member, with its size checked against the archive and its header checked
    against its size BEFORE anything is allocated (a header claiming shape (1e11, 3) in a
    small file is refused, not allocated). ``deferred``: a stored member's CRC-32 check is
    appended there instead of run (a caller whose payload sha256 covers the data runs them
    only to name the corrupt member when that hash mismatches)."""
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
            arr = _read_stored(zf, info, header_len, dtype, count, name, src, deferred)
            if arr is None:  # (a deflated member: zipfile reads it and checks its CRC-32)
                data = fh.read(nbytes + 1)
                if len(data) != nbytes:
                    raise ValueError(f"{len(data)} data bytes, header says {nbytes}")
                arr = np.frombuffer(data, dtype=dtype, count=count).copy()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, zlib.error) as exc:
        raise TableError(f"corrupt array '{name}': {exc}", file=src, key=name) from exc
    # a new array of its own (FeedforwardTable adopts it: table.adopting)
    return arr.reshape(shape, order="F" if fortran else "C")


def _read_stored(zf: zipfile.ZipFile, info: zipfile.ZipInfo, header_len: int, dtype: Any,
                 count: int, name: str, src: str,
                 deferred: list[Callable[[], None]] | None) -> NDArray[Any] | None:
    """The data of a stored (uncompressed) ``.npy`` member read straight from the file into
    a new array (no chunked reads, no intermediate bytes: a 10 MB table loads in half the
    time), with the member's CRC-32 checked as zipfile checks it (now, or appended to
    ``deferred``). None for a compressed member or a file this module did not open
    (zipfile's own read then).

    ``zf.open`` has already read and checked the member's local header (name, flags) and
    the ``.npy`` header (``header_len`` bytes), so the data start at the local header's
    offset + its size + ``header_len``."""
    own = getattr(zf, "_own", None)
    if info.compress_type != zipfile.ZIP_STORED or own is None:
        return None
    fd = own.fileno()
    local = os.pread(fd, 30, info.header_offset)
    if len(local) != 30 or local[:4] != b"PK\x03\x04":
        raise zipfile.BadZipFile(f"bad local header of member {info.filename}")
    start = info.header_offset + 30 + int.from_bytes(local[26:28], "little") + int.from_bytes(
        local[28:30], "little")
    head = os.pread(fd, header_len, start)
    arr = np.empty(count, dtype=dtype)
    view = memoryview(arr).cast("B")  # type: ignore[arg-type]
    done, pos = 0, start + header_len
    while done < len(view):
        got = os.preadv(fd, [view[done:]], pos + done)
        if got <= 0:
            raise EOFError(f"{done} data bytes, header says {len(view)}")
        done += got
    def check_crc() -> None:
        if zlib.crc32(view, zlib.crc32(head)) != info.CRC:
            raise zipfile.BadZipFile(f"Bad CRC-32 for file {info.filename!r}")

    def check_later() -> None:
        try:
            check_crc()
        except zipfile.BadZipFile as exc:  # (as _read_member reports it)
            raise TableError(f"corrupt array '{name}': {exc}", file=src, key=name) from exc

    if deferred is None:
        check_crc()
    else:
        deferred.append(check_later)
    return arr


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


#: the metadata keys that are FeedforwardTable fields as they are
_TABLE_FIELDS = ("joint_names", "rate_hz", "trajectory_name", "trajectory_hash", "model",
                 "model_hash", "controller", "controller_hash", "created_utc", "creator",
                 "units", "info")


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

    Checks the ZIP container (truncation; the stored arrays' CRC-32s run only to name the
    corrupt one when the payload sha256 mismatches), the metadata (format, version, keys,
    types), the array shapes against the metadata, dtype float64, finite values, uniform time
    at ``rate_hz`` from 0, the payload sha256, the model/controller hashes against their
    stored dicts, and then any expectations given.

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
        # the stored members' CRC-32s: the payload sha256 below covers every data byte they
        # cover (and the shapes and dtypes their headers give are checked against the
        # metadata), so they run only to name the corrupt member when that hash mismatches
        # (a 10 MB table: ~3 ms of ~20 saved)
        crc_checks: list[Callable[[], None]] = []
        for name, shape in shapes.items():
            a = _read_member(zf, name, src, crc_checks)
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
        for check in crc_checks:
            check()  # (raises for a member corrupt in the file)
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
    from .table import FeedforwardTable, adopting  # the table module imports this one

    extras = {k: v for k, v in arrays.items() if k not in _RESERVED}
    with adopting(arrays.values()):  # (the arrays just read are the table's: no copies)
        table = FeedforwardTable(
            time_s=arrays["time_s"], effort_nm=arrays["effort_nm"], extras=extras, source=src,
            **{k: meta[k] for k in _TABLE_FIELDS})
    for key, want in (
        ("trajectory_hash", expect_trajectory_hash),
        ("model_hash", expect_model_hash),
        ("controller_hash", expect_controller_hash),
    ):
        if want is not None and getattr(table, key) != want:
            what = key.removesuffix("_hash")
            made_for = (
                f" (table made for trajectory '{table.trajectory_name}')"
                if what == "trajectory"
                else ""
            )
            raise TableError(
                f"{key} mismatch: expected {want}, found {getattr(table, key)}{made_for}; "
                "this table "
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
