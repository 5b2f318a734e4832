"""Errors, locations and constants shared by the launcher's modules."""

from __future__ import annotations

from dataclasses import dataclass

from excavator_control.core.errors import ExcavatorError

PACKAGE = "excavator_osc"
DEFAULT_LAUNCH_FILE = "excavator.launch.yaml"

#: Default escalation delays (s), as in ``ros2 launch``: SIGINT, then SIGTERM after
#: ``sigterm_timeout``, then SIGKILL after a further ``sigkill_timeout``.
DEFAULT_SIGTERM_TIMEOUT_S = 5.0
DEFAULT_SIGKILL_TIMEOUT_S = 5.0

EXIT_OK = 0
EXIT_RUNTIME_FAILURE = 1
EXIT_LAUNCH_FILE_ERROR = 2

POLL_PERIOD_S = 0.02


class LaunchError(ExcavatorError):
    """A launch problem the user must fix (bad file, argument, missing executable...)."""


class LaunchFileError(LaunchError):
    """An error located in a launch file: ``<file>:<line>: <element>: <message>``."""

    def __init__(self, where: Where, message: str) -> None:
        self.where = where
        self.message = message
        super().__init__(f"{where}: {message}")


class SubstitutionSyntaxError(LaunchError):
    """Malformed or unsupported ``$(...)`` substitution (raised without a location)."""


@dataclass(frozen=True)
class Where:
    """Location of an element in a launch file, for error messages."""

    file: str
    line: int
    element: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.element}"

    def child(self, element: str, line: int | None = None) -> Where:
        return Where(self.file, self.line if line is None else line, f"{self.element} > {element}")

