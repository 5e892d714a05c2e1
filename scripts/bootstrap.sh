#!/usr/bin/env bash
# One-time set-up on a fresh machine: system libraries for headless rendering,
# a virtual environment in .venv, the CPU build of torch, and fcca-mj itself.
set -euo pipefail
cd "$(dirname "$0")/.."

if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  if ! dpkg -s libegl1 libgl1-mesa-dri libegl-mesa0 libosmesa6 >/dev/null 2>&1; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libgl1-mesa-dri libegl-mesa0 libosmesa6 >/dev/null
  fi
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first, pinned to the CPU build on disk: a bare `torch` requirement would pull a multi-GB CUDA build
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[test]"
echo "fcca-mj installed in .venv (activate with: . .venv/bin/activate)"
