#!/usr/bin/env bash
# Set up, then run the default test suite (slow learning checks: add -m slow).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pytest -q "$@"
