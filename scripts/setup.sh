#!/usr/bin/env bash
# Set up a checkout (idempotent): Debian's libusb (open3d needs it), a venv in .venv, torch, then
# the package with its dev, real, video and zoo extras. Prints one line per step; pip's full output
# goes to .venv/setup.log (its last lines are printed if a step fails).
#
# torch: without an NVIDIA GPU the CPU build, from PyTorch's CPU wheel index where that index
# is reachable (a plain install of torch on Linux pulls the CUDA build, gigabytes), else from the
# default index (which may serve a CPU build, as a mirror does, or the CUDA one). Override the
# index with TORCH_INDEX_URL; an installed torch of the pinned version is kept.
set -euo pipefail
cd "$(dirname "$0")/.."
TORCH_VERSION=2.13.0
TORCH_CPU_INDEX="${TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}"
PIP=(.venv/bin/python -m pip --disable-pip-version-check)
LOG=.venv/setup.log

step() {  # step "what" command...: run quietly into the log, say ok or show why not
  local what=$1
  shift
  printf 'setup: %s ... ' "$what"
  if "$@" >>"$LOG" 2>&1; then
    echo ok
  else
    echo "FAILED; the last lines of $LOG:"
    tail -n 25 "$LOG" >&2
    exit 1
  fi
}

if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then
  if command -v apt-get >/dev/null; then
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    printf 'setup: libusb-1.0-0 (apt) ... '
    $SUDO apt-get update -qq && $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
    echo ok
  else
    echo "setup: please install libusb-1.0 (needed by open3d)" >&2
    exit 1
  fi
fi
# Xvfb, xdotool and ImageMagick's import: the teleop window tests (skipped without them).
if ! { command -v Xvfb && command -v xdotool && command -v import; } >/dev/null; then
  if command -v apt-get >/dev/null; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    { $SUDO apt-get update -qq && $SUDO apt-get install -y -qq --no-install-recommends \
        xvfb xdotool imagemagick; } >/dev/null 2>&1 \
      || echo "setup: could not install xvfb xdotool imagemagick; the teleop window tests skip" >&2
  fi
fi
[ -x .venv/bin/python ] || python3 -m venv .venv
: >"$LOG"
step "pip" "${PIP[@]}" install --upgrade pip

have_torch() {
  .venv/bin/python -c "import sys, torch; sys.exit(torch.__version__.split('+')[0] != '$TORCH_VERSION')" \
    >/dev/null 2>&1
}
if have_torch; then
  echo "setup: torch $TORCH_VERSION already installed"
elif command -v nvidia-smi >/dev/null && nvidia-smi -L >/dev/null 2>&1; then
  step "torch $TORCH_VERSION (NVIDIA GPU found: the default build)" \
    "${PIP[@]}" install "torch==$TORCH_VERSION"
elif "${PIP[@]}" install --timeout 20 --retries 1 --index-url "$TORCH_CPU_INDEX" \
  "torch==$TORCH_VERSION" >>"$LOG" 2>&1; then
  echo "setup: torch $TORCH_VERSION, CPU build from $TORCH_CPU_INDEX ... ok"
else
  step "torch $TORCH_VERSION ($TORCH_CPU_INDEX unreachable: the default index)" \
    "${PIP[@]}" install "torch==$TORCH_VERSION"
fi
step "inspect-env and its dependencies (.[dev,real,video,zoo,data])" \
  "${PIP[@]}" install -e ".[dev,real,video,zoo,data]"
echo "setup: done; $(.venv/bin/inspect-env --version), torch $(.venv/bin/python -c 'import torch; print(torch.__version__)')"
