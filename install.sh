#!/usr/bin/env bash
# One-command install of arc6d: system OpenGL (EGL, Mesa llvmpipe) + the Python package with test extras.
# Usage: bash install.sh            (run as root, or with sudo available for apt-get)
set -euo pipefail
cd "$(dirname "$0")"
SUDO=""
if [ "$(id -u)" != "0" ] && command -v sudo >/dev/null; then SUDO="sudo"; fi
if command -v apt-get >/dev/null; then
  # Headless OpenGL through EGL: libEGL + Mesa's EGL/DRI drivers (llvmpipe on CPU) + GBM.
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
      libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libgles2 >/dev/null
fi
python3 -m pip install -q --upgrade pip >/dev/null 2>&1 || true
python3 -m pip install -q -e ".[test]"
python3 -c "import refiner, metrics, bench; print('arc6d installed')"
