"""DesignBuffer: the best designs found so far, with values that follow the improving policy.

Rules:

- capacity ``N``; starts as ``{(d_null, 0)}``;
- insert ``(d, G)``: a design already stored (same canonical key) has its value refreshed by an
  exponential moving average ``v <- (1 - alpha) v + alpha G``; otherwise it is added while there is
  room, or it replaces the lowest-valued entry if ``G`` is higher than that value;
- sample: ``P(d_i) = softmax(z_i / tau)`` with ``z`` the values standardised inside the buffer;
- re-evaluation (``rescore``): the trainer periodically controls the highest-valued designs
  over several episodes; each gets the mean return with mode actions as its *score*, and its
  value is replaced by the mean return with sampled actions, the kind of episode values come
  from (later returns are folded in by the EMA again). Scores of designs outside the
  latest round are dropped, so ``top(k, by="score")`` ranks by the latest round's scores first
  (the evaluator's top-k candidates take the best of both kinds, ``Evaluator.candidates``).

Keys are unique: the buffer never holds two designs with the same canonical key, so its size is
its number of distinct designs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Hashable

import numpy as np

from edison.core.checks import check_int


def sampling_probs(values: np.ndarray, temperature: float) -> np.ndarray:
    """Softmax over standardised values (pure). Equal values give a uniform distribution."""
    values = np.asarray(values, dtype=np.float64)
    std = values.std()
    z = (values - values.mean()) / std if std > 1e-12 else np.zeros_like(values)
    logits = z / temperature
    logits -= logits.max()
    w = np.exp(logits)
    return w / w.sum()


@dataclass
class Entry:
    key: Hashable
    design: Any
    value: float
    count: int  # how many returns have been folded into ``value``
    score: float | None = None  # mean deterministic return in the latest re-evaluation round


class DesignBuffer:
    def __init__(self, capacity: int, temperature: float, ema: float, key_fn: Callable[[Any], Hashable]):
        check_int("buffer capacity", capacity, 1)
        if temperature <= 0:
            raise ValueError(f"buffer temperature must be > 0 (got {temperature})")
        if not 0 < ema <= 1:
            raise ValueError(f"buffer ema must be in (0, 1] (got {ema})")
        self.capacity, self.temperature, self.ema, self.key_fn = capacity, temperature, ema, key_fn
        self.entries: list[Entry] = []
        self._index: dict[Hashable, int] = {}

    def __len__(self) -> int:
        return len(self.entries)

    def __contains__(self, design: Any) -> bool:
        return self.key_fn(design) in self._index

    def insert(self, design: Any, value: float) -> str:
        """Insert a design with the return it obtained; says what happened: refreshed/added/replaced/rejected."""
        key = self.key_fn(design)
        if key in self._index:
            e = self.entries[self._index[key]]
            e.value = (1.0 - self.ema) * e.value + self.ema * float(value)
            e.count += 1
            return "refreshed"
        if len(self.entries) < self.capacity:
            self._index[key] = len(self.entries)
            self.entries.append(Entry(key, design, float(value), 1))
            return "added"
        worst = int(np.argmin([e.value for e in self.entries]))
        if float(value) > self.entries[worst].value:
            del self._index[self.entries[worst].key]
            self.entries[worst] = Entry(key, design, float(value), 1)
            self._index[key] = worst
            return "replaced"
        return "rejected"

    def values(self) -> np.ndarray:
        return np.array([e.value for e in self.entries], dtype=np.float64)

    def probs(self) -> np.ndarray:
        return sampling_probs(self.values(), self.temperature)

    def sample(self, rng: np.random.Generator) -> Any:
        if not self.entries:
            raise RuntimeError("cannot sample from an empty design buffer")
        i = int(rng.choice(len(self.entries), p=self.probs()))
        return self.entries[i].design

    def effective_size(self) -> float:
        """``exp`` of the entropy of the sampling distribution: how many designs sampling really
        spreads over (1: one design takes all draws; ``len(self)``: uniform)."""
        p = self.probs()
        p = p[p > 0]
        return float(np.exp(-(p * np.log(p)).sum()))

    def top(self, k: int, by: str = "value") -> list[Entry]:
        """The ``k`` best entries, best first (ties: earlier insertion first). ``by="value"``
        ranks by value; ``by="score"`` ranks the entries scored in the latest re-evaluation round
        by score, then the others by value."""
        if by == "value":
            key = lambda i: (-self.entries[i].value, i)  # noqa: E731
        elif by == "score":
            key = lambda i: ((0, -self.entries[i].score) if self.entries[i].score is not None  # noqa: E731
                             else (1, -self.entries[i].value), i)
        else:
            raise ValueError(f"top() ranks by 'value' or 'score' (got {by!r})")
        order = sorted(range(len(self.entries)), key=key)
        return [self.entries[i] for i in order[:k]]

    def rescore(self, keys: list[Hashable], scores: list[float], values: list[float] | None = None) -> None:
        """One re-evaluation round: the designs with these keys get these scores, and their
        values are replaced by ``values`` (default: by the scores); every other design loses its
        score (it is from an older policy)."""
        values = scores if values is None else values
        if not len(keys) == len(scores) == len(values):
            raise ValueError("rescore needs one score and one value per key")
        for e in self.entries:
            e.score = None
        for k, s, v in zip(keys, scores, values):
            e = self.entries[self._index[k]]
            e.score, e.value = float(s), float(v)

    # -- persistence ------------------------------------------------------------------------
    def state_dict(self, to_json: Callable[[Any], Any]) -> dict:
        return {
            "capacity": self.capacity,
            "entries": [{"design": to_json(e.design), "value": e.value, "count": e.count, "score": e.score}
                        for e in self.entries],
        }

    def load_state_dict(self, state: dict, from_json: Callable[[Any], Any]) -> None:
        self.entries, self._index = [], {}
        for item in state["entries"]:
            d = from_json(item["design"])
            key = self.key_fn(d)
            self._index[key] = len(self.entries)
            score = item.get("score")  # absent in checkpoints from before re-evaluation
            self.entries.append(Entry(key, d, float(item["value"]), int(item["count"]),
                                      None if score is None else float(score)))
