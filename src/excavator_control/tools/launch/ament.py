"""Ament index look-ups (through ``ament_index_python``) and ``ros2 run``-style executables.

``ament_index_python`` reads ``AMENT_PREFIX_PATH`` from ``os.environ`` only, so
:class:`AmentIndex` holds its own prefix list (from the environment the launcher was given, or
the interpreter prefix when that has none) and sets it for the duration of each call.
"""

from __future__ import annotations

import os
import shutil
import sys
import sysconfig
import threading
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_prefix

from .errors import DEFAULT_LAUNCH_FILE, PACKAGE, LaunchError

_ENV_LOCK = threading.Lock()


@contextmanager
def _prefix_path(prefixes: Sequence[Path]) -> Iterator[None]:
    """``os.environ['AMENT_PREFIX_PATH']`` = ``prefixes`` while the block runs."""
    with _ENV_LOCK:
        old = os.environ.get("AMENT_PREFIX_PATH")
        os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(str(p) for p in prefixes)
        try:
            yield
        finally:
            if old is None:
                del os.environ["AMENT_PREFIX_PATH"]
            else:
                os.environ["AMENT_PREFIX_PATH"] = old


class AmentIndex:
    """Package look-ups in a list of ament prefixes (first match wins, as ``ros2 run``).

    A package ``P`` is in prefix ``X`` iff ``X/share/ament_index/resource_index/packages/P``
    exists. If ``AMENT_PREFIX_PATH`` is unset, the launcher's own interpreter prefix (the venv)
    is searched instead (``from_env`` False) and the children get it as their
    ``AMENT_PREFIX_PATH``.
    """

    def __init__(self, prefixes: Sequence[Path], *, from_env: bool = True) -> None:
        self.prefixes = [Path(p) for p in prefixes]
        self.from_env = from_env

    @classmethod
    def from_environ(cls, environ: Mapping[str, str]) -> AmentIndex:
        value = environ.get("AMENT_PREFIX_PATH")
        if value is None:
            return cls([Path(sys.prefix)], from_env=False)
        return cls([Path(p) for p in value.split(os.pathsep) if p])

    def describe(self) -> str:
        joined = os.pathsep.join(str(p) for p in self.prefixes)
        if self.from_env:
            return f"AMENT_PREFIX_PATH={joined}"
        return f"AMENT_PREFIX_PATH unset; searched the interpreter prefix {joined}"

    def package_prefix(self, package: str) -> Path | None:
        """The package's prefix, or None if no prefix has it (or the name is invalid)."""
        if not self.prefixes:
            return None
        with _prefix_path(self.prefixes):
            try:
                return Path(get_package_prefix(package))
            except (PackageNotFoundError, ValueError, OSError):
                return None

    def package_share(self, package: str) -> Path | None:
        prefix = self.package_prefix(package)
        return None if prefix is None else prefix / "share" / package


def _package_name_of(directory: Path) -> str | None:
    """``<name>`` from ``directory/package.xml``, or None."""
    try:
        root = ET.parse(directory / "package.xml").getroot()
    except (OSError, ET.ParseError):
        return None
    name = root.findtext("name")
    return name.strip() if name else None


def own_package_dir(launch_file: Path) -> tuple[str, Path] | None:
    """(package, dir) if ``launch_file`` is ``<dir>/launch/<f>`` and ``<dir>/package.xml`` exists.

    Installed: ``<prefix>/share/<pkg>/launch/f`` with ``share/<pkg>/package.xml``. Checkout:
    ``<repo>/launch/f`` with ``<repo>/package.xml``. Either way ``<dir>`` is the package's
    share directory as far as this launch file is concerned.
    """
    launch_dir = Path(os.path.abspath(launch_file)).parent  # no resolve(): keep symlinked installs
    if launch_dir.name != "launch":
        return None
    pkg_dir = launch_dir.parent
    name = _package_name_of(pkg_dir)
    return None if name is None else (name, pkg_dir)


def _checkout_root() -> Path | None:
    """The source checkout this module runs from (editable install / PYTHONPATH=src), if any."""
    root = Path(__file__).resolve().parents[4]
    if _package_name_of(root) == PACKAGE and (root / "launch" / DEFAULT_LAUNCH_FILE).is_file():
        return root
    return None


def find_default_launch_file(ament: AmentIndex) -> Path:
    """The package's launch file: the running checkout's, else the ament index's."""
    root = _checkout_root()
    if root is not None:
        return root / "launch" / DEFAULT_LAUNCH_FILE
    share = ament.package_share(PACKAGE)
    if share is not None and (share / "launch" / DEFAULT_LAUNCH_FILE).is_file():
        return share / "launch" / DEFAULT_LAUNCH_FILE
    raise LaunchError(
        f"cannot find {DEFAULT_LAUNCH_FILE}: not running from a checkout and package "
        f"'{PACKAGE}' has no launch/{DEFAULT_LAUNCH_FILE} in the ament index "
        f"({ament.describe()}); pass the file explicitly"
    )


def find_package_launch_file(ament: AmentIndex, package: str, name: str) -> Path:
    """``ros2 launch <pkg> <file>`` look-up: ``share/<pkg>/launch/<file>``, else any depth."""
    share = ament.package_share(package)
    if share is None:
        raise LaunchError(f"package '{package}' not found in the ament index ({ament.describe()})")
    direct = share / "launch" / name
    if direct.is_file():
        return direct
    matches = sorted(p for p in share.rglob(name) if p.is_file())
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise LaunchError(f"file '{name}' not found in the share directory {share}")
    raise LaunchError(f"file '{name}' is ambiguous in {share}: {', '.join(map(str, matches))}")


def find_executable(
    package: str, executable: str, ament: AmentIndex, path: str | None
) -> tuple[Path | None, str]:
    """Resolve a node's executable like ``ros2 run``, with a console-script fallback.

    1. ``<prefix>/lib/<package>/<executable>`` of the package's ament prefix (``ros2 run``).
    2. ``<executable>`` on ``path`` (PATH), then in the launcher interpreter's scripts dir
       (where pip puts console scripts, e.g. ``.venv/bin``).

    Returns (path or None, explanation of where it was searched).
    """
    searched: list[str] = []
    prefix = ament.package_prefix(package)
    if prefix is None:
        searched.append(f"package '{package}' is not in the ament index ({ament.describe()})")
    else:
        candidate = prefix / "lib" / package / executable
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate, f"ament index ({prefix})"
        searched.append(f"no executable {candidate}")
    found = shutil.which(executable, path=path) if path else None
    if found:
        return Path(found), "PATH"
    searched.append(f"'{executable}' not on PATH")
    scripts = Path(sysconfig.get_path("scripts"))
    candidate = scripts / executable
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return candidate, f"interpreter scripts dir ({scripts})"
    searched.append(f"not in {scripts}")
    return None, "; ".join(searched)
