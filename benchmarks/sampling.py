"""Sampling alone: env-steps/s of ``collect`` for a fresh run's untrained policy, batch after batch.

No update runs between batches, so every batch samples with the same policy, and two versions of
edison whose runs are identical (same seed, same task) sample exactly the same trajectories: their
rates compare the same work, which the end-to-end benchmark (``throughput.py``), whose raw and
sampled designs change with every arithmetic change, cannot. Alternate the two versions,
pinned to the same core, and compare medians:

    for rep in 1 2 3; do for tree in BEFORE AFTER; do
      PYTHONPATH=$tree/src taskset -c 1 python benchmarks/sampling.py --task locomotion2d --batches 3 --label $tree
    done; done
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import tempfile
import time
from pathlib import Path

import torch

import edison
import edison.tasks  # noqa: F401
from edison import training
from edison.config import resolve
from edison.core.task import make_task


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="locomotion2d")
    ap.add_argument("--batches", type=int, default=3, help="batches to collect (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override (default: workers=1, torch_threads=1)")
    ap.add_argument("--label", default="", help="a name for this version, printed with the rates")
    args = ap.parse_args(argv)
    if args.batches < 1:
        ap.error(f"--batches must be >= 1 (got {args.batches})")
    torch.set_num_threads(1)
    task = make_task(args.task)
    cfg = resolve(task.train_defaults, {"task": args.task, "steps": 10**12, "seed": args.seed},
                  ["workers=1", "torch_threads=1", *args.set])
    with tempfile.TemporaryDirectory() as tmp:
        trainer = training.start(cfg, Path(tmp) / "run", task=task)
        rates, steps = [], []
        try:
            for _ in range(args.batches):
                t0 = time.perf_counter()
                batch = trainer.sample()
                rates.append(batch.env_steps / (time.perf_counter() - t0))
                steps.append(batch.env_steps)
        finally:
            trainer.close()
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=Path(edison.__file__).parent).stdout.strip()
    except OSError:
        commit = ""
    print(json.dumps({"label": args.label, "commit": commit, "task": args.task, "workers": cfg.workers,
                      "env_steps": steps, "env_steps_per_s": [round(r) for r in rates],
                      "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
