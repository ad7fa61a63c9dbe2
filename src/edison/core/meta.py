"""The meta-controller: per trajectory, design from scratch (arm 0) or refine a buffered design (arm 1).

Methods:

========================  =====================================  ==========================
name                      choice of arm                          paper's name
========================  =====================================  ==========================
``edison``                bandit population (majority vote)      Ours (Bandit)
``fixed`` (with ``p``)    arm 0 with probability ``p``            Ours (fixed p)
``transform2act``         always arm 0                           Transform2Act
``exploit``               always arm 1                           Ours w/o Exploration
========================  =====================================  ==========================

Every method records every finished design in the buffer (for top-k statistics), whether or
not it samples from it; the bandits are updated only where they choose.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from edison.core.bandit import BanditPopulation
from edison.core.buffer import DesignBuffer

METHODS = ("edison", "fixed", "transform2act", "exploit")
SCRATCH, REUSE = 0, 1


def parse_method(label: str) -> tuple[str, float | None]:
    """``"fixed:0.5"`` -> ``("fixed", 0.5)``; other names take no ``p``. Raises ValueError."""
    name, _, rest = label.partition(":")
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose one of: {', '.join(METHODS)} (fixed as fixed:P)")
    if name != "fixed":
        if rest:
            raise ValueError(f"method {name!r} takes no p (got {label!r}); only fixed:P does")
        return name, None
    if not rest:
        raise ValueError("method 'fixed' needs p: write fixed:P (e.g. fixed:0.5) or pass --p P")
    try:
        p = float(rest)
    except ValueError:
        raise ValueError(f"p in {label!r} is not a number; write e.g. fixed:0.5") from None
    check_p(p)
    return name, p


def check_p(p: float) -> float:
    if not (0.0 <= p <= 1.0) or p != p:
        raise ValueError(f"p must be in [0, 1] (got {p}); it is the probability of designing from scratch")
    return p


class DesignScheduler:
    """Chooses the starting design of each trajectory and records its outcome."""

    def __init__(self, method: str, p: float | None, buffer: DesignBuffer, bandits: BanditPopulation, null_design: Any,
                 fixed_design: Any = None):
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; choose one of: {', '.join(METHODS)}")
        if method == "fixed":
            if p is None:
                raise ValueError("method 'fixed' needs p in [0, 1] (--p P)")
            check_p(p)
        self.method, self.p_fixed = method, p
        self.buffer, self.bandits, self.null_design = buffer, bandits, null_design
        #: control-only training: every trajectory uses this design, with no design steps; the
        #: bandits are not used and the buffer only follows the design's value
        self.fixed_design = fixed_design

    @property
    def designs(self) -> bool:
        """Whether trajectories have a design stage (False when the design is fixed)."""
        return self.fixed_design is None

    def choose(self, rng: np.random.Generator) -> tuple[int, Any]:
        """An arm and the design to start from."""
        if self.fixed_design is not None:
            return REUSE, self.fixed_design
        if self.method == "edison":
            arm = self.bandits.select(rng)
        elif self.method == "fixed":
            arm = SCRATCH if rng.random() < self.p_fixed else REUSE
        elif self.method == "transform2act":
            arm = SCRATCH
        else:
            arm = REUSE
        # An empty buffer (before the first trajectory ends, when the null design is unplayable)
        # has nothing to reuse: the trajectory starts from the null design under either arm.
        start = self.null_design if arm == SCRATCH or not len(self.buffer) else self.buffer.sample(rng)
        return arm, start

    def record(self, arm: int, design: Any, ret: float) -> str:
        if self.method == "edison" and self.fixed_design is None:
            self.bandits.update(arm, ret)
        return self.buffer.insert(design, ret)

    @property
    def p(self) -> float:
        """The current design exploration rate (probability of arm 0); NaN with a fixed design."""
        if self.fixed_design is not None:
            return float("nan")
        if self.method == "edison":
            return self.bandits.p
        return {"fixed": self.p_fixed, "transform2act": 1.0, "exploit": 0.0}[self.method]
