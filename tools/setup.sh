#!/usr/bin/env bash
# Install everything radiomap needs on a fresh Debian machine (idempotent; safe to rerun):
# the Debian libraries Open3D needs, a virtual environment in .venv, the CPU build of torch,
# and radiomap itself (editable, with the dev, learn and fast extras).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
SUDO=""
if [ "$(id -u)" != "0" ] && command -v sudo >/dev/null 2>&1; then SUDO="sudo"; fi

debs="libusb-1.0-0 libgomp1 libegl1 libgl1 libvulkan1 mesa-vulkan-drivers"
missing=""
for p in $debs; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  echo "[setup] installing Debian packages:$missing"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv"
  "$PY" -m venv .venv
fi
VPY=.venv/bin/python
stamp=.venv/.radiomap-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  $VPY -m pip install -q --upgrade pip
  # The CPU wheel first: a bare torch requirement would pull a multi-GB CUDA build.
  $VPY -m pip install -q "torch==2.13.0"
  $VPY -m pip install -q -e ".[dev,learn,fast]"
  touch "$stamp"
fi
echo "[setup] ready: $($VPY -c 'import radiomap, open3d, torch; print("radiomap", radiomap.__version__, "open3d", open3d.__version__, "torch", torch.__version__)')"
