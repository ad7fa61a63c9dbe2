"""Blocks on a 3x3 grid: bit masks, rotations, canonical forms and the design moves.

A block is a 9-bit integer: bit ``r * 3 + c`` is the cell in row ``r`` (from the top) and column
``c``. A *valid* block has exactly four cells that are 4-connected (edge adjacency); on a 3x3 grid
these are the tetrominoes other than the straight one (O, T, S, Z, L and J), in every rotation and
position.

Design moves: a block has 4 filled and 5 empty cells, and a design action for one block is one of
``N_MOVES = 21`` choices. Action 0 is the no-op; action ``1 + i * 5 + j`` moves the ``i``-th filled
cell (row-major among the filled cells) to the ``j``-th empty cell (row-major among the empty
cells), and is allowed only if the result is 4-connected. :data:`MOVE_RESULT` and
:data:`MOVE_VALID` hold the result and the validity of every action for every 9-bit mask.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Iterable, Sequence

import numpy as np

GRID = 3
N_CELLS = GRID * GRID
BLOCK_CELLS = 4
N_MOVES = 1 + BLOCK_CELLS * (N_CELLS - BLOCK_CELLS)  # 21
FULL = (1 << N_CELLS) - 1


def bit(r: int, c: int) -> int:
    """The mask of the single cell at row ``r``, column ``c``."""
    return 1 << (r * GRID + c)


def cells(mask: int) -> list[tuple[int, int]]:
    """The filled cells ``(r, c)`` of a mask, row-major."""
    return [(i // GRID, i % GRID) for i in range(N_CELLS) if (mask >> i) & 1]


def from_cells(cs: Iterable[tuple[int, int]]) -> int:
    """The mask with the given cells filled (each must lie on the 3x3 grid)."""
    mask = 0
    for r, c in cs:
        if not (0 <= r < GRID and 0 <= c < GRID):
            raise ValueError(f"cell ({r}, {c}) is off the {GRID}x{GRID} grid")
        mask |= bit(r, c)
    return mask


def from_rows(rows: Sequence[str]) -> int:
    """The mask drawn by three strings of three characters, ``'#'`` filled and ``'.'`` empty."""
    return from_cells((r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch == "#")


def to_rows(mask: int) -> list[str]:
    """Three strings of three characters (top row first), ``'#'`` filled and ``'.'`` empty."""
    return ["".join("#" if (mask >> (r * GRID + c)) & 1 else "." for c in range(GRID)) for r in range(GRID)]


def popcount(mask: int) -> int:
    return bin(mask).count("1")


def is_connected(mask: int) -> bool:
    """True iff the mask is non-empty and its cells are 4-connected."""
    cs = set(cells(mask))
    if not cs:
        return False
    start = next(iter(cs))
    seen = {start}
    todo = [start]
    while todo:
        r, c = todo.pop()
        for nb in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if nb in cs and nb not in seen:
                seen.add(nb)
                todo.append(nb)
    return len(seen) == len(cs)


def normalise(mask: int) -> int:
    """The mask translated so that its bounding box touches the top and left edges."""
    cs = cells(mask)
    if not cs:
        return 0
    r0 = min(r for r, _ in cs)
    c0 = min(c for _, c in cs)
    return from_cells((r - r0, c - c0) for r, c in cs)


def _rotate_once(mask: int) -> int:
    # Clockwise quarter turn of the 3x3 grid: (r, c) -> (c, 2 - r).
    return from_cells((c, GRID - 1 - r) for r, c in cells(mask))


def rotate(mask: int, k: int = 1) -> int:
    """``k`` clockwise quarter turns, translated to the top-left of the grid."""
    for _ in range(k % 4):
        mask = _rotate_once(mask)
    return normalise(mask)


def canonical(mask: int) -> int:
    """Rotation- and translation-invariant form: the smallest of the four normalised rotations."""
    return min(rotate(mask, k) for k in range(4))


#: All valid blocks (4 connected cells on the 3x3 grid), ascending.
VALID_MASKS: tuple[int, ...] = tuple(m for m in range(FULL + 1) if popcount(m) == BLOCK_CELLS and is_connected(m))

_VALID_SET = frozenset(VALID_MASKS)


def is_block(mask: int) -> bool:
    """True iff ``mask`` is a valid block: 4 cells, 4-connected, on the 3x3 grid."""
    return isinstance(mask, (int, np.integer)) and not isinstance(mask, bool) and int(mask) in _VALID_SET


#: The named tetrominoes that fit the 3x3 grid, drawn at its top-left.
SHAPES: dict[str, int] = {
    "O": from_rows(["##.", "##.", "..."]),
    "T": from_rows(["###", ".#.", "..."]),
    "S": from_rows([".##", "##.", "..."]),
    "Z": from_rows(["##.", ".##", "..."]),
    "L": from_rows(["#..", "#..", "##."]),
    "J": from_rows([".#.", ".#.", "##."]),
}

_NAME_OF_CANONICAL: dict[int, str] = {canonical(m): name for name, m in SHAPES.items()}


def shape_name(mask: int) -> str | None:
    """The name of the block's shape (up to rotation and translation), or None if unnamed."""
    return _NAME_OF_CANONICAL.get(canonical(mask))


def shape_mask(name: str) -> int:
    """The mask of a named shape; unknown names raise ``ValueError``."""
    try:
        return SHAPES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown block shape {name!r}; choose one of: {', '.join(SHAPES)}") from None


@dataclass(frozen=True)
class RotatedBlock:
    """A block after ``k`` clockwise quarter turns, relative to its bounding box.

    ``cells`` are ``(dr, dc)`` offsets from the bounding box's top-left corner (``dr`` counts
    rows downwards), row-major; ``height`` and ``width`` are the bounding box's size.
    """

    cells: tuple[tuple[int, int], ...]
    height: int
    width: int


@lru_cache(maxsize=None)
def rotated_block(mask: int, k: int) -> RotatedBlock:
    """The bounding-box-relative cells of ``mask`` turned ``k`` quarter turns clockwise (cached)."""
    cs = tuple(cells(rotate(int(mask), int(k))))
    if not cs:
        raise ValueError("an empty mask has no cells to rotate")
    return RotatedBlock(cs, max(r for r, _ in cs) + 1, max(c for _, c in cs) + 1)


def _move_tables() -> tuple[np.ndarray, np.ndarray]:
    result = np.repeat(np.arange(FULL + 1, dtype=np.int16)[:, None], N_MOVES, axis=1)
    valid = np.zeros((FULL + 1, N_MOVES), dtype=bool)
    valid[:, 0] = True
    for m in range(FULL + 1):
        if popcount(m) != BLOCK_CELLS:
            continue
        filled = [i for i in range(N_CELLS) if (m >> i) & 1]
        empty = [i for i in range(N_CELLS) if not (m >> i) & 1]
        for i, src in enumerate(filled):
            for j, dst in enumerate(empty):
                a = 1 + i * len(empty) + j
                new = (m & ~(1 << src)) | (1 << dst)
                result[m, a] = new
                valid[m, a] = is_connected(new)
    result.setflags(write=False)
    valid.setflags(write=False)
    return result, valid


#: ``MOVE_RESULT[mask, a]``: the mask after design action ``a`` (the mask itself where invalid).
#: ``MOVE_VALID[mask, a]``: whether the action is allowed (the no-op always is).
MOVE_RESULT, MOVE_VALID = _move_tables()


def _extendable() -> np.ndarray:
    ok = np.zeros(FULL + 1, dtype=bool)
    for m in VALID_MASKS:
        sub = m
        while True:  # every subset of a valid block, the empty mask included
            ok[sub] = True
            if sub == 0:
                break
            sub = (sub - 1) & m
    return ok


#: ``EXTENDABLE[mask]``: the mask is a subset of some valid block (so it can be completed).
EXTENDABLE = _extendable()
EXTENDABLE.setflags(write=False)

N_BUILD_ACTIONS = N_MOVES + N_CELLS  # 30
"""Design actions when blocks are built cell by cell: the :data:`N_MOVES` moves, then one
"place a square on cell ``i``" action per cell (action ``N_MOVES + i``)."""


def _build_tables() -> tuple[np.ndarray, np.ndarray]:
    result = np.zeros((FULL + 1, N_BUILD_ACTIONS), dtype=np.int16)
    valid = np.zeros((FULL + 1, N_BUILD_ACTIONS), dtype=bool)
    result[:, :N_MOVES] = MOVE_RESULT
    for m in range(FULL + 1):
        result[m, N_MOVES:] = m
        if popcount(m) == BLOCK_CELLS:
            valid[m, :N_MOVES] = MOVE_VALID[m]  # a finished block is refined by moves (or left)
        elif EXTENDABLE[m]:
            for i in range(N_CELLS):  # an unfinished one only grows, towards some valid block
                new = m | (1 << i)
                if new != m and EXTENDABLE[new]:
                    result[m, N_MOVES + i] = new
                    valid[m, N_MOVES + i] = True
    result.setflags(write=False)
    valid.setflags(write=False)
    return result, valid


#: Like :data:`MOVE_RESULT` / :data:`MOVE_VALID` over :data:`N_BUILD_ACTIONS` actions: a block
#: with fewer than 4 cells may only place a square (so that it can still become a valid block);
#: a finished block may move a cell or do nothing.
BUILD_RESULT, BUILD_VALID = _build_tables()


def move(mask: int, action: int) -> int:
    """Apply one design action to one block; forbidden actions raise ``ValueError``."""
    if not 0 <= action < N_MOVES:
        raise ValueError(f"design action {action} out of range 0..{N_MOVES - 1}")
    if not MOVE_VALID[mask, action]:
        raise ValueError(f"design action {action} is not allowed for block {to_rows(mask)}")
    return int(MOVE_RESULT[mask, action])


def cell_vector(mask: int) -> np.ndarray:
    """The 9 cells of a mask as float32 (1.0 filled), row-major."""
    return ((int(mask) >> np.arange(N_CELLS)) & 1).astype(np.float32)
