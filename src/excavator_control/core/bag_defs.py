"""Message definitions and type hashes for bags (rosbag2's ``ros2msg`` format). ROS-free.

- Packages are found through the ament index (``ament_index_python``: ``AMENT_PREFIX_PATH``);
  with no ament prefix set, this interpreter's prefix is searched (a venv install).
- ``.msg`` texts are parsed by ``rosbags`` (``get_types_from_msg``), which gives the nested
  types; hashes are read from rosidl's installed ``.json`` type descriptions, else computed by
  ``rosbags`` (``hash_rihs01``).

Ours (no library does it): the *composition* of rosbag2's complete definition (the root
``.msg`` text verbatim, then every nested type's text depth-first, each once, after a line of
80 ``=`` and ``MSG: pkg/Type``, as rosbag2's ``LocalMessageDefinitionSource`` writes it; rosbags'
``generate_msgdef`` regenerates texts without their comments and layout), and the action
sub-types (``pkg/action/X_Goal``, ``_Result``, ``_Feedback``, ``_FeedbackMessage``) built from
``share/<pkg>/action/X.action``: neither rosbags nor ament reads ``.action`` files.
"""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from .bag_meta import BagError, TopicInfo

__all__ = [
    "SEPARATOR",
    "DefinitionSource",
    "MessageDefinitionError",
    "ament_prefixes",
    "compute_type_hash",
    "normalize_type",
]

SEPARATOR = "=" * 80
_ACTION_SUFFIXES = ("_FeedbackMessage", "_Feedback", "_Goal", "_Result")


class MessageDefinitionError(BagError):
    """A message type's definition (``.msg``/``.action``) cannot be found or parsed."""


def ament_prefixes() -> list[Path]:
    """Install prefixes searched: the ament index's (``AMENT_PREFIX_PATH``), else this
    interpreter's prefix."""
    from ament_index_python.packages import get_search_paths

    try:
        prefixes = [Path(p) for p in get_search_paths()]
    except OSError:  # ament_index_python raises EnvironmentError when the variable is unset
        prefixes = []
    return prefixes or [Path(sys.prefix)]


def _split_type(type_name: str) -> tuple[str, str, str]:
    """``pkg/Type`` or ``pkg/ns/Type`` -> (pkg, ns, Type)."""
    parts = type_name.split("/")
    if len(parts) == 2 and all(parts):
        return parts[0], "msg", parts[1]
    if len(parts) == 3 and all(parts):
        return parts[0], parts[1], parts[2]
    raise MessageDefinitionError(f"message type name not understood: {type_name!r}")


def normalize_type(type_name: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type``; full names unchanged."""
    pkg, ns, name = _split_type(type_name)
    return f"{pkg}/{ns}/{name}"


def _parse(text: str, type_name: str) -> dict[str, Any]:
    from rosbags.typesys import get_types_from_msg

    try:
        types: dict[str, Any] = get_types_from_msg(text, type_name)
        return types
    except Exception as exc:  # noqa: BLE001 - rosbags raises various parse errors
        raise MessageDefinitionError(f"{type_name}: cannot parse definition: {exc}") from exc


def _nested_names(desc: Any) -> Iterator[str]:
    """Message type names inside a rosbags field description (arrays and sequences too)."""
    from rosbags.interfaces import Nodetype

    kind, rest = desc
    if kind == Nodetype.NAME:
        yield rest
    elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        yield from _nested_names(rest[0])


def _header_name(full: str) -> str:
    """``pkg/msg/T`` -> ``pkg/T`` (rosbag2's ``MSG:`` line); ``pkg/action/T`` unchanged."""
    pkg, ns, name = _split_type(full)
    return f"{pkg}/{name}" if ns == "msg" else full


def _qualify_bare_types(text: str, package: str) -> str:
    """Prefix bare field types of an ``.action`` section with ``package/`` (they mean
    ``package/msg/T``, but the section is embedded as a ``package/action/...`` type, where a
    reader would look for them in the action namespace). Comments and layout are kept."""
    fields = _parse(text, f"{package}/msg/Section")[f"{package}/msg/Section"][1]
    bare = {
        n.split("/")[-1]
        for _, desc in fields
        for n in _nested_names(desc)
        if n.startswith(f"{package}/msg/")
    }
    if not bare:
        return text
    pattern = re.compile(r"^(\s*)(" + "|".join(map(re.escape, sorted(bare))) + r")(?=[\[<\s])")
    return "".join(
        pattern.sub(lambda m: f"{m.group(1)}{package}/{m.group(2)}", line)
        for line in text.splitlines(keepends=True)
    )


class DefinitionSource:
    """Finds ``.msg`` texts, complete definitions and type hashes of installed packages.

    Args:
        prefixes: install prefixes (each with ``share/<pkg>/...``); default: the ament index.
        share_dirs: explicit ``{package: share_dir}`` overrides (e.g. a source tree in tests).
    """

    def __init__(
        self,
        prefixes: Sequence[str | os.PathLike[str]] | None = None,
        share_dirs: Mapping[str, str | os.PathLike[str]] | None = None,
    ) -> None:
        self._explicit = prefixes is not None
        self.prefixes = [Path(p) for p in (prefixes if prefixes is not None else ament_prefixes())]
        self._share: dict[str, Path] = {k: Path(v) for k, v in (share_dirs or {}).items()}
        self._texts: dict[str, str] = {}
        self._full: dict[str, str] = {}
        self._hashes: dict[str, str] = {}

    def share_dir(self, package: str) -> Path:
        """The package's share directory (ament index first, then a plain ``share/<pkg>``)."""
        if package in self._share:
            return self._share[package]
        if not self._explicit:
            from ament_index_python.packages import PackageNotFoundError, get_package_share_path

            try:
                self._share[package] = Path(get_package_share_path(package))
                return self._share[package]
            except (PackageNotFoundError, OSError, ValueError):
                pass
        for prefix in self.prefixes:
            cand = prefix / "share" / package
            if cand.is_dir():
                self._share[package] = cand
                return cand
        raise MessageDefinitionError(
            f"package {package!r} not found in the ament prefixes "
            f"({os.pathsep.join(map(str, self.prefixes))}); set AMENT_PREFIX_PATH"
        )

    def _action_sections(self, package: str, action: str) -> list[str]:
        path = self.share_dir(package) / "action" / f"{action}.action"
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise MessageDefinitionError(f"{path}: cannot read action definition") from exc
        sections = re.split(r"^---[ \t]*\r?\n?", text, flags=re.MULTILINE)
        if len(sections) != 3:
            raise MessageDefinitionError(f"{path}: expected 3 sections separated by '---'")
        return [s.rstrip("\n") + "\n" if s.strip() else "" for s in sections]

    def msg_text(self, type_name: str) -> str:
        """The ``.msg`` text of one type (for action sub-types: synthesized from ``.action``)."""
        full = normalize_type(type_name)
        if full in self._texts:
            return self._texts[full]
        pkg, ns, name = _split_type(full)
        if ns == "action":
            for suffix in _ACTION_SUFFIXES:
                if name.endswith(suffix):
                    base = name[: -len(suffix)]
                    break
            else:
                raise MessageDefinitionError(
                    f"{full}: only action Goal/Result/Feedback/FeedbackMessage types are supported"
                )
            if suffix == "_FeedbackMessage":
                # A bare name: resolved in the action's own namespace by rosbags
                # (pkg/action/...) and by mcap_ros2/Foxglove (pkg/...), unlike pkg/action/T.
                text = f"unique_identifier_msgs/UUID goal_id\n{base}_Feedback feedback\n"
            else:
                goal, result, feedback = self._action_sections(pkg, base)
                text = {"_Goal": goal, "_Result": result, "_Feedback": feedback}[suffix]
                text = _qualify_bare_types(text, pkg)
        else:
            path = self.share_dir(pkg) / ns / f"{name}.msg"
            try:
                text = path.read_text(encoding="utf-8")
            except OSError as exc:
                raise MessageDefinitionError(f"{path}: no .msg definition for {full}") from exc
        self._texts[full] = text
        return text

    def dependencies(self, type_name: str) -> list[str]:
        """Full names of the message types ``type_name``'s fields use, sorted by their
        ``MSG:`` name and unique (rosbag2 keeps them in a ``std::set``)."""
        full = normalize_type(type_name)
        parsed = _parse(self.msg_text(full), full)
        deps = {n for _, desc in parsed[full][1] for n in _nested_names(desc)}
        return sorted(deps, key=lambda n: _header_name(n).replace("/action/", "/"))

    def full_text(self, type_name: str) -> str:
        """The complete definition in rosbag2's ``ros2msg`` format (root text + nested types)."""
        full = normalize_type(type_name)
        if full in self._full:
            return self._full[full]
        seen: set[str] = set()

        def append(tname: str, depth: int) -> str:
            if depth <= 0:
                raise MessageDefinitionError(f"{full}: definition nests too deeply")
            out = self.msg_text(tname)
            for dep in self.dependencies(tname):
                if dep in seen:
                    continue
                seen.add(dep)
                out += f"\n{SEPARATOR}\nMSG: {_header_name(dep)}\n" + append(dep, depth - 1)
            return out

        self._full[full] = append(full, 50)
        return self._full[full]

    def type_hash(self, type_name: str) -> str:
        """RIHS01 hash: from the installed ``.json`` type description, else computed."""
        full = normalize_type(type_name)
        if full in self._hashes:
            return self._hashes[full]
        pkg, ns, name = _split_type(full)
        jsons = [self.share_dir(pkg) / ns / f"{name}.json"]
        if ns == "action":
            jsons.append(self.share_dir(pkg) / ns / f"{name.split('_')[0]}.json")
        for path in jsons:
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            for entry in data.get("type_hashes", []):
                if entry.get("type_name") == full and entry.get("hash_string"):
                    self._hashes[full] = entry["hash_string"]
                    return self._hashes[full]
        self._hashes[full] = compute_type_hash(full, self.full_text(full))
        return self._hashes[full]

    def topic_info(
        self, topic: str, type_name: str, offered_qos_profiles: Sequence[Mapping[str, Any]] = ()
    ) -> TopicInfo:
        """A :class:`TopicInfo` with the definition and hash of ``type_name`` filled in."""
        full = normalize_type(type_name)
        return TopicInfo(
            name=topic,
            type=full,
            offered_qos_profiles=[dict(q) for q in offered_qos_profiles],
            type_description_hash=self.type_hash(full),
            msgdef=self.full_text(full),
        )


def compute_type_hash(type_name: str, msgdef: str) -> str:
    """RIHS01 type hash of ``type_name`` computed (by rosbags) from a complete definition."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    full = normalize_type(type_name)
    try:
        store.register(get_types_from_msg(msgdef, full))
        rihs: str = store.hash_rihs01(full)
        return rihs
    except Exception as exc:  # noqa: BLE001 - rosbags raises various parse errors
        raise MessageDefinitionError(f"{type_name}: cannot parse definition: {exc}") from exc
