"""Project-wide pytest set-up. Keep this file small; put fixtures near the tests using them."""

import os
import signal
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]

# Tests run on shared machines: keep DDS discovery on this host unless told otherwise.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# Let a plain `.venv/bin/python -m pytest` find the ament index of the venv prefix
# (scripts/test.sh sources scripts/env.sh, which sets it too).
if (Path(sys.prefix) / "share" / "ament_index").is_dir():
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
# The graph's Fast DDS profile (config/fastdds.xml: discovery at start-up), as scripts/env.sh
# sets it, unless one is set already.
from excavator_control.core.paths import dds_profile_defaults  # noqa: E402

dds_profile_defaults(os.environ)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root (the directory holding package.xml and setup.py)."""
    return REPO_ROOT


def pytest_configure(config: pytest.Config) -> None:
    """SIGTERM (a CI timeout, `kill`) ends the run like Ctrl-C: pytest then unwinds the
    fixtures, which stop every node they started (tests/ros_helpers.py also ends the process
    groups left at interpreter exit)."""

    def _terminate(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
        signal.signal(signal.SIGTERM, _terminate)


# -- which tests start ROS nodes -------------------------------------------------------------
#: a test module "starts nodes" when it uses these (directly, or through another test module
#: it imports from); scripts/test.sh runs those tests one at a time (no real-time graph shares
#: the CPU with another), the others on all cores (pytest-xdist)
_NODE_SIGNS = ("ros_helpers", "rclpy.init(")
#: modules that take a minute or more of a worker (besides the lockstep-marked ones)
_HEAVY_MODULES = {"test_packaging", "test_experiments", "test_identification"}


def _starts_nodes(path: Path, seen: dict[Path, bool]) -> bool:
    if path in seen:
        return seen[path]
    seen[path] = False  # (an import cycle)
    try:
        text = path.read_text()
    except OSError:
        return False
    found = any(s in text for s in _NODE_SIGNS)
    if not found:
        import re

        for name in re.findall(r"^\s*(?:from|import)\s+(test_\w+|\w+_helpers)\b", text, re.M):
            if _starts_nodes(path.with_name(name + ".py"), seen):
                found = True
                break
    seen[path] = found
    return found


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test of a module that starts ROS nodes ``nodes`` (``-m nodes`` /
    ``-m "not nodes"``: scripts/test.sh's two phases)."""
    seen: dict[Path, bool] = {}
    for item in items:
        # a module may say it itself: STARTS_NODES = False for one that uses ros_helpers only
        # to run short-lived tools on their own domain (no graph, nothing timed)
        own = getattr(getattr(item, "module", None), "STARTS_NODES", None)
        starts = own if own is not None else _starts_nodes(Path(str(item.path)), seen)
        if starts:
            item.add_marker(pytest.mark.nodes)
    # Long modules first: pytest-xdist hands out whole modules (--dist loadfile) in this
    # order, so a minute-long module picked up last would run alone at the end while the
    # other workers idle. Stable: the order within a module (and of the rest) is kept.
    def module_of(it: pytest.Item) -> str:
        return getattr(getattr(it, "module", None), "__name__", "")

    heavy = {module_of(it) for it in items
             if it.get_closest_marker("lockstep") is not None or module_of(it) in _HEAVY_MODULES}
    items.sort(key=lambda it: 0 if module_of(it) in heavy else 1)
