#!/usr/bin/env bash
# The test suite, after the set-up (idempotent): every test, slow ones included.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}"
.venv/bin/python -m pytest -q "$@"
