#!/usr/bin/env bash
# Run a command with the venv as the ROS prefix:  bash scripts/run.sh valve_sim --ros-args ...
set -euo pipefail
# shellcheck source=scripts/env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
[ -n "${VIRTUAL_ENV:-}" ] || exit 1
[ "$#" -gt 0 ] || { echo "usage: scripts/run.sh CMD [ARGS...]" >&2; exit 2; }
exec "$@"
