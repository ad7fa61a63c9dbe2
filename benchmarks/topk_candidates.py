"""Which buffered designs the top-k evaluation considers, and what it misses: a finished run's
final policy and buffer under two candidate rules.

- ``scored``: the ``top_k`` designs with the highest scores in the latest re-evaluation round
  (the rule before the unscored designs were added);
- ``both``: those plus the ``top_k`` highest-valued designs that round did not score
  (``Evaluator.candidates``, the current rule).

For each run it prints both rules' top-1 (the best candidate's mean return over the run's own
evaluation episodes and seeds) and, as the yardstick, the best of the ``--pool`` highest-valued
designs measured the same way, with the rank (1-based, by value) of that design.

    python benchmarks/topk_candidates.py RUN [RUN ...] [--pool 50] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import edison.tasks  # noqa: F401
from edison.runs import load_run


def inspect(run: Path, pool: int) -> dict:
    r = load_run(run)
    ev, buf, k = r.evaluator, r.buffer, r.config.top_k
    both = ev.candidates(buf)
    # the previous rule: the latest round's scored designs first, then the others by value
    scored = ev.playable(buf, k, by="score")
    cand = ev.playable(buf, pool)
    keys = {e.key for e in cand}
    extra = [e for e in both if e.key not in keys]  # candidates outside the pool are measured too
    rets = ev.design_returns(r.policy, [e.design for e in cand + extra])
    ret = {e.key: float(x) for e, x in zip(cand + extra, rets)}
    pool_best = int(np.argmax(rets[: len(cand)]))
    return {
        "run": str(run), "task": r.config.task, "method": r.config.method, "seed": r.config.seed,
        "iteration": r.iteration, "top_k": k, "reeval_every": r.config.reeval_every,
        "top1_scored": max(ret[e.key] for e in scored), "top1_both": max(ret[e.key] for e in both),
        "candidates_scored": len(scored), "candidates_both": len(both),
        "pool": len(cand), "pool_best": float(rets[pool_best]), "pool_best_value_rank": pool_best + 1,
        "pool_best_in_scored": cand[pool_best].key in {e.key for e in scored},
        "pool_best_in_both": cand[pool_best].key in {e.key for e in both},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--pool", type=int, default=50, help="highest-valued designs measured as the yardstick")
    ap.add_argument("--json", type=Path, help="also write the rows to this file")
    args = ap.parse_args()
    rows = []
    for run in args.runs:
        row = inspect(run, args.pool)
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
