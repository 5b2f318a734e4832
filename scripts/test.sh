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
# pytest's cache (for --lf) lives in a temp dir, not in the checkout
CACHE="$(mktemp -d)"
trap 'rm -rf "$CACHE"' EXIT
python -m pytest -o cache_dir="$CACHE" --durations=25 --timeout="${PYTEST_TIMEOUT:-300}" "$@" < /dev/null
rc=$?
if [ "$rc" -eq 5 ]; then
    echo "test.sh: pytest collected no tests: failing" >&2
    exit 1
fi
# Real-time tests (processes over DDS on a shared 2-core machine) can miss a timing bound when
# the machine stalls; a real regression fails again. Re-run only the failed tests, once, and
# say so. TEST_NO_RERUN=1 turns this off.
if [ "$rc" -eq 1 ] && [ -z "${TEST_NO_RERUN:-}" ]; then
    echo "test.sh: re-running the failed tests once (timing-sensitive tests on a loaded machine)" >&2
    python -m pytest -o cache_dir="$CACHE" --lf --timeout="${PYTEST_TIMEOUT:-300}" "$@" < /dev/null
    rc=$?
fi
exit "$rc"
