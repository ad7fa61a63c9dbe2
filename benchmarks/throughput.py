"""Throughput of training on any task: env stepping alone, sampling, and end-to-end training.

In one run on the same task and settings it measures
- raw env-steps/s: the vectorised control env stepped with random valid actions, no policy (with
  ``workers`` W > 1, W processes at once, their rates summed; one process is printed too);
- sampling env-steps/s: `collect` (design + control, batched policy calls, buffer and bandits);
- end-to-end training env-steps/s: sampling + PPO update, iteration by iteration (no evaluation),
and prints the ratios and the share of training time spent sampling vs updating (medians over
iterations).

    python benchmarks/throughput.py --task tetris --iterations 10 [--json out.json]
    python benchmarks/throughput.py --task locomotion2d --iterations 3 --set batch_size=10000

It also counts the PPO update's floating-point operations per env step (matmuls, with torch's
FlopCounterMode) and the GFLOP/s the update reached on the learner device (``learner_device``), and
measures that device's matmul peak on the update's shapes in the same run
(``benchmarks/matmul_peak.py``): ``update_over_peak`` is the update's rate over the peak,
``limit_env_steps_per_s`` = 1 / (1/raw + FLOPs per env step / peak) is what training could reach
if sampling ran at the raw env rate and the update at the matmul peak, one after the other, and
``train_over_limit`` is how close the measured end-to-end rate comes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np
import torch

import edison.tasks  # noqa: F401
from edison.config import resolve
from edison.core.task import make_task
from edison.core.checkpoint import list_checkpoints, load_checkpoint
from edison import training
from edison.core.trainer import Trainer

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from matmul_peak import update_peak  # noqa: E402


def _matmul_flops(*args, out_val=None, **kwargs) -> int:
    """FLOPs of ``mm(a, b)`` or ``addmm(x, a, b)``, a sparse ``a`` (the graph layers' adjacency)
    counted by its stored entries, ``2·nnz·n``; torch's own formula would count it as dense."""
    a, b = args[-2:]
    if a.layout != torch.strided:
        return 2 * a._nnz() * b.shape[1]
    return 2 * a.shape[0] * a.shape[1] * b.shape[1]


_matmul_flops._get_raw = True  # FlopCounterMode passes the tensors, not their shapes


def update_flops(tr: Trainer, batch) -> int:
    """The matmul FLOPs of one PPO update of ``batch`` (``tr.update``, run once here), counted by
    torch's FlopCounterMode, sparse matmuls by their entries. Counted on whole minibatches: the
    counter sees only this thread's operations, and a CPU update with several torch threads
    computes parts of each minibatch in other threads (the same arithmetic)."""
    from torch.utils.flop_counter import FlopCounterMode

    aten = torch.ops.aten
    settings, tr.settings = tr.settings, dataclasses.replace(tr.settings, shards=1)
    try:
        with FlopCounterMode(display=False, custom_mapping={aten.mm: _matmul_flops, aten.addmm: _matmul_flops}) as c:
            tr.update(batch)
    finally:
        tr.settings = settings
    return c.get_total_flops()


def random_actions(obs: dict, rng: np.random.Generator) -> np.ndarray:
    """Uniform random valid actions: masked categorical (block tasks) or torques in [-1, 1]."""
    if "mask" in obs:
        u = rng.random(obs["mask"][:, 0, :].shape) * obs["mask"][:, 0, :]
        return u.argmax(axis=1)
    return rng.uniform(-1.0, 1.0, size=obs["act_mask"].shape).astype(np.float32)


def raw_env_steps_per_s(task, num_envs: int, steps: int, designs: list, seed: int = 0) -> float:
    """The environment alone (no policy) on ``designs`` (used in turn): the limit sampling can
    approach."""
    env = task.make_control_env(num_envs, "train")
    rng = np.random.default_rng(seed)
    slots = np.arange(num_envs)
    turn = iter(range(10**12))
    pick = lambda k: [designs[next(turn) % len(designs)] for _ in range(k)]  # noqa: E731
    env.reset(slots, pick(num_envs), list(range(num_envs)))
    done_steps, t0 = 0, time.perf_counter()
    next_seed = num_envs
    while done_steps < steps:
        res = env.step(slots, random_actions(env.observe(slots), rng))
        done_steps += num_envs
        ended = slots[res.terminated | res.truncated]
        if ended.size:
            env.reset(ended, pick(ended.size), list(range(next_seed, next_seed + ended.size)))
            next_seed += ended.size
    return done_steps / (time.perf_counter() - t0)


def _raw_in_process(args) -> float:
    """One process of the parallel raw measurement (designs travel as JSON)."""
    task_name, task_args, num_envs, steps, designs_json, seed = args
    import torch

    torch.set_num_threads(1)  # like a rollout worker
    task = make_task(task_name, **task_args)
    designs = [task.design_from_json(d) for d in designs_json]
    return raw_env_steps_per_s(task, num_envs, steps, designs, seed)


def raw_parallel(task_name: str, task_args: dict, task, processes: int, num_envs: int, steps: int,
                 designs: list) -> float:
    """The raw limit of ``processes`` cores: that many processes step their own envs at once
    (what ``workers`` rollout processes could reach without a policy); the sum of their rates."""
    import multiprocessing as mp

    designs_json = [task.design_to_json(d) for d in designs]
    jobs = [(task_name, task_args, num_envs, steps, designs_json, seed) for seed in range(processes)]
    with mp.get_context("spawn").Pool(processes) as pool:
        return float(sum(pool.map(_raw_in_process, jobs)))


def timed_iterations(tr: Trainer, iterations: int):
    """``iterations`` of sample + PPO update (no evaluation): per iteration the sampling and the
    training env-steps/s and the share of the time spent sampling; and the last batch."""
    sample_rates, train_rates, shares = [], [], []
    b = None
    for _ in range(iterations):
        tr.iteration += 1
        t0 = time.perf_counter()
        b = tr.sample()
        t1 = time.perf_counter()
        tr.update(b)
        t2 = time.perf_counter()
        sample_rates.append(b.env_steps / (t1 - t0))
        train_rates.append(b.env_steps / (t2 - t0))
        shares.append((t1 - t0) / (t2 - t0))
    return sample_rates, train_rates, shares, b


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="tetris")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--raw-steps", type=int, default=50_000, help="env steps for the raw measurement")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None)
    ap.add_argument("--update-repeats", type=int, default=1, help="timed updates of the last batch (median)")
    ap.add_argument("--from-run", default=None, metavar="DIR",
                    help="start from a run's newest checkpoint (its policy, buffer and bandits; the task "
                         "and settings are the run's, then --set): trained robots live longer and grow")
    args = ap.parse_args()
    start = None
    if args.from_run:
        start = load_checkpoint(list_checkpoints(args.from_run)[-1])
        base = training.read_config(args.from_run).to_json()
        base.pop("workers", None)  # the measurement's own, like batch_size and num_envs
        args.task = base["task"]
        task = make_task(args.task, **base["task_args"])
        cfg = resolve({}, {**base, "steps": 10**9}, args.set)
    else:
        task = make_task(args.task)
        cfg = resolve(task.train_defaults, {"task": args.task, "steps": 10**9}, args.set)
        if cfg.task_args:  # --set task.KEY=VALUE: measure the task the config names
            task = make_task(args.task, **cfg.task_args)
    tr = training.start(cfg, "/tmp/edison-throughput", task=task)
    cfg = tr.cfg  # "auto" sizes resolved for this machine
    if start is not None:
        tr.learner.load(start["policy"], start["optimizer"])
        tr.buffer.load_state_dict(start["buffer"], task.design_from_json)
        tr.bandits.load_state_dict(start["bandits"])
        tr.iteration = int(start["iteration"])
    warm = tr.sample()  # starts the workers; its designs are the raw measurement's
    designs = [t.design for t in warm.trajectories]
    raw = raw_env_steps_per_s(task, cfg.num_envs, args.raw_steps, designs)
    # With several workers, sampling is compared with as many raw processes stepping at once.
    raw_w = raw if cfg.workers == 1 else raw_parallel(cfg.task, cfg.task_args, task, cfg.workers, cfg.num_envs,
                                                      args.raw_steps, designs)
    sample_rates, train_rates, shares, b = timed_iterations(tr, args.iterations)
    tr.close()
    out = {
        "task": args.task,
        "from_run": args.from_run,
        "workers": cfg.workers,
        "mean_episode_steps": float(np.mean([t.length for t in warm.trajectories])),
        "num_envs": cfg.num_envs,
        "batch_size": cfg.batch_size,
        "torch_threads": cfg.torch_threads,
        "learner_device": str(tr.learner.device) + (f" ({torch.cuda.get_device_name(tr.learner.device)})"
                                                    if tr.learner.device.type == "cuda" else ""),
        "raw_env_steps_per_s": raw_w,
        "raw_env_steps_per_s_one_process": raw,
        "sampling_env_steps_per_s": float(np.median(sample_rates)),
        "train_env_steps_per_s": float(np.median(train_rates)),
        "sampling_share_of_training": float(np.median(shares)),
    }
    out["sampling_over_raw"] = out["sampling_env_steps_per_s"] / raw_w
    out["train_over_raw"] = out["train_env_steps_per_s"] / raw_w
    # How much arithmetic the PPO update is (matmul FLOPs per env step of the batch), and the
    # rate the update achieved.
    flops = update_flops(tr, b)
    times = []
    for _ in range(args.update_repeats):  # the update alone, on the learner device
        if tr.learner.device.type == "cuda":
            torch.cuda.synchronize(tr.learner.device)
        t0 = time.perf_counter()
        tr.update(b)  # ends with the weights shipped back to the CPU policy
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times))
    out["update_gflop_per_env_step"] = flops / b.env_steps / 1e9
    out["update_gflop_per_s"] = flops / dt / 1e9
    out["update_env_steps_per_s"] = b.env_steps / dt
    # The learner device's matmul peak on the update's shapes, measured now (same load, same threads).
    peak = update_peak(tr.learner.device)
    out["matmul_peak_gflop_per_s"] = peak["peak"]
    out["update_over_peak"] = out["update_gflop_per_s"] / peak["peak"]
    out["limit_env_steps_per_s"] = 1.0 / (1.0 / raw_w + flops / b.env_steps / (peak["peak"] * 1e9))
    out["train_over_limit"] = out["train_env_steps_per_s"] / out["limit_env_steps_per_s"]
    w = max(len(k) for k in out)
    for k, v in out.items():
        print(f"{k:<{w}}  {v:.4g}" if isinstance(v, float) else f"{k:<{w}}  {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
