"""Throughput of training on any task: env stepping alone, sampling, and end-to-end training.

In one run on the same task and settings it measures
- raw env-steps/s: the vectorised control env stepped with random valid actions, no policy;
- sampling env-steps/s: `collect` (design + control, batched policy calls, buffer and bandits);
- end-to-end training env-steps/s: sampling + PPO update, iteration by iteration (no evaluation),
and prints the ratios and the share of training time spent sampling vs updating (medians over
iterations).

    python benchmarks/throughput.py --task tetris --iterations 10 [--json out.json]
    python benchmarks/throughput.py --task locomotion2d --iterations 3 --set batch_size=10000
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import edison.tasks  # noqa: F401
from edison.config import resolve
from edison.core.task import make_task
from edison.core.trainer import Trainer


def random_actions(obs: dict, rng: np.random.Generator) -> np.ndarray:
    """Uniform random valid actions: masked categorical (block tasks) or torques in [-1, 1]."""
    if "mask" in obs:
        u = rng.random(obs["mask"][:, 0, :].shape) * obs["mask"][:, 0, :]
        return u.argmax(axis=1)
    return rng.uniform(-1.0, 1.0, size=obs["act_mask"].shape).astype(np.float32)


def raw_env_steps_per_s(task, num_envs: int, steps: int, seed: int = 0) -> float:
    """The environment alone (no policy): the limit sampling can approach."""
    env = task.make_control_env(num_envs, "train")
    rng = np.random.default_rng(seed)
    design = task.null_design()
    slots = np.arange(num_envs)
    env.reset(slots, [design] * num_envs, list(range(num_envs)))
    done_steps, t0 = 0, time.perf_counter()
    next_seed = num_envs
    while done_steps < steps:
        res = env.step(slots, random_actions(env.observe(slots), rng))
        done_steps += num_envs
        ended = slots[res.terminated | res.truncated]
        if ended.size:
            env.reset(ended, [design] * ended.size, list(range(next_seed, next_seed + ended.size)))
            next_seed += ended.size
    return done_steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="tetris")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--raw-steps", type=int, default=50_000, help="env steps for the raw measurement")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    task = make_task(args.task)
    cfg = resolve(task.train_defaults, {"task": args.task, "steps": 10**9}, args.set)
    tr = Trainer(cfg, "/tmp/edison-throughput", task=task)
    raw = raw_env_steps_per_s(task, cfg.num_envs, args.raw_steps)
    sample_rates, train_rates, shares = [], [], []
    for _ in range(args.iterations):
        t0 = time.perf_counter()
        b = tr.sample()
        t1 = time.perf_counter()
        tr.update(b)
        t2 = time.perf_counter()
        sample_rates.append(b.env_steps / (t1 - t0))
        train_rates.append(b.env_steps / (t2 - t0))
        shares.append((t1 - t0) / (t2 - t0))
    out = {
        "task": args.task,
        "num_envs": cfg.num_envs,
        "batch_size": cfg.batch_size,
        "torch_threads": cfg.torch_threads,
        "raw_env_steps_per_s": raw,
        "sampling_env_steps_per_s": float(np.median(sample_rates)),
        "train_env_steps_per_s": float(np.median(train_rates)),
        "sampling_share_of_training": float(np.median(shares)),
    }
    out["sampling_over_raw"] = out["sampling_env_steps_per_s"] / raw
    out["train_over_raw"] = out["train_env_steps_per_s"] / raw
    w = max(len(k) for k in out)
    for k, v in out.items():
        print(f"{k:<{w}}  {v:.4g}" if isinstance(v, float) else f"{k:<{w}}  {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
