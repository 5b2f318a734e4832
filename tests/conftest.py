"""Project-wide pytest set-up. Keep this file small; put fixtures near the tests using them."""

import os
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
