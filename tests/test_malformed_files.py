"""Malformed files of every kind are refused with ONE clear line naming the file (and the key),
never a traceback, never silent defaults, never unbounded memory or a blocked read.

In-process (fast): the core loaders every node and tool uses (``core.params_file.load_node_params``
for the nodes' ROS params files = the rules ``nodes/params.py`` applies; machine/plant/model
loaders; tables; trajectories), each case under ``tracemalloc`` (peak bounded) and a thread
with a deadline (a FIFO must not block). Subprocesses (sample): every node started with a bad
params file exits 1 at start-up with the message and no traceback; ``ros2 param set`` style
run-time changes are validated / refused.

The counts per kind are printed (``pytest -s``) and are in the assertion messages.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import tracemalloc
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml

from excavator_control.core.arm import load_arm_params
from excavator_control.core.errors import ConfigError, ExcavatorError, TableError, TrajectoryError
from excavator_control.core.model import load_model_params
from excavator_control.core.params_file import load_node_params
from excavator_control.core.table import FeedforwardTable, TableLibrary, load_table, save_table
from excavator_control.core.trajectory import MAX_DURATION_S, from_waypoints, load_trajectory
from excavator_sim.core.plant import load_plant_params

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
#: Peak Python/numpy allocation allowed while refusing one file, bytes.
PEAK_BYTES = 64 * 1024 * 1024
#: A refusal must come within this, s (a blocked FIFO read would not).
DEADLINE_S = 20.0


_NODE_MODULES = {
    "valve_sim": "excavator_sim.nodes.valve_sim",
    "hardware_interface": "excavator_control.nodes.hardware_interface",
    "osc_controller": "excavator_control.nodes.osc_controller",
    "compensation_cacher": "excavator_control.nodes.compensation_cacher",
    "recorder": "excavator_control.nodes.recorder",
    "replay": "excavator_control.nodes.replay",
}


def _node_classes() -> dict[str, tuple[type, ...]]:
    """Each node's parameter dataclasses, as its constructor declares them (read from its
    source: ``declare_dataclass(self, X)``), so the test follows the nodes."""
    import importlib
    import inspect

    out = {}
    for node, modname in _NODE_MODULES.items():
        mod = importlib.import_module(modname)
        names = re.findall(r"declare_dataclass(?:_params)?\(self, (\w+)", inspect.getsource(mod))
        assert names, f"{modname}: no declare_dataclass(self, ...) found"
        out[node] = tuple(getattr(mod, n) for n in names)
    return out


NODES = ("valve_sim", "hardware_interface", "osc_controller", "compensation_cacher",
         "recorder", "replay")


def _base_text(node: str) -> str:
    text = (CONFIG / f"{node}.yaml").read_text(encoding="utf-8")
    if node == "replay":  # the shipped file leaves the required bag to -p bag:=...
        text = text.replace('bag: ""', "bag: bags/some_session")
    return text


# --------------------------------------------------------------------------- the harness
class Outcome:
    def __init__(self, label: str, ok: bool, detail: str) -> None:
        self.label, self.ok, self.detail = label, ok, detail


def _run_case(
    label: str, load: Callable[[], object], file: Path | str, key: str | None,
    error: type[BaseException] = ExcavatorError,
) -> Outcome:
    """``load()`` must raise ``error`` with one line naming ``file`` (and ``key``), within
    :data:`DEADLINE_S` and :data:`PEAK_BYTES`."""
    box: dict[str, object] = {}

    def target() -> None:
        tracemalloc.start()
        try:
            box["value"] = load()
        except BaseException as exc:  # noqa: BLE001 - classified below
            box["exc"] = exc
        finally:
            box["peak"] = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()

    th = threading.Thread(target=target, daemon=True)
    th.start()
    th.join(DEADLINE_S)
    if th.is_alive():
        return Outcome(label, False, f"still running after {DEADLINE_S} s (blocked?)")
    exc = box.get("exc")
    if exc is None:
        return Outcome(label, False, f"accepted: {box.get('value')!r:.200}")
    msg = str(exc)
    problems = []
    if not isinstance(exc, error):
        problems.append(f"{type(exc).__name__} is not a {error.__name__}")
    if "\n" in msg:
        problems.append("message has several lines")
    if str(file) not in msg:
        problems.append(f"message does not name the file {file}")
    if key is not None and key not in msg:
        problems.append(f"message does not name the key {key!r}")
    if int(box["peak"]) > PEAK_BYTES:  # type: ignore[call-overload]
        problems.append(f"peak allocation {int(box['peak']) / 1e6:.0f} MB")  # type: ignore[call-overload]
    return Outcome(label, not problems, "; ".join(problems) + f" | {type(exc).__name__}: {msg}")


def _report(kind: str, outcomes: list[Outcome]) -> None:
    bad = [o for o in outcomes if not o.ok]
    print(f"\n{kind}: {len(outcomes)} malformed files, {len(outcomes) - len(bad)} refused "
          f"clearly, {len(bad)} not")
    assert not bad, f"{kind}: {len(bad)} of {len(outcomes)} not refused clearly:\n" + "\n".join(
        f"  {o.label}: {o.detail}" for o in bad
    )


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _devzero(path: Path) -> Path:
    path.symlink_to("/dev/zero")
    return path


def _first_key(text: str, want: type, indent: str = "    ") -> str:
    """The first parameter line ``<indent>key: value`` whose YAML value is of type ``want``."""
    for line in text.splitlines():
        m = re.match(rf"^{indent}([a-z_]+): (.*?)(\s+#.*)?$", line)
        if m:
            v = yaml.safe_load(m.group(2))
            if isinstance(v, want) and not (want is float and isinstance(v, bool)):
                if want is not float or isinstance(v, float):
                    return m.group(1)
    raise AssertionError(f"no {want.__name__} parameter")


def _keys(text: str, indent: str = "    ") -> list[str]:
    """Keys with a value on their line (not section headers) at ``indent``."""
    return [m.group(1) for m in re.finditer(rf"^{indent}([a-z_]+): +[^\s#]", text, flags=re.M)]


def _sub(text: str, key: str, value: str, indent: str = "    ") -> str:
    new, n = re.subn(rf"^({indent}{key}:) .*$", rf"\1 {value}", text, count=1, flags=re.M)
    assert n == 1, key
    return new


def _drop(text: str, key: str, indent: str = "    ") -> str:
    new, n = re.subn(rf"^{indent}{key}:.*\n", "", text, count=1, flags=re.M)
    assert n == 1, key
    return new


Case = tuple[str, "str | bytes | Callable", "str | None"]


def _generic_mutations(text: str, indent: str) -> list[Case]:
    """(label, new content or a path factory, key the message must name) for one file."""
    keys = _keys(text, indent)
    fkey = _first_key(text, float, indent)
    out: list[Case] = [
        ("empty", "", None),
        ("comments only", "# nothing here\n", None),
        ("truncated at a line", text[: len(text) // 2].rsplit("\n", 1)[0] + "\n", None),
        ("truncated mid-line", text[: len(text) * 2 // 3], None),
        ("scalar root", "42\n", None),
        ("list root", "- a\n- b\n", None),
        ("duplicate key", text + f"{indent}{keys[0]}: {0}\n", keys[0]),
        ("unknown key", text + f"{indent}made_up_key_s: 1.0\n", "made_up_key_s"),
        ("missing first key", _drop(text, keys[0], indent), keys[0]),
        ("missing last key", _drop(text, keys[-1], indent), keys[-1]),
        ("number as text", _sub(text, fkey, "fast", indent), fkey),
        ("NaN", _sub(text, fkey, ".nan", indent), fkey),
        ("infinite", _sub(text, fkey, "-.inf", indent), fkey),
        ("1e308", _sub(text, fkey, "1.0e+308", indent), fkey),
        ("list for a number", _sub(text, fkey, "[1.0, 2.0]", indent), fkey),
        ("not UTF-8", b"\xff\xfe\x00garbage\x80\n", None),
        ("binary zeros", b"\x00" * 4096, None),
        ("too large", text + "#" + "x" * (5 * 1024 * 1024) + "\n", None),
        ("FIFO", _fifo, None),
        ("/dev/zero symlink", _devzero, None),
        ("directory", lambda p: (p.mkdir(), p)[1], None),
        ("missing file", lambda p: p, None),
    ]
    bools = [k for k in keys if re.search(rf"^{indent}{k}: (true|false)\b", text, flags=re.M)]
    if bools:
        out.append(("1 for a boolean", _sub(text, bools[0], "1", indent), bools[0]))
    return out


def _materialise(tmp: Path, name: str, content) -> Path:
    p = tmp / name
    if callable(content):
        return content(p)
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, encoding="utf-8")
    return p


# --------------------------------------------------------------------------- node params files
def test_node_params_files_malformed(tmp_path: Path) -> None:
    classes = _node_classes()
    outcomes: list[Outcome] = []
    for node in NODES:
        text = _base_text(node)
        # the shipped file itself loads (the base of every mutation is valid)
        good = tmp_path / f"{node}.good.yaml"
        good.write_text(text, encoding="utf-8")
        load_node_params(good, f"/{node}", classes[node])
        cases = _generic_mutations(text, "    ")
        cases += [
            ("wrong root (other node)", text.replace("/**:", "some_other_node:", 1), None),
            ("no ros__parameters", text.replace("ros__parameters:", "parameters:", 1),
             "parameters"),
            ("empty ros__parameters", "/**:\n  ros__parameters: {}\n", "ros__parameters"),
        ]
        for i, (label, content, key) in enumerate(cases):
            p = _materialise(tmp_path, f"{node}.{i}.yaml", content)
            outcomes.append(_run_case(
                f"{node}: {label}",
                lambda p=p, node=node: load_node_params(p, f"/{node}", classes[node]),
                p, key, ConfigError,
            ))
    assert len(outcomes) >= 100
    _report("node params files", outcomes)


def test_overlay_params_files_complete_together(tmp_path: Path) -> None:
    """Several --params-file are merged in order: a partial overlay on top of a complete file
    is fine; the overlay alone is incomplete (named key)."""
    from excavator_control.nodes.replay import ReplayParams

    base = tmp_path / "replay.yaml"
    base.write_text(_base_text("replay"), encoding="utf-8")
    over = tmp_path / "over.yaml"
    over.write_text("/**:\n  ros__parameters:\n    rate: 2.0\n", encoding="utf-8")
    (p,) = load_node_params([base, over], "/replay", (ReplayParams,))
    assert p.rate == 2.0
    with pytest.raises(ConfigError, match="'bag': missing required parameter"):
        load_node_params([over], "/replay", (ReplayParams,))


# --------------------------------------------------------------------------- core config files
CORE_FILES = {
    "machine.yaml": (load_arm_params, "  "),
    "plant.yaml": (load_plant_params, "  "),
    "model.yaml": (load_model_params, "  "),
}


def test_core_config_files_malformed(tmp_path: Path) -> None:
    outcomes: list[Outcome] = []
    for name, (loader, indent) in CORE_FILES.items():
        text = (CONFIG / name).read_text(encoding="utf-8")
        cases = _generic_mutations(text, indent)
        cases.append(("nested duplicate", re.sub(r"^(  (\w+):.*\n)", r"\1\1", text, count=1,
                                                 flags=re.M), None))
        for i, (label, content, key) in enumerate(cases):
            d = tmp_path / f"{name}.{i}"
            d.mkdir()
            (d / "machine.yaml").write_text((CONFIG / "machine.yaml").read_text())
            p = d / name
            if p.exists():
                p.unlink()
            p = _materialise(d, name, content)
            outcomes.append(_run_case(f"{name}: {label}", lambda p=p, f=loader: f(p), p, key,
                                      ConfigError))
    _report("machine/plant/model files", outcomes)


# --------------------------------------------------------------------------- tables
def _good_table(path: Path) -> Path:
    n = 101
    t = np.arange(n) / 100.0
    tab = FeedforwardTable.create(
        np.column_stack([t, -t, 2 * t]), rate_hz=100.0, joint_names=["boom", "arm", "bucket"],
        trajectory_name="excavation", trajectory_hash="0" * 64, model={"m": 1.0},
        controller={"c": 1.0}, creator_tool="test", creator_version="0",
    )
    return save_table(tab, path)


def _huge_header_table(path: Path, member: str, shape: tuple[int, ...]) -> Path:
    """A table whose ``member`` .npy header claims ``shape`` (float64) while holding a few
    bytes; the metadata claims the same shape."""
    src = _good_table(path.with_name("src_" + path.name))
    with zipfile.ZipFile(src) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    meta = json.loads(str(np.lib.format.read_array(
        __import__("io").BytesIO(members["metadata_json.npy"]))[()]))
    if member != "metadata_json":
        meta["arrays"][member] = list(shape)
        buf = __import__("io").BytesIO()
        np.lib.format.write_array(buf, np.array(json.dumps(meta)))
        members["metadata_json.npy"] = buf.getvalue()
    header = {"descr": "<f8" if member != "metadata_json" else "<U1000000000",
              "fortran_order": False, "shape": shape}
    buf = __import__("io").BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    members[f"{member}.npy"] = buf.getvalue() + b"\x00" * 64
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    return path


def _lying_size_table(path: Path) -> Path:
    """A member whose ZIP header claims 100 GB (uncompressed size patched in the directory)."""
    src = _good_table(path)
    raw = bytearray(src.read_bytes())
    cd = raw.rfind(b"PK\x01\x02")  # the last central-directory entry
    raw[cd + 24: cd + 28] = (0xFFFFFFF0).to_bytes(4, "little")
    path.write_bytes(bytes(raw))
    return path


def test_tables_malformed(tmp_path: Path) -> None:
    lib_dir = tmp_path / "tables"
    lib_dir.mkdir()
    cases: list[tuple[str, Path]] = [
        ("npy header claims (1e11, 3)",
         _huge_header_table(lib_dir / "huge.fftable.npz", "effort_nm", (10**11, 3))),
        ("npy header claims (1e11,) times",
         _huge_header_table(lib_dir / "huget.fftable.npz", "time_s", (10**11,))),
        ("metadata header claims 4 GB",
         _huge_header_table(lib_dir / "hugemeta.fftable.npz", "metadata_json", ())),
        ("ZIP size field claims 4 GB", _lying_size_table(lib_dir / "lying.fftable.npz")),
        ("FIFO", _fifo(lib_dir / "fifo.fftable.npz")),
        ("/dev/zero symlink", _devzero(lib_dir / "zero.fftable.npz")),
        ("directory", (lib_dir / "dir.fftable.npz", (lib_dir / "dir.fftable.npz").mkdir())[0]),
        ("empty", (lib_dir / "empty.fftable.npz",
                   (lib_dir / "empty.fftable.npz").write_bytes(b""))[0]),
        ("random bytes", (lib_dir / "rnd.fftable.npz",
                          (lib_dir / "rnd.fftable.npz").write_bytes(os.urandom(5000)))[0]),
    ]
    trunc = _good_table(tmp_path / "t.fftable.npz")
    data = trunc.read_bytes()
    (lib_dir / "trunc.fftable.npz").write_bytes(data[: len(data) // 2])
    cases.append(("truncated", lib_dir / "trunc.fftable.npz"))
    for name in ("src_huge.fftable.npz", "src_huget.fftable.npz", "src_hugemeta.fftable.npz"):
        (lib_dir / name).unlink()
    outcomes = [_run_case(f"table: {label}", lambda p=p: load_table(p), p, None, TableError)
                for label, p in cases]
    # table_path=/dev/zero (a goal's explicit table) and a FIFO given directly
    outcomes.append(_run_case("table_path /dev/zero", lambda: load_table("/dev/zero"),
                              "/dev/zero", None, TableError))
    # the library (osc_controller start-up) scans all of them without blocking or allocating
    box: dict[str, object] = {}

    def scan() -> None:
        tracemalloc.start()
        box["lib"] = TableLibrary(lib_dir)
        box["peak"] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()

    th = threading.Thread(target=scan, daemon=True)
    th.start()
    th.join(DEADLINE_S)
    assert not th.is_alive(), "TableLibrary blocked on the table directory"
    lib = box["lib"]
    assert int(box["peak"]) < PEAK_BYTES, box["peak"]  # type: ignore[call-overload]
    broken = {p.name for p, _ in lib.broken}  # type: ignore[attr-defined]
    listed = {e.path.name for e in lib.entries}  # type: ignore[attr-defined]
    # metadata-only scan: a table with valid metadata is listed (and refused when loaded)
    assert broken | listed == {p.name for _, p in cases}, (broken, listed)
    assert {"fifo.fftable.npz", "zero.fftable.npz", "dir.fftable.npz",
            "hugemeta.fftable.npz"} <= broken, lib.broken  # type: ignore[attr-defined]
    _report("tables", outcomes)


# --------------------------------------------------------------------------- trajectories
def test_trajectories_malformed(tmp_path: Path) -> None:
    text = (CONFIG / "trajectories" / "excavation.yaml").read_text(encoding="utf-8")
    step = (CONFIG / "trajectories" / "step_x.yaml").read_text(encoding="utf-8")
    last_t = re.findall(r"\{t: ([0-9.]+)", text)[-1]
    cases: list[tuple[str, object, str | None]] = [
        ("waypoint t = 1e12 s", text.replace(f"{{t: {last_t}", "{t: 1.0e+12", 1), "t"),
        ("waypoint beyond 1 h", text.replace(f"{{t: {last_t}", "{t: 3601.0", 1), "t"),
        ("step duration 1e12 s", re.sub(r"^duration: .*$", "duration: 1.0e+12", step,
                                        flags=re.M), "duration"),
        ("NaN time", text.replace(f"{{t: {last_t}", "{t: .nan", 1), "t"),
        ("duplicate top key", text + "\nname: again\n", "name"),
        ("duplicate waypoint key", text.replace("{t: 0.0,", "{t: 0.0, t: 0.5,", 1), "'t'"),
        ("unknown key", text + "\nspeed: 3\n", "speed"),
        ("missing type", re.sub(r"^type: .*\n", "", text, flags=re.M), "type"),
        ("empty", "", None),
        ("list root", "- 1\n", None),
        ("not UTF-8", b"\xff\xfe\x80\n", None),
        ("too large", text + "#" + "x" * (5 * 1024 * 1024) + "\n", None),
        ("FIFO", _fifo, None),
        ("/dev/zero symlink", _devzero, None),
        ("directory", lambda p: (p.mkdir(), p)[1], None),
    ]
    outcomes = []
    for i, (label, content, key) in enumerate(cases):
        p = _materialise(tmp_path, f"traj{i}.yaml", content)
        outcomes.append(_run_case(f"trajectory: {label}", lambda p=p: load_trajectory(p), p, key,
                                  TrajectoryError))
    _report("trajectories", outcomes)


def test_inline_goal_times_bounded() -> None:
    """A goal's waypoints at t = 1e12 s are refused up front with the waypoint named."""
    with pytest.raises(TrajectoryError, match=r"waypoints\[1\]\.t: .*longest trajectory"):
        from_waypoints([(0.0, 2.2, -0.3, -1.5), (1e12, 2.2, -0.3, -1.5)])
    from_waypoints([(0.0, 2.2, -0.3, -1.5), (MAX_DURATION_S, 2.2, -0.3, -1.5)])  # 1 h: fine


# --------------------------------------------------------------------------- nodes as processes
def _start(node: str, params_file: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", f"excavator_{'sim' if node == 'valve_sim' else 'control'}"
         f".nodes.{node}", "--ros-args", "--params-file", str(params_file)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        start_new_session=True,
    )


@pytest.mark.slow
def test_nodes_exit_at_start_up_with_the_message(tmp_path: Path) -> None:
    """Every node given a bad params file exits 1 before doing anything, with one line that
    names the file and the parameter, and no traceback."""
    # a domain outside the range the graph fixtures reserve (1-120): scripts/test.sh runs this
    # module beside the real-time tests' graphs (no import of their helpers here: that would
    # make this module a node test, tests/conftest.py)
    env = dict(os.environ, ROS_DOMAIN_ID=str(121 + os.getpid() % 79),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    cases: list[tuple[str, Path, str]] = []
    for node in NODES:
        text = _base_text(node)
        keys = _keys(text)
        p = tmp_path / f"{node}.missing.yaml"
        p.write_text(_drop(text, keys[-1]), encoding="utf-8")
        cases.append((node, p, keys[-1]))
        p = tmp_path / f"{node}.dup.yaml"
        p.write_text(text + f"    {keys[0]}: 1\n", encoding="utf-8")
        cases.append((node, p, keys[0]))
    p = tmp_path / "hi.1e308.yaml"
    p.write_text(_sub(_base_text("hardware_interface"), "velocity_filter_hz", "1.0e+308"))
    cases.append(("hardware_interface", p, "velocity_filter_hz"))
    p = tmp_path / "osc.root.yaml"
    p.write_text(_base_text("osc_controller").replace("/**:", "hardware_interface:", 1))
    cases.append(("osc_controller", p, "no section for node"))
    # a FIFO / /dev/zero as params file: refused before rcl would block on it (the nodes with
    # their own main; run_node's nodes need the same check before rclpy.init, see the report)
    fifo, zero = _fifo(tmp_path / "fifo.yaml"), _devzero(tmp_path / "zero.yaml")
    for node in ("recorder", "replay", "compensation_cacher"):
        cases += [(node, fifo, "FIFO"), (node, zero, "not a regular file")]
    bad = []
    for batch in range(0, len(cases), 4):  # 2 cores, shared: a few at a time
        procs = [(c, _start(c[0], c[1], env)) for c in cases[batch: batch + 4]]
        for (node, path, key), proc in procs:
            try:
                out, _ = proc.communicate(timeout=120)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, 9)
                out, _ = proc.communicate()
                bad.append(f"{node} {path.name}: did not exit: {out[-500:]}")
                continue
            lines = [ln for ln in out.splitlines() if ln.strip()]
            if (proc.returncode != 1 or "Traceback" in out or not lines
                    or str(path) not in lines[-1] or key not in lines[-1]
                    or not lines[-1].startswith(f"{node}:")):
                bad.append(f"{node} {path.name}: rc={proc.returncode}: {out[-800:]}")
    print(f"\nnodes: {len(cases)} bad params files, {len(cases) - len(bad)} clear exits")
    assert not bad, "\n".join(bad)
