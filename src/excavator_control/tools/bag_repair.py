"""excavator_bag_repair: make a bag whole again after a crash (SIGKILL, power loss).

``excavator_bag_repair bags/<session> [--no-backup]``

Each ``.mcap`` without a valid footer is read up to its last complete chunk and rewritten as a
valid, indexed file (summary, chunk and message indexes); the original is kept as
``<file>.orig`` unless ``--no-backup``. ``metadata.yaml`` is regenerated from all the files
(message counts, start times and durations, topics, types, offered QoS and type hashes).
Prints what was recovered. Exit code 0 on success; 1 if a bag cannot be repaired, or if it
had damaged files and not one message could be recovered from them (e.g. a zero-length file):
one line on stderr naming the bag and what is wrong, no traceback.
ROS-free: needs only this package, PyYAML and rosbags.
"""

from __future__ import annotations

import argparse
import sys

from excavator_control.core.bagfile import BagError, repair_bag

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Console script ``excavator_bag_repair``."""
    parser = argparse.ArgumentParser(
        prog="excavator_bag_repair",
        description="Recover a crashed rosbag2 MCAP bag directory up to its last complete chunk "
        "and regenerate its metadata.yaml.",
    )
    parser.add_argument("bags", nargs="+", help="bag directories (bags/<session>)")
    parser.add_argument(
        "--no-backup",
        action="store_true",
        help="do not keep the damaged originals as <file>.orig",
    )
    args = parser.parse_args(argv)
    rc = 0
    for bag in args.bags:
        try:
            report = repair_bag(bag, keep_backup=not args.no_backup)
        except (BagError, OSError) as exc:
            print(f"excavator_bag_repair: {bag}: {exc}", file=sys.stderr)
            rc = 1
            continue
        print(report.summary())
        damaged = [f for f in report.files if f.status != "ok"]
        if damaged and report.message_count == 0:
            lost = sum(report.previous_counts.values())
            print(
                f"excavator_bag_repair: {bag}: nothing could be recovered from "
                + ", ".join(f"{f.path} ({f.reason or f.status})" for f in damaged)
                + (f"; metadata.yaml had listed {lost} messages" if lost else ""),
                file=sys.stderr,
            )
            rc = 1
    return rc


if __name__ == "__main__":
    sys.exit(main())
