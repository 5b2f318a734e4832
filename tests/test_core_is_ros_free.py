"""The cores (excavator_control.core, excavator_sim.core) must import and work without ROS.

Every module is imported in a fresh interpreter in which ``rclpy`` (and any ROS message
package, ``*_msgs``) cannot be imported; their source text is also scanned for rclpy imports.
"""

from __future__ import annotations

import json
import os
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import excavator_control.core
import excavator_sim.core

CORES = (excavator_control.core, excavator_sim.core)


def _core_modules() -> list[str]:
    names = []
    for pkg in CORES:
        names.append(pkg.__name__)
        for info in pkgutil.walk_packages(pkg.__path__, prefix=pkg.__name__ + "."):
            names.append(info.name)
    return sorted(names)


def _core_files() -> list[Path]:
    return sorted(f for pkg in CORES for d in pkg.__path__ for f in Path(d).rglob("*.py"))


BLOCKER = r"""
import importlib.abc, json, sys

class _NoRos(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if top == "rclpy" or top.startswith("rclpy_") or top.endswith("_msgs"):
            raise ImportError(f"ROS module {name!r} is blocked in this test")
        return None

sys.meta_path.insert(0, _NoRos())
for m in [m for m in sys.modules if m.split(".")[0] == "rclpy"]:
    del sys.modules[m]
try:
    import rclpy  # noqa: F401
except ImportError:
    pass
else:
    raise SystemExit("the rclpy blocker does not work")

import importlib
failed = {}
for name in json.loads(sys.argv[1]):
    try:
        importlib.import_module(name)
    except Exception as exc:  # report every failure, not just the first
        failed[name] = f"{type(exc).__name__}: {exc}"
tops = {m: m.split(".")[0] for m in sys.modules}
ros = sorted(m for m, top in tops.items() if top == "rclpy" or top.endswith("_msgs"))
print(json.dumps({"failed": failed, "ros_modules": ros}))
"""


def test_modules_found():
    mods = _core_modules()
    for expected in (
        "excavator_control.core.arm",
        "excavator_control.core.osc",
        "excavator_control.core.hardware",
        "excavator_control.core.cacher",
        "excavator_sim.core.plant",
        "excavator_sim.core.closed_loop",
    ):
        assert expected in mods


def test_every_core_module_imports_without_rclpy():
    mods = _core_modules()
    env = dict(os.environ)
    r = subprocess.run(
        [sys.executable, "-c", BLOCKER, json.dumps(mods)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["failed"] == {}, f"core modules need ROS (or fail to import): {out['failed']}"
    assert out["ros_modules"] == []


def test_core_sources_do_not_import_rclpy():
    pat = re.compile(r"^\s*(import\s+rclpy|from\s+rclpy)\b", re.MULTILINE)
    offenders = []
    for f in _core_files():
        text = f.read_text(encoding="utf-8")
        if pat.search(text) or "import rclpy" in text or "from rclpy" in text:
            offenders.append(str(f.name))
    assert offenders == [], f"core modules importing rclpy: {offenders}"
    assert len(_core_files()) >= 10
