"""Argument checks shared by the core, the tasks and the commands: integers in a range, finite
numbers, env slots."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def check_int(name: str, value: Any, lo: int, hi: int | None = None, why: str = "") -> int:
    """``value`` as an int ``>= lo`` (and ``<= hi``), else ``ValueError`` naming ``name``. Integers
    only: not booleans, floats or text (numpy integers are integers); ``why`` explains the bounds.

    The messages: ``NAME must be an integer; got VALUE``, ``NAME must be in LO..HI (WHY); got
    VALUE``, and without ``hi`` ``NAME must be >= LO (WHY) (got VALUE)``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer; got {value!r}")
    reason = f" ({why})" if why else ""
    if hi is None:
        if value < lo:
            raise ValueError(f"{name} must be >= {lo}{reason} (got {value})")
    elif not lo <= value <= hi:
        raise ValueError(f"{name} must be in {lo}..{hi}{reason}; got {value}")
    return int(value)


def check_finite(name: str, value: Any) -> float:
    """``float(value)``, else ``ValueError`` naming ``name``: ``NAME must be a number; got VALUE``
    or ``NAME must be finite; got VALUE``."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number; got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite; got {value}")
    return out


def as_slots(slots: Any, num_envs: int) -> np.ndarray:
    """A control env's slots argument as a 1-D int64 array of distinct indices in ``0..num_envs-1``,
    else ``ValueError``."""
    s = np.asarray(slots, dtype=np.int64).reshape(-1)
    if s.size and (s.min() < 0 or s.max() >= num_envs):
        raise ValueError(f"slots must lie in 0..{num_envs - 1}; got {s.min()}..{s.max()}")
    if s.size > 1 and np.unique(s).size != s.size:
        raise ValueError(f"slots must be distinct; got {s.tolist()}")
    return s
