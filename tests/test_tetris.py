"""The Tetris control environment against a naive one-board reference, plus hand-made cases."""

import numpy as np
import pytest

from edison.tasks.blocks import pieces
from edison.tasks.blocks.tetris import TetrisTask
from edison.tasks.blocks.design import played_design

O, T = pieces.SHAPES["O"], pieces.SHAPES["T"]
# The env plays each design canonically (played_design), so the hand-made cases state their blocks
# in the pose and order they are played in: O and T are canonical as drawn, the L's canonical pose
# is "###/#.." (its drawing in pieces.SHAPES, "#../#../##.", is this L turned 3 times).
L = pieces.canonical(pieces.SHAPES["L"])


# -- a scalar reference for one board ---------------------------------------------------------
def ref_rotations(mask):
    """Cells (row from the top, col) of the mask after k clockwise turns, moved to the top-left."""
    cs = [(i // 3, i % 3) for i in range(9) if mask >> i & 1]
    out = []
    for _ in range(4):
        r0 = min(r for r, _ in cs)
        c0 = min(c for _, c in cs)
        out.append(sorted((r - r0, c - c0) for r, c in cs))
        cs = [(c, -r) for r, c in cs]  # clockwise on screen (rows grow downwards)
    return out


class RefTetris:
    def __init__(self, width, height, max_placements, penalty, design, seed):
        self.w, self.h, self.m, self.penalty = width, height, max_placements, penalty
        self.board = [[0] * width for _ in range(height)]  # board[row][col], row 0 at the bottom
        self.seq = [int(v) for v in np.random.default_rng(seed).integers(0, 4, size=max_placements)]
        self.rot = [ref_rotations(b) for b in design]
        self.n = 0
        self.done = False

    def piece_cells(self, action):
        """(row upwards within the piece, col) of the current piece for an action."""
        k, col = divmod(action, self.w)
        cs = self.rot[self.seq[self.n]][k]
        h = max(r for r, _ in cs) + 1
        return [(h - 1 - r, col + c) for r, c in cs]

    def valid(self, action):
        k, col = divmod(action, self.w)
        cs = self.rot[self.seq[self.n]][k]
        return col + max(c for _, c in cs) + 1 <= self.w

    def free(self, cells, y):
        for r, c in cells:
            row = y + r
            if row < 0:
                return False
            if row < self.h and self.board[row][c]:
                return False
        return True

    def step(self, action):
        cells = self.piece_cells(action)
        y = self.h  # entirely above the board
        while self.free(cells, y - 1):
            y -= 1
        if any(y + r >= self.h for r, _ in cells):
            self.done = True
            return self.penalty, True, False, 0
        for r, c in cells:
            self.board[y + r][c] = 1
        kept = [row for row in self.board if not all(row)]
        lines = self.h - len(kept)
        self.board = kept + [[0] * self.w for _ in range(lines)]
        self.n += 1
        trunc = self.n == self.m
        self.done = trunc
        return 1.0, False, trunc, lines


# -- comparisons -------------------------------------------------------------------------------
@pytest.mark.parametrize("width, height, max_placements", [(10, 20, 60), (4, 6, 40), (3, 4, 25), (7, 9, 30)])
def test_matches_reference(width, height, max_placements):
    task = TetrisTask(width=width, height=height, max_placements=max_placements)
    n = 6
    env = task.make_control_env(n)
    rng = np.random.default_rng(width * 100 + height)
    refs = [None] * n
    next_seed = 0

    def start(slots):
        nonlocal next_seed
        designs = [tuple(int(v) for v in rng.choice(pieces.VALID_MASKS, size=4)) for _ in slots]
        seeds = list(range(next_seed, next_seed + len(slots)))
        next_seed += len(slots)
        env.reset(np.array(slots), designs, seeds)
        for s, d, sd in zip(slots, designs, seeds):
            refs[s] = RefTetris(width, height, max_placements, -100.0, played_design(d), sd)  # played canonically

    start(list(range(n)))
    stats = {"lines": 0, "topouts": 0, "truncs": 0}
    for _ in range(250):
        slots = np.flatnonzero(rng.random(n) < 0.7)
        if slots.size == 0:
            continue
        obs = env.observe(slots)
        actions = []
        for i, s in enumerate(slots):
            ref = refs[s]
            valid = [ref.valid(a) for a in range(4 * width)]
            np.testing.assert_array_equal(obs["mask"][i, 0], valid)
            assert obs["x"][i, width * height + width + ref.seq[ref.n]] == 1.0
            actions.append(int(rng.choice(np.flatnonzero(valid))))
        res = env.step(slots, np.array(actions))
        for i, s in enumerate(slots):
            r, term, trunc, lines = refs[s].step(actions[i])
            assert res.reward[i] == r
            assert res.terminated[i] == term
            assert res.truncated[i] == trunc
            assert res.info["lines_cleared"][i] == lines
            assert res.info["reward_alive"][i] + res.info["reward_topout"][i] == res.reward[i]
            np.testing.assert_array_equal(env.board[s], np.array(refs[s].board, dtype=bool))
            stats["lines"] += lines
            stats["topouts"] += term
            stats["truncs"] += trunc
        # Heights in the observation agree with the reference board.
        obs = env.observe(slots)
        for i, s in enumerate(slots):
            b = np.array(refs[s].board, dtype=bool)
            heights = [max((r + 1 for r in range(height) if b[r, c]), default=0) for c in range(width)]
            np.testing.assert_allclose(obs["x"][i, width * height : width * height + width], np.array(heights) / height)
            np.testing.assert_array_equal(obs["x"][i, : width * height], b.reshape(-1))
        done = [int(s) for s in slots if refs[s].done]
        if done:
            start(done)
    assert stats["topouts"] > 0  # the comparison went through the interesting cases
    if width <= 4:
        assert stats["lines"] > 0


# -- hand-made cases ---------------------------------------------------------------------------
def make_env(width, height, block, max_placements=128, n=1):
    task = TetrisTask(width=width, height=height, max_placements=max_placements)
    env = task.make_control_env(n)
    design = (block,) * 4
    assert played_design(design) == design  # the expectations are on the blocks as played
    env.reset(np.arange(n), [design] * n, list(range(n)))
    return task, env


def test_l_constant_is_the_played_pose():
    assert pieces.to_rows(L) == ["###", "#..", "..."]
    assert pieces.rotate(L, 3) == pieces.normalise(pieces.SHAPES["L"])


def test_single_line_clear():
    # A T (###/.#.) dropped on an empty 3-wide board fills row 1 and leaves its stem.
    _, env = make_env(3, 6, T)
    res = env.step(np.array([0]), np.array([0]))
    assert res.reward[0] == 1.0 and res.info["lines_cleared"][0] == 1
    expected = np.zeros((6, 3), dtype=bool)
    expected[0, 1] = True
    np.testing.assert_array_equal(env.board[0], expected)
    np.testing.assert_array_equal(env.heights[0], [0, 1, 0])


def test_double_line_clear():
    _, env = make_env(4, 6, O)
    r1 = env.step(np.array([0]), np.array([0]))
    assert r1.info["lines_cleared"][0] == 0 and env.board[0].sum() == 4
    r2 = env.step(np.array([0]), np.array([2]))
    assert r2.info["lines_cleared"][0] == 2
    assert not env.board[0].any()
    np.testing.assert_array_equal(env.heights[0], 0)


def test_clear_shifts_rows_above_down():
    # L turned 3 times ("#../#../##.") at column 0 on a 3-wide board: rows 0 ("##."), 1 ("#..")
    # and 2 ("#..").
    _, env = make_env(3, 8, L)
    env.step(np.array([0]), np.array([3 * 3 + 0]))
    # An L turned twice ("..#/###") at column 0 rests on the column-0 stack (row 3) and fills it.
    res = env.step(np.array([0]), np.array([2 * 3 + 0]))
    assert res.info["lines_cleared"][0] == 1
    b = env.board[0]
    # Row 3 was full and cleared; its overhang cell (row 4, column 2) moved down to row 3.
    assert b[:4].tolist() == [[True, True, False], [True, False, False], [True, False, False], [False, False, True]]
    assert not b[4:].any()


def test_topout_penalty_and_termination():
    _, env = make_env(3, 4, O)
    env.step(np.array([0]), np.array([0]))
    env.step(np.array([0]), np.array([0]))
    before = env.board[0].copy()
    res = env.step(np.array([0]), np.array([0]))
    assert res.reward[0] == -100.0 and res.terminated[0] and not res.truncated[0]
    assert res.info["reward_alive"][0] == 0.0 and res.info["reward_topout"][0] == -100.0
    np.testing.assert_array_equal(env.board[0], before)  # not placed
    obs = env.observe(np.array([0]))  # still observable
    assert obs["x"].shape == (1, 4 * 3 + 3 + 4 + 9 + 36 + 1)
    with pytest.raises(ValueError, match="no running episode"):
        env.step(np.array([0]), np.array([0]))


def test_custom_topout_penalty():
    task = TetrisTask(width=3, height=4, topout_penalty=-7.5)
    env = task.make_control_env(1)
    env.reset(np.array([0]), [(O,) * 4], [0])
    total = sum(env.step(np.array([0]), np.array([0])).reward[0] for _ in range(3))
    assert total == 2 - 7.5


def test_truncation_after_max_placements_gives_max_return():
    _, env = make_env(4, 6, O, max_placements=128, n=2)
    total = np.zeros(2)
    for i in range(128):
        res = env.step(np.arange(2), np.array([0, 0]) if i % 2 == 0 else np.array([2, 2]))
        total += res.reward
        assert not res.terminated.any()
        assert res.truncated.all() == (i == 127)
    np.testing.assert_array_equal(total, [128, 128])
    obs = env.observe(np.arange(2))
    np.testing.assert_allclose(obs["x"][:, -1], 1.0)
    with pytest.raises(ValueError):
        env.step(np.arange(2), np.array([0, 0]))


def test_rotations_of_l_land_as_expected():
    width, height = 6, 6
    expected = {  # (row from the bottom, col) of the L ("###/#..") turned k times, dropped at column 1
        0: {(0, 1), (1, 1), (1, 2), (1, 3)},  # ###/#..
        1: {(2, 1), (2, 2), (1, 2), (0, 2)},  # ##/.#/.#
        2: {(0, 1), (0, 2), (0, 3), (1, 3)},  # ..#/###
        3: {(0, 1), (0, 2), (1, 1), (2, 1)},  # #./#./##
    }
    for k, cells in expected.items():
        _, env = make_env(width, height, L)
        env.step(np.array([0]), np.array([k * width + 1]))
        got = {(int(r), int(c)) for r, c in zip(*np.nonzero(env.board[0]))}
        assert got == cells, k


def test_overhang_leaves_hole():
    # L turned once ("##/.#/.#") at column 0 hangs over column 0; an O at column 0 lands on top of it.
    task = TetrisTask(width=6, height=10)
    env = task.make_control_env(1)
    seed = next(s for s in range(100) if list(np.random.default_rng(s).integers(0, 4, size=2)) == [0, 1])
    d = (L, O, O, O)
    assert played_design(d) == d  # block 0 is the L, as played
    env.reset(np.array([0]), [d], [seed])
    env.step(np.array([0]), np.array([1 * 6 + 0]))
    env.step(np.array([0]), np.array([0]))
    b = env.board[0]
    assert not b[0, 0] and not b[1, 0]  # the holes stay empty
    assert b[3, 0] and b[3, 1] and b[4, 0] and b[4, 1]
    np.testing.assert_array_equal(env.heights[0], [5, 5, 0, 0, 0, 0])


def test_masks_follow_rotated_width():
    _, env = make_env(10, 20, L)
    mask = env.observe(np.array([0]))["mask"]
    assert mask.shape == (1, 1, 40) and mask.dtype == bool
    m = mask[0, 0].reshape(4, 10)
    for k, w in enumerate([3, 2, 3, 2]):  # the L "###/#..", turned k times
        np.testing.assert_array_equal(m[k], np.arange(10) + w <= 10)
    _, env = make_env(10, 20, O)
    m = env.observe(np.array([0]))["mask"][0, 0].reshape(4, 10)
    np.testing.assert_array_equal(m, np.tile(np.arange(10) <= 8, (4, 1)))
    with pytest.raises(ValueError, match="does not fit"):
        env.step(np.array([0]), np.array([9]))
    with pytest.raises(ValueError, match="0..39"):
        env.step(np.array([0]), np.array([40]))


def test_piece_sequence_and_observation_layout():
    task = TetrisTask(width=5, height=6, max_placements=10)
    d = (L, T, O, pieces.SHAPES["S"])
    assert played_design(d) == d  # observed as given
    env = task.make_control_env(2)
    # Slot 1 gets the same blocks in another order and pose: it is observed as played, too.
    env.reset(np.arange(2), [d, (O, T, pieces.SHAPES["L"], pieces.SHAPES["S"])], [11, 12])
    seq = np.random.default_rng(11).integers(0, 4, size=10)
    np.testing.assert_array_equal(env.seq[0], seq)
    obs = env.observe(np.array([0]))
    x = obs["x"][0]
    assert x.dtype == np.float32 and x.shape == (task.control_obs_dim,) == (30 + 5 + 4 + 9 + 36 + 1,)
    p = seq[0]
    np.testing.assert_array_equal(x[35:39], np.eye(4)[p])
    np.testing.assert_array_equal(x[39:48], pieces.cell_vector(d[p]))
    np.testing.assert_array_equal(x[48:84], np.concatenate([pieces.cell_vector(b) for b in d]))
    assert x[84] == 0.0
    x1 = env.observe(np.array([1]))["x"][0]
    p1 = np.random.default_rng(12).integers(0, 4, size=10)[0]
    np.testing.assert_array_equal(x1[39:48], pieces.cell_vector(d[p1]))
    np.testing.assert_array_equal(x1[48:84], x[48:84])


def test_argument_validation_and_suites():
    for kwargs, word in [({"width": 2}, "width"), ({"height": 3}, "height"), ({"max_placements": 0}, "max_placements")]:
        with pytest.raises(ValueError, match=word):
            TetrisTask(**kwargs)
    task = TetrisTask()
    task.make_control_env(2, "eval")
    with pytest.raises(ValueError, match="suite"):
        task.make_control_env(2, "heldout")
    env = task.make_control_env(2)
    with pytest.raises(ValueError, match="no running episode"):
        env.step(np.array([0]), np.array([0]))
    env.reset(np.arange(2), [(T, T, T, T)] * 2, [0, 1])
    with pytest.raises(ValueError, match="distinct"):
        env.step(np.array([1, 1]), np.array([0, 0]))
