"""The design half shared by the block tasks: a design is four blocks on 3x3 grids.

A design is a tuple of four ints, each a valid block mask (see :mod:`.pieces`). Each design step
the policy picks one action for every block at once:

* a finished block (4 cells) takes one of :data:`~.pieces.N_MOVES` moves: the no-op, or move one
  of its cells so that it stays 4-connected;
* when the null design has empty blocks (``null_blocks`` naming ``"empty"``), blocks are built cell
  by cell, as in the paper's design MDP (appendix E.2.1): a block with fewer than 4 cells places
  one square on an empty cell of its 3x3 grid, only where the cells can still become a valid
  block. Designing from scratch then takes 4 design steps (at least), and refining a buffered
  design moves cells of its finished blocks. The action space is the moves followed by the 9
  placements (:data:`~.pieces.N_BUILD_ACTIONS`); with a finished null design it is the moves alone.

Block order, rotation and position inside the 3x3 grid do not matter to either game, so
:meth:`BlockDesignTask.design_key` forgets them.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Hashable, Sequence

import numpy as np

from edison.core.checks import check_int
from edison.core.task import DesignError, DesignTask
from edison.models.mlp import MLPPolicy, StageSpec
from edison.tasks.blocks import pieces
from edison.tasks.blocks.pieces import GRID, N_CELLS, N_MOVES

N_BLOCKS = 4
DESIGN_CELLS = N_BLOCKS * N_CELLS  # 36

BlockDesign = tuple[int, int, int, int]
EMPTY = "empty"
"""The name of an empty block in ``null_blocks`` (the design is then built cell by cell)."""

# Picture layout (pixels).
_CELL_PX = 24
_LINE_PX = 1
_GAP_PX = 16
_MARGIN_PX = 8
_BACKGROUND = (255, 255, 255)
_EMPTY = (236, 236, 236)
_LINE = (120, 120, 120)
_BLOCK_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40))


def check_design(design: Any) -> BlockDesign:
    """The design as a tuple of four ints, or :class:`DesignError` saying what is wrong."""
    if not isinstance(design, (tuple, list)) or len(design) != N_BLOCKS:
        raise DesignError(f"a block design is a tuple of {N_BLOCKS} block masks; got {design!r}")
    out = []
    for i, b in enumerate(design):
        if not pieces.is_block(b):
            raise DesignError(f"block {i} of design {design!r} is not 4 connected cells on the 3x3 grid")
        out.append(int(b))
    return tuple(out)  # type: ignore[return-value]


@lru_cache(maxsize=65536)
def design_vector(design: BlockDesign) -> np.ndarray:
    """The design's 36 cells (block-major, row-major) as float32; read-only, cached."""
    v = np.concatenate([pieces.cell_vector(b) for b in design])
    v.setflags(write=False)
    return v


class BlockDesignTask(DesignTask):
    """Base of the block tasks: designs, design moves, files and pictures.

    Subclasses set :attr:`control_obs_dim` and :attr:`n_control_actions` (one control action
    factor) and implement :meth:`make_control_env`.
    """

    control_obs_dim: int
    n_control_actions: int
    #: > 0: control logits come from per-cell scores through ``obs["footprint"]`` (see MLPPolicy)
    control_cell_scores: int = 0

    def __init__(self, design_steps: int = 3, null_blocks: Sequence[str] = ("T", "T", "T", "T")):
        check_int("design_steps", design_steps, 0)
        if isinstance(null_blocks, str) or len(null_blocks) != N_BLOCKS:
            raise ValueError(
                f"null_blocks must name {N_BLOCKS} shapes (one of {', '.join(pieces.SHAPES)} each); got {null_blocks!r}"
            )
        for name in null_blocks:
            if name not in pieces.SHAPES and name != EMPTY:
                raise ValueError(f"null_blocks: unknown shape {name!r}; choose from "
                                 f"{', '.join(pieces.SHAPES)} or {EMPTY!r}")
        self.design_steps = int(design_steps)
        self.null_blocks = tuple(null_blocks)
        self._null = tuple(0 if n == EMPTY else pieces.SHAPES[n] for n in self.null_blocks)
        #: blocks are built cell by cell from an empty null block (the moves-and-placements space)
        self.builds = EMPTY in self.null_blocks
        if self.builds and self.design_steps < pieces.BLOCK_CELLS:
            raise ValueError(f"design_steps must be >= {pieces.BLOCK_CELLS} when null_blocks has {EMPTY!r} blocks "
                             f"(one square per block and step); got {design_steps}")
        if self.builds:
            self.n_design_actions = pieces.N_BUILD_ACTIONS
            self._action_valid, self._action_result = pieces.BUILD_VALID, pieces.BUILD_RESULT
        else:
            self.n_design_actions = N_MOVES
            self._action_valid, self._action_result = pieces.MOVE_VALID, pieces.MOVE_RESULT

    def is_finished(self, design: BlockDesign) -> bool:
        """Whether every block has its 4 cells (only finished designs can be played)."""
        return all(pieces.is_block(b) for b in design)

    # -- designs ---------------------------------------------------------------------------
    def null_design(self) -> BlockDesign:
        return self._null  # type: ignore[return-value]

    def design_key(self, design: BlockDesign) -> Hashable:
        return tuple(sorted(pieces.canonical(b) for b in design))

    def design_observe(self, designs: Sequence[BlockDesign], step: int) -> dict[str, np.ndarray]:
        if not 0 <= step < self.design_steps:
            raise ValueError(f"design step {step} out of range 0..{self.design_steps - 1}")
        n = len(designs)
        x = np.zeros((n, DESIGN_CELLS + self.design_steps), dtype=np.float32)
        masks = np.zeros((n, N_BLOCKS), dtype=np.int64)
        for i, d in enumerate(designs):
            x[i, :DESIGN_CELLS] = design_vector(tuple(d))
            masks[i] = d
        x[:, DESIGN_CELLS + step] = 1.0
        return {"x": x, "mask": self._action_valid[masks]}

    def design_apply(self, designs: Sequence[BlockDesign], step: int, actions: np.ndarray) -> list[BlockDesign]:
        actions = np.asarray(actions)
        if actions.shape != (len(designs), N_BLOCKS):
            raise ValueError(f"design actions must have shape ({len(designs)}, {N_BLOCKS}); got {actions.shape}")
        if actions.size and not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"design actions must be integers; got dtype {actions.dtype}")
        n_actions = self.n_design_actions
        if actions.size and (actions.min() < 0 or actions.max() >= n_actions):
            raise ValueError(f"design actions must lie in 0..{n_actions - 1}; got {actions.min()}..{actions.max()}")
        masks = np.array([tuple(d) for d in designs], dtype=np.int64).reshape(len(designs), N_BLOCKS)
        ok = self._action_valid[masks, actions]
        if not ok.all():
            i, b = map(int, np.argwhere(~ok)[0])
            finished = pieces.popcount(int(masks[i, b])) == pieces.BLOCK_CELLS
            why = ("the block would not stay connected" if finished else
                   "an unfinished block only places a square where it can still become a valid block")
            raise ValueError(
                f"design action {int(actions[i, b])} is not allowed for block {b} of design {i} "
                f"({'/'.join(pieces.to_rows(int(masks[i, b])))}) at design step {step}: {why}"
            )
        new = self._action_result[masks, actions]
        return [tuple(int(v) for v in row) for row in new]  # type: ignore[misc]

    # -- policies ----------------------------------------------------------------------------
    def make_policy(self, hidden: Sequence[int], seed: int) -> MLPPolicy:
        return MLPPolicy(
            StageSpec(DESIGN_CELLS + self.design_steps, N_BLOCKS, self.n_design_actions),
            StageSpec(self.control_obs_dim, 1, self.n_control_actions, self.control_cell_scores),
            hidden,
            seed,
        )

    # -- files and pictures ------------------------------------------------------------------
    def design_to_json(self, design: BlockDesign) -> dict[str, Any]:
        return {"blocks": [pieces.to_rows(b) for b in design]}

    def design_from_json(self, data: Any) -> BlockDesign:
        if not isinstance(data, dict) or "blocks" not in data:
            raise DesignError(f'a block design file is an object with a "blocks" list; got {type(data).__name__}')
        blocks = data["blocks"]
        if not isinstance(blocks, (list, tuple)):
            raise DesignError(f'"blocks" must be a list of {N_BLOCKS} blocks; got {type(blocks).__name__}')
        if len(blocks) != N_BLOCKS:
            raise DesignError(f'"blocks" must hold exactly {N_BLOCKS} blocks; found {len(blocks)}')
        out = []
        for i, rows in enumerate(blocks):
            if not isinstance(rows, (list, tuple)):
                raise DesignError(f"block {i}: expected a list of {GRID} row strings; found {type(rows).__name__}")
            if len(rows) != GRID:
                raise DesignError(f"block {i}: expected {GRID} rows; found {len(rows)}")
            for r, row in enumerate(rows):
                if not isinstance(row, str):
                    raise DesignError(f"block {i}, row {r}: expected a string; found {type(row).__name__}")
                if len(row) != GRID:
                    raise DesignError(f"block {i}, row {r}: expected {GRID} characters; found {len(row)} in {row!r}")
                bad = sorted(set(row) - {"#", "."})
                if bad:
                    raise DesignError(
                        f"block {i}, row {r}: only '#' (filled) and '.' (empty) are allowed; found {''.join(bad)!r} in {row!r}"
                    )
            mask = pieces.from_rows(rows)
            n = pieces.popcount(mask)
            if self.builds and n < pieces.BLOCK_CELLS and pieces.EXTENDABLE[mask]:
                out.append(mask)  # a block still being built (the null design's empty blocks)
                continue
            if n != pieces.BLOCK_CELLS:
                raise DesignError(f"block {i}: expected exactly {pieces.BLOCK_CELLS} filled cells; found {n} in {'/'.join(rows)}")
            if not pieces.is_connected(mask):
                raise DesignError(f"block {i}: the filled cells are not 4-connected (edge to edge) in {'/'.join(rows)}")
            out.append(mask)
        return tuple(out)  # type: ignore[return-value]

    def render_design(self, design: BlockDesign) -> np.ndarray:
        grid_px = GRID * _CELL_PX + (GRID + 1) * _LINE_PX
        h = 2 * _MARGIN_PX + grid_px
        w = 2 * _MARGIN_PX + N_BLOCKS * grid_px + (N_BLOCKS - 1) * _GAP_PX
        img = np.empty((h, w, 3), dtype=np.uint8)
        img[:] = _BACKGROUND
        for b, mask in enumerate(design):
            x0 = _MARGIN_PX + b * (grid_px + _GAP_PX)
            y0 = _MARGIN_PX
            img[y0 : y0 + grid_px, x0 : x0 + grid_px] = _LINE
            for r in range(GRID):
                for c in range(GRID):
                    ys = y0 + _LINE_PX + r * (_CELL_PX + _LINE_PX)
                    xs = x0 + _LINE_PX + c * (_CELL_PX + _LINE_PX)
                    filled = (int(mask) >> (r * GRID + c)) & 1
                    img[ys : ys + _CELL_PX, xs : xs + _CELL_PX] = _BLOCK_COLOURS[b % len(_BLOCK_COLOURS)] if filled else _EMPTY
        return img

    def describe_design(self, design: BlockDesign) -> str:
        return " ".join(pieces.shape_name(b) or "/".join(pieces.to_rows(b)) for b in design)


# -- helpers shared by the block control environments ---------------------------------------
def as_actions(actions: Any, n: int, n_actions: int) -> np.ndarray:
    """One control action per stepped slot (``[B]`` or ``[B, 1]``) as int64 ``[B]``, range-checked."""
    a = np.asarray(actions)
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.shape != (n,):
        raise ValueError(f"expected one action per stepped slot, shape ({n},) or ({n}, 1); got {np.shape(actions)}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"actions must be integers; got dtype {a.dtype}")
    a = a.astype(np.int64, copy=False)
    if a.size and (a.min() < 0 or a.max() >= n_actions):
        raise ValueError(f"actions must lie in 0..{n_actions - 1}; got {a.min()}..{a.max()}")
    return a


def check_reset_args(slots: np.ndarray, designs: Sequence[Any], seeds: Sequence[int]) -> list[BlockDesign]:
    if len(designs) != len(slots) or len(seeds) != len(slots):
        raise ValueError(f"reset needs one design and one seed per slot; got {len(slots)} slots, "
                         f"{len(designs)} designs, {len(seeds)} seeds")
    return [played_design(check_design(d)) for d in designs]


def played_design(design: BlockDesign) -> BlockDesign:
    """The design as the control envs play it: each block in its canonical rotation and position,
    the blocks in canonical order (the design's key, :meth:`BlockDesignTask.design_key`).

    The game depends on neither, but a controller that sees the blocks' cells and turns them by
    its action would: trained on one rotation of a block, it misplays another, so a buffered
    design (stored as first met) would play worse than the same design as the design policy now
    builds it, and reusing the buffer would look worse than it is. Played canonically, every
    design with one key is one design to the controller too."""
    return tuple(sorted(pieces.canonical(b) for b in design))  # type: ignore[return-value]


def group_slots(slots: np.ndarray, designs: Sequence[BlockDesign]) -> list[tuple[BlockDesign, np.ndarray]]:
    """The slots grouped by design (so per-design tables are written once per distinct design)."""
    groups: dict[BlockDesign, list[int]] = {}
    for slot, d in zip(slots.tolist(), designs):
        groups.setdefault(d, []).append(slot)
    return [(d, np.array(ss, dtype=np.int64)) for d, ss in groups.items()]
