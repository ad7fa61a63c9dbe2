"""Collecting whole design+control trajectories over a vectorised control environment.

Each env slot runs trajectories one after another. A trajectory starts when the scheduler picks
an arm and a starting design; the ``design_steps`` design steps of all slots starting at the same
moment run as one batched policy call per step; then the control episode runs, one batched policy
call per tick for all active slots. When the episode ends, ``(design, G)`` goes to the buffer and
the bandits. New trajectories start until ``batch_size`` steps (design steps included) have been
collected; running ones are always finished, so a batch holds whole trajectories only and no
environment state survives an iteration (which keeps checkpoints small and resumes exact).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from edison.core.meta import SCRATCH, DesignScheduler
from edison.core.task import ControlEnv, DesignTask, Obs, Policy, task_stages


#: ``StepResult.info`` flags that are counted per batch (and so appear in the metrics): a design
#: that did not build, a simulation that went unstable.
FAILURE_KEYS = ("design_failed", "unstable")


#: Observations per critic call when the values of a whole batch are computed.
VALUE_CHUNK = 4096


def batched_values(policy: Policy, stage: str, obs: Obs) -> np.ndarray:
    """``policy.value`` of a stage's observations (batch-first arrays), ``VALUE_CHUNK`` at a time."""
    n = len(next(iter(obs.values()))) if obs else 0
    parts = [policy.value(stage, {k: v[i : i + VALUE_CHUNK] for k, v in obs.items()})
             for i in range(0, n, VALUE_CHUNK)]
    return np.concatenate(parts).astype(np.float64) if parts else np.zeros(0)


def cat_obs(chunks: list[Obs]) -> Obs:
    """Concatenate batched observation dicts along the batch dimension."""
    if not chunks:
        return {}
    return {k: np.concatenate([c[k] for c in chunks], axis=0) for k in chunks[0]}


class _StageStore:
    def __init__(self) -> None:
        self.obs: list[Obs] = []
        self.actions: list[np.ndarray] = []
        self.size = 0

    def add(self, obs: Obs, actions: np.ndarray) -> np.ndarray:
        n = len(actions)
        self.obs.append(obs)
        self.actions.append(np.asarray(actions))
        ids = np.arange(self.size, self.size + n)
        self.size += n
        return ids


@dataclass
class TrajectoryInfo:
    arm: int
    start_key: Any
    design: Any
    key: Any  # canonical key of the finished design
    ret: float
    length: int  # steps including design steps
    outcome: str  # what the buffer did with the design


class RolloutBatch(NamedTuple):
    """A batch of whole trajectories, flattened trajectory after trajectory."""

    stages: tuple[str, ...]  # policy stages in trajectory order (design stages, then "control")
    stage_obs: dict[str, Obs]
    stage_actions: dict[str, np.ndarray]
    stage_of: np.ndarray  # int [n]: index into ``stages``
    index_in_stage: np.ndarray  # int [n]
    rewards: np.ndarray
    values: np.ndarray
    next_values: np.ndarray
    terminated: np.ndarray
    ends: np.ndarray
    logp: np.ndarray
    trajectories: list[TrajectoryInfo]
    env_steps: int
    failures: dict[str, int] = {}  # steps whose info flagged each of FAILURE_KEYS


@dataclass
class _Running:
    arm: int
    start_key: Any
    design: Any = None
    ids: list[int] = field(default_factory=list)
    ret: float = 0.0
    outcome: str = ""


def collect(
    task: DesignTask,
    env: ControlEnv,
    policy: Policy,
    scheduler: DesignScheduler,
    batch_size: int,
    rng: np.random.Generator,
    torch_gen: Any,
    restart_min: int = 1,
) -> RolloutBatch:
    """Run trajectories until at least ``batch_size`` steps are collected; finish all of them.

    A slot whose episode ended waits until ``restart_min`` slots are free (or none is running)
    before new trajectories start in them, so their design steps run as batched policy calls."""
    # A fixed design (control-only training) has no design stage: control steps only.
    n_design = task.design_steps if scheduler.designs else 0
    stages = task_stages(task) if n_design else ("control",)
    control = len(stages) - 1
    design_stage = [stages.index(task.design_stage(t)) for t in range(n_design)]
    stores = {s: _StageStore() for s in stages}
    # Per transition (global id in creation order): stage, row in stage, and scalars.
    g_stage: list[int] = []
    g_row: list[int] = []
    g_reward: list[float] = []
    g_logp: list[float] = []
    g_term: list[bool] = []
    g_end: list[bool] = []
    # Final observations of time-limited episodes (their values bootstrap the returns).
    boot_ids: list[np.ndarray] = []
    boot_obs: list[Obs] = []

    def add(stage: int, obs: Obs, actions, logp, rewards=None, term=None, end=None) -> np.ndarray:
        rows = stores[stages[stage]].add(obs, actions)
        start = len(g_stage)
        n = len(rows)
        g_stage.extend([stage] * n)
        g_row.extend(rows.tolist())
        g_logp.extend(np.asarray(logp, dtype=np.float64).tolist())
        g_reward.extend([0.0] * n if rewards is None else np.asarray(rewards, dtype=np.float64).tolist())
        g_term.extend([False] * n if term is None else np.asarray(term, dtype=bool).tolist())
        g_end.extend([False] * n if end is None else np.asarray(end, dtype=bool).tolist())
        return np.arange(start, start + n)

    running: list[_Running | None] = [None] * env.num_envs
    failures = {k: 0 for k in FAILURE_KEYS}
    finished: list[tuple[_Running, int]] = []
    steps = 0

    def start(slots: np.ndarray) -> None:
        nonlocal steps
        if slots.size == 0:
            return
        designs = []
        for s in slots:
            arm, d0 = scheduler.choose(rng)
            running[s] = _Running(arm, task.design_key(d0))
            designs.append(d0)
        for t in range(n_design):
            obs = task.design_observe(designs, t)
            actions, logp = policy.act(stages[design_stage[t]], obs, False, torch_gen)
            ids = add(design_stage[t], obs, actions, logp)
            for j, s in enumerate(slots):
                running[s].ids.append(int(ids[j]))
            designs = task.design_apply(designs, t, actions)
        for j, s in enumerate(slots):
            running[s].design = designs[j]
        seeds = rng.integers(0, 2**31 - 1, size=len(slots))
        env.reset(slots, designs, [int(x) for x in seeds])
        steps += n_design * len(slots)

    start(np.arange(env.num_envs))
    active = np.ones(env.num_envs, dtype=bool)  # slots with a running control episode
    waiting: list[int] = []  # free slots waiting for a new trajectory
    while active.any():
        slots = np.flatnonzero(active)
        obs = env.observe(slots)
        actions, logp = policy.act("control", obs, False, torch_gen)
        res = env.step(slots, actions)
        for k in FAILURE_KEYS:
            if k in res.info:
                failures[k] += int(np.count_nonzero(res.info[k]))
        done = res.terminated | res.truncated
        ids = add(control, obs, actions, logp, res.reward, res.terminated, done)
        steps += len(slots)
        for j, s in enumerate(slots):
            running[s].ids.append(int(ids[j]))
            running[s].ret += float(res.reward[j])
        cut = res.truncated & ~res.terminated
        if cut.any():  # time limit: bootstrap from the value of the final observation
            boot_ids.append(ids[cut])
            boot_obs.append(env.observe(slots[cut]))
        ended = slots[done]
        for s in ended:
            r = running[s]
            r.outcome = scheduler.record(r.arm, r.design, r.ret)
            finished.append((r, len(r.ids)))
            running[s] = None
        active[ended] = False
        waiting.extend(int(s) for s in ended)
        if steps >= batch_size:
            waiting.clear()  # the batch is full: no new trajectories, the running ones finish
        elif waiting and (len(waiting) >= restart_min or not active.any()):
            # Free slots start together, so their design steps share batched policy calls.
            new = np.asarray(waiting)
            waiting.clear()
            start(new)
            active[new] = True

    # The critic is not needed to act: it runs once here over every observation of the batch, in
    # large batched calls, instead of once per step.
    stage_obs = {s: cat_obs(stores[s].obs) for s in stages}
    all_stage = np.asarray(g_stage, dtype=np.int64)
    all_row = np.asarray(g_row, dtype=np.int64)
    all_values = np.zeros(len(all_stage))
    for k, s in enumerate(stages):
        sel = all_stage == k
        all_values[sel] = batched_values(policy, s, stage_obs[s])[all_row[sel]]
    all_boot = np.zeros(len(all_stage))
    if boot_ids:
        all_boot[np.concatenate(boot_ids)] = batched_values(policy, "control", cat_obs(boot_obs))

    order = np.fromiter((i for r, _ in finished for i in r.ids), dtype=np.int64)
    stage_arr = all_stage[order]
    values = all_values[order]
    ends = np.asarray(g_end, dtype=bool)[order]
    terminated = np.asarray(g_term, dtype=bool)[order]
    next_values = np.zeros_like(values)
    next_values[:-1] = values[1:]  # inside a trajectory the next transition is the next state
    next_values = np.where(ends, all_boot[order], next_values)
    trajectories = [
        TrajectoryInfo(r.arm, r.start_key, r.design, task.design_key(r.design), r.ret, n, r.outcome)
        for r, n in finished
    ]
    return RolloutBatch(
        stages=stages,
        stage_obs=stage_obs,
        stage_actions={s: np.concatenate(stores[s].actions) if stores[s].actions else np.zeros(0) for s in stages},
        stage_of=stage_arr,
        index_in_stage=all_row[order],
        rewards=np.asarray(g_reward)[order],
        values=values,
        next_values=next_values,
        terminated=terminated,
        ends=ends,
        logp=np.asarray(g_logp)[order],
        trajectories=trajectories,
        env_steps=steps,
        failures=failures,
    )


def batch_stats(batch: RolloutBatch) -> dict[str, float]:
    rets = np.array([t.ret for t in batch.trajectories])
    scratch = np.array([t.arm == SCRATCH for t in batch.trajectories])
    return {
        "train_return": float(rets.mean()),
        "train_return_max": float(rets.max()),
        "trajectories": float(len(rets)),
        "frac_scratch": float(scratch.mean()),
        "unique_designs": float(len({t.key for t in batch.trajectories})),
        # 1: every trajectory of the batch had a different design; 1/n: all had the same one
        "distinct_share": float(len({t.key for t in batch.trajectories}) / max(len(rets), 1)),
        "failed_designs": float(batch.failures.get("design_failed", 0)),
        "unstable_episodes": float(batch.failures.get("unstable", 0)),
    }


def run_episodes(
    task: DesignTask,
    env: ControlEnv,
    policy: Policy,
    designs: list[Any],
    seeds: list[int],
    torch_gen: Any = None,
    with_lengths: bool = False,
    deterministic: bool = True,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Control of ``designs[i]`` with seed ``seeds[i]``, with mode actions (``deterministic``) or
    actions sampled from ``torch_gen``; returns the undiscounted returns (and, ``with_lengths``,
    each episode's control steps). Runs in waves of ``env.num_envs`` slots."""
    returns = np.zeros(len(designs))
    lengths = np.zeros(len(designs), dtype=np.int64)
    for lo in range(0, len(designs), env.num_envs):
        hi = min(lo + env.num_envs, len(designs))
        slots = np.arange(hi - lo)
        env.reset(slots, designs[lo:hi], seeds[lo:hi])
        active = np.ones(hi - lo, dtype=bool)
        while active.any():
            s = np.flatnonzero(active)
            actions, _ = policy.act("control", env.observe(s), deterministic, torch_gen)
            res = env.step(s, actions)
            returns[lo + s] += res.reward
            lengths[lo + s] += 1
            active[s[res.terminated | res.truncated]] = False
    return (returns, lengths) if with_lengths else returns


def design_deterministic(task: DesignTask, policy: Policy, starts: list[Any]) -> list[Any]:
    """Run the design stage with mode actions from each starting design."""
    designs = list(starts)
    for t in range(task.design_steps):
        actions, _ = policy.act(task.design_stage(t), task.design_observe(designs, t), True, None)
        designs = task.design_apply(designs, t, actions)
    return designs
