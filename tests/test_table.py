"""Feedforward table files: round trip, atomic write, corruption, validation, library."""

from __future__ import annotations

import io
import json
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest

from excavator_control.core import table_file as table_mod
from excavator_control.core.errors import ConfigError, TableError
from excavator_control.core.table import (
    FORMAT,
    FeedforwardTable,
    TableLibrary,
    canonical_json,
    dict_hash,
    load_table,
    payload_sha256,
    read_metadata,
    save_table,
    table_filename,
)

JOINTS = ("boom", "arm", "bucket")
MODEL = {"mass_kg": [60.9, 34.9, 14.2], "viscous_nm_s_rad": [9000.0, 1000.0, 60.0], "springs": True}
CONTROLLER = {"natural_frequency_hz": [3.0, 3.0, 3.0], "damping_ratio": [0.7, 0.7, 0.7]}
TRAJ_HASH = "ab" * 32
RATE = 100.0


def _table(n: int = 201, **overrides) -> FeedforwardTable:
    t = np.arange(n) / RATE
    effort = np.column_stack([1000 + 50 * np.sin(t), -200 * np.cos(t), 5 * t])
    kwargs = {
        "rate_hz": RATE,
        "joint_names": JOINTS,
        "trajectory_name": "excavation",
        "trajectory_hash": TRAJ_HASH,
        "model": MODEL,
        "controller": CONTROLLER,
        "creator_tool": "test_table",
        "creator_version": "0.0.1",
        "extras": {
            "sim_tip_pose": np.column_stack([t, -t, 0 * t]),
            "sim_joint_position_rad": effort / 1e4,
        },
        "extra_units": {"sim_tip_pose": "m, m, rad", "sim_joint_position_rad": "rad"},
        "info": {"elbow": "down", "sim_step_s": 0.0002},
        "created_utc": "2026-01-02T03:04:05Z",
    }
    kwargs.update(overrides)
    return FeedforwardTable.create(effort, **kwargs)


@pytest.fixture
def saved(tmp_path) -> tuple[Path, FeedforwardTable]:
    tab = _table()
    path = save_table(tab, tmp_path / "t.fftable.npz")
    return path, tab


def _rewrite(path: Path, meta_changes=None, arrays=None, fix_hash: bool = True) -> None:
    """Rewrite a table file with edited metadata/arrays (bypassing FeedforwardTable checks)."""
    with zipfile.ZipFile(path) as zf:
        meta = json.loads(str(np.lib.format.read_array(_bytes(zf, "metadata_json"))[()]))
        data = {n: np.lib.format.read_array(_bytes(zf, n)) for n in meta["arrays"]}
    data.update(arrays or {})
    meta["arrays"] = {k: list(v.shape) for k, v in data.items()}
    if fix_hash:
        meta["payload_sha256"] = payload_sha256(data)
    meta.update(meta_changes or {})
    with open(path, "wb") as f:
        table_mod._write_payload(f, meta, data)


def _bytes(zf: zipfile.ZipFile, name: str) -> io.BytesIO:
    return io.BytesIO(zf.read(f"{name}.npy"))


def _refused(path: Path, match: str, **expect) -> TableError:
    with pytest.raises(TableError, match=match) as info:
        load_table(path, **expect)
    assert str(info.value).startswith(f"{path}: "), str(info.value)
    assert info.value.file == str(path)
    return info.value


# --------------------------------------------------------------------------- hashing
def test_dict_hash_is_canonical() -> None:
    a = {"b": [1, 2.5], "a": {"y": -0.0, "x": (1.0, 2)}}
    b = {"a": {"x": [1, 2.0], "y": 0.0}, "b": np.array([1.0, 2.5])}
    assert dict_hash(a) == dict_hash(b)
    assert canonical_json(a) == '{"a":{"x":[1.0,2.0],"y":0.0},"b":[1.0,2.5]}'
    assert dict_hash(a) != dict_hash({**a, "b": [1, 2.6]})
    assert dict_hash({"flag": True}) != dict_hash({"flag": 1})
    assert len(dict_hash(a)) == 64


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ({"x": float("nan")}, r"non-finite .* at x"),
        ({1: 2}, "not a string"),
        ({"o": object()}, "o"),
    ],
)
def test_dict_hash_rejects_non_json(value, match) -> None:
    with pytest.raises(ValueError, match=match):
        dict_hash(value)


# --------------------------------------------------------------------------- round trip
def test_round_trip(saved) -> None:
    path, tab = saved
    got = load_table(
        path,
        expect_trajectory_hash=TRAJ_HASH,
        expect_joint_names=JOINTS,
        expect_model_hash=dict_hash(MODEL),
        expect_controller_hash=dict_hash(CONTROLLER),
        expect_min_end_time_s=2.0,
    )
    np.testing.assert_array_equal(got.time_s, tab.time_s)
    np.testing.assert_array_equal(got.effort_nm, tab.effort_nm)
    assert set(got.extras) == {"sim_tip_pose", "sim_joint_position_rad"}
    for k, v in tab.extras.items():
        np.testing.assert_array_equal(got.extras[k], v)
    assert got.metadata() == tab.metadata()
    assert got.model == MODEL and got.controller == CONTROLLER
    assert got.joint_names == JOINTS and got.rate_hz == RATE
    assert got.units == {
        "time_s": "s",
        "effort_nm": "N m",
        "sim_tip_pose": "m, m, rad",
        "sim_joint_position_rad": "rad",
    }
    assert got.creator == {"tool": "test_table", "version": "0.0.1"}
    assert got.created_utc == "2026-01-02T03:04:05Z"
    assert got.source == str(path)
    assert not got.effort_nm.flags.writeable


def test_file_is_a_plain_npz(saved) -> None:
    path, tab = saved
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["metadata_json"]))
        np.testing.assert_array_equal(z["effort_nm"], tab.effort_nm)
    assert meta["format"] == FORMAT and meta["format_version"] == 1
    assert meta["units"]["effort_nm"] == "N m"
    assert meta["arrays"]["effort_nm"] == [201, 3]
    assert meta["model_hash"] == dict_hash(MODEL)
    assert read_metadata(path) == meta


def test_created_utc_defaults_to_now() -> None:
    tab = _table(created_utc=None)
    assert tab.created_utc.endswith("Z") and len(tab.created_utc) == 20


# --------------------------------------------------------------------------- playback
def test_effort_at_gives_the_values_of_effort_many(saved) -> None:
    """effort_at (the controller's once-per-cycle call, scalar arithmetic) and effort_many
    (numpy) are the same operations: identical values at control times of any rate, on and
    between samples, before the start and after the end."""
    _, tab = saved
    ts = np.concatenate([
        np.arange(-50, 2600) / 500.0, np.arange(0, 230) / 113.0, tab.time_s,
        np.nextafter(tab.time_s, -np.inf), np.nextafter(tab.time_s, np.inf), [1e9, -1e9]])
    many = tab.effort_many(ts)
    for i, t in enumerate(ts):
        np.testing.assert_array_equal(tab.effort_at(float(t)), many[i])
    with pytest.raises(ValueError, match="finite"):
        tab.effort_at(float("nan"))


def test_effort_interpolation_and_hold(saved) -> None:
    _, tab = saved
    np.testing.assert_array_equal(tab.effort_at(0.0), tab.effort_nm[0])
    np.testing.assert_array_equal(tab.effort_at(0.05), tab.effort_nm[5])
    mid = tab.effort_at(0.055)
    np.testing.assert_allclose(mid, 0.5 * (tab.effort_nm[5] + tab.effort_nm[6]))
    # before the start: first row; after the end: last row (no extrapolation)
    np.testing.assert_array_equal(tab.effort_at(-3.0), tab.effort_nm[0])
    np.testing.assert_array_equal(tab.effort_at(tab.end_time_s), tab.effort_nm[-1])
    np.testing.assert_array_equal(tab.effort_at(tab.end_time_s + 10.0), tab.effort_nm[-1])
    # any controller rate: matches numpy's linear interpolation inside the range
    ts = np.linspace(-0.1, 2.2, 1157)
    got = tab.effort_many(ts)
    for j in range(3):
        np.testing.assert_allclose(got[:, j], np.interp(ts, tab.time_s, tab.effort_nm[:, j]))
    np.testing.assert_allclose(tab.extra_at("sim_tip_pose", 0.055), [0.055, -0.055, 0.0])
    assert tab.extra_at("sim_tip_pose", ts).shape == (len(ts), 3)
    with pytest.raises(KeyError, match="sim_tip_pose"):
        tab.extra_at("nope", 0.0)
    with pytest.raises(ValueError, match="finite"):
        tab.effort_at(float("nan"))


# --------------------------------------------------------------------------- atomic write
def test_atomic_write_leaves_no_partial_file(tmp_path, monkeypatch) -> None:
    tab = _table()
    path = tmp_path / "t.fftable.npz"

    def broken(f, metadata, arrays):
        f.write(b"PK\x03\x04 partial archive")
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(table_mod, "_write_payload", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        save_table(tab, path)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch) -> None:
    path = save_table(_table(), tmp_path / "t.fftable.npz")
    before = path.read_bytes()

    def broken(f, metadata, arrays):
        f.write(b"junk")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(table_mod, "_write_payload", broken)
    with pytest.raises(TableError, match="No space left") as info:
        save_table(_table(n=50), path)
    assert str(info.value).startswith(str(path))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.fftable.npz"]
    load_table(path)


def test_overwrite_replaces_completely(tmp_path) -> None:
    path = save_table(_table(), tmp_path / "t.fftable.npz")
    save_table(_table(n=20), path)
    assert load_table(path).n_samples == 20
    assert oct(path.stat().st_mode & 0o777) == oct(0o644)


def test_save_into_missing_directory(tmp_path) -> None:
    with pytest.raises(TableError, match="does not exist"):
        save_table(_table(), tmp_path / "nope" / "t.fftable.npz")


# --------------------------------------------------------------------------- corruption
def test_flipped_bytes_in_arrays_are_refused(saved) -> None:
    path, _ = saved
    _flip_member_byte(path, "effort_nm.npy")  # inside the effort data
    _refused(path, "corrupt array 'effort_nm'.*CRC")


def _flip_member_byte(path: Path, member: str) -> None:
    """Flip the byte in the middle of ``member``'s data as stored (compressed or not)."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data[start + info.compress_size // 2] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("where", [0.1, 0.5, 0.9])
def test_any_flipped_data_byte_is_refused(saved, where) -> None:
    path, _ = saved
    data = bytearray(path.read_bytes())
    data[int(len(data) * where)] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(TableError) as info:
        load_table(path)
    assert str(info.value).startswith(str(path))


@pytest.mark.parametrize("keep", [0.0, 0.3, 0.99])
def test_truncation_is_refused(saved, keep) -> None:
    path, _ = saved
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    _refused(path, "truncated or corrupt")


def test_missing_and_non_table_files(tmp_path) -> None:
    _refused(tmp_path / "none.fftable.npz", "does not exist")
    p = tmp_path / "other.npz"
    np.savez(p, a=np.zeros(3))
    _refused(p, "missing array 'metadata_json'")


def test_nan_is_refused(saved) -> None:
    path, tab = saved
    effort = tab.effort_nm.copy()
    effort[17, 1] = np.nan
    _rewrite(path, arrays={"effort_nm": effort})
    _refused(path, r"array 'effort_nm' has a non-finite value nan at index \[17, 1\]")


def test_nan_in_extra_is_refused(saved) -> None:
    path, tab = saved
    pose = tab.extras["sim_tip_pose"].copy()
    pose[3, 0] = np.inf
    _rewrite(path, arrays={"sim_tip_pose": pose})
    _refused(path, "array 'sim_tip_pose' has a non-finite value inf")


def test_payload_hash_mismatch_is_refused(saved) -> None:
    path, tab = saved
    effort = tab.effort_nm.copy()
    effort[0, 0] += 1.0
    _rewrite(path, arrays={"effort_nm": effort}, fix_hash=False)
    _refused(path, "payload sha256 mismatch")


def test_wrong_shape_is_refused(saved) -> None:
    path, tab = saved
    _rewrite(path, arrays={"effort_nm": tab.effort_nm[:, :2].copy()})
    _refused(path, r"effort_nm must have shape \(N, n_joints\) = \(201, 3\), got \(201, 2\)")
    _rewrite(path, arrays={"effort_nm": tab.effort_nm[:100].copy()})
    _refused(path, r"effort_nm must have shape")


def test_shape_disagreeing_with_metadata_is_refused(saved) -> None:
    path, _ = saved
    _rewrite(
        path,
        meta_changes={
            "arrays": {
                "time_s": [201],
                "effort_nm": [201, 4],
                "sim_tip_pose": [201, 3],
                "sim_joint_position_rad": [201, 3],
            }
        },
    )
    _refused(path, r"array 'effort_nm' has shape \[201, 3\], metadata says \[201, 4\]")


def test_wrong_dtype_is_refused(saved) -> None:
    path, tab = saved
    _rewrite(path, arrays={"effort_nm": tab.effort_nm.astype(np.float32)})
    _refused(path, "array 'effort_nm' must be float64, found dtype float32")


def test_non_uniform_time_is_refused(saved) -> None:
    path, tab = saved
    t = tab.time_s.copy()
    t[50] += 1e-4
    _rewrite(path, arrays={"time_s": t})
    _refused(path, r"time_s is not uniform at rate_hz = 100.0: time_s\[50\]")
    t = tab.time_s + 0.5  # uniform, but does not start at 0
    _rewrite(path, arrays={"time_s": t})
    _refused(path, r"time_s\[0\] = 0.5 s, expected 0.0 s")


def test_rate_mismatch_is_refused(saved) -> None:
    path, _ = saved
    _rewrite(path, meta_changes={"rate_hz": 50.0})
    _refused(path, "time_s is not uniform at rate_hz = 50.0")


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"format": "something-else"}, "metadata format: expected 'excavator-feedforward-table'"),
        ({"format_version": 2}, "this software reads version 1, found 2"),
        ({"surprise": 1}, r"unknown key\(s\) \['surprise'\]"),
        ({"joint_names": ["boom", "boom", "bucket"]}, "joint_names must be distinct"),
        ({"model_hash": "cd" * 32}, "model_hash .* does not match the stored model parameters"),
        ({"model": {**MODEL, "springs": False}}, "does not match the stored model"),
        ({"controller_hash": "x"}, "controller_hash must be a 64-digit"),
        ({"created_utc": "yesterday"}, "created_utc must be"),
        ({"n_samples": 7}, "n_samples is 7"),
        ({"creator": {"tool": "x"}}, "creator must be"),
        ({"units": {"time_s": "s"}}, "units must give a unit string"),
    ],
)
def test_bad_metadata_is_refused(saved, changes, match) -> None:
    path, _ = saved
    _rewrite(path, meta_changes=changes)
    _refused(path, match)


def test_missing_metadata_key_is_refused(saved) -> None:
    path, _ = saved
    with zipfile.ZipFile(path) as zf:
        meta = json.loads(str(np.lib.format.read_array(_bytes(zf, "metadata_json"))[()]))
        data = {n: np.lib.format.read_array(_bytes(zf, n)) for n in meta["arrays"]}
    del meta["info"]
    with open(path, "wb") as f:
        table_mod._write_payload(f, meta, data)
    _refused(path, r"missing key\(s\) \['info'\]")


def test_unlisted_member_is_refused(saved) -> None:
    path, _ = saved
    with zipfile.ZipFile(path, "a") as zf:
        zf.writestr("sneaky.npy", b"")
    _refused(path, r"unexpected \['sneaky.npy'\]")


# --------------------------------------------------------------------------- expectations
@pytest.mark.parametrize(
    ("expect", "match"),
    [
        (
            {"expect_trajectory_hash": "cd" * 32},
            "trajectory_hash mismatch: expected cdcd.*, found abab.*'excavation'",
        ),
        ({"expect_model_hash": "cd" * 32}, "model_hash mismatch: expected cdcd.*different model"),
        ({"expect_controller_hash": "cd" * 32}, "controller_hash mismatch: expected cdcd"),
        (
            {"expect_joint_names": ("boom", "stick", "bucket")},
            r"joint_names mismatch: expected \['boom', 'stick'",
        ),
        (
            {"expect_min_end_time_s": 12.0},
            "table too short: ends at 2.0000 s, expected at least 12.0000 s",
        ),
    ],
)
def test_mismatched_expectations_are_refused(saved, expect, match) -> None:
    path, _ = saved
    err = _refused(path, match, **expect)
    assert isinstance(err, ConfigError) and isinstance(err, ValueError)


def test_error_pickles(saved) -> None:
    path, _ = saved
    err = _refused(path, "mismatch", expect_model_hash="cd" * 32)
    again = pickle.loads(pickle.dumps(err))
    assert type(again) is TableError and str(again) == str(err) and again.key == "model_hash"


# --------------------------------------------------------------------------- construction
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rate_hz": 0.0}, "rate_hz must be a finite number > 0"),
        (
            {"joint_names": ("boom", "arm")},
            r"effort_nm must have shape \(N, n_joints\) = \(201, 2\)",
        ),
        ({"trajectory_hash": "nothex"}, "trajectory_hash must be a 64-digit"),
        ({"extras": {"time_s": np.zeros(201)}}, "extra array name 'time_s' is invalid"),
        ({"extras": {"short": np.zeros(5)}}, "first dimension N = 201"),
        ({"extras": {"x": np.zeros(201)}, "extra_units": {}}, "units must give a unit string"),
        ({"model": {"bad": float("nan")}}, "non-finite"),
    ],
)
def test_create_validates(kwargs, match) -> None:
    with pytest.raises(TableError, match=match):
        _table(**kwargs)


def test_too_few_samples() -> None:
    with pytest.raises(TableError, match="N >= 2"):
        _table(n=1, extras={}, extra_units={})


def test_table_is_immutable(saved) -> None:
    _, tab = saved
    with pytest.raises(ValueError):
        tab.effort_nm[0, 0] = 1.0
    with pytest.raises(AttributeError):
        tab.rate_hz = 5.0  # type: ignore[misc]


# --------------------------------------------------------------------------- library
def test_library_save_find_load(tmp_path) -> None:
    lib = TableLibrary(tmp_path / "tables")
    assert lib.entries == ()
    tab = _table()
    path = lib.save(tab)
    mh, ch = dict_hash(MODEL), dict_hash(CONTROLLER)
    assert path.name == f"excavation__{mh[:8]}__{ch[:8]}.fftable.npz"
    assert path == lib.path_for("excavation", mh, ch)
    assert lib.find(TRAJ_HASH, mh, ch) == path
    got = lib.load(TRAJ_HASH, mh, ch, expect_joint_names=JOINTS)
    np.testing.assert_array_equal(got.effort_nm, tab.effort_nm)
    # a second controller for the same trajectory, and another trajectory
    fast = {**CONTROLLER, "natural_frequency_hz": [12.0, 12.0, 12.0]}
    lib.save(_table(controller=fast))
    lib.save(_table(trajectory_name="step_x", trajectory_hash="ef" * 32))
    assert len(TableLibrary(tmp_path / "tables").entries) == 3
    assert len(lib.for_trajectory(TRAJ_HASH)) == 2
    assert lib.find(TRAJ_HASH, mh, dict_hash(fast)).name.startswith("excavation__")


def test_library_find_lists_what_exists(tmp_path) -> None:
    lib = TableLibrary(tmp_path)
    lib.save(_table())
    mh = dict_hash(MODEL)
    with pytest.raises(TableError) as info:
        lib.find(TRAJ_HASH, mh, "00" * 32)
    msg = str(info.value)
    assert msg.startswith(f"{tmp_path}: no feedforward table for trajectory abababababab")
    assert "tables for this trajectory ('excavation')" in msg
    assert f"controller {dict_hash(CONTROLLER)[:12]}" in msg
    with pytest.raises(TableError, match=r"no table for this trajectory at all .*'excavation'"):
        lib.find("11" * 32, mh, "00" * 32)
    with pytest.raises(TableError, match="does not exist"):
        TableLibrary(tmp_path / "missing").find(TRAJ_HASH, mh, "00" * 32)
    with pytest.raises(TableError, match="library is empty"):
        (tmp_path / "empty").mkdir()
        TableLibrary(tmp_path / "empty").find(TRAJ_HASH, mh, "00" * 32)


def test_library_reports_broken_files_and_ignores_temp_files(tmp_path) -> None:
    lib = TableLibrary(tmp_path)
    lib.save(_table())
    (tmp_path / "junk.fftable.npz").write_bytes(b"not a zip")
    (tmp_path / ".excavation.fftable.npz.abc.tmp").write_bytes(b"partial")
    (tmp_path / "notes.txt").write_text("hi")
    lib.refresh()
    assert len(lib.entries) == 1
    assert [p.name for p, _ in lib.broken] == ["junk.fftable.npz"]
    with pytest.raises(TableError, match="unreadable files: junk.fftable.npz"):
        lib.find(TRAJ_HASH, dict_hash(MODEL), "00" * 32)


def test_library_refuses_ambiguous_match(tmp_path) -> None:
    lib = TableLibrary(tmp_path)
    path = lib.save(_table())
    os.link(path, tmp_path / "copy.fftable.npz")
    lib.refresh()
    with pytest.raises(TableError, match="several tables match"):
        lib.find(TRAJ_HASH, dict_hash(MODEL), dict_hash(CONTROLLER))


def test_table_filename_sanitises() -> None:
    mh, ch = "12345678" + "0" * 56, "abcdef01" + "0" * 56
    assert table_filename("dig pass/1", mh, ch) == "dig_pass_1__12345678__abcdef01.fftable.npz"
    with pytest.raises(ValueError, match="model_hash"):
        table_filename("x", "short", ch)


def test_loaded_arrays_are_the_tables_own_and_read_only(saved) -> None:
    """load_table reads each array straight into a new array the table keeps (no second copy,
    core/table.adopting); a table built from a caller's arrays still copies them."""
    path, _ = saved
    a, b = load_table(path), load_table(path)
    for t in (a, b):
        for arr in (t.time_s, t.effort_nm, *t.extras.values()):
            assert not arr.flags.writeable and arr.flags.c_contiguous and arr.dtype == np.float64
    assert not np.shares_memory(a.effort_nm, b.effort_nm)
    np.testing.assert_array_equal(a.effort_nm, b.effort_nm)
    effort = np.array(a.effort_nm)  # a caller's own, writable array
    own = FeedforwardTable(**{**{k: getattr(a, k) for k in (
        "joint_names", "rate_hz", "trajectory_name", "trajectory_hash", "model", "model_hash",
        "controller", "controller_hash", "created_utc", "creator", "extras", "units", "info")},
        "time_s": np.array(a.time_s), "effort_nm": effort})
    effort[0, 0] = 1e9
    assert own.effort_nm[0, 0] == a.effort_nm[0, 0] and effort.flags.writeable


def test_a_deflated_table_loads_like_a_stored_one(saved, tmp_path) -> None:
    """Members compressed by another writer (zip -9) take zipfile's own read and CRC check."""
    path, table = saved
    packed = tmp_path / "deflated.fftable.npz"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(packed, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info))
    got = load_table(packed)
    np.testing.assert_array_equal(got.effort_nm, table.effort_nm)
    assert got.payload_sha256() == table.payload_sha256()
    _flip_member_byte(packed, "effort_nm.npy")  # a flipped byte in a deflated member
    _refused(packed, "corrupt array 'effort_nm'")
