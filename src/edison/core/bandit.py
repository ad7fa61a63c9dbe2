"""BanditPopulation: K two-armed UCB bandits that decide explore (arm 0) or exploit (arm 1).

Arm 0 = design from scratch, arm 1 = refine a design sampled from the buffer. Every bandit sees
the same history (each is updated with every ``(arm, G)``); they differ by their exploration
constant ``c_i ~ U(0, 2)`` and by their own draws. For bandit ``i`` (paper, Eq. 34):

    Score_k = z(V_k) + c_i * sqrt(log(1 + sum_j N_j) / (1 + N_k))

with ``N_k`` the number of pulls of arm ``k``, ``V_k`` the mean of its last ``window`` returns
(the window handles non-stationarity: the returns grow as the policies learn) and ``z`` a
z-score over the recent returns of both arms. An arm with no return yet has ``z = 0``. Each
bandit draws an arm from ``softmax(Score)``; the arm most bandits drew is used (ties at random).
The reported exploration rate is ``p = mean_i softmax(Score_i)[0]``.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from edison.core.checks import check_int

ARMS = 2


def ucb_scores(values: np.ndarray, counts: np.ndarray, c: np.ndarray, recent: np.ndarray) -> np.ndarray:
    """Scores ``[K, arms]`` for ``K`` exploration constants (pure).

    ``values[k]`` is the windowed mean return of arm ``k`` (NaN when the arm has none),
    ``counts[k]`` its pulls, ``recent`` the pooled recent returns of all arms (for the z-score).
    """
    values = np.asarray(values, dtype=np.float64)
    counts = np.asarray(counts, dtype=np.float64)
    recent = np.asarray(recent, dtype=np.float64)
    if recent.size >= 2 and recent.std() > 1e-12:
        z = (values - recent.mean()) / recent.std()
    else:
        z = np.zeros_like(values)
    z = np.where(np.isnan(values), 0.0, z)
    bonus = np.sqrt(np.log1p(counts.sum()) / (1.0 + counts))
    return z[None, :] + np.asarray(c, dtype=np.float64)[:, None] * bonus[None, :]


def softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    x = x - x.max(axis=axis, keepdims=True)
    e = np.exp(x)
    return e / e.sum(axis=axis, keepdims=True)


def majority(draws: np.ndarray, rng: np.random.Generator, arms: int = ARMS) -> int:
    """The arm drawn most often; ties broken uniformly at random."""
    votes = np.bincount(draws, minlength=arms)
    best = np.flatnonzero(votes == votes.max())
    return int(best[0]) if best.size == 1 else int(rng.choice(best))


class BanditPopulation:
    def __init__(self, size: int, window: int, rng: np.random.Generator, c_max: float = 2.0):
        check_int("bandit population size", size, 1)
        check_int("bandit window", window, 1)
        self.size, self.window = size, window
        self.c = rng.uniform(0.0, c_max, size=size)
        self.counts = np.zeros(ARMS, dtype=np.int64)
        self.recent: list[deque] = [deque(maxlen=window) for _ in range(ARMS)]

    def arm_values(self) -> np.ndarray:
        return np.array([np.mean(r) if r else np.nan for r in self.recent])

    def scores(self) -> np.ndarray:
        pooled = np.concatenate([np.asarray(r, dtype=np.float64) for r in self.recent])
        return ucb_scores(self.arm_values(), self.counts, self.c, pooled)

    def arm_probs(self) -> np.ndarray:
        """``[K, arms]``: each bandit's softmax over its scores."""
        return softmax(self.scores(), axis=1)

    @property
    def p(self) -> float:
        """Design exploration rate: mean probability of arm 0 (design from scratch)."""
        return float(self.arm_probs()[:, 0].mean())

    def select(self, rng: np.random.Generator) -> int:
        probs = self.arm_probs()
        u = rng.random(self.size)
        draws = (u[:, None] > np.cumsum(probs, axis=1)[:, :-1]).sum(axis=1)
        return majority(draws, rng)

    def update(self, arm: int, ret: float) -> None:
        if arm not in range(ARMS):
            raise ValueError(f"arm must be 0 or 1 (got {arm})")
        self.counts[arm] += 1
        self.recent[arm].append(float(ret))

    def stats(self) -> dict[str, float]:
        v = self.arm_values()
        return {
            "p": self.p,
            "arm0_count": float(self.counts[0]),
            "arm1_count": float(self.counts[1]),
            "arm0_value": float(v[0]),
            "arm1_value": float(v[1]),
        }

    def state_dict(self) -> dict:
        return {"c": self.c.tolist(), "counts": self.counts.tolist(), "recent": [list(r) for r in self.recent]}

    def load_state_dict(self, state: dict) -> None:
        self.c = np.asarray(state["c"], dtype=np.float64)
        self.size = len(self.c)
        self.counts = np.asarray(state["counts"], dtype=np.int64)
        self.recent = [deque(r, maxlen=self.window) for r in state["recent"]]
