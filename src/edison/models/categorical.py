"""Masked categorical actions, as every policy here draws them.

A forbidden choice gets a large negative logit (finite, so that log-softmax, its gradient and
the entropy stay finite); a sample is drawn by Gumbel-max from the run's own generator, never
from torch's global random state.
"""

from __future__ import annotations

import torch


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Logits with forbidden choices (``mask`` False) pushed to a large negative number (not -inf)."""
    return torch.where(mask, logits, torch.full_like(logits, -1e9))


def choose(logp_all: torch.Tensor, deterministic: bool, generator: torch.Generator | None) -> torch.Tensor:
    """One choice along the last dimension of the log-probabilities ``logp_all``: the mode, or a
    Gumbel-max draw with ``generator``; a forbidden choice (log-probability near -1e9) is never
    drawn."""
    if deterministic:
        return logp_all.argmax(-1)
    u = torch.rand(logp_all.shape, generator=generator).clamp_(1e-12, 1.0 - 1e-7)
    return (logp_all - torch.log(-torch.log(u))).argmax(-1)
