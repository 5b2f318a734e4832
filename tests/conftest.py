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
