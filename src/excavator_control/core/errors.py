"""Shared domain errors for the ROS-free core.

:class:`ExcavatorError` is the one base of every domain error of the project: bad user input
(files, parameters, goals, bags, tables), infeasible requests. ``run_node`` and the CLIs print an
``ExcavatorError`` as one line and exit 1; any other exception is a bug and keeps its traceback.
For compatibility every domain error is also a :class:`ValueError`, so callers that only know
"bad input" can still catch ``ValueError``; callers that know more catch the narrower class.

- :class:`ConfigError`: a file or mapping given by the user is wrong (bad YAML, unknown or
  missing key, out-of-range value). Carries ``file`` (path as given, or ``None`` for inline data
  such as an action goal) and ``key`` (dotted key path, e.g. ``"waypoints[2].t"``, or ``None``).
  ``str(err)`` is ``"<file>: <message>"`` when ``file`` is set, so the message always names the
  file; the message itself names the key.
- :class:`TrajectoryError`: a trajectory file or inline trajectory is malformed or infeasible.
- :class:`TableError`: a feedforward table file is malformed, corrupt or does not match what the
  caller expects.
- :class:`KinematicsError`: a kinematic query has no answer (e.g. a singular Jacobian);
  :class:`UnreachableError` (pose out of reach) and :class:`JointLimitError` (joint outside its
  limits) narrow it.

``TrajectoryError`` and ``TableError`` derive from ``ConfigError`` so that start-up code can catch
every "bad input file" with one ``except ConfigError``.

Defined next to their code, also under ``ExcavatorError``: ``core.bag_meta.BagError`` (and
``MessageDefinitionError``), ``core.analysis_topics.AnalysisError``,
``core.identification_data.IdentificationError``, ``core.goals.GoalRejected``,
``core.trajectory_motion.TrajectoryInfeasibleError``, ``nodes.params.ParameterError``,
``tools.goal.UsageError``, ``tools.launch.errors.LaunchError``, and the run-time rejections
of one message, ``core.hardware.CommandRejected`` and
``excavator_sim.core.sim_driver.CommandInvalid`` (logged by the node, which goes on).
"""

from __future__ import annotations

import os
from typing import Any

__all__ = [
    "ExcavatorError",
    "ConfigError",
    "JointLimitError",
    "KinematicsError",
    "TableError",
    "TrajectoryError",
    "UnreachableError",
]


class ExcavatorError(ValueError):
    """Base of every domain error (see module docstring): a user error, never a bug.

    ``str(err)`` is the complete one-line message for the user.
    """


class ConfigError(ExcavatorError):
    """A configuration, trajectory or table input is invalid.

    Args:
        message: what is wrong; should name the offending key.
        file: the file the input came from (path as given by the caller), or ``None``.
        key: dotted key path of the offending entry (e.g. ``"waypoints[2].t"``), or ``None``.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | os.PathLike[str] | None = None,
        key: str | None = None,
    ) -> None:
        self.message = message
        self.file = None if file is None else os.fspath(file)
        self.key = key
        super().__init__(f"{self.file}: {message}" if self.file is not None else message)

    def __reduce__(self) -> tuple[Any, ...]:
        # keep pickling (multiprocessing) working with keyword-only args
        return (_rebuild, (type(self), self.message, self.file, self.key))


def _rebuild(
    cls: type[ConfigError], message: str, file: str | None, key: str | None
) -> ConfigError:
    return cls(message, file=file, key=key)


class TrajectoryError(ConfigError):
    """A task-space trajectory is malformed (file or inline) or infeasible for the arm."""


class TableError(ConfigError):
    """A feedforward table file is malformed, corrupt or mismatched."""


class KinematicsError(ExcavatorError):
    """A kinematic query has no valid answer."""


class UnreachableError(KinematicsError):
    """The requested task-space pose is outside the arm's reach."""


class JointLimitError(KinematicsError):
    """A joint configuration is outside the joint limits."""
