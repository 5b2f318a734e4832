"""Static checks in the test command: ruff over the repo, mypy over src/.

Both tools are pinned in requirements.txt and configured in pyproject.toml; they run from the
venv the suite runs in (``python -m ruff``, ``python -m mypy``), from the repo root.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(module: str, *args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    if importlib.util.find_spec(module) is None:
        pytest.fail(f"{module} is not installed in this venv: run scripts/setup.sh")
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_ruff_check_is_clean():
    r = _run("ruff", "check", ".", "--output-format", "concise", "--no-cache")
    assert r.returncode == 0, f"ruff check . found problems:\n{r.stdout}{r.stderr}"


def test_packages_are_marked_typed():
    for pkg in ("excavator_control", "excavator_sim"):
        assert (ROOT / "src" / pkg / "py.typed").is_file(), pkg


def test_mypy_is_clean():
    # Configured in pyproject.toml ([tool.mypy]: files, per-module strictness, the cache in
    # .venv/mypy_cache): ~20 s cold on a quiet 2-core machine, ~1 s warm.
    r = _run("mypy", timeout=300)
    assert r.returncode == 0, f"mypy found problems:\n{r.stdout}{r.stderr}"


#: Still plain ValueErrors: their modules are changed on other branches (issue 11).
_VALUE_ERRORS_LEFT = {"CommandRejected", "CommandInvalid"}


def test_domain_errors_derive_from_excavator_error():
    # run_node reports only ExcavatorError as a user error: a domain error that subclasses
    # ValueError directly would be printed with a traceback, as a bug.
    import ast

    direct = []
    for path in sorted((ROOT / "src").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and any(
                isinstance(b, ast.Name) and b.id == "ValueError" for b in node.bases
            ):
                direct.append(node.name)
    assert sorted(set(direct) - _VALUE_ERRORS_LEFT) == ["ExcavatorError"]


def test_valve_sim_builds_on_the_node_kit_not_the_controller_nodes():
    # the node a driver author copies: its shared part is excavator_control.node_kit
    import ast

    path = ROOT / "src" / "excavator_sim" / "nodes" / "valve_sim.py"
    mods = {
        n.module
        for n in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(n, ast.ImportFrom) and n.module
    }
    assert not {m for m in mods if m.startswith("excavator_control.nodes")}, mods
    assert "excavator_control.node_kit.common" in mods
