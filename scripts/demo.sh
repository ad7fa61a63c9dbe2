#!/usr/bin/env bash
# Quick start: set up, then train EDiSon on Tetris (a small default budget) into runs/demo.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/edison train --task tetris --method edison --seed 0 --steps "${STEPS:-100000}" --out runs/demo --overwrite "$@"
echo "run folder: runs/demo (curves.png, designs/best_1.png, metrics.csv, summary.json)"
