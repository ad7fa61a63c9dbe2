"""MLP policies for tasks whose observations are flat feature vectors (the block tasks).

Observation contract (per stage): ``obs["x"]`` float32 ``[B, D]`` and ``obs["mask"]`` bool
``[B, F, C]`` — ``F`` independent categorical action factors of ``C`` choices each, ``True`` where a
choice is allowed. Actions are int64 ``[B, F]``; the log-probability of an action is the sum over
its factors. Each stage has its own actor and its own critic, all 3-layer MLPs (two hidden
layers and an output layer), so the critic "reads the stage" by construction.

Spatial actions (optional, ``StageSpec.cell_scores = M``): when every choice places something on
``M`` cells, the actor's MLP outputs one score per cell and a choice's logit is the sum of the
scores of the cells it covers, plus a learned bias per choice. The observation then carries
``obs["footprint"]``, int ``[B, F * C, K]``: the (up to ``K``) cells each choice covers, ``M`` for
"no cell". The same per-cell judgement ("this cell should be filled") then serves every
placement of every block, which a plain MLP head over hundreds of placements must learn one by one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from edison.models.categorical import choose, masked_logits


@dataclass(frozen=True)
class StageSpec:
    """Sizes of one stage: observation width, action factors and choices per factor."""

    obs_dim: int
    factors: int
    choices: int
    cell_scores: int = 0  #: M > 0: logits from per-cell scores through obs["footprint"]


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


class MLPPolicy(nn.Module):
    """An actor and a critic per stage: ``design``, ``control`` and any ``more_stages`` (for tasks
    whose design steps differ in kind, see ``DesignTask.design_stage``)."""

    #: ``evaluate`` reads the module and writes nothing: PPO may call it from several threads.
    parallel_evaluate = True

    def __init__(self, design: StageSpec, control: StageSpec, hidden: Sequence[int] = (256, 256), seed: int = 0,
                 more_stages: Mapping[str, StageSpec] | None = None):
        super().__init__()
        self.specs = {"design": design, "control": control, **(more_stages or {})}
        gen_state = torch.random.get_rng_state()
        torch.manual_seed(seed)  # initialisation from the run's seed, global state restored below
        try:
            self.actors = nn.ModuleDict(
                {s: mlp([sp.obs_dim, *hidden, sp.cell_scores or sp.factors * sp.choices], 0.01)
                 for s, sp in self.specs.items()}
            )
            self.choice_bias = nn.ParameterDict(
                {s: nn.Parameter(torch.zeros(sp.factors * sp.choices)) for s, sp in self.specs.items() if sp.cell_scores}
            )
            self.critics = nn.ModuleDict({s: mlp([sp.obs_dim, *hidden, 1], 1.0) for s, sp in self.specs.items()})
        finally:
            torch.random.set_rng_state(gen_state)

    def actor_parameters(self):
        return list(self.actors.parameters()) + list(self.choice_bias.parameters())

    def critic_parameters(self):
        return list(self.critics.parameters())

    # -- torch side (used by PPO) -----------------------------------------------------------
    def _logits(self, stage: str, x: torch.Tensor, mask: torch.Tensor, obs: Mapping[str, Any]) -> torch.Tensor:
        sp = self.specs[stage]
        out = self.actors[stage](x)
        if sp.cell_scores:
            fp = torch.as_tensor(obs["footprint"]).long()  # [B, F*C, K]
            scores = torch.nn.functional.pad(out, (0, 1))  # index M ("no cell") scores 0
            covered = torch.gather(scores.unsqueeze(1).expand(-1, fp.shape[1], -1), 2, fp)
            out = covered.sum(-1) + self.choice_bias[stage]
        return masked_logits(out.view(-1, sp.factors, sp.choices), mask)

    def evaluate(self, stage: str, obs: Mapping[str, Any], actions: torch.Tensor):
        x, mask = obs["x"], obs["mask"]
        logits = self._logits(stage, x, mask, obs)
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
        logits = self._logits(stage, x, mask, obs)
        logp_all = torch.log_softmax(logits, dim=-1)
        actions = choose(logp_all, deterministic, generator)
        logp = logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1).sum(-1)
        return actions.numpy(), logp.numpy().astype(np.float64)

    @torch.no_grad()
    def value(self, stage: str, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        x = torch.as_tensor(obs["x"], dtype=torch.float32)
        return self.critics[stage](x).squeeze(-1).numpy().astype(np.float64)
