"""The ``excavator_launch`` command line."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from .ament import AmentIndex, find_default_launch_file, find_package_launch_file
from .errors import (
    DEFAULT_LAUNCH_FILE,
    DEFAULT_SIGKILL_TIMEOUT_S,
    DEFAULT_SIGTERM_TIMEOUT_S,
    EXIT_LAUNCH_FILE_ERROR,
    EXIT_OK,
    PACKAGE,
    LaunchError,
)
from .evaluation import EvaluationResult, evaluate, parse_cli_arguments
from .frontend import LaunchDescription, load_launch_file
from .supervisor import Supervisor, default_log_dir


def format_arguments(desc: LaunchDescription) -> str:
    """``--list-args`` text, in the style of ``ros2 launch --show-args``."""
    lines = ["Arguments (pass arguments as '<name>:=<value>'):"]
    args = desc.arguments
    if not args:
        lines.append("\n  No arguments.")
    for arg in args:
        lines.append("")
        lines.append(f"    '{arg.name}':")
        lines.append(f"        {arg.description or 'no description given'}")
        if arg.choices is not None:
            lines.append(f"        Valid choices are: {list(arg.choices)}")
        if arg.default_source is None:
            lines.append("        (required)")
        else:
            lines.append(f"        (default: '{arg.default_source}')")
    return "\n".join(lines) + "\n"


def format_dry_run(result: EvaluationResult) -> str:
    lines = []
    for node in result.nodes:
        env = "".join(f"{k}={shlex.quote(v)} " for k, v in node.env.items())
        env = f"env {env}" if env else ""
        lines.append(f"[{node.label}] {env}{shlex.join(node.cmd)}")
    if not lines:
        lines.append("(no nodes to start)")
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="excavator_launch",
        description=(
            "Run a ROS 2 YAML launch file (a strict subset of the format; see docs/launch.md). "
            f"Default file: {PACKAGE}'s launch/{DEFAULT_LAUNCH_FILE}."
        ),
        epilog="Examples: excavator_launch record:=false | excavator_launch --dry-run "
        "time_mode:=lockstep use_sim_time:=true | excavator_launch path/to/x.launch.yaml",
    )
    parser.add_argument(
        "items",
        nargs="*",
        metavar="[file | package file] [name:=value ...]",
        help="launch file (path, or package + file name as in ros2 launch) and arguments",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="print the resolved command lines and exit"
    )
    parser.add_argument(
        "--list-args",
        "--show-args",
        "-s",
        action="store_true",
        dest="list_args",
        help="list the file's arguments and exit",
    )
    parser.add_argument(
        "--sigterm-timeout",
        type=float,
        default=DEFAULT_SIGTERM_TIMEOUT_S,
        metavar="S",
        help="seconds from SIGINT to SIGTERM on shutdown "
        "(default %(default)s; a node's sigterm_timeout wins)",
    )
    parser.add_argument(
        "--sigkill-timeout",
        type=float,
        default=DEFAULT_SIGKILL_TIMEOUT_S,
        metavar="S",
        help="seconds from SIGTERM to SIGKILL on shutdown "
        "(default %(default)s; a node's sigkill_timeout wins)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point of ``excavator_launch``."""
    parser = build_parser()
    options = parser.parse_args(argv)
    positional = [i for i in options.items if ":=" not in i]
    arguments = [i for i in options.items if ":=" in i]
    environ = dict(os.environ)
    ament = AmentIndex.from_environ(environ)
    try:
        if len(positional) == 0:
            path = find_default_launch_file(ament)
        elif len(positional) == 1:
            path = Path(positional[0])
        elif len(positional) == 2:
            path = find_package_launch_file(ament, positional[0], positional[1])
        else:
            parser.error(f"too many positional arguments: {positional}")
        desc = load_launch_file(path)
        if options.list_args:
            sys.stdout.write(format_arguments(desc))
            return EXIT_OK
        result = evaluate(
            desc,
            parse_cli_arguments(arguments),
            environ=environ,
            ament=ament,
            sigterm_timeout_s=options.sigterm_timeout,
            sigkill_timeout_s=options.sigkill_timeout,
        )
    except LaunchError as exc:
        sys.stderr.write(f"excavator_launch: error: {exc}\n")
        return EXIT_LAUNCH_FILE_ERROR
    if options.dry_run:
        sys.stdout.write(format_dry_run(result))
        return EXIT_OK
    supervisor = Supervisor(
        result.nodes,
        environ=environ,
        ament=ament,
        log_dir=default_log_dir(environ),
        sigterm_timeout_s=options.sigterm_timeout,
        sigkill_timeout_s=options.sigkill_timeout,
    )
    supervisor.out.launcher(f"launch file {desc.path}")
    return supervisor.run()


