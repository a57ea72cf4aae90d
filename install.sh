#!/usr/bin/env bash
# One-command install of arc6d into a virtual environment (.venv beside this file, or $ARC6D_VENV):
# system OpenGL (EGL, Mesa llvmpipe) and the venv module with apt, then the package and its test extras
# with the venv's pip. Works with the OS Python of Debian 12 / Ubuntu 24.04 (PEP 668 forbids a system-wide
# pip install there). Afterwards:  . .venv/bin/activate
# Usage: bash install.sh       (as root, or with sudo available for apt-get; PYTHON=python3.12 picks another)
set -euo pipefail
cd "$(dirname "$0")"
VENV="${ARC6D_VENV:-.venv}"
PYTHON="${PYTHON:-python3}"
SUDO=""
if [ "$(id -u)" != "0" ] && command -v sudo >/dev/null; then SUDO="sudo"; fi
if command -v apt-get >/dev/null; then
  # Headless OpenGL through EGL: libEGL + Mesa's EGL/DRI drivers (llvmpipe on CPU) + GBM; python3-venv for
  # 'python3 -m venv' (Debian ships the interpreter without it).
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
      libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libgles2 python3-venv >/dev/null
fi
if ! "$PYTHON" -c 'import sys; sys.exit(not ((3, 11) <= sys.version_info[:2] <= (3, 13)))'; then
  echo "install.sh: $PYTHON is Python $("$PYTHON" -c 'import platform; print(platform.python_version())'); arc6d needs 3.11 to 3.13 (set PYTHON=...)" >&2
  exit 1
fi
[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"

# pip reads its user configuration (extra indexes, local wheel folders such as the CPU build of torch) from
# $HOME. The venv keeps a copy as its site configuration, so the install below and every later pip call in
# the venv see the same sources under another or an empty HOME; without $HOME's file, the account's own home
# (from the passwd database) is looked at.
if [ ! -f "$VENV/pip.conf" ]; then
  account_home="$(getent passwd "$(id -u)" 2>/dev/null | cut -d: -f6 || true)"
  for conf in "${XDG_CONFIG_HOME:-${HOME:-/nonexistent}/.config}/pip/pip.conf" "${HOME:-/nonexistent}/.pip/pip.conf" \
              "$account_home/.config/pip/pip.conf" "$account_home/.pip/pip.conf"; do
    if [ -f "$conf" ]; then cp "$conf" "$VENV/pip.conf"; echo "install.sh: pip configuration from $conf"; break; fi
  done
fi
"$VENV/bin/python" -m pip install -q -e ".[test]"
"$VENV/bin/python" -c "import refiner, metrics, bench; print('arc6d installed in $VENV')"
"$VENV/bin/bench" --version
