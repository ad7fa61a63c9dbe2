"""MLP policies for tasks whose observations are flat feature vectors (the block tasks).

Observation contract (per stage): ``obs["x"]`` float32 ``[B, D]`` and ``obs["mask"]`` bool
``[B, F, C]`` — ``F`` independent categorical action factors of ``C`` choices each, ``True`` where a
choice is allowed. Actions are int64 ``[B, F]``; the log-probability of an action is the sum over
its factors. Each stage has its own actor and its own critic, all 3-layer MLPs (two hidden
layers and an output layer), so the critic "reads the stage" by construction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import nn

STAGES = ("design", "control")


@dataclass(frozen=True)
class StageSpec:
    """Sizes of one stage: observation width, action factors and choices per factor."""

    obs_dim: int
    factors: int
    choices: int


def mlp(sizes: Sequence[int], out_gain: float) -> nn.Sequential:
    """Tanh MLP with orthogonal initialisation; the last layer is scaled by ``out_gain``."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(lin.weight, gain=out_gain if last else float(np.sqrt(2)))
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Logits with forbidden choices pushed to a large negative number (not -inf: stays finite)."""
    return torch.where(mask, logits, torch.full_like(logits, -1e9))


class MLPPolicy(nn.Module):
    """Design actor + control actor + one critic per stage."""

    def __init__(self, design: StageSpec, control: StageSpec, hidden: Sequence[int] = (256, 256), seed: int = 0):
        super().__init__()
        self.specs = {"design": design, "control": control}
        gen_state = torch.random.get_rng_state()
        torch.manual_seed(seed)  # initialisation from the run's seed, global state restored below
        try:
            self.actors = nn.ModuleDict(
                {s: mlp([sp.obs_dim, *hidden, sp.factors * sp.choices], 0.01) for s, sp in self.specs.items()}
            )
            self.critics = nn.ModuleDict({s: mlp([sp.obs_dim, *hidden, 1], 1.0) for s, sp in self.specs.items()})
        finally:
            torch.random.set_rng_state(gen_state)

    def actor_parameters(self):
        return list(self.actors.parameters())

    def critic_parameters(self):
        return list(self.critics.parameters())

    # -- torch side (used by PPO) -----------------------------------------------------------
    def _logits(self, stage: str, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        sp = self.specs[stage]
        logits = self.actors[stage](x).view(-1, sp.factors, sp.choices)
        return masked_logits(logits, mask)

    def evaluate(self, stage: str, obs: Mapping[str, Any], actions: torch.Tensor):
        x, mask = obs["x"], obs["mask"]
        logits = self._logits(stage, x, mask)
        logp_all = torch.log_softmax(logits, dim=-1)
        logp = logp_all.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1).sum(-1)
        probs = logp_all.exp()
        entropy = -(torch.where(mask, probs * logp_all, torch.zeros_like(probs))).sum(-1).sum(-1)
        value = self.critics[stage](x).squeeze(-1)
        return logp, entropy, value

    # -- numpy side (used by rollouts) ------------------------------------------------------
    @torch.no_grad()
    def act(self, stage: str, obs: Mapping[str, np.ndarray], deterministic: bool, generator: torch.Generator):
        x = torch.as_tensor(obs["x"], dtype=torch.float32)
        mask = torch.as_tensor(obs["mask"], dtype=torch.bool)
        logits = self._logits(stage, x, mask)
        logp_all = torch.log_softmax(logits, dim=-1)
        if deterministic:
            actions = logp_all.argmax(-1)
        else:
            # Gumbel-max sampling with the run's own generator (no global random state).
            u = torch.rand(logp_all.shape, generator=generator).clamp_(1e-12, 1.0 - 1e-7)
            actions = (logp_all - torch.log(-torch.log(u))).argmax(-1)
        logp = logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1).sum(-1)
        value = self.critics[stage](x).squeeze(-1)
        return actions.numpy(), logp.numpy().astype(np.float64), value.numpy().astype(np.float64)

    @torch.no_grad()
    def value(self, stage: str, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        x = torch.as_tensor(obs["x"], dtype=torch.float32)
        return self.critics[stage](x).squeeze(-1).numpy().astype(np.float64)
