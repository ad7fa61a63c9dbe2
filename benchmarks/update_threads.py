"""The PPO update with each minibatch's gradient computed in threads over parts of it
(``PPOSettings.shards``, what ``torch_threads`` > 1 gives a CPU learner) against the whole
minibatch on the same torch threads: one sampled batch, updates alternating, median ratio.

    python benchmarks/update_threads.py --task locomotion2d --set batch_size=20000 --set epochs=2
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

import edison.tasks  # noqa: F401
from edison import training
from edison.config import resolve
from edison.core.task import make_task


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="locomotion2d")
    ap.add_argument("--threads", type=int, default=2, help="torch threads, and threads of the sharded update")
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    task = make_task(args.task)
    cfg = resolve(task.train_defaults, {"task": args.task, "steps": 10**9},
                  ["workers=1", f"torch_threads={args.threads}", *args.set])
    tr = training.start(cfg, "/tmp/edison-update-threads", task=task)
    batch = tr.sample()
    base = tr.settings

    def timed(shards: int) -> float:
        tr.settings = dataclasses.replace(base, shards=shards)
        t = time.perf_counter()
        tr.update(batch)
        return time.perf_counter() - t

    timed(1), timed(args.threads)  # warm-up
    whole, parts = [], []
    for i in range(args.pairs):
        for shards in ((1, args.threads) if i % 2 else (args.threads, 1)):
            (whole if shards == 1 else parts).append(timed(shards))
    tr.close()
    whole, parts = np.array(whole), np.array(parts)
    print(f"{args.task}: {batch.env_steps} env steps, {torch.get_num_threads()} torch threads")
    print(f"update, whole minibatches: {np.median(whole):.2f} s; in {args.threads} threads over parts: "
          f"{np.median(parts):.2f} s; whole / parts {np.median(whole / parts):.2f}x (median of {args.pairs} pairs)")


if __name__ == "__main__":
    main()
