"""``excavator_launch``: run a ROS 2 YAML launch file without ``ros2 launch``.

``launch`` / ``launch_ros`` are not on PyPI, so this package implements a strict subset of the
ROS 2 YAML launch frontend (``launch_yaml`` + ``launch_ros``) and a small process supervisor.
The same file runs unchanged under ``ros2 launch`` on a full ROS 2 install. Anything outside the
subset is an error naming the file, line and element; nothing is silently ignored. The subset
and the CLI are documented in ``docs/launch.md``.

Pipeline, one module per role:

- :mod:`.substitutions`: the ``$(...)`` grammar;
- :mod:`.frontend`: :func:`load_launch_file` (YAML -> :class:`LaunchDescription`, structure
  and substitution syntax checked);
- :mod:`.ament`: package look-ups (``ament_index_python``) and executable resolution;
- :mod:`.evaluation`: :func:`evaluate` (arguments, conditions, substitutions, executables and
  parameter files resolved -> :class:`NodeProcess` list, nothing started yet);
- :mod:`.supervisor`: :class:`Supervisor` (start, prefix output, forward signals, stop
  everything when one exits); :func:`prepare` = load + evaluate for a program that wants to
  run the graph itself;
- :mod:`.cli`: :func:`main`, the ``excavator_launch`` console script.
"""

from __future__ import annotations

from .ament import AmentIndex, find_default_launch_file, find_executable, find_package_launch_file
from .cli import main
from .errors import (
    DEFAULT_LAUNCH_FILE,
    EXIT_LAUNCH_FILE_ERROR,
    EXIT_OK,
    EXIT_RUNTIME_FAILURE,
    PACKAGE,
    LaunchError,
    LaunchFileError,
    SubstitutionSyntaxError,
    Where,
)
from .evaluation import (
    EvaluationResult,
    NodeProcess,
    evaluate,
    parse_cli_arguments,
    render_param_value,
    split_cmdline,
)
from .frontend import (
    ArgAction,
    GroupAction,
    LaunchDescription,
    LetAction,
    NodeAction,
    ParamFile,
    ParamValue,
    load_launch_file,
)
from .substitutions import Substitution, parse_substitutions
from .supervisor import Supervisor, child_environment, prepare

__all__ = [
    "DEFAULT_LAUNCH_FILE",
    "EXIT_LAUNCH_FILE_ERROR",
    "EXIT_OK",
    "EXIT_RUNTIME_FAILURE",
    "PACKAGE",
    "AmentIndex",
    "ArgAction",
    "EvaluationResult",
    "GroupAction",
    "LaunchDescription",
    "LaunchError",
    "LaunchFileError",
    "LetAction",
    "NodeAction",
    "NodeProcess",
    "ParamFile",
    "ParamValue",
    "Substitution",
    "SubstitutionSyntaxError",
    "Supervisor",
    "Where",
    "child_environment",
    "evaluate",
    "find_default_launch_file",
    "find_executable",
    "find_package_launch_file",
    "load_launch_file",
    "main",
    "parse_cli_arguments",
    "parse_substitutions",
    "prepare",
    "render_param_value",
    "split_cmdline",
]
