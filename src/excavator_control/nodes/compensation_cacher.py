"""compensation_cacher: forward-simulate the simple model along known trajectories and write
feedforward tables (the paper's cached open-loop compensation). Runs, writes, exits.

    compensation_cacher --ros-args --params-file config/compensation_cacher.yaml \
        -p trajectories:='[excavation]' -p natural_frequency_hz:=12.0 -p compliant:=false

An empty ``trajectories`` list caches every trajectory of ``trajectory_dir`` (batch form) with
a progress bar. Exit code 0 when every table was written, 1 on any error (named).
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.node import Node

from excavator_control.core.cacher import CacherParams, run_batch
from excavator_control.core.errors import ExcavatorError
from excavator_control.node_kit.common import exit_at_start_up

from .params import check_params_files, declare_dataclass, reject_unknown_parameters


class ProgressBar:
    """One-line text progress bar on stderr (only redrawn on whole-percent changes)."""

    def __init__(self, stream=sys.stderr, width: int = 30) -> None:
        self.stream, self.width = stream, width
        self._last: tuple[str, int] | None = None

    def __call__(self, name: str, fraction: float) -> None:
        pct = int(100 * fraction)  # 100 only when done
        if self._last == (name, pct):
            return
        self._last = (name, pct)
        n = int(self.width * fraction)
        end = "\n" if pct >= 100 else ""
        tty = self.stream.isatty()
        if tty or pct >= 100:
            self.stream.write(f"\r{name:>16s} [{'#' * n}{'.' * (self.width - n)}] {pct:3d}%{end}")
            self.stream.flush()


class CompensationCacher(Node):
    """Declares the CacherParams as ROS parameters, runs the batch, remembers the result."""

    def __init__(self) -> None:
        super().__init__("compensation_cacher")
        self.params = declare_dataclass(self, CacherParams)
        reject_unknown_parameters(self)
        self.written: list = []

    def run(self) -> None:
        log = self.get_logger().info
        self.written = run_batch(self.params, progress=ProgressBar(), log=log)
        log(f"wrote {len(self.written)} table(s) into {self.params.table_dir}")


def main(args: list[str] | None = None) -> int:
    argv = args if args is not None else sys.argv
    try:  # before rcl reads them: a FIFO or /dev/zero given as params file would block it
        check_params_files(argv)
    except ExcavatorError as exc:
        print(f"compensation_cacher: {exc}", file=sys.stderr)
        return 1
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # noqa: BLE001 - e.g. an unparsable --params-file (rcl's parser)
        print(f"compensation_cacher: cannot initialise ROS: {exc}", file=sys.stderr)
        return 1
    node = None
    rc = 0
    try:
        node = CompensationCacher()
        node.run()
    except KeyboardInterrupt:
        rc = 130
    except (ExcavatorError, FloatingPointError) as exc:  # ConfigError, ParameterError, ...
        text = str(exc)
        prefix = "" if text.startswith("compensation_cacher:") else "compensation_cacher: "
        print(f"{prefix}{text}", file=sys.stderr)
        if node is None:  # the constructor failed: no teardown (node_kit/common.py)
            exit_at_start_up(1)
        rc = 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
