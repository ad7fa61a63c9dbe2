"""A complete small design problem written only against edison's public API.

**Jumper.** The design is a robot's jump length ``L`` in ``1..max_jump``; the design policy changes
it by -1 / 0 / +1 per design step, starting from ``L = 1``. The robot then walks a line from 0
towards a goal at ``goal``: each control step it either steps 1 cell or jumps ``L`` cells. Landing
exactly on the goal pays +1 and ends the episode; passing it ends the episode with nothing;
every step costs 0.02. The best designs divide the goal into few jumps (with goal 12 and
max_jump 6: L = 6 reaches it in 2 steps), so the design matters and the controller must
adapt to it.

Run it::

    python examples/jumper.py --steps 30000 --out runs/jumper
"""

from __future__ import annotations

import argparse
from typing import Sequence

import numpy as np

from edison import ControlEnv, DesignError, DesignTask, StepResult, register_task
from edison.models.mlp import MLPPolicy, StageSpec


class JumperEnv(ControlEnv):
    def __init__(self, num_envs: int, goal: int, max_jump: int, max_steps: int):
        self.num_envs, self.goal, self.max_jump, self.max_steps = num_envs, goal, max_jump, max_steps
        self.pos = np.zeros(num_envs, dtype=np.int64)
        self.jump = np.ones(num_envs, dtype=np.int64)
        self.t = np.zeros(num_envs, dtype=np.int64)

    def reset(self, slots, designs, seeds):
        slots = np.asarray(slots)
        self.pos[slots] = 0
        self.t[slots] = 0
        self.jump[slots] = [int(d) for d in designs]

    def observe(self, slots):
        slots = np.asarray(slots)
        x = np.zeros((len(slots), self.goal + 1 + self.max_jump + 1), dtype=np.float32)
        x[np.arange(len(slots)), np.minimum(self.pos[slots], self.goal)] = 1.0
        x[np.arange(len(slots)), self.goal + self.jump[slots]] = 1.0
        x[:, -1] = self.t[slots] / self.max_steps
        return {"x": x, "mask": np.ones((len(slots), 1, 2), dtype=bool)}

    def step(self, slots, actions):
        slots = np.asarray(slots)
        a = np.asarray(actions).reshape(len(slots))
        self.pos[slots] += np.where(a == 1, self.jump[slots], 1)
        self.t[slots] += 1
        reached = self.pos[slots] == self.goal
        passed = self.pos[slots] > self.goal
        reward = np.where(reached, 1.0, 0.0) - 0.02
        terminated = reached | passed
        truncated = ~terminated & (self.t[slots] >= self.max_steps)
        return StepResult(reward, terminated, truncated, {"reward_goal": np.where(reached, 1.0, 0.0),
                                                           "reward_step": np.full(len(slots), -0.02)})


class JumperTask(DesignTask):
    name = "jumper"
    train_defaults = {"steps": 30_000, "batch_size": 1024, "minibatch": 256, "epochs": 6,
                      "hidden": [64, 64], "num_envs": 16, "eval_episodes": 2, "top_k": 3}

    def __init__(self, goal: int = 12, max_jump: int = 6, design_steps: int = 5, max_steps: int = 20):
        if goal < 2 or max_jump < 2:
            raise ValueError("goal and max_jump must be >= 2")
        self.goal, self.max_jump, self.design_steps, self.max_steps = goal, max_jump, design_steps, max_steps

    def null_design(self) -> int:
        return 1

    def design_key(self, design: int) -> int:
        return int(design)

    def design_observe(self, designs: Sequence[int], step: int):
        x = np.zeros((len(designs), self.max_jump + self.design_steps), dtype=np.float32)
        x[np.arange(len(designs)), np.asarray(designs) - 1] = 1.0
        x[:, self.max_jump + step] = 1.0
        mask = np.ones((len(designs), 1, 3), dtype=bool)  # 0: no-op, 1: -1, 2: +1
        mask[:, 0, 1] = np.asarray(designs) > 1
        mask[:, 0, 2] = np.asarray(designs) < self.max_jump
        return {"x": x, "mask": mask}

    def design_apply(self, designs, step, actions):
        delta = np.array([0, -1, 1])[np.asarray(actions).reshape(len(designs))]
        return [int(np.clip(d + dd, 1, self.max_jump)) for d, dd in zip(designs, delta)]

    def make_control_env(self, num_envs: int, suite: str = "train") -> JumperEnv:
        return JumperEnv(num_envs, self.goal, self.max_jump, self.max_steps)

    def make_policy(self, hidden, seed):
        design = StageSpec(self.max_jump + self.design_steps, 1, 3)
        control = StageSpec(self.goal + 1 + self.max_jump + 1, 1, 2)
        return MLPPolicy(design, control, hidden, seed)

    def design_to_json(self, design: int):
        return {"jump": int(design)}

    def design_from_json(self, data) -> int:
        if not isinstance(data, dict) or not isinstance(data.get("jump"), int):
            raise DesignError('a jumper design is {"jump": L} with an integer L')
        if not 1 <= data["jump"] <= self.max_jump:
            raise DesignError(f"jump must be in 1..{self.max_jump} (got {data['jump']})")
        return data["jump"]

    def render_design(self, design: int) -> np.ndarray:
        img = np.full((24, 12 * self.max_jump + 4, 3), 255, dtype=np.uint8)
        img[4:20, 2 : 2 + 12 * int(design)] = (40, 110, 200)
        return img

    def describe_design(self, design: int) -> str:
        return f"jump {design}"


register_task("jumper", JumperTask)


def main() -> None:
    from edison.config import resolve
    from edison.training import train

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=30_000)
    ap.add_argument("--method", default="edison")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/jumper")
    ap.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out")
    args = ap.parse_args()
    task = JumperTask()
    cfg = resolve(task.train_defaults, {"task": "jumper", "method": args.method, "seed": args.seed,
                                        "steps": args.steps})
    summary = train(cfg, args.out, task=task, progress=True, overwrite=args.overwrite)
    print(f"eval return {summary['eval_return']:.3f}, best design: {summary['best_design']}")


if __name__ == "__main__":
    main()
