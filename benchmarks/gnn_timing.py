"""Costs of the graph policy on one thread: a PPO minibatch step, a rollout ``act()``, and tanh.

- the PPO step: ``evaluate`` + backward + Adam on the control stage, 2048 random robots of 2 to
  13 bodies (about 7 on average); also timed with the neighbours summed over the edge list
  (``index_select`` + ``index_add_``, what batches below ``ADJACENCY_MIN_NODES`` use) instead of
  the sparse adjacency, alternating step by step in this process (medians of 20 pairs);
- ``act()`` on 32 such robots (a rollout's batched policy call);
- ``torch.tanh`` (what the policy uses) against tanh computed as ``2·sigmoid(2x) − 1`` (what it
  used before torch 2.13, when that was faster) on tensors of several sizes, forward and
  forward + backward.

    python benchmarks/gnn_timing.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

from edison.models import gnn
from edison.models.gnn import GraphPolicy

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_gnn import NODE_DIMS, random_actions, random_obs, tensors  # noqa: E402  (random robots)


def best_ms(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times) * 1e3


def policy_costs() -> None:
    rng = np.random.default_rng(13)
    max_nodes = 13
    pol = GraphPolicy(NODE_DIMS, max_nodes, seed=0)
    opt = torch.optim.Adam([{"params": pol.actor_parameters(), "lr": 5e-5},
                            {"params": pol.critic_parameters(), "lr": 3e-4}], eps=1e-5)
    sizes = np.clip(rng.poisson(7, size=2048), 2, max_nodes)
    obs = random_obs(rng, "control", sizes, width=max_nodes, max_nodes=max_nodes)
    t_obs = tensors(obs)
    actions = torch.as_tensor(random_actions(rng, "control", obs))
    ret = torch.as_tensor(rng.normal(size=2048), dtype=torch.float32)

    def step():
        lp, ent, v = pol.evaluate("control", t_obs, actions)
        loss = -(lp * ret).mean() + 0.5 * (v - ret).pow(2).mean() - 0.01 * ent.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    small = random_obs(rng, "control", np.clip(rng.poisson(7, size=32), 2, max_nodes), width=max_nodes,
                       max_nodes=max_nodes)
    gen = torch.Generator().manual_seed(0)
    print(f"PPO step (evaluate + backward + Adam, control stage), 2048 robots / {int(sizes.sum())} bodies: "
          f"{best_ms(step, 3):.1f} ms")
    print(f"act() on 32 robots: {best_ms(lambda: pol.act('control', small, False, gen), 30):.2f} ms")

    def timed(min_nodes: int) -> float:
        gnn.ADJACENCY_MIN_NODES = min_nodes
        t = time.perf_counter()
        step()
        return time.perf_counter() - t

    default = gnn.ADJACENCY_MIN_NODES
    pairs = []
    for i in range(22):
        order = (default, 10**9) if i % 2 else (10**9, default)
        times = dict(zip(order, (timed(order[0]), timed(order[1]))))
        if i >= 2:  # warm-up
            pairs.append((times[default], times[10**9]))
    gnn.ADJACENCY_MIN_NODES = default
    sparse, edges = np.array(pairs).T
    print(f"PPO step, neighbours summed by sparse adjacency {np.median(sparse) * 1e3:.1f} ms, over the edge list "
          f"{np.median(edges) * 1e3:.1f} ms: {np.median(edges / sparse):.2f}x (median of {len(pairs)} pairs)")


def tanh_by_sigmoid(x: torch.Tensor) -> torch.Tensor:
    """tanh as ``2·sigmoid(2x) − 1`` (autograd differentiates the three operations)."""
    return torch.sigmoid(x * 2.0) * 2.0 - 1.0


def tanh_costs() -> None:
    print("tanh (ms, best of 20): torch.tanh against 2·sigmoid(2x) − 1")
    print(f"{'elements':>10} {'tanh fwd':>10} {'sigmoid fwd':>12} {'tanh f+b':>10} {'sigmoid f+b':>12}")
    for n in (4096, 16384, 65536, 262144, 1048576):
        x = torch.randn(n // 64, 64)
        xg = x.clone().requires_grad_(True)

        def fwd_bwd(f):
            return lambda: f(xg).sum().backward()

        with torch.no_grad():
            t_fwd = best_ms(lambda: torch.tanh(x), 20)
            s_fwd = best_ms(lambda: tanh_by_sigmoid(x), 20)
        t_fb = best_ms(fwd_bwd(torch.tanh), 20)
        s_fb = best_ms(fwd_bwd(tanh_by_sigmoid), 20)
        print(f"{n:>10} {t_fwd:>10.3f} {s_fwd:>12.3f} {t_fb:>10.3f} {s_fb:>12.3f}")


if __name__ == "__main__":
    torch.set_num_threads(1)
    policy_costs()
    tanh_costs()
