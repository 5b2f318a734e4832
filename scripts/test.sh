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
# TEST_OVERLAP=1 (an experiment, off by default): phase 1 holds only the lockstep tests and the
# colcon build; the other tests that start no ROS node run in the background beside phase 2,
# in a session of their own at the lowest CPU priority (nice 19, and its autogroup's nice 19:
# with sched_autogroup the kernel shares the CPUs between sessions first), on the CPU the
# real-time graph leaves idle; their output follows phase 2's. In five clean clones it saved up
# to 1.5 min, and two of the five failed real-time tests in their first pass (README).
WORKERS="${TEST_WORKERS:-auto}"
if [ "$WORKERS" = "1" ]; then PAR=(); else PAR=(-n "$WORKERS" --dist loadfile); fi
OVERLAP="${TEST_OVERLAP:-0}"
if [ "$WORKERS" = "1" ]; then OVERLAP=0; fi
# the lowest priority, in a new session (this process's own children only): nice 19 for the
# process and its session's autogroup (raising one's own nice needs no privilege)
LOWEST=(python -c 'import os, sys
os.setsid()
try:
    with open("/proc/self/autogroup", "w") as f:
        f.write("19")
except OSError:
    pass
os.nice(19)
os.execvp(sys.argv[1], sys.argv[1:])')
BG_PID=""
cleanup() {
    if [ -n "$BG_PID" ]; then kill -TERM -- "-$BG_PID" 2>/dev/null || true; fi
    rm -rf "$CACHE"
}
trap cleanup EXIT
trap 'exit 143' TERM
trap 'exit 130' INT
T0=$(date +%s)
if [ "$OVERLAP" = "1" ]; then
    echo "test.sh: phase 1 of 2: tests that start only lockstep graphs, and the colcon build (workers: $WORKERS)" >&2
    "${PYTEST[@]}" -o cache_dir="$CACHE/lockstep" "${PAR[@]}" --durations=15 \
        -m "(nodes and lockstep) or (colcon and not nodes)" "$@" < /dev/null
    rc1=$?
    echo "test.sh: the other tests that start no ROS node: from now on in the background at nice 19 (output after the real-time tests)" >&2
    "${LOWEST[@]}" "${PYTEST[@]}" -o cache_dir="$CACHE/free" --durations=15 -m "not nodes and not colcon" "$@" \
        < /dev/null > "$CACHE/free.log" 2>&1 &
    BG_PID=$!
else
    echo "test.sh: phase 1 of 2: tests that start no ROS node or only lockstep graphs (workers: $WORKERS)" >&2
    "${PYTEST[@]}" -o cache_dir="$CACHE/lockstep" "${PAR[@]}" --durations=15 -m "not nodes or lockstep" "$@" < /dev/null
    rc1=$?
fi
echo "test.sh: phase 2 of 2: tests that start real-time ROS nodes, one at a time ($(( $(date +%s) - T0 )) s so far)" >&2
"${PYTEST[@]}" -o cache_dir="$CACHE/realtime" --durations=25 -m "nodes and not lockstep" "$@" < /dev/null
rc2=$?
rc0=5
if [ -n "$BG_PID" ]; then
    echo "test.sh: waiting for the tests that start no ROS node ($(( $(date +%s) - T0 )) s so far)" >&2
    wait "$BG_PID"
    rc0=$?
    BG_PID=""
    echo "test.sh: ---- the tests that start no ROS node (ran in the background) ----" >&2
    cat "$CACHE/free.log"
    echo "test.sh: ---- ($(( $(date +%s) - T0 )) s of tests in all) ----" >&2
fi
# pytest's exit code 5 = no test collected (a part whose tests were all deselected): a
# failure only when every part collected nothing
if [ "$rc0" -eq 5 ] && [ "$rc1" -eq 5 ] && [ "$rc2" -eq 5 ]; then
    echo "test.sh: pytest collected no tests: failing" >&2
    exit 1
fi
rc=0
for r in "$rc0" "$rc1" "$rc2"; do
    if [ "$r" -ne 0 ] && [ "$r" -ne 5 ]; then
        if [ "$rc" -eq 0 ] || [ "$r" -ne 1 ]; then rc=$r; fi
    fi
done
# Real-time tests (processes over DDS on a shared 2-core machine) can miss a timing bound when
# the machine stalls; a real regression fails again. Re-run only the failed tests, once, each
# part's from its own cache (in the foreground), and say so. TEST_NO_RERUN=1 turns this off.
if [ "$rc" -eq 1 ] && [ -z "${TEST_NO_RERUN:-}" ]; then
    echo "test.sh: re-running the failed tests once (timing-sensitive tests on a loaded machine)" >&2
    rc=0
    for part in free lockstep realtime; do
        [ -d "$CACHE/$part" ] || continue
        "${PYTEST[@]}" -o cache_dir="$CACHE/$part" --lf --lfnf none "$@" < /dev/null
        r=$?
        if [ "$r" -ne 0 ] && [ "$r" -ne 5 ]; then rc=$r; fi
    done
fi
exit "$rc"
