"""Blocks built cell by cell from an empty null design (the paper's design MDP, appendix E.2.1)."""

import itertools
import json

import numpy as np
import pytest

from edison.core.buffer import DesignBuffer
from edison.core.evaluate import Evaluator
from edison.core.task import DesignError
from edison.tasks.blocks import pieces
from edison.tasks.blocks.pattern import PatternTask
from edison.tasks.blocks.tetris import TetrisTask

EMPTY4 = ("empty",) * 4


def _subsets_of_valid_blocks():
    """Brute force: every mask contained in some 4-connected 4-cell mask of the 3x3 grid."""
    valid = [m for m in range(512) if bin(m).count("1") == 4 and pieces.is_connected(m)]
    return {m for m in range(512) if any(m & v == m for v in valid)}


def test_extendable_is_every_subset_of_a_block():
    assert len(pieces.VALID_MASKS) == 36  # the six tetrominoes other than I, in every pose
    assert set(np.flatnonzero(pieces.EXTENDABLE).tolist()) == _subsets_of_valid_blocks()
    assert pieces.EXTENDABLE[0] and not pieces.EXTENDABLE[pieces.from_rows(["#.#", "...", "#.#"])]


def test_an_unfinished_block_only_places_squares_and_a_finished_one_only_moves():
    n = pieces.N_MOVES
    assert pieces.N_BUILD_ACTIONS == n + 9
    # The empty block may start on any of the 9 cells, and nothing else (no no-op).
    assert pieces.BUILD_VALID[0].tolist() == [False] * n + [True] * 9
    diag = pieces.from_rows(["#..", "...", "..#"])  # no tetromino of the 3x3 grid holds both corners
    assert not pieces.EXTENDABLE[diag]
    two = pieces.from_rows(["#..", "#..", "..."])
    ok = pieces.BUILD_VALID[two]
    assert not ok[:n].any()
    placed = {i for i in range(9) if ok[n + i]}
    assert placed == {i for i in range(9) if not two >> i & 1 and pieces.EXTENDABLE[two | 1 << i]}
    assert 8 not in placed  # cells (0,0), (1,0) and (2,2) are in no common tetromino of the grid
    for i in placed:
        assert pieces.BUILD_RESULT[two, n + i] == two | 1 << i
    for m in pieces.VALID_MASKS:
        assert (pieces.BUILD_VALID[m, :n] == pieces.MOVE_VALID[m]).all() and not pieces.BUILD_VALID[m, n:].any()
        assert (pieces.BUILD_RESULT[m, :n] == pieces.MOVE_RESULT[m]).all()


def test_four_design_steps_from_scratch_reach_every_block_and_only_blocks():
    task = TetrisTask(null_blocks=EMPTY4, design_steps=4)
    assert task.builds and task.n_design_actions == pieces.N_BUILD_ACTIONS
    assert not task.is_finished(task.null_design())
    reached = set()
    frontier = {0}
    for _ in range(4):
        frontier = {int(pieces.BUILD_RESULT[m, a]) for m in frontier
                    for a in np.flatnonzero(pieces.BUILD_VALID[m])}
    reached |= frontier
    assert reached == set(pieces.VALID_MASKS)
    rng = np.random.default_rng(0)
    designs = [task.null_design()] * 64
    for step in range(4):
        obs = task.design_observe(designs, step)
        assert obs["mask"].shape == (64, 4, pieces.N_BUILD_ACTIONS)
        acts = np.array([[rng.choice(np.flatnonzero(obs["mask"][i, b])) for b in range(4)] for i in range(64)])
        designs = task.design_apply(designs, step, acts)
        assert all(sum(bin(b).count("1") for b in d) == 4 * (step + 1) for d in designs)
    assert all(task.is_finished(d) for d in designs)
    with pytest.raises(ValueError, match="only places a square"):
        task.design_apply([task.null_design()], 0, np.zeros((1, 4), dtype=np.int64))


def test_build_settings_are_checked_and_the_move_space_is_unchanged_without_empty_blocks():
    with pytest.raises(ValueError, match="design_steps must be >= 4"):
        TetrisTask(null_blocks=EMPTY4, design_steps=3)
    with pytest.raises(ValueError, match="unknown shape"):
        TetrisTask(null_blocks=("T", "T", "T", "none"))
    old = TetrisTask(width=10, height=20, null_blocks=("T",) * 4, design_steps=1)  # the former default
    assert not old.builds and old.n_design_actions == pieces.N_MOVES
    assert old.design_observe([old.null_design()], 0)["mask"].shape == (1, 4, pieces.N_MOVES)
    new = TetrisTask()
    assert new.builds and new.design_steps == 4 and (new.width, new.height) == (5, 12)
    assert not new.is_finished(new.null_design())
    assert PatternTask(null_blocks=EMPTY4, design_steps=4).n_design_actions == pieces.N_BUILD_ACTIONS


def test_the_empty_null_design_round_trips_but_is_never_played_or_ranked():
    task = TetrisTask(null_blocks=EMPTY4, design_steps=4, width=6, height=8, max_placements=8)
    null = task.null_design()
    assert task.design_from_json(json.loads(json.dumps(task.design_to_json(null)))) == null
    env = task.make_control_env(1)
    with pytest.raises(DesignError):
        env.reset([0], [null], [0])
    buf = DesignBuffer(10, temperature=0.5, ema=0.3, key_fn=task.design_key)
    buf.insert(null, 0.0)
    o = (pieces.SHAPES["O"],) * 4
    buf.insert(o, -50.0)  # ranked below the null by value, yet the only playable one
    ev = Evaluator(task, episodes=2, top_k=3, seed=0)
    policy = task.make_policy([16], 0)
    ranked = ev.top(policy, buf)
    assert [r.design for r in ranked] == [o]
    metrics, design, ranked = ev.evaluate(policy, buf)
    assert task.is_finished(design) and np.isfinite(metrics["top1_return"])


def test_an_unplayable_null_design_never_enters_the_buffer(tmp_path):
    from edison.config import resolve
    from edison import training
    from edison.core.workers import make_scheduler

    build = TetrisTask(width=5, height=8, max_placements=16)
    cfg = resolve({}, {"task": "tetris", "method": "exploit", "steps": 600, "batch_size": 200, "minibatch": 100,
                       "epochs": 1, "hidden": [16, 16], "num_envs": 4, "eval_episodes": 2, "top_k": 2,
                       "reeval_every": 1, "task_args": {"width": 5, "height": 8, "max_placements": 16}})
    sched = make_scheduler(cfg, build)
    assert len(sched.buffer) == 0  # (d_null, 0) would outrank every design with a negative return
    arm, start = sched.choose(np.random.default_rng(0))
    assert start == build.null_design()  # nothing to reuse yet: the null design, whichever arm
    moves = TetrisTask(null_blocks=("T",) * 4, design_steps=1)
    assert [e.design for e in make_scheduler(cfg, moves).buffer.entries] == [moves.null_design()]
    t = training.start(cfg, tmp_path / "r", task=build)
    t.run()
    assert len(t.buffer) > 0 and all(build.is_finished(e.design) for e in t.buffer.entries)


@pytest.mark.parametrize("task", [TetrisTask(), PatternTask()], ids=["tetris", "pattern"])
def test_designs_with_one_key_are_one_design_to_the_controller(task):
    """The buffer keys a design by its blocks' shapes (rotation, position in the grid and order
    forgotten) and replays the design it stored first; the control env must then play every
    design of a key alike, or a controller trained on one rotation misplays the stored one."""
    rng = np.random.default_rng(0)
    l_block, t_block, o_block, s_block = (pieces.shape_mask(n) for n in ("L", "T", "O", "S"))
    a = (l_block, t_block, o_block, s_block)
    # the same shapes, each turned and shifted in its grid, in another order
    b = (pieces.rotate(s_block, 1), pieces.rotate(t_block, 2), o_block, pieces.rotate(l_block, 3))
    assert task.design_key(a) == task.design_key(b) and a != b
    n = 4
    env_a, env_b = task.make_control_env(n), task.make_control_env(n)
    env_a.reset(np.arange(n), [a] * n, list(range(n)))
    env_b.reset(np.arange(n), [b] * n, list(range(n)))
    slots = np.arange(n)
    for _ in range(30):
        oa, ob = env_a.observe(slots), env_b.observe(slots)
        assert oa.keys() == ob.keys()
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k], err_msg=k)
        mask = oa["mask"][:, 0, :]
        actions = np.array([rng.choice(np.flatnonzero(m)) for m in mask])
        ra, rb = env_a.step(slots, actions), env_b.step(slots, actions)
        np.testing.assert_array_equal(ra.reward, rb.reward)
        np.testing.assert_array_equal(ra.terminated, rb.terminated)
        done = np.flatnonzero(ra.terminated | ra.truncated)
        if done.size:
            seeds = list(range(100, 100 + done.size))
            env_a.reset(done, [a] * done.size, seeds)
            env_b.reset(done, [b] * done.size, seeds)
