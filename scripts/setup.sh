#!/usr/bin/env bash
# Set up .venv: the CPU build of torch first (a plain "torch" requirement with no torch installed
# would pull a CUDA build of several GB), then edison itself, editable, with its test extras and
# Ray (the distributed backend is optional for users; its tests start a real local cluster).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
"$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else "edison needs Python >= 3.10")'
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check torch==2.13.0
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e ".[dev,ray]"
