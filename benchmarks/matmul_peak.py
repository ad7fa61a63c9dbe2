"""This CPU's float32 matmul rate on the shapes of the robot policies' PPO update.

The update of the reference graph networks is mostly matmuls of these shapes (a minibatch of
2048 robots, ~10k bodies): its arithmetic per env step (``benchmarks/throughput.py`` prints it)
divided by the rate printed here bounds the update's speed from above.

    python benchmarks/matmul_peak.py [--threads 1 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

# (rows, inner, cols): GraphConv layers on every body (both linear maps in one), the
# joint-specialised MLP per slot, the critic's MLP on the roots
SHAPES = [(10_000, 64, 128), (700, 64, 128), (700, 128, 128), (2048, 64, 512), (2048, 512, 256), (4096, 4096, 4096)]


#: The update's shapes (all but the last, a large square reference).
UPDATE_SHAPES = SHAPES[:-1]


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def gflops(m: int, k: int, n: int, reps: int = 20, device: str | torch.device = "cpu") -> float:
    """float32 GFLOP/s of ``[m, k] @ [k, n]`` on ``device`` (median over ``reps``)."""
    device = torch.device(device)
    gen = torch.Generator().manual_seed(0)
    a, b = torch.randn(m, k, generator=gen).to(device), torch.randn(k, n, generator=gen).to(device)
    for _ in range(3):
        a @ b
    _sync(device)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        a @ b
        _sync(device)
        times.append(time.perf_counter() - t0)
    return 2.0 * m * k * n / float(np.median(times)) / 1e9


def update_peak(device: str | torch.device = "cpu", reps: int = 20) -> dict[str, float]:
    """This device's matmul rate on the update's shapes at the current torch thread count:
    ``{"RxKxC": GFLOP/s, ...}`` and ``"peak"``, the best of them (the update's ceiling)."""
    gflops(2048, 512, 256, reps=max(reps, 10), device=device)  # the thread pool's first calls after a change are slow
    rates = {"x".join(map(str, s)): gflops(*s, reps=reps, device=device) for s in UPDATE_SHAPES}
    return {**rates, "peak": max(rates.values())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    rates = {}
    for t in args.threads:
        torch.set_num_threads(t)
        gflops(2048, 512, 256, reps=50)  # the thread pool's first calls after a change are slow
        rates[t] = [gflops(*shape) for shape in SHAPES]
    print("shape (rows x inner x cols)  " + "  ".join(f"{t} thread(s) GFLOP/s" for t in args.threads))
    for i, shape in enumerate(SHAPES):
        print(f"{'x'.join(map(str, shape)):<28} " + "  ".join(f"{rates[t][i]:>20.1f}" for t in args.threads))


if __name__ == "__main__":
    main()
