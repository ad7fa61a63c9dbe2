"""PPO over whole design+control trajectories: GAE, the clipped loss, and the update step.

A batch is a flat sequence of transitions, trajectory after trajectory, each trajectory being
its design steps (reward 0) followed by its control steps. GAE runs back through both stages:
the last design step bootstraps from the value of the first control state, so the control
return is the design policy's learning signal.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple

import numpy as np
import torch


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    ends: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation on a flat sequence of transitions (pure).

    ``next_values[t]`` is V(s_{t+1}): the value of the next transition's state inside a
    trajectory, the value of the final observation where the episode was truncated, anything
    where it terminated (it is ignored there). ``terminated[t]`` stops bootstrapping;
    ``ends[t]`` (terminated or truncated) stops the advantage recursion. Returns
    ``(advantages, returns)`` with ``returns = advantages + values``.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    not_term = 1.0 - np.asarray(terminated, dtype=np.float64)
    not_end = 1.0 - np.asarray(ends, dtype=np.float64)
    deltas = rewards + gamma * not_term * np.asarray(next_values, dtype=np.float64) - values
    adv = np.zeros_like(deltas)
    last = 0.0
    for t in range(len(deltas) - 1, -1, -1):
        last = deltas[t] + gamma * lam * not_end[t] * last
        adv[t] = last
    return adv, adv + values


class LossStats(NamedTuple):
    policy_loss: torch.Tensor
    value_loss: torch.Tensor
    entropy: torch.Tensor
    approx_kl: torch.Tensor
    clip_frac: torch.Tensor


def ppo_loss(
    logp: torch.Tensor,
    old_logp: torch.Tensor,
    adv: torch.Tensor,
    value: torch.Tensor,
    returns: torch.Tensor,
    entropy: torch.Tensor,
    clip: float,
    vf_coef: float,
    ent_coef: float,
) -> tuple[torch.Tensor, LossStats]:
    """The clipped surrogate + value loss − entropy bonus (pure function of tensors)."""
    log_ratio = logp - old_logp
    ratio = log_ratio.exp()
    surrogate = torch.min(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv)
    policy_loss = -surrogate.mean()
    value_loss = 0.5 * (value - returns).pow(2).mean()
    ent = entropy.mean()
    loss = policy_loss + vf_coef * value_loss - ent_coef * ent
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()  # the low-variance k3 estimator
        clip_frac = ((ratio - 1.0).abs() > clip).float().mean()
    return loss, LossStats(policy_loss.detach(), value_loss.detach(), ent.detach(), approx_kl, clip_frac)


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    var = np.var(target)
    return float("nan") if var < 1e-12 else float(1.0 - np.var(target - pred) / var)


@dataclass
class PPOSettings:
    epochs: int
    minibatch: int
    clip: float
    vf_coef: float
    ent_coef: float
    max_grad_norm: float
    target_kl: float | None = None
    clip_critic_grad: bool = True  # clip the critics' gradient norm too (else only the actors')
    by_stage: bool = False  # each epoch's shuffled samples re-sorted by stage
    drop_partial: bool = False  # an epoch's short last minibatch skipped (unless it is the only one)
    #: Threads that compute a minibatch's gradient at once, each on an equal part of it with one
    #: torch thread (the parts' gradients are then summed in part order): a policy whose
    #: ``evaluate`` is thread-safe (``parallel_evaluate``) and a CPU learner only. Minibatches
    #: whose parts would hold fewer than ``shard_min`` samples run whole.
    shards: int = 1
    shard_min: int = 256


def minibatch_indices(n: int, stage_of: np.ndarray, size: int, rng: np.random.Generator, by_stage: bool = False,
                      drop_partial: bool = False) -> list[np.ndarray]:
    """One epoch's minibatches: a random permutation of ``range(n)`` cut into runs of ``size``.

    With ``by_stage`` the permutation is first re-sorted by ``stage_of`` (stable, so each stage's
    samples stay in shuffled order), which puts a stage's samples together (Transform2Act's
    ``batch_design``: a minibatch then holds one or two stages, not a mix of all). With
    ``drop_partial`` only ``n // size`` full minibatches are taken, the remainder skipped this epoch,
    except when ``n < size``: then the whole batch is the one minibatch (as the reference, which
    updates on the full batch when its minibatch is not smaller than the batch).
    """
    perm = rng.permutation(n)
    if by_stage:
        perm = perm[np.argsort(np.asarray(stage_of)[perm], kind="stable")]
    stop = n - n % size if drop_partial and n >= size else n
    return [perm[start : start + size] for start in range(0, stop, size)]


class StageBatch(NamedTuple):
    """Everything PPO needs of one stage, as torch tensors indexed by the stage's own ids."""

    obs: dict[str, torch.Tensor]
    actions: torch.Tensor


@dataclass
class PPOBatch:
    """The samples of one update: per stage its observations and actions (torch tensors on the
    update's device, indexed by the stage's own rows), and per transition, in one flat sequence,
    numpy arrays of what PPO needs of it."""

    stages: dict[str, StageBatch]
    stage_of: np.ndarray  # int [n]: the transition's stage, an index into list(stages)
    index_in_stage: np.ndarray  # int [n]: its row in that stage's tensors
    old_logp: np.ndarray  # [n]: the log-probability its action was sampled with
    advantages: np.ndarray  # [n]
    returns: np.ndarray  # [n]: the critic's target
    values: np.ndarray  # [n]: the critic's value when the transition was collected

    def __len__(self) -> int:
        return len(self.old_logp)


def _take(obs: Mapping[str, torch.Tensor], idx: torch.Tensor) -> dict[str, torch.Tensor]:
    return {k: v.index_select(0, idx) for k, v in obs.items()}


@contextmanager
def _torch_threads(n: int):
    """Run the block with ``n`` torch threads in the calling thread, then restore its count."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _sharded_gradient(loss_of, parts: list[np.ndarray], params: list[torch.Tensor],
                      pool: ThreadPoolExecutor) -> LossStats:
    """Set ``params``' gradients to the minibatch's (the union of ``parts``), its parts computed
    at once in ``pool``'s threads, one torch thread each, and return the minibatch's statistics.

    Every term of the PPO loss is a mean over the minibatch, so the whole loss is the sum of the
    parts' losses weighted by their shares of the samples. Each part's gradient comes from its
    own backward pass (``autograd.grad``, which accumulates nothing), and they are summed in part
    order: the result does not depend on which thread finishes first."""
    n = sum(len(p) for p in parts)

    def part(mb: np.ndarray):
        # In a thread of its own, OpenMP (hence MKL's matmuls) keeps the process's initial team
        # size whatever the calling thread set: without this, each part's matmuls ran on as many
        # OpenMP threads as cores, parts x cores threads competing for the cores.
        torch.set_num_threads(1)
        loss, stats = loss_of(mb)
        w = len(mb) / n
        grads = torch.autograd.grad(loss * w, params, allow_unused=True)
        return grads, [v * w for v in stats]

    results = list(pool.map(part, parts))
    for i, p in enumerate(params):
        grad = None
        for g, _ in results:
            if g[i] is not None:
                grad = g[i] if grad is None else grad + g[i]
        p.grad = grad
    return LossStats(*(sum(v) for v in zip(*(st for _, st in results))))


def ppo_update(policy: Any, optimizer: torch.optim.Optimizer, batch: PPOBatch, settings: PPOSettings,
               rng: np.random.Generator) -> dict[str, float]:
    """Epochs of minibatch PPO over a flat batch whose transitions come from several stages.

    Advantages are normalised over the whole batch. Returns averaged statistics (approx-KL, clip
    fraction, entropy, losses, explained variance, gradient norm).

    The update runs on the device of the stages' tensors (the policy's): the per-transition
    arrays and the minibatches' indices go there too; the bookkeeping stays in numpy.
    """
    stages, stage_of, index_in_stage = batch.stages, batch.stage_of, batch.index_in_stage
    advantages, returns = batch.advantages, batch.returns
    names = list(stages)
    n = len(batch)
    dev = next(iter(stages.values())).actions.device if stages else torch.device("cpu")
    adv_n = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    t_old_logp = torch.as_tensor(batch.old_logp, dtype=torch.float32).to(dev)
    t_adv = torch.as_tensor(adv_n, dtype=torch.float32).to(dev)
    t_ret = torch.as_tensor(returns, dtype=torch.float32).to(dev)
    groups = [list(g["params"]) for g in optimizer.param_groups]
    params = [p for g in groups for p in g if p.requires_grad]

    def loss_of(mb: np.ndarray) -> tuple[torch.Tensor, LossStats]:
        """The PPO loss of the samples ``mb`` (every stage they hold, evaluated stage by stage)."""
        parts_logp, parts_ent, parts_v, parts_ids = [], [], [], []
        for s, name in enumerate(names):
            sel = mb[stage_of[mb] == s]
            if sel.size == 0:
                continue
            rows = torch.as_tensor(index_in_stage[sel]).to(dev)
            st = stages[name]
            lp, ent, v = policy.evaluate(name, _take(st.obs, rows), st.actions.index_select(0, rows))
            parts_logp.append(lp)
            parts_ent.append(ent)
            parts_v.append(v)
            parts_ids.append(sel)
        ids = torch.as_tensor(np.concatenate(parts_ids)).to(dev)
        return ppo_loss(
            torch.cat(parts_logp), t_old_logp.index_select(0, ids), t_adv.index_select(0, ids), torch.cat(parts_v),
            t_ret.index_select(0, ids),
            torch.cat(parts_ent), settings.clip, settings.vf_coef, settings.ent_coef,
        )

    shards = settings.shards if dev.type == "cpu" and getattr(policy, "parallel_evaluate", False) else 1
    threads = torch.get_num_threads()
    sums: dict[str, float] = {}
    count = 0
    stop = False
    # Sharded, the whole update runs on one torch thread here, its gradient clipping and Adam
    # steps too (small): an OpenMP team started by this thread between minibatches would spin
    # on a core, waiting for work, while the parts compute (on locomotion2d, 7 % of the update).
    # A minibatch too small to shard runs whole on every torch thread.
    with (ThreadPoolExecutor(shards) if shards > 1 else nullcontext()) as pool, \
            _torch_threads(1 if pool is not None else threads):
        for _ in range(settings.epochs):
            for mb in minibatch_indices(n, stage_of, settings.minibatch, rng, settings.by_stage, settings.drop_partial):
                optimizer.zero_grad(set_to_none=True)
                if pool is not None and len(mb) >= shards * settings.shard_min:
                    stats = _sharded_gradient(loss_of, np.array_split(mb, shards), params, pool)
                else:
                    with _torch_threads(threads):
                        loss, stats = loss_of(mb)
                        loss.backward()
                # Actors and critics share no weights; each parameter group (actors, critics) is
                # clipped on its own so large value gradients never shrink the policy's step.
                grad_norm = torch.nn.utils.clip_grad_norm_(groups[0], settings.max_grad_norm)
                if settings.clip_critic_grad:
                    for g in groups[1:]:
                        torch.nn.utils.clip_grad_norm_(g, settings.max_grad_norm)
                optimizer.step()
                for k, v in stats._asdict().items():
                    sums[k] = sums.get(k, 0.0) + float(v)
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(grad_norm)
                count += 1
                if settings.target_kl is not None and float(stats.approx_kl) > settings.target_kl:
                    stop = True
                    break
            if stop:
                break
    out = {k: v / max(count, 1) for k, v in sums.items()}
    out["explained_variance"] = explained_variance(batch.values, returns)
    out["minibatches"] = float(count)
    return out
