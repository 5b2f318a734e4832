"""A directory of feedforward table files indexed by (trajectory, model, controller) hash.

Library
-------
:class:`TableLibrary` indexes a directory of ``*.fftable.npz`` files by their metadata and finds
the one made for a (trajectory, model, controller) triple of hashes. Files are named
``<trajectory_name>__<model_hash[:8]>__<controller_hash[:8]>.fftable.npz``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import TableError
from .table_file import _HEX64, TABLE_SUFFIX, load_table, read_metadata, save_table

if TYPE_CHECKING:
    from .table import FeedforwardTable

__all__ = ["TableInfo", "TableLibrary", "table_filename"]


_SAFE_NAME = re.compile(r"[^A-Za-z0-9_.-]")


def table_filename(trajectory_name: str, model_hash: str, controller_hash: str) -> str:
    """Deterministic file name ``<name>__<model_hash[:8]>__<controller_hash[:8]>.fftable.npz``.

    Characters of ``trajectory_name`` outside ``[A-Za-z0-9_.-]`` become ``_``.
    """
    safe = _SAFE_NAME.sub("_", trajectory_name).strip(".") or "trajectory"
    for key, h in (("model_hash", model_hash), ("controller_hash", controller_hash)):
        if not _HEX64.match(h):
            raise ValueError(f"table_filename: {key} must be a sha256 hex string, got {h!r}")
    return f"{safe}__{model_hash[:8]}__{controller_hash[:8]}{TABLE_SUFFIX}"


@dataclass(frozen=True)
class TableInfo:
    """Index entry of a table file (from its metadata only).

    Attributes:
        path: the file.
        trajectory_name: trajectory name.
        trajectory_hash: trajectory content hash.
        model_hash: model hash.
        controller_hash: controller hash.
        created_utc: creation time.
        joint_names: effort columns.
        rate_hz: sample rate, Hz.
    """

    path: Path
    trajectory_name: str
    trajectory_hash: str
    model_hash: str
    controller_hash: str
    created_utc: str
    joint_names: tuple[str, ...]
    rate_hz: float

    def describe(self) -> str:
        """One line: file, model and controller hash prefixes, creation time."""
        return (
            f"{self.path.name} (model {self.model_hash[:12]}, controller "
            f"{self.controller_hash[:12]}, created {self.created_utc})"
        )


class TableLibrary:
    """A directory of feedforward tables, indexed by (trajectory, model, controller) hash.

    The index is built from each file's metadata at construction and by :meth:`refresh`; files
    that cannot be indexed are listed in :attr:`broken` (and in lookup errors), not fatal.

    Args:
        directory: the table directory (need not exist until :meth:`save`).
    """

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        self.entries: tuple[TableInfo, ...] = ()
        self.broken: tuple[tuple[Path, str], ...] = ()
        self.refresh()

    def refresh(self) -> None:
        """Re-scan the directory for ``*.fftable.npz`` files."""
        entries: list[TableInfo] = []
        broken: list[tuple[Path, str]] = []
        if self.directory.is_dir():
            for p in sorted(self.directory.glob(f"*{TABLE_SUFFIX}")):
                try:
                    m = read_metadata(p)
                    entries.append(
                        TableInfo(
                            path=p,
                            trajectory_name=str(m["trajectory_name"]),
                            trajectory_hash=str(m["trajectory_hash"]),
                            model_hash=str(m["model_hash"]),
                            controller_hash=str(m["controller_hash"]),
                            created_utc=str(m["created_utc"]),
                            joint_names=tuple(m["joint_names"]),
                            rate_hz=float(m["rate_hz"]),
                        )
                    )
                except (TableError, TypeError, ValueError) as exc:
                    broken.append((p, str(exc)))
        self.entries = tuple(entries)
        self.broken = tuple(broken)

    def path_for(self, trajectory_name: str, model_hash: str, controller_hash: str) -> Path:
        """Where a table for this triple is (or would be) stored."""
        return self.directory / table_filename(trajectory_name, model_hash, controller_hash)

    def for_trajectory(self, trajectory_hash: str) -> list[TableInfo]:
        """Entries made for ``trajectory_hash``."""
        return [e for e in self.entries if e.trajectory_hash == trajectory_hash]

    def find(self, trajectory_hash: str, model_hash: str, controller_hash: str) -> Path:
        """Path of the table for exactly this (trajectory, model, controller).

        Raises:
            TableError: none or several match; the message lists the tables that exist for
                the trajectory (or, if none, which trajectories the library covers) and any
                files that could not be indexed.
        """
        src = str(self.directory)
        matches = [
            e
            for e in self.for_trajectory(trajectory_hash)
            if e.model_hash == model_hash and e.controller_hash == controller_hash
        ]
        if len(matches) == 1:
            return matches[0].path
        if len(matches) > 1:
            raise TableError(
                "several tables match trajectory "
                f"{trajectory_hash[:12]}, model {model_hash[:12]}, controller "
                f"{controller_hash[:12]}: {', '.join(e.path.name for e in matches)}; "
                "remove all but one",
                file=src,
            )
        same = self.for_trajectory(trajectory_hash)
        want = (
            f"no feedforward table for trajectory {trajectory_hash[:12]} with model "
            f"{model_hash[:12]} and controller {controller_hash[:12]}"
        )
        if same:
            have = (
                "; tables for this trajectory ('"
                + same[0].trajectory_name
                + "'): "
                + "; ".join(e.describe() for e in same)
            )
        elif self.entries:
            names = sorted(
                {f"'{e.trajectory_name}' ({e.trajectory_hash[:12]})" for e in self.entries}
            )
            have = (
                f"; no table for this trajectory at all (library has tables for {', '.join(names)})"
            )
        elif not self.directory.is_dir():
            have = "; the table directory does not exist"
        else:
            have = "; the library is empty"
        if self.broken:
            have += "; unreadable files: " + "; ".join(f"{p.name}: {why}" for p, why in self.broken)
        raise TableError(want + have + " (run the compensation cacher to create it)", file=src)

    def load(
        self,
        trajectory_hash: str,
        model_hash: str,
        controller_hash: str,
        **expect: Any,
    ) -> FeedforwardTable:
        """:meth:`find` then :func:`load_table` with the three hashes expected.

        Extra keyword arguments (``expect_joint_names``, ``expect_min_end_time_s``) are
        passed to :func:`load_table`.
        """
        path = self.find(trajectory_hash, model_hash, controller_hash)
        return load_table(
            path,
            expect_trajectory_hash=trajectory_hash,
            expect_model_hash=model_hash,
            expect_controller_hash=controller_hash,
            **expect,
        )

    def save(self, table: FeedforwardTable) -> Path:
        """Write ``table`` under its deterministic name (creating the directory) and re-index."""
        self.directory.mkdir(parents=True, exist_ok=True)
        path = save_table(
            table, self.path_for(table.trajectory_name, table.model_hash, table.controller_hash)
        )
        self.refresh()
        return path
