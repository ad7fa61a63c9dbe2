"""Fixed-design table for Tetris: the controller alone trained on one design, per board.

Which designs can a trained controller play to the time limit, on which board? Each cell of the
table is ``edison train --task tetris --design D`` (control-only training: no design stage) with
the same budget and seeds; a board where design matters has designs that reach the maximum
return and designs that cannot, including ones that an untrained controller survives longest
with early on (see ``benchmarks/tetris_boards.py`` for a quick screen with fixed controllers).

    python benchmarks/tetris_designs.py --boards 7x12,5x12 --steps 100000 --seeds 2

Run folders go to ``--scratch`` (default ``runs/tetris_designs``); finished runs are skipped when
the command is run again. The table (markdown and JSON) is written to
``benchmarks/results/tetris_designs/``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

DESIGNS = {
    "OOOO": "O O O O", "TTTT": "T T T T", "LLLL": "L L L L", "JJJJ": "J J J J", "SSSS": "S S S S",
    "SZSZ": "S Z S Z", "LJLJ": "L J L J", "OTLJ": "O T L J", "TTLJ": "T T L J",
}
RESULTS = Path(__file__).resolve().parent / "results" / "tetris_designs"


def design_json(name: str) -> dict:
    from edison.tasks.blocks import pieces

    return {"blocks": [pieces.to_rows(pieces.SHAPES[c]) for c in DESIGNS[name].split()]}


def early_return(run: Path, upto: int) -> float:
    """Mean training return over the iterations up to ``upto`` env steps (what the controller
    does with a design early in training)."""
    import csv

    with open(run / "metrics.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if float(r["env_steps"]) <= upto]
    vals = [float(r["train_return"]) for r in rows if r.get("train_return")]
    return float(np.mean(vals)) if vals else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--boards", default="7x12,5x12")
    ap.add_argument("--designs", default=",".join(DESIGNS))
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--scratch", type=Path, default=Path("runs/tetris_designs"))
    ap.add_argument("--early", type=int, default=20_000, help="env steps counted as 'early' in the table")
    args = ap.parse_args()
    designs = args.designs.split(",")
    boards = [tuple(map(int, b.lower().split("x"))) for b in args.boards.split(",")]
    args.scratch.mkdir(parents=True, exist_ok=True)
    for name in designs:
        (args.scratch / f"{name}.json").write_text(json.dumps(design_json(name)))
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")

    def one(job):
        (w, h), name, seed = job
        out = args.scratch / f"{w}x{h}" / name / f"seed{seed}"
        if (out / "summary.json").is_file():
            return out
        if (out / "config.json").is_file():  # interrupted: continue from its checkpoint
            cmd = ["--resume", str(out)]
        else:
            cmd = ["--task", "tetris", "--task-arg", f"width={w}", "--task-arg", f"height={h}",
                   "--design", str(args.scratch / f"{name}.json"), "--seed", str(seed), "--steps", str(args.steps),
                   "--out", str(out)]
        cmd = [sys.executable, "-m", "edison.cli", "train", *cmd, "--quiet"]
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(out.parent / f"seed{seed}.log", "a") as log:
            rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        print(f"{w}x{h} {name} seed{seed}: {'done' if rc == 0 else f'FAILED ({rc})'}", flush=True)
        return out

    jobs = [(b, n, s) for b in boards for n in designs for s in range(args.seeds)]
    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(one, jobs))

    table = {}
    lines = [f"# Tetris: control-only training per fixed design", "",
             "```", "python benchmarks/tetris_designs.py " + " ".join(sys.argv[1:]), "```", "",
             f"{args.steps:,} env steps per run, seeds 0..{args.seeds - 1}; max return 128 (the time limit). "
             f"'early' is the mean training return over the first {args.early:,} steps; 'final' the greedy "
             f"evaluation at the end (mean over seeds, each seed's value in brackets).", ""]
    for (w, h) in boards:
        lines += [f"## board {w} wide × {h} tall", "", "| design | early train return | final eval return | seeds at 128 |",
                  "|---|---|---|---|"]
        for name in designs:
            runs = [args.scratch / f"{w}x{h}" / name / f"seed{s}" for s in range(args.seeds)]
            fin = [json.loads((r / "summary.json").read_text()) for r in runs if (r / "summary.json").is_file()]
            evals = [f["eval_return"] for f in fin]
            early = [early_return(r, args.early) for r in runs if (r / "summary.json").is_file()]
            table[f"{w}x{h}/{name}"] = {"eval_return": evals, "early_train_return": early}
            shown = ", ".join(f"{v:.0f}" for v in evals)
            lines.append(f"| {name} | {np.mean(early):.1f} | {np.mean(evals):.1f} ({shown}) | "
                         f"{sum(v >= 128 for v in evals)}/{len(evals)} |" if evals else f"| {name} | – | – | 0/0 |")
        lines.append("")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "table.json").write_text(json.dumps(table, indent=2))
    (RESULTS / "README.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
