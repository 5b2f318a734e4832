"""Task-space reference trajectories of the bucket tip: one import for the three modules.

The kinds and sampling (:mod:`.trajectory_motion`), the YAML file format and content hash
(:mod:`.trajectory_file`), feasibility on the arm (:mod:`.trajectory_check`).
"""

from __future__ import annotations

from .errors import TrajectoryError
from .trajectory_check import TrajectoryCheck, joint_trajectory, validate_trajectory
from .trajectory_file import from_waypoints, load_trajectory, parse_trajectory
from .trajectory_motion import (
    FORMAT_VERSION,
    MAX_DURATION_S,
    MAX_WAYPOINTS,
    MinimumJerkTrajectory,
    PoseSample,
    StepTrajectory,
    TaskTrajectory,
    TrajectoryInfeasibleError,
    Waypoint,
)

__all__ = [
    "FORMAT_VERSION",
    "MAX_DURATION_S",
    "MAX_WAYPOINTS",
    "MinimumJerkTrajectory",
    "PoseSample",
    "StepTrajectory",
    "TaskTrajectory",
    "TrajectoryCheck",
    "TrajectoryError",
    "TrajectoryInfeasibleError",
    "Waypoint",
    "from_waypoints",
    "joint_trajectory",
    "load_trajectory",
    "parse_trajectory",
    "validate_trajectory",
]
