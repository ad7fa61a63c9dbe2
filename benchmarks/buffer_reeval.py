"""Buffer re-evaluation on and off: what the finished runs report as their best design, and how
good that design really is.

Train the runs first (one at a time on a small machine), e.g.::

    for s in 0 1; do for r in 0 5; do
      edison train --task pattern --steps 100000 --seed $s --set reeval_every=$r --quiet \\
                   --out runs/reeval/pattern-r$r-s$s
    done; done
    python benchmarks/buffer_reeval.py runs/reeval/pattern-r*-s*

For each run it prints the final ``top1_return`` / ``eval_return``, the re-evaluation steps, the
best design, and that design controlled by the final policy over every target of the training
and held-out pools (``--episodes``, default 64: one episode per target). For Pattern it also
places the target family's generator design (the known optimum, a perfect match for every
target) in the final buffer: its rank by value and by score, how often it was visited, and its
return with the same controller.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import edison.tasks  # noqa: F401
from edison.core.evaluate import Evaluator
from edison import training


def inspect(run: Path, episodes: int) -> dict:
    t = training.resume(run)
    summary = json.loads((run / "summary.json").read_text())
    task = t.task
    best = t.ranked[0].design
    first = {}
    for r in t.metrics:  # env steps of the first evaluation reaching 98 % of the final top-1
        for k in ("eval_return", "top1_return"):
            if k in r and k not in first and r[k] >= summary["top1_return"] - 0.02 * abs(summary["top1_return"]):
                first[k] = r["env_steps"]
    out = {"run": run.name, "task": t.cfg.task, "seed": t.cfg.seed, "reeval_every": t.cfg.reeval_every,
           "steps_to_98pc_final_top1": first.get("top1_return"),
           "top1_return": summary["top1_return"], "eval_return": summary["eval_return"],
           "reeval_steps": summary.get("reeval_steps", 0), "env_steps": summary["env_steps"],
           "best_design": task.describe_design(best), "buffer_size": len(t.buffer)}
    ev = Evaluator(task, episodes, 1, t.cfg.seed)
    for suite in task.eval_suites():
        out[f"best_{suite}"] = float(ev.design_returns(t.policy, [best], suite)[0])
    # Ranking quality: the 50 highest-valued designs, each controlled on the headline suite
    # (``--episodes`` episodes): where the truly best of them stands in the run's own ranking.
    cand = t.buffer.top(50)
    true = ev.design_returns(t.policy, [e.design for e in cand])
    order = [e.key for e in t.buffer.top(len(t.buffer), by="score" if t.reevaluates else "value")]
    best_true = cand[int(np.argmax(true))].key
    out["truly_best_of_top50"] = float(true.max())
    out["its_rank_in_run_ranking"] = order.index(best_true) + 1
    topk = {e.key for e in t.evaluator.candidates(t.buffer)}  # what the top-k evaluation controls
    out["it_is_a_top_k_candidate"] = best_true in topk
    in_top_k = [float(r) for e, r in zip(cand, true) if e.key in topk]
    out["best_true_of_run_top_k"] = max(in_top_k) if in_top_k else None
    if hasattr(task, "generator_design"):
        g = task.generator_design()
        key = task.design_key(g)
        out["best_is_optimum"] = task.design_key(best) == key
        by_value = [e.key for e in t.buffer.top(len(t.buffer))]
        by_score = [e.key for e in t.buffer.top(len(t.buffer), by="score")]
        if key in by_value:
            out["optimum_rank_by_value"] = by_value.index(key) + 1
            out["optimum_rank_by_score"] = by_score.index(key) + 1 if t.cfg.reeval_every else None
            out["optimum_visits"] = t.buffer.entries[t.buffer._index[key]].count
        for suite in task.eval_suites():
            out[f"optimum_{suite}"] = float(ev.design_returns(t.policy, [g], suite)[0])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--episodes", type=int, default=64)
    args = ap.parse_args()
    rows = [inspect(r, args.episodes) for r in args.runs]
    for r in rows:
        print(json.dumps(r))
    for task, r_every in sorted({(r["task"], r["reeval_every"]) for r in rows}):
        sel = [r for r in rows if r["task"] == task and r["reeval_every"] == r_every]
        print(f"{task} reeval_every={r_every}: top1 {np.mean([r['top1_return'] for r in sel]):.4f}, "
              f"eval {np.mean([r['eval_return'] for r in sel]):.4f}, reeval steps "
              f"{np.mean([r['reeval_steps'] for r in sel]):.0f} over {len(sel)} runs")


if __name__ == "__main__":
    main()
