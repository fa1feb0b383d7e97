#!/usr/bin/env bash
# The main job, after the set-up (idempotent): evaluate the reference controller on defaults.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}"
.venv/bin/inspect-env eval "$@"
