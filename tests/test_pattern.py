"""The pattern-matching task: IoU maths, returns, reachable perfect matches, the target family."""

import numpy as np
import pytest

from edison.tasks.blocks import pieces
from edison.tasks.blocks.design import played_design
from edison.tasks.blocks.pattern import PatternTask, block_cells_at, matching_rate, played_placement

O, T, S = (pieces.SHAPES[n] for n in "OTS")
# The env plays each design canonically (played_design), so the hand-made cases state their blocks
# in the pose and order they are played in: O, T and S are canonical as drawn, the L's canonical
# pose is "###/#.." (its drawing in pieces.SHAPES is this L turned 3 times), and the canonical
# order of these four is L T O S.
L = pieces.canonical(pieces.SHAPES["L"])
D = (L, T, O, S)


@pytest.fixture(scope="module")
def task():
    return PatternTask()


def grid(rows):
    return np.array([[ch == "#" for ch in row] for row in rows])


def test_matching_rate_on_hand_made_grids():
    target = grid(["##..", "##..", "....", "...."])
    assert matching_rate(target, target) == 1.0
    assert matching_rate(grid(["..##", "..##", "....", "...."]), target) == 0.0
    half = grid(["###.", "#...", "#...", "...."])  # 3 of 4 target cells, 2 extra: 3 / 6
    assert matching_rate(half, target) == pytest.approx(0.5)
    part = grid(["#...", "....", "....", "...."])
    assert matching_rate(part, target) == pytest.approx(0.25)
    empty = np.zeros((4, 4), dtype=bool)
    assert matching_rate(empty, empty) == 0.0
    assert matching_rate(empty, target) == 0.0
    batch = np.stack([target, half, empty])
    np.testing.assert_allclose(matching_rate(batch, np.stack([target] * 3)), [1.0, 0.5, 0.0])


def test_family_shape_and_determinism(task):
    assert task.train_targets.shape == (64, 6, 6) and task.heldout_targets.shape == (64, 6, 6)
    # Each target is pieces_per_target non-overlapping pieces: exactly 16 cells.
    np.testing.assert_array_equal(task.train_targets.sum(axis=(1, 2)), 16)
    np.testing.assert_array_equal(task.heldout_targets.sum(axis=(1, 2)), 16)
    again = PatternTask()
    np.testing.assert_array_equal(again.train_targets, task.train_targets)
    np.testing.assert_array_equal(again.heldout_targets, task.heldout_targets)
    assert again.train_placements == task.train_placements
    other = PatternTask(family_seed=1)
    assert not np.array_equal(other.train_targets, task.train_targets)
    assert len({t.tobytes() for t in task.train_targets}) > 50  # a varied family


def test_heldout_targets_differ_from_training(task):
    train = {t.tobytes() for t in task.train_targets}
    assert not any(t.tobytes() in train for t in task.heldout_targets)


def test_heldout_bumps_past_collisions():
    # Only 4 targets exist (one O on a 3x3 grid): held-out ones must avoid the training ones.
    small = PatternTask(size=3, pieces_per_target=1, generator=("O",) * 4, n_train_targets=2, n_heldout_targets=6)
    train = {t.tobytes() for t in small.train_targets}
    assert len(train) <= 2
    assert all(t.tobytes() not in train for t in small.heldout_targets)
    assert len(small.heldout_targets) == 6
    with pytest.raises(ValueError, match="held-out"):
        PatternTask(size=3, pieces_per_target=1, generator=("O",) * 4, n_train_targets=64, n_heldout_targets=2)


def test_hand_made_designs_are_played_as_given():
    assert played_design(D) == D
    assert pieces.to_rows(L) == ["###", "#..", "..."]


@pytest.fixture(scope="module")
def odd_generator_task():
    # A generator whose played form reorders it, turns its J and L and holds one shape twice.
    return PatternTask(generator=("J", "O", "L", "J"), n_train_targets=32, n_heldout_targets=32)


@pytest.mark.parametrize("which", ["task", "odd_generator_task"])
def test_replaying_generating_placements_reaches_perfect_match(which, request):
    task = request.getfixturevalue(which)
    assert task.generator_design() == played_design(task.generator_masks)
    for suite in task.eval_suites():
        targets = task.targets(suite)
        n = len(targets)
        env = task.make_control_env(n, suite)
        # The placements are the played generator's; the generator as named is played the same.
        designs = [task.generator_design() if i % 2 else task.generator_masks for i in range(n)]
        env.reset(np.arange(n), designs, list(range(n)))
        total = np.zeros(n)
        for step in range(task.pieces_per_target):
            acts = np.array([task.placement_action(*task.target_placements(suite, i)[step]) for i in range(n)])
            res = env.step(np.arange(n), acts[:, None])
            total += res.reward
            assert res.terminated.all() == (step == task.pieces_per_target - 1)
            assert not res.truncated.any()
        np.testing.assert_allclose(total, 1.0)
        np.testing.assert_allclose(res.info["matching_rate"], 1.0)
        np.testing.assert_array_equal(env.built.reshape(n, 6, 6), targets)


def test_played_placement_covers_the_same_cells():
    rng = np.random.default_rng(1)
    for _ in range(200):
        design = tuple(int(v) for v in rng.choice(pieces.VALID_MASKS, size=4))
        b, k = int(rng.integers(4)), int(rng.integers(4))
        j, q, r, c = played_placement(design, (b, k, 1, 2))
        assert (r, c) == (1, 2)
        np.testing.assert_array_equal(block_cells_at(played_design(design)[j], q, r, c, 6),
                                      block_cells_at(design[b], k, 1, 2, 6))


def test_return_equals_final_matching_rate(task):
    env = task.make_control_env(8)
    rng = np.random.default_rng(3)
    designs = [tuple(int(v) for v in rng.choice(pieces.VALID_MASKS, size=4)) for _ in range(8)]
    env.reset(np.arange(8), designs, list(range(100, 108)))
    total = np.zeros(8)
    for _ in range(4):
        obs = env.observe(np.arange(8))
        acts = np.argmax(rng.random(obs["mask"].shape) * obs["mask"], axis=-1)
        res = env.step(np.arange(8), acts)
        total += res.reward
    np.testing.assert_allclose(total, res.info["matching_rate"])
    targets = task.train_targets[np.arange(100, 108) % 64].reshape(8, -1)
    np.testing.assert_allclose(res.info["matching_rate"], matching_rate(env.built.reshape(8, 6, 6), targets.reshape(8, 6, 6)))
    assert res.terminated.all()
    with pytest.raises(ValueError, match="no running episode"):
        env.step(np.arange(8), acts)


def test_hand_made_episode_rewards():
    task = PatternTask(size=4, pieces_per_target=2, generator=("O", "O", "L", "T"), n_train_targets=4, n_heldout_targets=4)
    env = task.make_control_env(1)
    env.reset(np.array([0]), [D], [0])
    target = task.train_targets[0]
    # Place an O (block 2) at the top-left corner of the grid.
    res = env.step(np.array([0]), np.array([task.placement_action(2, 0, 0, 0)]))
    built = np.zeros((4, 4), dtype=bool)
    built[:2, :2] = True
    np.testing.assert_array_equal(env.built[0].reshape(4, 4), built)
    inter, union = (built & target).sum(), (built | target).sum()
    assert res.reward[0] == pytest.approx(inter / union)
    # The same O again changes nothing (union of cells): zero reward.
    res2 = env.step(np.array([0]), np.array([task.placement_action(2, 0, 0, 0)]))
    assert res2.reward[0] == 0.0 and res2.terminated[0]
    assert res2.info["matching_rate"][0] == pytest.approx(inter / union)


def test_action_decoding_and_masks():
    task = PatternTask(size=5, pieces_per_target=2, n_train_targets=2, n_heldout_targets=2)
    assert task.n_control_actions == 4 * 4 * 25
    env = task.make_control_env(1)
    env.reset(np.array([0]), [D], [0])
    mask = env.observe(np.array([0]))["mask"]
    assert mask.shape == (1, 1, 400) and mask.dtype == bool
    m = mask[0, 0].reshape(4, 4, 5, 5)  # block, rotation, row, col
    assert m[2].sum() == 4 * 4 * 4  # an O (block 2) fits at 4x4 positions in every rotation
    for k, (h, w) in enumerate([(2, 3), (3, 2), (2, 3), (3, 2)]):  # L (block 0, "###/#..")
        assert m[0, k].sum() == (6 - h) * (6 - w)
        assert m[0, k, 5 - h, 5 - w] and not m[0, k, 6 - h, 0] and not m[0, k, 0, 6 - w]
    # Block 0 (L) turned 3 times ("#../#../##.") with its top-left at row 2, column 1.
    a = 0 * 100 + 3 * 25 + 2 * 5 + 1
    assert a == task.placement_action(0, 3, 2, 1)
    env.step(np.array([0]), np.array([a]))
    expected = np.zeros((5, 5), dtype=bool)
    expected[2:5, 1] = True
    expected[4, 2] = True
    np.testing.assert_array_equal(env.built[0].reshape(5, 5), expected)
    with pytest.raises(ValueError, match="outside the grid"):
        env.step(np.array([0]), np.array([task.placement_action(2, 0, 4, 4)]))
    # Block 1 (T) turned once (".#/##/.#") with its top-left at row 0, column 2.
    a = 1 * 100 + 1 * 25 + 0 * 5 + 2
    assert a == task.placement_action(1, 1, 0, 2)
    env.step(np.array([0]), np.array([a]))
    expected[0:3, 3] = True
    expected[1, 2] = True
    np.testing.assert_array_equal(env.built[0].reshape(5, 5), expected)


def test_observation_layout(task):
    env = task.make_control_env(2)
    d = D
    env.reset(np.arange(2), [d, task.null_design()], [5, 64 + 7])
    obs = env.observe(np.arange(2))
    x = obs["x"]
    assert x.dtype == np.float32 and x.shape == (2, task.control_obs_dim) == (2, 36 * 3 + 36 + 4)
    t5, t7 = task.train_targets[5].reshape(-1), task.train_targets[7].reshape(-1)
    np.testing.assert_array_equal(x[0, :36], t5)
    np.testing.assert_array_equal(x[1, :36], t7)
    np.testing.assert_array_equal(x[0, 36:72], t5)  # nothing built: everything is missing
    np.testing.assert_array_equal(x[:, 72:108], 0.0)  # and nothing is in excess
    np.testing.assert_array_equal(x[0, 108:144], np.concatenate([pieces.cell_vector(b) for b in d]))
    np.testing.assert_array_equal(x[:, 144:], [[1, 0, 0, 0], [1, 0, 0, 0]])
    env.step(np.arange(2), np.array([0, 0]))
    x = env.observe(np.arange(2))["x"]
    np.testing.assert_array_equal(x[:, 144:], [[0, 1, 0, 0], [0, 1, 0, 0]])
    built = env.built[0]
    np.testing.assert_array_equal(x[0, 36:72], t5 & ~built)
    np.testing.assert_array_equal(x[0, 72:108], built & ~t5)
    assert built.sum() == 4


def test_suites_and_validation(task):
    assert task.eval_suites() == ["train_targets", "heldout_targets"]
    env = task.make_control_env(1, "heldout_targets")
    env.reset(np.array([0]), [task.null_design()], [3])
    np.testing.assert_array_equal(env.target[0].reshape(6, 6), task.heldout_targets[3])
    np.testing.assert_array_equal(task.make_control_env(1, "train").targets, task.make_control_env(1, "train_targets").targets)
    with pytest.raises(ValueError, match="suite"):
        task.make_control_env(1, "eval")
    with pytest.raises(ValueError, match="cannot fit"):
        PatternTask(size=3, pieces_per_target=3)
    with pytest.raises(ValueError, match="size"):
        PatternTask(size=2)
    with pytest.raises(ValueError, match="unknown block shape"):
        PatternTask(generator=("O", "L", "S", "I"))
    with pytest.raises(ValueError, match="4 shapes"):
        PatternTask(generator=("O", "L"))
