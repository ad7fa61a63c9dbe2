"""Deterministic evaluation on the run's own evaluation seeds (never used for training).

- From scratch: the design stage from the null design with mode design actions, then control with
  mode actions, ``episodes`` episodes per evaluation suite; undiscounted returns averaged.
- Top-k: candidate buffered designs, each controlled for ``episodes`` episodes on the headline
  suite; the ``k`` with the highest mean returns are the best designs and ``top1_return`` is the
  best of them. The candidates are the ``k`` highest-valued designs; when the run re-evaluates
  its buffer (``rank_by="score"``), the ``k`` with the highest scores in the latest round plus the
  ``k`` highest-valued designs that round did not score (found or risen since: their values,
  training returns, are not comparable with scores, so neither list can stand for the other).
- Re-evaluation (:meth:`Evaluator.reevaluate`, part of training): the ``n`` highest-valued
  buffered designs, each controlled for ``episodes`` episodes of the *training* suite on seeds
  drawn from ``(seed, iteration)`` (the same seeds for every design of a round, never the
  evaluation seeds, so the top-k evaluation stays independent of the selection): with mode
  actions for their scores, and again with actions sampled as in training (from a generator
  seeded by ``(seed, iteration)``) for their new values; with ``deterministic``, the scores are
  the values too (one pass).
- With a fixed design (control-only training), "from scratch" evaluates that design.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from edison.core.buffer import DesignBuffer
from edison.core.rollout import design_deterministic, run_episodes
from edison.core.task import ControlEnv, DesignTask, Policy


def eval_seeds(seed: int, episodes: int) -> list[int]:
    """The fixed evaluation seeds of a run: ``episodes`` consecutive integers from a base drawn
    from the run's seed (the same at every evaluation; training draws its own). Consecutive seeds
    let a task with a finite pool of conditions (``seed % n``) cover ``n`` of them exactly."""
    base = int(np.random.default_rng([seed, 104_729]).integers(0, 2**30))
    return [base + i for i in range(episodes)]


@dataclass
class RankedDesign:
    design: Any
    key: Any
    buffer_value: float
    eval_return: float
    score: float | None = None  # the latest re-evaluation's mean return, if it had one


def ranked_to_json(task: DesignTask, ranked: list[RankedDesign]) -> list[dict[str, Any]]:
    """Ranked designs as a checkpoint stores them."""
    return [{"design": task.design_to_json(r.design), "buffer_value": r.buffer_value, "eval_return": r.eval_return,
             "score": r.score} for r in ranked]


def ranked_from_json(task: DesignTask, items: list[dict[str, Any]]) -> list[RankedDesign]:
    """Inverse of :func:`ranked_to_json`."""
    ranked = []
    for r in items:
        d = task.design_from_json(r["design"])
        ranked.append(RankedDesign(d, task.design_key(d), r["buffer_value"], r["eval_return"], r.get("score")))
    return ranked


class Evaluator:
    """Holds one control env per suite so repeated evaluations do not rebuild them."""

    #: most control-env slots one evaluation call steps at once
    MAX_SLOTS = 512

    def __init__(self, task: DesignTask, episodes: int, top_k: int, seed: int, rank_by: str = "value",
                 fixed_design: Any = None):
        self.task, self.episodes, self.top_k, self.seed = task, episodes, top_k, seed
        self.rank_by, self.fixed_design = rank_by, fixed_design
        self.seeds = eval_seeds(seed, episodes)
        self.suites = task.eval_suites()
        self._envs: dict[str, ControlEnv] = {}

    def _env(self, suite: str, n: int) -> ControlEnv:
        env = self._envs.get(suite)
        if env is None or env.num_envs < n:
            env = self._envs[suite] = self.task.make_control_env(n, suite)
        return env

    def design_returns(self, policy: Policy, designs: list[Any], suite: str | None = None) -> np.ndarray:
        """Mean deterministic return of each design on a suite (default: the headline one)."""
        suite = suite or self.suites[0]
        n = len(designs) * self.episodes
        env = self._env(suite, min(n, max(self.episodes, 2 * self.top_k * self.episodes)))  # the candidates at once
        rets = run_episodes(self.task, env, policy, [d for d in designs for _ in self.seeds],
                            self.seeds * len(designs))
        return rets.reshape(len(designs), self.episodes).mean(axis=1)

    def playable(self, buffer: DesignBuffer, k: int, by: str = "value") -> list:
        """The ``k`` best buffered designs (``buffer.top`` order, ``by`` value or score) that the
        control stage can run (a null design still to be built stays out)."""
        return [e for e in buffer.top(len(buffer), by=by) if self.task.is_finished(e.design)][:k]

    def reevaluate(self, policy: Policy, buffer: DesignBuffer, n: int, episodes: int, iteration: int,
                   deterministic: bool = False) -> int:
        """One re-evaluation round of the ``n`` highest-valued designs (see the module doc):
        their scores become their mean returns with mode actions, their values those with
        sampled actions (``deterministic``: the scores). Returns the control steps it took."""
        import torch

        entries = self.playable(buffer, n)
        seeds = [int(x) for x in np.random.default_rng([self.seed, 5, iteration]).integers(0, 2**31 - 1, episodes)]
        env = self._env("train", min(len(entries) * episodes, self.MAX_SLOTS))
        designs, all_seeds = [e.design for e in entries for _ in seeds], seeds * len(entries)

        def means(**kw) -> tuple[list[float], int]:
            rets, lengths = run_episodes(self.task, env, policy, designs, all_seeds, with_lengths=True, **kw)
            return rets.reshape(len(entries), episodes).mean(axis=1).tolist(), int(lengths.sum())

        scores, steps = means()
        values = None
        if not deterministic:
            gen = torch.Generator().manual_seed(int(np.random.default_rng([self.seed, 6, iteration]).integers(0, 2**62)))
            values, more = means(torch_gen=gen, deterministic=False)
            steps += more
        buffer.rescore([e.key for e in entries], scores, values)
        return steps

    def from_scratch(self, policy: Policy) -> tuple[Any, dict[str, float]]:
        if self.fixed_design is not None:  # control-only training: the design is given
            design = self.fixed_design
        else:
            design = design_deterministic(self.task, policy, [self.task.null_design()])[0]
        out = {}
        for i, suite in enumerate(self.suites):
            r = float(self.design_returns(policy, [design], suite)[0])
            if i == 0:
                out["eval_return"] = r
            if suite != "eval":
                out[f"eval_{suite}"] = r
        return design, out

    def candidates(self, buffer: DesignBuffer) -> list:
        """The buffered designs the top-k evaluation controls (see the module doc): scored ones
        first, by score, then the unscored, by value."""
        if self.rank_by == "value":
            return self.playable(buffer, self.top_k)
        order = self.playable(buffer, len(buffer), by="score")
        return ([e for e in order if e.score is not None][: self.top_k]
                + [e for e in order if e.score is None][: self.top_k])

    def top(self, policy: Policy, buffer: DesignBuffer) -> list[RankedDesign]:
        """The ``top_k`` best of :meth:`candidates` by their mean return here, best first (ties:
        candidate order)."""
        entries = self.candidates(buffer)
        rets = self.design_returns(policy, [e.design for e in entries])
        ranked = [RankedDesign(e.design, e.key, e.value, float(r), e.score) for e, r in zip(entries, rets)]
        return sorted(ranked, key=lambda r: -r.eval_return)[: self.top_k]

    def evaluate(self, policy: Policy, buffer: DesignBuffer) -> tuple[dict[str, float], Any, list[RankedDesign]]:
        design, metrics = self.from_scratch(policy)
        ranked = self.top(policy, buffer)
        metrics["top1_return"] = ranked[0].eval_return if ranked else float("nan")
        metrics["topk_mean"] = float(np.mean([r.eval_return for r in ranked])) if ranked else float("nan")
        return metrics, design, ranked


def run_evaluator(task: DesignTask, cfg: Any, fixed_design: Any = None, episodes: int | None = None,
                  top_k: int | None = None) -> Evaluator:
    """The evaluator of a run with settings ``cfg``: its ``eval_episodes`` (or ``episodes``), its
    ``top_k`` (or ``top_k``), its seed, and ranking by the re-evaluation scores where the run
    re-evaluates its buffer (``reeval_every`` > 0, no fixed design), else by buffer value."""
    reevaluates = cfg.reeval_every > 0 and fixed_design is None
    return Evaluator(task, cfg.eval_episodes if episodes is None else episodes, cfg.top_k if top_k is None else top_k,
                     cfg.seed, rank_by="score" if reevaluates else "value", fixed_design=fixed_design)
