"""Buffer values against re-evaluation scores with mode and with sampled actions, on finished runs.

A re-evaluation score replaces a buffer value, so the two must measure the same kind of
episode. For each run this takes the ``--designs`` highest-valued designs of the final buffer and
controls each for ``--episodes`` episodes of the training suite with the final policy, once with
mode actions and once with actions sampled as in training, and prints the means next to the
designs' values and the buffer's value quantiles.

    python benchmarks/reeval_control.py RUN [RUN ...] [--designs 20] [--episodes 4]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

import edison.tasks  # noqa: F401
from edison.core.rollout import run_episodes
from edison.runs import load_run


def inspect(run: Path, designs: int, episodes: int) -> dict:
    r = load_run(run)
    top = r.evaluator.playable(r.buffer, designs)
    env = r.task.make_control_env(min(len(top) * episodes, 512), "train")
    ds = [e.design for e in top for _ in range(episodes)]
    seeds = list(range(1000, 1000 + episodes)) * len(top)
    mode = run_episodes(r.task, env, r.policy, ds, seeds).reshape(len(top), episodes).mean(axis=1)
    sampled = run_episodes(r.task, env, r.policy, ds, seeds, torch_gen=torch.Generator().manual_seed(0),
                           deterministic=False).reshape(len(top), episodes).mean(axis=1)
    values = np.array([e.value for e in r.buffer.entries])
    return {"run": str(run), "task": r.config.task, "method": r.config.method, "seed": r.config.seed,
            "iteration": r.iteration, "designs": len(top),
            "scored_among_them": sum(e.score is not None for e in top),
            "value_mean": float(np.mean([e.value for e in top])), "mode_mean": float(mode.mean()),
            "sampled_mean": float(sampled.mean()),
            "buffer_value_q10": float(np.quantile(values, 0.1)), "buffer_value_median": float(np.median(values)),
            "visited_more_than_once": sum(e.count > 1 for e in r.buffer.entries), "buffer_size": len(r.buffer)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--designs", type=int, default=20)
    ap.add_argument("--episodes", type=int, default=4)
    args = ap.parse_args()
    for run in args.runs:
        print(json.dumps(inspect(run, args.designs, args.episodes)), flush=True)


if __name__ == "__main__":
    main()
