"""Learning benchmark for the block tasks: one `edison sweep` per task, four methods, N seeds.

Prints, per method: final greedy eval return (mean, median), top-1 design return, steps to reach
the thresholds (median seed), wall time per run; and per seed the same. The sweep folder keeps
the runs, report.md and plots.

    python benchmarks/learning_blocks.py --task tetris --steps 150000 --seeds 5 --out runs/bench-tetris
    python benchmarks/learning_blocks.py --task pattern --steps 100000 --seeds 5 --out runs/bench-pattern
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import edison.tasks  # noqa: F401
from edison.report.plots import read_run
from edison.sweep import run_sweep

THRESHOLDS = {"tetris": (120.0, 125.0), "pattern": (0.95,)}


def steps_to(run, threshold: float) -> float:
    x, y = run.column("env_steps"), run.column("eval_return")
    hit = np.flatnonzero(np.nan_to_num(y, nan=-np.inf) >= threshold)
    return float(x[hit[0]]) if hit.size else float("inf")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="tetris", choices=sorted(THRESHOLDS))
    ap.add_argument("--methods", default="edison,transform2act,fixed:0.5,exploit")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--out", default=None)
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--json", default=None, help="write the numbers to this file")
    args = ap.parse_args()
    out = Path(args.out or f"runs/bench-{args.task}")
    thresholds = THRESHOLDS[args.task]
    run_sweep(task=args.task, methods=args.methods, seeds=args.seeds, steps=args.steps, out=out, jobs=args.jobs,
              threshold=thresholds[0])
    table = {}
    print(f"\n{args.task}: {args.seeds} seeds, {args.steps or 'default'} steps per run")
    for label in [m.strip() for m in args.methods.split(",")]:
        runs = [read_run(out / "runs" / label / f"seed{s}") for s in range(args.seeds)]
        per_seed = []
        for s, r in enumerate(runs):
            row = {"seed": s, "eval_return": r.final("eval_return"), "top1_return": r.final("top1_return"),
                   "wall_s": r.final("wall_s"), "env_steps": r.final("env_steps")}
            for k in ("eval_heldout_targets", "eval_train_targets"):
                if k in r.metrics:
                    row[k] = r.final(k)
            for t in thresholds:
                row[f"steps_to_{t:g}"] = steps_to(r, t)
            per_seed.append(row)
        agg = {k: float(np.median([p[k] for p in per_seed])) for k in per_seed[0] if k != "seed"}
        agg["eval_return_mean"] = float(np.mean([p["eval_return"] for p in per_seed]))
        table[label] = {"median": agg, "seeds": per_seed}
        print(f"\n  {label}")
        for p in per_seed:
            cells = "  ".join(f"{k} {v:.4g}" for k, v in p.items() if k != "seed")
            print(f"    seed {p['seed']}: {cells}")
        print("    median: " + "  ".join(f"{k} {v:.4g}" for k, v in agg.items()))
    if args.json:
        Path(args.json).write_text(json.dumps(table, indent=2))
    print(f"\nreport: {out / 'report.md'}")


if __name__ == "__main__":
    main()
