"""The parsed launch description (what :mod:`.frontend` builds and :mod:`.evaluation` reads).

Substitution parts are kept unevaluated; ``where`` locates each element for error messages.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import Where
from .substitutions import Parts


@dataclass(frozen=True)
class Condition:
    """``if`` / ``unless`` attribute."""

    kind: str  # "if" | "unless"
    expression: Parts
    source: str


@dataclass(frozen=True)
class ArgAction:
    name: str
    default: Parts | None
    default_source: str | None
    description: str
    choices: tuple[str, ...] | None
    condition: Condition | None
    where: Where


@dataclass(frozen=True)
class LetAction:
    name: Parts
    value: Parts
    condition: Condition | None
    where: Where


@dataclass(frozen=True)
class ParamFile:
    path: Parts
    source: str
    where: Where


@dataclass(frozen=True)
class ParamValue:
    name: tuple[Parts, ...]  # nested names, joined with "."
    value: Any  # bool | int | float | Parts (a YAML string) | list of those
    type: str | None  # a PARAM_TYPES key, or None (YAML rules)
    where: Where


#: ``type`` attribute of ``<param>``: (scalar type, is list). "yaml" = no type = YAML rules.
PARAM_TYPES: dict[str, tuple[type | None, bool]] = {
    "str": (str, False),
    "bool": (bool, False),
    "int": (int, False),
    "float": (float, False),
    "list_of_str": (str, True),
    "list_of_bool": (bool, True),
    "list_of_int": (int, True),
    "list_of_float": (float, True),
    "yaml": (None, False),
}


@dataclass(frozen=True)
class NodeAction:
    pkg: Parts
    exec: Parts
    name: Parts | None
    namespace: Parts | None
    exec_name: Parts | None
    args: Parts | None
    ros_args: Parts | None
    output: Parts | None
    respawn: Parts | None
    respawn_delay: float | None
    respawn_max_retries: int | None
    on_exit: str | None
    sigterm_timeout: float | None
    sigkill_timeout: float | None
    params: tuple[ParamFile | ParamValue, ...]
    remaps: tuple[tuple[Parts, Parts], ...]
    env: tuple[tuple[Parts, Parts], ...]
    condition: Condition | None
    where: Where


@dataclass(frozen=True)
class GroupAction:
    """``group``: child actions under one condition; ``scoped`` (default true) keeps the
    ``arg``/``let`` values set inside from leaking out (launch's ``GroupAction``)."""

    actions: tuple[Action, ...]
    scoped: bool
    condition: Condition | None
    where: Where


Action = ArgAction | LetAction | NodeAction | GroupAction


def walk(actions: tuple[Action, ...]) -> list[Action]:
    """Every action, groups' children included, in file order (groups before their children)."""
    result: list[Action] = []
    for action in actions:
        result.append(action)
        if isinstance(action, GroupAction):
            result.extend(walk(action.actions))
    return result


@dataclass(frozen=True)
class LaunchDescription:
    path: Path
    actions: tuple[Action, ...]

    @property
    def arguments(self) -> list[ArgAction]:
        """Every declared argument, inside groups too (as ``ros2 launch --show-args``)."""
        return [a for a in walk(self.actions) if isinstance(a, ArgAction)]
