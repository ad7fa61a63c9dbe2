"""Env steps per second of each robot task's control env alone: 16 slots of the seed design,
random actions, no policy (episodes that end are reset).

    python benchmarks/robot_env_steps.py [--seconds 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from edison.tasks.robots import body as rb
from edison.tasks.robots.env import RobotEnv

NAMES = ["swimmer", "locomotion2d", "locomotion3d", "gapcrosser"]
SLOTS = 16


def steps_per_second(name: str, seconds: float) -> float:
    env = RobotEnv(name, SLOTS)
    seed = rb.seed_robot(name)
    slots = np.arange(SLOTS)
    env.reset(slots, [seed] * SLOTS, list(range(SLOTS)))
    rng = np.random.default_rng(0)

    def actions():
        return rng.uniform(-1.5, 1.5, (SLOTS, env.max_nodes)).astype(np.float32)  # beyond [-1, 1]: the env clips

    a = actions()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        r = env.step(slots, a)
        n += SLOTS
        done = np.flatnonzero(r.terminated | r.truncated)
        if done.size:
            env.reset(done, [seed] * done.size, [int(x) for x in done])
        a = actions()
    return n / (time.perf_counter() - t0)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="stepping time per task")
    args = ap.parse_args()
    for name in NAMES:
        print(f"{name}: {steps_per_second(name, args.seconds):,.0f} env-steps/s ({SLOTS} slots, seed design)")
