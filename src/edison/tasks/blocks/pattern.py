"""Pattern matching with designed blocks: design four blocks, then rebuild target pictures.

Each episode shows a target on a ``size x size`` grid, made of ``pieces_per_target`` copies of the
*generator* shapes (rotated, non-overlapping). The controller places ``pieces_per_target`` blocks of
its design (any block, any rotation, any position where it fits; placements are unioned) and the
return is the final matching rate, the intersection-over-union of what it built with the target.
The generator design reaches a perfect match on every target; other designs may not.

The env plays every design in canonical form (:func:`~.design.played_design`: each block in its
canonical pose, the blocks in canonical order), so a control action's block and rotation refer to
the design as played. Targets are drawn with the generator as named; the placements that built
them are kept as placements of the played generator (:meth:`PatternTask.generator_design`), so
replaying them through the env rebuilds the target.

Targets come in two seeded pools: pool 0 for training and pool 1, disjoint from pool 0, held out
for evaluation.

Frames (:meth:`PatternEnv.render`): the design's picture above the grid, built against the target.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import numpy as np

from edison.core.checks import as_slots, check_int
from edison.core.task import ControlEnv, StepResult
from edison.tasks.blocks import draw, pieces
from edison.tasks.blocks.design import (
    DESIGN_CELLS,
    N_BLOCKS,
    BlockDesign,
    BlockDesignTask,
    as_actions,
    check_reset_args,
    design_vector,
    group_slots,
    played_design,
)

N_ROTATIONS = 4
TRAIN_POOL, HELDOUT_POOL = 0, 1
_TRIES_PER_PIECE = 200
_RESTARTS_PER_TARGET = 50
_HELDOUT_BUMPS = 100

Placement = tuple[int, int, int, int]  # (block, rotation, row, column)


def matching_rate(built: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Intersection over union of boolean grids ``[..., size, size]`` (0 where both are empty)."""
    built = np.asarray(built, dtype=bool)
    target = np.asarray(target, dtype=bool)
    return _rate(built, target, axis=(-2, -1))


def _rate(built: np.ndarray, target: np.ndarray, axis) -> np.ndarray:
    inter = (built & target).sum(axis=axis)
    union = (built | target).sum(axis=axis)
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)


def block_cells_at(mask: int, k: int, r: int, c: int, size: int) -> np.ndarray | None:
    """The ``size x size`` grid covered by block ``mask`` turned ``k`` times with its bounding box's
    top-left at row ``r``, column ``c``; None if it does not fit."""
    rb = pieces.rotated_block(mask, k)
    if r < 0 or c < 0 or r + rb.height > size or c + rb.width > size:
        return None
    grid = np.zeros((size, size), dtype=bool)
    for dr, dc in rb.cells:
        grid[r + dr, c + dc] = True
    return grid


def generate_target(
    size: int, n_pieces: int, generator: Sequence[int], seed: Sequence[int]
) -> tuple[np.ndarray, tuple[Placement, ...]]:
    """One target: ``n_pieces`` non-overlapping generator blocks drawn with ``default_rng(seed)``.

    Returns the target grid and the placements ``(block, rotation, row, column)`` that built it.
    """
    rng = np.random.default_rng(list(seed))
    for _ in range(_RESTARTS_PER_TARGET):
        grid = np.zeros((size, size), dtype=bool)
        placements: list[Placement] = []
        for _ in range(n_pieces):
            for _ in range(_TRIES_PER_PIECE):
                b = int(rng.integers(len(generator)))
                k = int(rng.integers(N_ROTATIONS))
                rb = pieces.rotated_block(generator[b], k)
                r = int(rng.integers(size - rb.height + 1))
                c = int(rng.integers(size - rb.width + 1))
                cells = block_cells_at(generator[b], k, r, c, size)
                if not (cells & grid).any():
                    grid |= cells
                    placements.append((b, k, r, c))
                    break
            else:
                break  # this piece found no room: start the target again
        if len(placements) == n_pieces:
            return grid, tuple(placements)
    raise ValueError(
        f"could not fit {n_pieces} non-overlapping pieces on a {size}x{size} grid; "
        f"increase size or reduce pieces_per_target"
    )


def played_placement(design: Sequence[int], placement: Placement) -> Placement:
    """``placement`` of a block of ``design`` as the placement covering the same cells with the
    design as the control env plays it (:func:`~.design.played_design`): the index of the block's
    shape there and the rotation that turns its played pose into the same cells; row and column
    stay (a normalised rotation of one shape covers the same bounding box)."""
    b, k, r, c = placement
    played = played_design(tuple(int(m) for m in design))  # type: ignore[arg-type]
    turned = pieces.rotate(int(design[b]), k)
    j = played.index(pieces.canonical(int(design[b])))
    q = next(q for q in range(N_ROTATIONS) if pieces.rotate(played[j], q) == turned)
    return (j, q, r, c)


@lru_cache(maxsize=None)  # at most 36 blocks per grid size
def _block_table(mask: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """For one block, every (rotation, position): the cells it covers and whether it fits."""
    area = size * size
    cells = np.zeros((N_ROTATIONS, area, area), dtype=bool)
    ok = np.zeros((N_ROTATIONS, area), dtype=bool)
    for k in range(N_ROTATIONS):
        rb = pieces.rotated_block(mask, k)
        offsets = np.array([dr * size + dc for dr, dc in rb.cells])
        for r in range(size - rb.height + 1):
            for c in range(size - rb.width + 1):
                pos = r * size + c
                ok[k, pos] = True
                cells[k, pos, pos + offsets] = True
    return cells.reshape(-1, area), ok.reshape(-1)


@lru_cache(maxsize=256)
def _placement_table(design: BlockDesign, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every control action: the cells it covers ``[A, S*S]``, whether it fits ``[A]``, and
    the covered cells' indices ``[A, 4]`` (``S*S`` for an action that does not fit)."""
    tables = [_block_table(b, size) for b in design]
    cells = np.concatenate([c for c, _ in tables])
    ok = np.concatenate([o for _, o in tables])
    footprint = np.full((len(cells), pieces.BLOCK_CELLS), size * size, dtype=np.int16)
    rows, cols = np.nonzero(cells)
    footprint[ok] = cols.reshape(-1, pieces.BLOCK_CELLS)  # every fitting action covers 4 cells
    for arr in (cells, ok, footprint):
        arr.setflags(write=False)
    return cells, ok, footprint


class PatternEnv(ControlEnv):
    """``num_envs`` independent pattern-building episodes over one pool of targets."""

    def __init__(self, task: "PatternTask", num_envs: int, targets: np.ndarray):
        check_int("num_envs", num_envs, 1)
        self.task = task
        self.num_envs = n = int(num_envs)
        self.size = task.size
        self.area = a = task.size * task.size
        self.n_pieces = task.pieces_per_target
        self.n_actions = task.n_control_actions
        self.targets = targets.reshape(len(targets), a)
        self.target = np.zeros((n, a), dtype=bool)
        self.built = np.zeros((n, a), dtype=bool)
        self.steps = np.zeros(n, dtype=np.int64)
        self.rate = np.zeros(n, dtype=np.float64)
        self.target_index = np.zeros(n, dtype=np.int64)
        self.running = np.zeros(n, dtype=bool)
        self.cells = np.zeros((n, self.n_actions, a), dtype=bool)
        self.action_ok = np.zeros((n, self.n_actions), dtype=bool)
        self.footprint = np.zeros((n, self.n_actions, pieces.BLOCK_CELLS), dtype=np.int16)
        self.design_x = np.zeros((n, DESIGN_CELLS), dtype=np.float32)
        self.designs: list[BlockDesign | None] = [None] * n  # per slot, for its frames

    def reset(self, slots, designs: Sequence[BlockDesign], seeds: Sequence[int]) -> None:
        s = as_slots(slots, self.num_envs)
        ds = check_reset_args(s, designs, seeds)
        for d, ss in group_slots(s, ds):
            cells, ok, footprint = _placement_table(d, self.size)
            self.cells[ss] = cells
            self.action_ok[ss] = ok
            self.footprint[ss] = footprint
            self.design_x[ss] = design_vector(d)
        idx = np.array([int(seed) % len(self.targets) for seed in seeds], dtype=np.int64)
        self.target_index[s] = idx
        self.target[s] = self.targets[idx]
        self.built[s] = False
        self.steps[s] = 0
        self.rate[s] = 0.0
        self.running[s] = True
        for slot, d in zip(s.tolist(), ds):
            self.designs[slot] = d

    def observe(self, slots) -> dict[str, np.ndarray]:
        s = as_slots(slots, self.num_envs)
        b, a = s.size, self.area
        x = np.zeros((b, self.task.control_obs_dim), dtype=np.float32)
        target, built = self.target[s], self.built[s]
        # The target, what is still missing and what was built outside it (an MLP would otherwise
        # have to learn these cell-wise ANDs itself).
        x[:, :a] = target
        x[:, a : 2 * a] = target & ~built
        x[:, 2 * a : 3 * a] = built & ~target
        x[:, 3 * a : 3 * a + DESIGN_CELLS] = self.design_x[s]
        st = self.steps[s]
        live = st < self.n_pieces  # an ended episode shows no step
        x[np.arange(b)[live], 3 * a + DESIGN_CELLS + st[live]] = 1.0
        return {"x": x, "mask": self.action_ok[s][:, None, :], "footprint": self.footprint[s]}

    def step(self, slots, actions) -> StepResult:
        s = as_slots(slots, self.num_envs)
        act = as_actions(actions, s.size, self.n_actions)
        if not self.running[s].all():
            bad = s[~self.running[s]].tolist()
            raise ValueError(f"slots {bad} have no running episode (reset them first)")
        if not self.action_ok[s, act].all():
            i = int(np.argmin(self.action_ok[s, act]))
            raise ValueError(f"action {int(act[i])} places a block outside the grid in slot {int(s[i])}")
        built = self.built[s] | self.cells[s, act]
        self.built[s] = built
        rate = _rate(built, self.target[s], axis=-1)
        reward = rate - self.rate[s]
        self.rate[s] = rate
        self.steps[s] += 1
        terminated = self.steps[s] >= self.n_pieces
        self.running[s] = ~terminated
        return StepResult(
            reward=reward,
            terminated=terminated,
            truncated=np.zeros(s.size, dtype=bool),
            info={"matching_rate": rate},
        )

    def render(self, slot: int) -> np.ndarray:
        """The slot's frame: the design's picture (the task's ``render_design``) above the grid,
        target cells built green, target cells still missing pale, cells built outside the target red."""
        i = int(as_slots([slot], self.num_envs)[0])
        if self.designs[i] is None:
            raise ValueError(f"slot {i} has no episode to draw (reset it first)")
        s = self.size
        return draw.pattern_frame(self.task.render_design(self.designs[i]), self.built[i].reshape(s, s),
                                  self.target[i].reshape(s, s))


class PatternTask(BlockDesignTask):
    """Design four blocks, then rebuild seeded targets with them (see the module docstring)."""

    name = "pattern"
    #: Placement logits learn faster at a higher actor learning rate (seed 0, 150k steps: 0.98
    #: matching rate on training targets); 64 evaluation episodes cover the 64 targets of a pool.
    train_defaults = {"steps": 150_000, "lr": 1e-3, "eval_episodes": 64}

    def __init__(
        self,
        size: int = 6,
        pieces_per_target: int = 4,
        generator: Sequence[str] = ("O", "L", "S", "T"),
        n_train_targets: int = 64,
        n_heldout_targets: int = 64,
        family_seed: int = 0,
        design_steps: int = 1,
        null_blocks: Sequence[str] = ("T", "T", "T", "T"),
    ):
        super().__init__(design_steps=design_steps, null_blocks=null_blocks)
        check_int("size", size, 3, 32, "the grid is observed cell by cell and scored per placement")
        check_int("pieces_per_target", pieces_per_target, 1, 256)
        check_int("n_train_targets", n_train_targets, 1, 100_000)
        check_int("n_heldout_targets", n_heldout_targets, 1, 100_000)
        check_int("family_seed", family_seed, 0, 2**31 - 1)
        if pieces_per_target * pieces.BLOCK_CELLS > size * size:
            raise ValueError(
                f"{pieces_per_target} pieces of {pieces.BLOCK_CELLS} cells cannot fit a {size}x{size} grid; "
                f"increase size or reduce pieces_per_target"
            )
        if isinstance(generator, str) or len(generator) != N_BLOCKS:
            raise ValueError(f"generator must name {N_BLOCKS} shapes (it is a design); got {generator!r}")
        self.generator = tuple(generator)
        self.generator_masks = tuple(pieces.shape_mask(g) for g in self.generator)
        self.size = int(size)
        self.pieces_per_target = int(pieces_per_target)
        self.family_seed = int(family_seed)
        self.n_control_actions = N_BLOCKS * N_ROTATIONS * self.size * self.size
        self.control_obs_dim = 3 * self.size * self.size + DESIGN_CELLS + self.pieces_per_target
        self.control_cell_scores = self.size * self.size

        train = [self._generate(TRAIN_POOL, i) for i in range(int(n_train_targets))]
        seen = {g.tobytes() for g, _ in train}
        heldout = []
        n_h = int(n_heldout_targets)
        for i in range(n_h):
            for bump in range(_HELDOUT_BUMPS):
                grid, placed = self._generate(HELDOUT_POOL, i + bump * n_h)
                if grid.tobytes() not in seen:
                    heldout.append((grid, placed))
                    break
            else:
                raise ValueError(
                    f"could not find held-out targets that differ from the {n_train_targets} training targets; "
                    f"increase size or pieces_per_target, or use fewer training targets"
                )
        self.train_targets = np.stack([g for g, _ in train])
        self.train_placements = [p for _, p in train]
        self.heldout_targets = np.stack([g for g, _ in heldout])
        self.heldout_placements = [p for _, p in heldout]
        for arr in (self.train_targets, self.heldout_targets):
            arr.setflags(write=False)

    def _generate(self, pool: int, index: int) -> tuple[np.ndarray, tuple[Placement, ...]]:
        # Drawn with the generator as named (so the family does not depend on how the env plays
        # it), kept as placements of the generator as played.
        grid, placed = generate_target(
            self.size, self.pieces_per_target, self.generator_masks, (self.family_seed, pool, index)
        )
        return grid, tuple(played_placement(self.generator_masks, p) for p in placed)

    # -- targets -------------------------------------------------------------------------------
    def generator_design(self) -> BlockDesign:
        """The design the targets are made of, as the control env plays it (its canonical form;
        a perfect match is reachable with it): :meth:`target_placements` index its blocks."""
        return played_design(self.generator_masks)  # type: ignore[arg-type]

    def pool(self, suite: str) -> int:
        """The target pool a suite plays: 0 (training) or 1 (held-out)."""
        if suite in ("train", "train_targets"):
            return TRAIN_POOL
        if suite == "heldout_targets":
            return HELDOUT_POOL
        raise ValueError(f"unknown suite {suite!r} for pattern; choose 'train' or one of {self.eval_suites()}")

    def targets(self, suite: str) -> np.ndarray:
        """The suite's targets, bool ``[n, size, size]`` (row 0 at the top)."""
        return self.train_targets if self.pool(suite) == TRAIN_POOL else self.heldout_targets

    def target_placements(self, suite: str, index: int) -> tuple[Placement, ...]:
        """The placements ``(block, rotation, row, column)`` that built target ``index``, as
        placements of :meth:`generator_design` (the generator as played): replayed through
        :meth:`placement_action` they rebuild the target."""
        pl = self.train_placements if self.pool(suite) == TRAIN_POOL else self.heldout_placements
        return pl[index]

    def placement_action(self, block: int, rotation: int, row: int, col: int) -> int:
        """The control action placing ``block`` turned ``rotation`` times with its top-left at (row, col);
        ``block`` and ``rotation`` refer to the design as played (:func:`~.design.played_design`)."""
        s = self.size
        return ((block * N_ROTATIONS + rotation) * s + row) * s + col

    # -- DesignTask ----------------------------------------------------------------------------
    def eval_suites(self) -> list[str]:
        return ["train_targets", "heldout_targets"]

    def make_control_env(self, num_envs: int, suite: str = "train") -> PatternEnv:
        return PatternEnv(self, num_envs, self.targets(suite))
