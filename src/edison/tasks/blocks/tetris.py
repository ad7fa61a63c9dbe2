"""Tetris with designed pieces: design the four blocks, then stack them for as long as possible.

Control: a ``width x height`` board (row 0 at the bottom). The piece to place is drawn uniformly
from the design's four blocks; an action picks a rotation ``k = a // width`` (clockwise quarter
turns) and the column ``a % width`` of the rotated piece's left edge, and the piece is dropped
straight down from above the board. Each placed piece earns +1, full rows are cleared, a piece
that would stick out of the top ends the episode with ``topout_penalty``, and ``max_placements``
placements end it by the time limit (so the best return is ``max_placements``).

Frames (:meth:`TetrisEnv.render`): the design's picture above the board, the piece the last step
placed in its block's colour.

Design (the paper's design MDP, appendix E.2.1): by default the four blocks start empty and are
built cell by cell, one square per block and design step, in 4 design steps; refining a buffered
design moves cells of its finished blocks. The null design (empty blocks) cannot be played, so it
is not itself an answer.

The default board, 5 wide and 12 tall, is one where the design decides the game, chosen by
measurement (``benchmarks/tetris_designs.py``: the controller alone trained on each fixed design,
100k steps, 2 seeds, results in ``benchmarks/results/tetris_designs/``): four T, four L or four J
blocks are played to the time limit (128), while four O blocks (which an untrained controller
survives longest with), four S, S Z S Z and the mixed designs top out (−69 to −88). On a
10 × 20 board almost any single piece type plays forever; it is one set of task arguments
away: ``width=10 height=20 null_blocks=["T","T","T","T"] design_steps=1`` (four T blocks, each
tetromino one cell move away, one design step).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import numpy as np

from edison.core.checks import as_slots, check_finite, check_int
from edison.core.task import ControlEnv, StepResult
from edison.tasks.blocks import draw, pieces
from edison.tasks.blocks.design import (
    DESIGN_CELLS,
    EMPTY,
    N_BLOCKS,
    BlockDesign,
    BlockDesignTask,
    as_actions,
    check_reset_args,
    design_vector,
    group_slots,
)

N_ROTATIONS = 4
MAX_WIDTH, MAX_HEIGHT = 64, 256


@lru_cache(maxsize=16384)
def _piece_tables(design: BlockDesign, width: int):
    """Per block and rotation: column offsets, row offsets (upwards), widths; the allowed actions."""
    dx = np.zeros((N_BLOCKS, N_ROTATIONS, pieces.BLOCK_CELLS), dtype=np.int64)
    dy = np.zeros_like(dx)
    pw = np.zeros((N_BLOCKS, N_ROTATIONS), dtype=np.int64)
    for p, mask in enumerate(design):
        for k in range(N_ROTATIONS):
            rb = pieces.rotated_block(mask, k)
            dx[p, k] = [c for _, c in rb.cells]
            dy[p, k] = [rb.height - 1 - r for r, _ in rb.cells]  # board rows count upwards
            pw[p, k] = rb.width
    cols = np.arange(width)
    ok = (cols[None, None, :] + pw[:, :, None] <= width).reshape(N_BLOCKS, N_ROTATIONS * width)
    cells = np.stack([pieces.cell_vector(b) for b in design])
    return dx, dy, pw, ok, cells


class TetrisEnv(ControlEnv):
    """``num_envs`` independent Tetris boards, stepped together in numpy."""

    def __init__(self, task: "TetrisTask", num_envs: int):
        check_int("num_envs", num_envs, 1)
        self.task = task
        self.num_envs = n = int(num_envs)
        self.width = w = task.width
        self.height = h = task.height
        self.max_placements = m = task.max_placements
        self.topout_penalty = float(task.topout_penalty)
        self.n_actions = N_ROTATIONS * w
        self.board = np.zeros((n, h, w), dtype=bool)
        self.heights = np.zeros((n, w), dtype=np.int64)
        self.placements = np.zeros(n, dtype=np.int64)
        self.seq = np.zeros((n, m), dtype=np.int64)
        self.running = np.zeros(n, dtype=bool)
        self.dx = np.zeros((n, N_BLOCKS, N_ROTATIONS, pieces.BLOCK_CELLS), dtype=np.int64)
        self.dy = np.zeros_like(self.dx)
        self.action_ok = np.zeros((n, N_BLOCKS, self.n_actions), dtype=bool)
        self.piece_cells = np.zeros((n, N_BLOCKS, pieces.N_CELLS), dtype=np.float32)
        self.design_x = np.zeros((n, DESIGN_CELLS), dtype=np.float32)
        self._rows = np.arange(h)
        self.designs: list[BlockDesign | None] = [None] * n  # per slot, for its frames
        self._drawn_board = np.zeros((n, h, w), dtype=bool)  # the board of the slot's last frame (or reset)
        self._drawn_placements = np.zeros(n, dtype=np.int64)  # and its placements then

    # -- ControlEnv ------------------------------------------------------------------------------
    def reset(self, slots, designs: Sequence[BlockDesign], seeds: Sequence[int]) -> None:
        s = as_slots(slots, self.num_envs)
        ds = check_reset_args(s, designs, seeds)
        for d, ss in group_slots(s, ds):
            dx, dy, _, ok, cells = _piece_tables(d, self.width)
            self.dx[ss] = dx
            self.dy[ss] = dy
            self.action_ok[ss] = ok
            self.piece_cells[ss] = cells
            self.design_x[ss] = design_vector(d)
        for slot, seed in zip(s.tolist(), seeds):
            self.seq[slot] = np.random.default_rng(int(seed)).integers(0, N_BLOCKS, size=self.max_placements)
        self.board[s] = False
        self.heights[s] = 0
        self.placements[s] = 0
        self.running[s] = True
        for slot, d in zip(s.tolist(), ds):
            self.designs[slot] = d
        self._drawn_board[s] = False
        self._drawn_placements[s] = 0

    def current_piece(self, slots) -> np.ndarray:
        """Index (into the design) of the piece each slot places next (the last one once ended)."""
        s = as_slots(slots, self.num_envs)
        return self.seq[s, np.minimum(self.placements[s], self.max_placements - 1)]

    def observe(self, slots) -> dict[str, np.ndarray]:
        s = as_slots(slots, self.num_envs)
        b = s.size
        h, w = self.height, self.width
        p = self.seq[s, np.minimum(self.placements[s], self.max_placements - 1)]
        x = np.empty((b, self.task.control_obs_dim), dtype=np.float32)
        o = 0
        x[:, o : o + h * w] = self.board[s].reshape(b, h * w)
        o += h * w
        x[:, o : o + w] = self.heights[s] * (1.0 / h)
        o += w
        x[:, o : o + N_BLOCKS] = 0.0
        x[np.arange(b), o + p] = 1.0
        o += N_BLOCKS
        x[:, o : o + pieces.N_CELLS] = self.piece_cells[s, p]
        o += pieces.N_CELLS
        x[:, o : o + DESIGN_CELLS] = self.design_x[s]
        o += DESIGN_CELLS
        x[:, o] = self.placements[s] * (1.0 / self.max_placements)
        mask = self.action_ok[s, p][:, None, :]
        return {"x": x, "mask": mask}

    def step(self, slots, actions) -> StepResult:
        s = as_slots(slots, self.num_envs)
        a = as_actions(actions, s.size, self.n_actions)
        if not self.running[s].all():
            bad = s[~self.running[s]].tolist()
            raise ValueError(f"slots {bad} have no running episode (reset them first)")
        h, w = self.height, self.width
        p = self.seq[s, self.placements[s]]
        if not self.action_ok[s, p, a].all():
            i = int(np.argmin(self.action_ok[s, p, a]))
            raise ValueError(
                f"action {int(a[i])} (rotation {int(a[i]) // w}, column {int(a[i]) % w}) does not fit the "
                f"{w}-wide board for the piece of slot {int(s[i])}"
            )
        k = a // w
        col = a % w
        dy = self.dy[s, p, k]  # [B, 4]
        cols = col[:, None] + self.dx[s, p, k]
        base = (self.heights[s[:, None], cols] - dy).max(axis=1)
        rows = base[:, None] + dy
        topout = rows.max(axis=1) >= h
        placed = ~topout
        lines = np.zeros(s.size, dtype=np.int64)
        if placed.any():
            sp = s[placed]
            self.board[sp[:, None], rows[placed], cols[placed]] = True
            boards = self.board[sp]
            full = boards.all(axis=2)  # [b, H]
            n_full = full.sum(axis=1)
            lines[placed] = n_full
            if n_full.any():
                c = n_full > 0
                f = full[c]
                order = np.argsort(f, axis=1, kind="stable")  # kept rows first, in order
                nb = np.take_along_axis(boards[c], order[:, :, None], axis=1)
                nb[self._rows[None, :] >= (h - n_full[c])[:, None]] = False
                boards[c] = nb
                self.board[sp[c]] = nb
            col_any = boards.any(axis=1)  # [b, W]
            top = h - np.argmax(boards[:, ::-1, :], axis=1)
            self.heights[sp] = np.where(col_any, top, 0)
            self.placements[sp] += 1
        truncated = placed & (self.placements[s] >= self.max_placements)
        self.running[s] = ~(topout | truncated)
        alive = placed.astype(np.float64)
        penalty = np.where(topout, self.topout_penalty, 0.0)
        return StepResult(
            reward=alive + penalty,
            terminated=topout,
            truncated=truncated,
            info={"reward_alive": alive, "reward_topout": penalty, "lines_cleared": lines},
        )

    def render(self, slot: int) -> np.ndarray:
        """The slot's frame: the design's picture (the task's ``render_design``) above the board,
        row 0 at the bottom; cells filled before the slot's previous frame (or its reset) grey, the
        cells filled since in the colour of the block that was to be placed then: the piece the
        last step placed, when called after every step."""
        i = int(as_slots([slot], self.num_envs)[0])
        if self.designs[i] is None:
            raise ValueError(f"slot {i} has no episode to draw (reset it first)")
        board = self.board[i].copy()
        piece = self.seq[i, min(int(self._drawn_placements[i]), self.max_placements - 1)]
        frame = draw.board_frame(self.task.render_design(self.designs[i]), board, self._drawn_board[i], piece)
        self._drawn_board[i] = board
        self._drawn_placements[i] = self.placements[i]
        return frame


class TetrisTask(BlockDesignTask):
    """Design four blocks, then play Tetris with them (see the module docstring)."""

    name = "tetris"
    train_defaults = {"steps": 150_000}

    def __init__(
        self,
        width: int = 5,
        height: int = 12,
        max_placements: int = 128,
        topout_penalty: float = -100.0,
        design_steps: int = 4,
        null_blocks: Sequence[str] = (EMPTY,) * N_BLOCKS,
    ):
        super().__init__(design_steps=design_steps, null_blocks=null_blocks)
        check_int("width", width, 3, MAX_WIDTH, "a rotated block can be 3 cells wide; the board is observed cell by cell")
        check_int("height", height, 4, MAX_HEIGHT, "a rotated block can be 3 cells tall and needs room to land")
        check_int("max_placements", max_placements, 1, 10**6, "it is the episode's time limit")
        topout_penalty = check_finite("topout_penalty", topout_penalty)
        self.width = int(width)
        self.height = int(height)
        self.max_placements = int(max_placements)
        self.topout_penalty = topout_penalty
        self.n_control_actions = N_ROTATIONS * self.width
        self.control_obs_dim = (
            self.height * self.width + self.width + N_BLOCKS + pieces.N_CELLS + DESIGN_CELLS + 1
        )

    def make_control_env(self, num_envs: int, suite: str = "train") -> TetrisEnv:
        if suite not in ("train", *self.eval_suites()):
            raise ValueError(f"unknown suite {suite!r} for tetris; choose 'train' or one of {self.eval_suites()}")
        return TetrisEnv(self, num_envs)
