#!/usr/bin/env bash
# THE test command (README, CI):  bash scripts/test.sh [pytest args...]
# Sets up / updates .venv (seconds when nothing changed), then runs the whole pytest suite
# from it. Exits with pytest's code; "no tests collected" (5) counts as a failure.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

bash "$ROOT/scripts/setup.sh" || { rc=$?; echo "test.sh: set-up failed (exit $rc)" >&2; exit "$rc"; }

# shellcheck source=scripts/env.sh
source "$ROOT/scripts/env.sh"
export PYTHONDONTWRITEBYTECODE=1
python -m pytest -p no:cacheprovider --timeout="${PYTEST_TIMEOUT:-300}" "$@" < /dev/null
rc=$?
if [ "$rc" -eq 5 ]; then
    echo "test.sh: pytest collected no tests: failing" >&2
    exit 1
fi
exit "$rc"
