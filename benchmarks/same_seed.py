"""Are two training runs the same run? Compare their ``metrics.csv`` column by column.

Every column but the timings (``wall_s``, ``env_steps_per_s``, ``sample_s``, ``update_s``,
``eval_s``) must agree exactly, row by row: what a refactoring that promises unchanged behaviour
must show on runs trained with the same seed and settings before and after it::

    edison train --task tetris --seed 3 --steps 20000 --set workers=1 --set torch_threads=1 --out A/tetris
    # ... the same command with the changed code, into B/tetris
    python benchmarks/same_seed.py A/tetris B/tetris

Prints the rows and columns compared, or every difference; exits 1 when the runs differ.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

TIMINGS = {"wall_s", "env_steps_per_s", "sample_s", "update_s", "eval_s"}


def differences(a: Path, b: Path) -> tuple[int, int, list[str]]:
    """Rows and columns compared, and the differences (one line each)."""
    ra = list(csv.DictReader(open(Path(a) / "metrics.csv", newline="")))
    rb = list(csv.DictReader(open(Path(b) / "metrics.csv", newline="")))
    out = []
    if len(ra) != len(rb):
        out.append(f"rows: {len(ra)} against {len(rb)}")
    cols = [k for k in (ra[0] if ra else {}) if k not in TIMINGS]
    if rb and set(cols) - set(rb[0]):
        out.append(f"columns missing in {b}: {', '.join(sorted(set(cols) - set(rb[0])))}")
    for i, (x, y) in enumerate(zip(ra, rb), start=1):
        out += [f"row {i} {k}: {x[k]} against {y.get(k)}" for k in cols if x[k] != y.get(k)]
    return min(len(ra), len(rb)), len(cols), out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path, help="a run folder")
    ap.add_argument("b", type=Path, help="the run folder to compare it with")
    args = ap.parse_args(argv)
    rows, cols, diff = differences(args.a, args.b)
    for line in diff:
        print(line)
    print(f"{rows} rows x {cols} columns compared: " + ("IDENTICAL" if not diff else f"{len(diff)} differences"))
    return 0 if not diff else 1


if __name__ == "__main__":
    sys.exit(main())
