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
PYTEST=(python -m pytest -rs --timeout="${PYTEST_TIMEOUT:-300}")
# Two phases. 1: the tests that start no ROS node and those that start only lockstep graphs
# (marked "lockstep": sim time, nothing judged on the wall clock), on every core (pytest-xdist,
# a module's tests in one worker: its module fixtures are built once). 2: the tests that start
# real-time nodes (tests/conftest.py marks every node test "nodes"), one at a time: a real-time
# graph never shares the CPU with another test. TEST_WORKERS=1 runs phase 1 in this process.
WORKERS="${TEST_WORKERS:-auto}"
if [ "$WORKERS" = "1" ]; then PAR=(); else PAR=(-n "$WORKERS" --dist loadfile); fi
trap 'rm -rf "$CACHE"' EXIT
trap 'exit 143' TERM
trap 'exit 130' INT
T0=$(date +%s)
echo "test.sh: phase 1 of 2: tests that start no ROS node or only lockstep graphs (workers: $WORKERS)" >&2
"${PYTEST[@]}" -o cache_dir="$CACHE/phase1" "${PAR[@]}" --durations=15 -m "not nodes or lockstep" "$@" < /dev/null
rc1=$?
echo "test.sh: phase 2 of 2: tests that start real-time ROS nodes, one at a time ($(( $(date +%s) - T0 )) s so far)" >&2
"${PYTEST[@]}" -o cache_dir="$CACHE/phase2" --durations=25 -m "nodes and not lockstep" "$@" < /dev/null
rc2=$?
# pytest's exit code 5 = no test collected (a phase whose tests were all deselected): a
# failure only when both phases collected nothing
if [ "$rc1" -eq 5 ] && [ "$rc2" -eq 5 ]; then
    echo "test.sh: pytest collected no tests: failing" >&2
    exit 1
fi
rc=0
for r in "$rc1" "$rc2"; do
    if [ "$r" -ne 0 ] && [ "$r" -ne 5 ]; then
        if [ "$rc" -eq 0 ] || [ "$r" -ne 1 ]; then rc=$r; fi
    fi
done
# Real-time tests (processes over DDS on a shared 2-core machine) can miss a timing bound when
# the machine stalls; a real regression fails again. Re-run only the failed tests, once, each
# phase's from its own cache (in the foreground), and say so. TEST_NO_RERUN=1 turns this off.
if [ "$rc" -eq 1 ] && [ -z "${TEST_NO_RERUN:-}" ]; then
    echo "test.sh: re-running the failed tests once (timing-sensitive tests on a loaded machine)" >&2
    rc=0
    for part in phase1 phase2; do
        [ -d "$CACHE/$part" ] || continue
        "${PYTEST[@]}" -o cache_dir="$CACHE/$part" --lf --lfnf none "$@" < /dev/null
        r=$?
        if [ "$r" -ne 0 ] && [ "$r" -ne 5 ]; then rc=$r; fi
    done
fi
exit "$rc"
