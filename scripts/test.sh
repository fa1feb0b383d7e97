#!/usr/bin/env bash
# The test suite, after the set-up (idempotent): every test, slow ones included.
# With no arguments: the tests that do not depend on wall-clock timing on every core
# (pytest-xdist), then the real-time ones (bridge, twin, Ray, X server: tests/conftest.py)
# serially, so nothing competes with them for the CPU. With arguments: pytest with those.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}"
if [ "$#" -gt 0 ]; then
    exec .venv/bin/python -m pytest -q "$@"
fi
workers="${INSPECT_ENV_TEST_WORKERS:-$(nproc)}"
rc=0
.venv/bin/python -m pytest -q -n "$workers" -m "not realtime" || rc=$?
.venv/bin/python -m pytest -q -m realtime || rc=$((rc ? rc : $?))
exit "$rc"
