"""Every bag tool on malformed bags: one clear line naming the file, non-zero exit, no traceback.

A table of malformed bags (made from the committed reference bag) x tools (replay, analyze,
identify, bag_repair). bag_repair is expected to succeed where something can be recovered
(flipped bytes, a truncated file: it keeps what is whole; binary metadata.yaml: it regenerates
it) and to fail (exit 1, one line) when nothing can be (a zero-length file). The number of
cases is printed.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import ros_helpers

#: tests/conftest.py: the tools run on their own domain, no graph and nothing timed: these
#: tests may share the CPU (the test command's first phase)
STARTS_NODES = False

REPO = Path(__file__).resolve().parents[1]
REF_BAG = REPO / "bags" / "reference" / "excavation_cached_4s"


def _mcap(bag: Path) -> Path:
    (f,) = sorted(bag.glob("*.mcap"))
    return f


def _flip(bag: Path) -> None:
    """XOR 64 bytes inside the first chunk's data (after its header): a CRC mismatch."""
    from mcap.reader import make_reader

    f = _mcap(bag)
    with open(f, "rb") as fh:
        chunk = make_reader(fh).get_summary().chunk_indexes[0]
    data = bytearray(f.read_bytes())
    at = chunk.chunk_start_offset + 80
    for i in range(at, at + 64):
        data[i] ^= 0xFF
    f.write_bytes(bytes(data))


def _truncate(bag: Path) -> None:
    f = _mcap(bag)
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * 0.6)])


def _zero(bag: Path) -> None:
    _mcap(bag).write_bytes(b"")


def _binary_metadata(bag: Path) -> None:
    (bag / "metadata.yaml").write_bytes(bytes(range(256)) * 8)


DAMAGE = {
    "flipped_bytes": _flip,
    "truncated": _truncate,
    "zero_length": _zero,
    "binary_metadata": _binary_metadata,
}

#: bag_repair's expected exit per damage (it fails only when nothing can be recovered)
REPAIR_RC = {"flipped_bytes": 0, "truncated": 0, "zero_length": 1, "binary_metadata": 0}


def _cmd(tool: str, bag: Path, tmp: Path) -> list[str]:
    py = [sys.executable, "-m"]
    if tool == "replay":
        return py + [
            "excavator_control.nodes.replay",
            "--ros-args",
            "-p",
            f"bag:={bag}",
            "-p",
            "rate:=20.0",
        ]
    if tool == "analyze":
        return py + ["excavator_control.tools.analyze", str(bag), "--out", str(tmp / "an")]
    if tool == "identify":
        return py + ["excavator_control.tools.identify", str(bag), "--out", ""]
    return py + ["excavator_control.tools.bag_repair", str(bag)]


CASES = [(d, t) for d in DAMAGE for t in ("replay", "analyze", "identify", "bag_repair")]


def test_case_count(capsys) -> None:
    with capsys.disabled():
        print(f"\nmalformed bags x tools: {len(CASES)} cases ({len(DAMAGE)} kinds of damage)")
    assert len(CASES) == 16


@pytest.mark.parametrize(("damage", "tool"), CASES, ids=[f"{d}-{t}" for d, t in CASES])
def test_tool_on_malformed_bag(tmp_path: Path, damage: str, tool: str) -> None:
    bag = tmp_path / "bag"
    shutil.copytree(REF_BAG, bag)
    DAMAGE[damage](bag)
    # a domain no graph holds (scripts/test.sh runs this module beside the real-time tests)
    domain_id, lock = ros_helpers.reserve_domain_id()
    try:
        env = ros_helpers.ros_env(tmp_path, domain_id)
        r = subprocess.run(
            _cmd(tool, bag, tmp_path),
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=180,
        )
    finally:
        lock.close()
    out = r.stdout + r.stderr
    assert "Traceback" not in out, out[-3000:]
    expected_rc = REPAIR_RC[damage] if tool == "bag_repair" else None
    if expected_rc == 0:
        assert r.returncode == 0, out[-3000:]
        assert "recovered" in r.stdout or "ok" in r.stdout, out[-3000:]
        # what it left is a bag every tool reads
        from excavator_control.core.bagfile import BagReader

        assert sum(1 for _ in BagReader(bag).messages()) > 0
        return
    assert r.returncode != 0, out[-3000:]
    errors = [ln for ln in r.stderr.splitlines() if ln.strip() and str(bag) in ln]
    assert errors, f"no stderr line names {bag}:\n{r.stderr[-3000:]}"
    what = {
        "flipped_bytes": ("corrupt", "crc"),
        "truncated": ("truncated", "ends"),
        "zero_length": ("empty", "0 bytes", "nothing could be recovered"),
        "binary_metadata": ("metadata.yaml",),
    }[damage]
    assert any(w in ln.lower() for ln in errors for w in what), (what, errors)
