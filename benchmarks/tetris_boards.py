"""Which Tetris boards make the design matter? A screen with two fixed controllers per design.

For each candidate board and each fixed design, two controllers play the task's own
``TetrisEnv`` on the same piece sequences:

* ``random``: uniformly random valid placements, what an untrained policy roughly does;
* ``greedy``: a one-piece look-ahead with a hand-weighted board score (rows cleared, holes,
  aggregate height, bumpiness: the classic features of Tetris heuristics), a stand-in for a
  well-trained controller.

A board where design matters has designs that the greedy controller plays to the time limit
(return = ``max_placements``) and designs that it cannot, and ideally a design that the random
controller survives longest with but that does not solve the board (the trap the paper's method
has to escape). This only screens boards; the fixed-design table with trained controllers is
``edison train --design`` per design.

    python benchmarks/tetris_boards.py --boards 10x20,7x12,6x10,5x12 --episodes 16
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from edison.tasks.blocks import pieces
from edison.tasks.blocks.tetris import TetrisTask

DESIGNS = {
    "OOOO": "O O O O", "TTTT": "T T T T", "LLLL": "L L L L", "JJJJ": "J J J J", "SSSS": "S S S S",
    "ZZZZ": "Z Z Z Z", "SZSZ": "S Z S Z", "LJLJ": "L J L J", "OTLJ": "O T L J", "OOLJ": "O O L J",
    "TTLJ": "T T L J", "OSZT": "O S Z T",
}
WEIGHTS = {"lines": 0.76, "height": -0.51, "holes": -0.36, "bumpiness": -0.18}


def _features(board: np.ndarray) -> tuple[float, float, float]:
    """Aggregate height, holes (empty cells below a column's top) and bumpiness of a board
    (``board[row, col]``, row 0 at the bottom)."""
    h, w = board.shape
    any_col = board.any(axis=0)
    top = np.where(any_col, h - np.argmax(board[::-1], axis=0), 0)
    filled = board.sum(axis=0)
    return float(top.sum()), float((top - filled).sum()), float(np.abs(np.diff(top)).sum())


def _place(board: np.ndarray, heights: np.ndarray, dx, dy, col: int) -> tuple[np.ndarray, int] | None:
    """The board after dropping a piece (offsets dx, dy) at column ``col``, and the rows cleared;
    None on a top-out. Mirrors ``TetrisEnv.step`` for one board."""
    h = board.shape[0]
    cols = col + dx
    base = int((heights[cols] - dy).max())
    rows = base + dy
    if rows.max() >= h:
        return None
    b = board.copy()
    b[rows, cols] = True
    full = b.all(axis=1)
    n = int(full.sum())
    if n:
        b = np.concatenate([b[~full], np.zeros((n, b.shape[1]), dtype=bool)])
    return b, n


def greedy_action(env, slot: int) -> int:
    """The valid action with the best board score after placing the current piece."""
    p = int(env.current_piece([slot])[0])
    w = env.width
    best, best_a = -np.inf, None
    ok = env.action_ok[slot, p]
    for a in np.flatnonzero(ok):
        k, col = divmod(int(a), w)
        out = _place(env.board[slot], env.heights[slot], env.dx[slot, p, k], env.dy[slot, p, k], col)
        if out is None:
            score = -1e9
        else:
            agg, holes, bump = _features(out[0])
            score = (WEIGHTS["lines"] * out[1] + WEIGHTS["height"] * agg + WEIGHTS["holes"] * holes
                     + WEIGHTS["bumpiness"] * bump)
        if score > best:
            best, best_a = score, int(a)
    return best_a


def play(task: TetrisTask, design, episodes: int, controller: str, seed: int = 0) -> np.ndarray:
    """Returns of ``episodes`` episodes of ``design`` under a fixed controller."""
    env = task.make_control_env(episodes)
    slots = np.arange(episodes)
    env.reset(slots, [design] * episodes, [seed * 100_003 + i for i in range(episodes)])
    rng = np.random.default_rng(seed)
    ret = np.zeros(episodes)
    while env.running.any():
        s = np.flatnonzero(env.running)
        if controller == "random":
            mask = env.observe(s)["mask"][:, 0]
            a = np.array([rng.choice(np.flatnonzero(m)) for m in mask])
        else:
            a = np.array([greedy_action(env, int(i)) for i in s])
        r = env.step(s, a)
        ret[s] += r.reward
    return ret


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--boards", default="10x20,8x12,7x12,6x10,5x12,5x8")
    ap.add_argument("--designs", default=",".join(DESIGNS))
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--max-placements", type=int, default=128)
    ap.add_argument("--json", default=None, help="write the table to this file")
    args = ap.parse_args()
    out = {}
    for board in args.boards.split(","):
        w, h = map(int, board.lower().split("x"))
        task = TetrisTask(width=w, height=h, max_placements=args.max_placements)
        print(f"\nboard {w} wide x {h} tall, {args.episodes} episodes, max return {args.max_placements}")
        print(f"{'design':>6} {'random':>14} {'greedy':>14} {'greedy solved':>14}")
        t0 = time.time()
        rows = {}
        for name in args.designs.split(","):
            design = tuple(pieces.SHAPES[c] for c in DESIGNS[name].split())
            rnd = play(task, design, args.episodes, "random")
            gr = play(task, design, args.episodes, "greedy")
            solved = float(np.mean(gr >= args.max_placements))
            rows[name] = {"random_mean": float(rnd.mean()), "greedy_mean": float(gr.mean()), "greedy_solved": solved}
            print(f"{name:>6} {rnd.mean():>9.1f} ±{rnd.std():>4.0f} {gr.mean():>9.1f} ±{gr.std():>4.0f} {solved:>14.2f}")
        out[board] = rows
        print(f"({time.time() - t0:.0f} s)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()
