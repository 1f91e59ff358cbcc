#!/usr/bin/env bash
# One-time setup on a fresh Debian 12 machine: system libraries for headless rendering and ROS 1
# tests, a virtual environment in .venv, CPU PyTorch, and strnet with all its extras.
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
if command -v apt-get >/dev/null 2>&1; then
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
    libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libglu1-mesa \
    python3-rosmaster python3-rospy python3-std-msgs python3-sensor-msgs python3-geometry-msgs python3-nav-msgs >/dev/null
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# CPU torch first: a bare range would pull a multi-GB CUDA build.
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[all,dev]"
echo "strnet is installed in .venv"
