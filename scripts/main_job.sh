#!/usr/bin/env bash
# The main job: set up if needed, cache the excavation trajectory if its table is missing,
# run the whole graph on the simulator with cached compensation and once with feedback only,
# record both sessions as bags, analyse them and print a summary.
#   bash scripts/main_job.sh [--realtime] [--trajectory NAME] [--out DIR]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
# shellcheck disable=SC1091
source scripts/env.sh
exec excavator_main_job "$@"
