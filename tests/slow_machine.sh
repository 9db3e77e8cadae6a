#!/usr/bin/env bash
# The suite as a slow machine runs it: every process of every test on one core (taskset -c 0),
# which is about what a busy 2-core CI runner gives. Run it before you stop when you touch timing.
#
#   tests/slow_machine.sh                 # the whole suite, pinned to core 0
#   tests/slow_machine.sh --cold          # ... with an empty JIT cache too (a fresh clone's first run)
#   tests/slow_machine.sh -k failsafe     # any pytest arguments
#
# PYTHON picks the interpreter (default: the repository's .venv).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
if [[ ${1:-} == --cold ]]; then
    shift
    NUMBA_CACHE_DIR=$(mktemp -d /tmp/tricopter-numba-cold.XXXXXX)
    export NUMBA_CACHE_DIR
    trap 'rm -rf "$NUMBA_CACHE_DIR"' EXIT
fi
start=$(date +%s)
rc=0
taskset -c 0 "$PY" -m pytest "$@" || rc=$?
echo "slow_machine.sh: pytest exited $rc after $(($(date +%s) - start)) s on one core"
exit "$rc"
