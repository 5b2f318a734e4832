"""Where the package's data lives: config files, trajectories, URDF, launch files.

Resolution order for the share directory of ``excavator_osc``:

1. a source checkout: when this module runs from ``<repo>/src/excavator_control/core`` and
   ``<repo>/package.xml`` exists, ``<repo>`` itself (so edits to ``config/`` take effect
   without reinstalling; this is the pip ``-e`` set-up);
2. the ament index: the first ``<prefix>/share/excavator_osc`` over ``AMENT_PREFIX_PATH``
   (a colcon install, or the venv acting as ROS prefix).

Relative file parameters of the nodes (``plant_file: plant.yaml``) are resolved against the
config directory; absolute paths are used as they are.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

from .errors import ConfigError

__all__ = [
    "DDS_PROFILE_VARS",
    "PACKAGE",
    "config_dir",
    "dds_profile_defaults",
    "resolve_config_path",
    "share_dir",
    "trajectory_dir",
]

PACKAGE = "excavator_osc"


def share_dir() -> Path:
    """The package's share directory (see module docstring)."""
    repo = Path(__file__).resolve().parents[3]
    if (repo / "package.xml").is_file() and (repo / "config").is_dir():
        return repo
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            d = Path(prefix) / "share" / PACKAGE
            if (d / "package.xml").is_file():
                return d
    raise ConfigError(
        f"cannot find the share directory of '{PACKAGE}': not running from a source checkout and "
        f"no share/{PACKAGE} under AMENT_PREFIX_PATH (source scripts/env.sh or the colcon install)"
    )


def config_dir() -> Path:
    """``<share>/config``."""
    return share_dir() / "config"


#: the environment variables Fast DDS reads a profiles file from (the second: its older name)
DDS_PROFILE_VARS = ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")


def dds_profile_defaults(env: MutableMapping[str, str]) -> None:
    """Point Fast DDS at ``config/fastdds.xml`` (the graph's discovery timing; the file says
    why) in ``env``, unless a profiles file is already set there. scripts/env.sh does the same
    for a shell."""
    if not any(env.get(k) for k in DDS_PROFILE_VARS):
        env[DDS_PROFILE_VARS[0]] = str(config_dir() / "fastdds.xml")


def trajectory_dir() -> Path:
    """``<share>/config/trajectories``."""
    return config_dir() / "trajectories"


def resolve_config_path(
    path: str | os.PathLike[str], base: str | os.PathLike[str] | None = None, *, key: str = ""
) -> Path:
    """Absolute path for a file parameter; relative ones are taken from ``base`` (default: the
    config directory). Raises ConfigError naming ``key`` when the file does not exist."""
    p = Path(os.path.expanduser(os.fspath(path)))
    if not p.is_absolute():
        p = (Path(base) if base is not None else config_dir()) / p
    if not p.is_file():
        raise ConfigError(f"{key + ': ' if key else ''}file not found: {p}", key=key or None)
    return p
