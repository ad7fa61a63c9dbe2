"""Block masks, rotations, design moves and the shared block design (JSON, observations, pictures)."""

import itertools

import numpy as np
import pytest

import edison.tasks  # noqa: F401  (registers the tasks)
from edison.core.task import DesignError, make_task
from edison.tasks.blocks import pieces
from edison.tasks.blocks.design import BlockDesignTask
from edison.tasks.blocks.tetris import TetrisTask


# -- independent helpers (do not use the module under test) -----------------------------------
def bits_to_cells(mask):
    return {(i // 3, i % 3) for i in range(9) if mask >> i & 1}


def connected_by_flood(cs):
    cs = set(cs)
    if not cs:
        return False
    start = min(cs)
    seen, todo = {start}, [start]
    while todo:
        r, c = todo.pop()
        for nb in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if nb in cs and nb not in seen:
                seen.add(nb)
                todo.append(nb)
    return seen == cs


def brute_force_blocks():
    out = set()
    for combo in itertools.combinations(range(9), 4):
        cs = {(i // 3, i % 3) for i in combo}
        if connected_by_flood(cs):
            out.add(sum(1 << i for i in combo))
    return out


# -- masks ---------------------------------------------------------------------------------------
def test_valid_masks_match_brute_force_count_and_set():
    expected = brute_force_blocks()
    assert len(expected) == 36
    assert len(pieces.VALID_MASKS) == len(expected)
    assert set(pieces.VALID_MASKS) == expected


def test_all_enumerated_masks_are_connected_four_cells():
    for m in pieces.VALID_MASKS:
        assert pieces.is_connected(m)
        assert len(pieces.cells(m)) == 4
        assert pieces.is_block(m)


def test_is_connected_rejects_disconnected_and_empty():
    assert not pieces.is_connected(0)
    assert not pieces.is_connected(pieces.from_rows(["#.#", "...", "#.#"]))
    assert not pieces.is_connected(pieces.from_rows(["##.", "...", ".##"]))
    assert not pieces.is_connected(pieces.from_rows(["#..", ".#.", "..#"]))  # diagonal only
    assert pieces.is_connected(pieces.from_rows(["#..", "#..", "#.."]))
    for m in range(512):
        assert pieces.is_connected(m) == connected_by_flood(bits_to_cells(m))


def test_cells_and_rows_round_trip():
    m = pieces.from_rows([".#.", "##.", ".#."])
    assert pieces.cells(m) == [(0, 1), (1, 0), (1, 1), (2, 1)]
    assert pieces.to_rows(m) == [".#.", "##.", ".#."]
    assert pieces.from_cells(pieces.cells(m)) == m
    assert m == (1 << 1) | (1 << 3) | (1 << 4) | (1 << 7)


def test_rotate_clockwise_and_four_turns_identity():
    t = pieces.SHAPES["T"]  # ###/.#.
    assert pieces.to_rows(pieces.rotate(t, 1)) == [".#.", "##.", ".#."]
    assert pieces.to_rows(pieces.rotate(t, 2)) == [".#.", "###", "..."]
    assert pieces.to_rows(pieces.rotate(t, 3)) == ["#..", "##.", "#.."]
    for m in pieces.VALID_MASKS:
        n = pieces.normalise(m)
        assert pieces.rotate(n, 4) == n
        assert pieces.rotate(m, 4) == n
        assert pieces.rotate(pieces.rotate(n, 1), 3) == n
        assert len(pieces.cells(pieces.rotate(m, 1))) == 4


def test_normalise_moves_to_top_left():
    m = pieces.from_rows(["...", ".##", ".##"])
    assert pieces.normalise(m) == pieces.SHAPES["O"]
    for m in pieces.VALID_MASKS:
        cs = pieces.cells(pieces.normalise(m))
        assert min(r for r, _ in cs) == 0 and min(c for _, c in cs) == 0


def test_canonical_invariant_under_rotation_and_translation():
    for m in pieces.VALID_MASKS:
        c = pieces.canonical(m)
        for k in range(4):
            assert pieces.canonical(pieces.rotate(m, k)) == c
        cs = pieces.cells(pieces.normalise(m))
        h = max(r for r, _ in cs) + 1
        w = max(cc for _, cc in cs) + 1
        for dr in range(4 - h):
            for dc in range(4 - w):
                shifted = pieces.from_cells((r + dr, cc + dc) for r, cc in cs)
                assert pieces.canonical(shifted) == c
    # Exactly the six named tetrominoes (chiral pairs S/Z and L/J stay apart).
    assert len({pieces.canonical(m) for m in pieces.VALID_MASKS}) == 6
    assert {pieces.shape_name(m) for m in pieces.VALID_MASKS} == set("OTSZLJ")
    assert pieces.canonical(pieces.SHAPES["S"]) != pieces.canonical(pieces.SHAPES["Z"])
    assert pieces.canonical(pieces.SHAPES["L"]) != pieces.canonical(pieces.SHAPES["J"])


def test_rotated_block_of_l():
    L = pieces.SHAPES["L"]
    rb = [pieces.rotated_block(L, k) for k in range(4)]
    assert [(b.height, b.width) for b in rb] == [(3, 2), (2, 3), (3, 2), (2, 3)]
    assert rb[0].cells == ((0, 0), (1, 0), (2, 0), (2, 1))
    assert rb[1].cells == ((0, 0), (0, 1), (0, 2), (1, 0))
    assert rb[2].cells == ((0, 0), (0, 1), (1, 1), (2, 1))
    assert rb[3].cells == ((0, 2), (1, 0), (1, 1), (1, 2))


# -- design moves ------------------------------------------------------------------------------
def test_move_table_against_definition():
    assert pieces.N_MOVES == 21
    for m in pieces.VALID_MASKS:
        filled = [i for i in range(9) if m >> i & 1]
        empty = [i for i in range(9) if not m >> i & 1]
        assert pieces.MOVE_VALID[m, 0] and pieces.MOVE_RESULT[m, 0] == m
        n_valid = 0
        for i, src in enumerate(filled):
            for j, dst in enumerate(empty):
                a = 1 + 5 * i + j
                new = (m ^ (1 << src)) | (1 << dst)
                ok = connected_by_flood(bits_to_cells(new))
                assert bool(pieces.MOVE_VALID[m, a]) == ok, (m, a)
                if ok:
                    n_valid += 1
                    res = int(pieces.MOVE_RESULT[m, a])
                    assert res == new
                    assert bin(res).count("1") == 4
                    assert connected_by_flood(bits_to_cells(res))
                    assert bin(res ^ m).count("1") == 2
        assert n_valid >= 1  # every block can change


def test_move_function_and_errors():
    t = pieces.SHAPES["T"]  # cells 0,1,2,4; empty 3,5,6,7,8
    # Move cell 0 (top-left) to cell 3 (middle-left): the T becomes an S.
    a = 1 + 0 * 5 + 0
    assert pieces.to_rows(pieces.move(t, a)) == [".##", "##.", "..."]
    # Move the stem (filled index 3, cell 4) to cell 8: ###/.../..# is disconnected.
    bad = 1 + 3 * 5 + 4
    assert not pieces.MOVE_VALID[t, bad]
    with pytest.raises(ValueError, match="not allowed"):
        pieces.move(t, bad)
    with pytest.raises(ValueError, match="out of range"):
        pieces.move(t, 21)


# -- the block design task ---------------------------------------------------------------------
@pytest.fixture
def task():
    return TetrisTask(width=6, height=8, design_steps=3, null_blocks=("T",) * 4)  # the move-only design space


def test_null_design_and_validation(task):
    assert task.null_design() == (pieces.SHAPES["T"],) * 4
    t2 = TetrisTask(null_blocks=("O", "L", "S", "J"))
    assert t2.null_design() == tuple(pieces.SHAPES[n] for n in "OLSJ")
    assert t2.describe_design(t2.null_design()) == "O L S J"
    with pytest.raises(ValueError, match="unknown shape 'I'"):
        TetrisTask(null_blocks=("O", "O", "O", "I"))
    with pytest.raises(ValueError, match="4 shapes"):
        TetrisTask(null_blocks=("O", "O"))
    with pytest.raises(ValueError, match="design_steps"):
        TetrisTask(design_steps=-1)


def test_design_key_ignores_order_rotation_and_position(task):
    O, T, L = pieces.SHAPES["O"], pieces.SHAPES["T"], pieces.SHAPES["L"]
    d1 = (O, T, L, T)
    d2 = (pieces.rotate(T, 1), L << 1, O << 3, pieces.rotate(T, 2))  # L<<1, O<<3: shifted in the grid
    assert pieces.is_block(L << 1) and pieces.is_block(O << 3)
    assert task.design_key(d1) == task.design_key(d2)
    assert task.design_key(d1) != task.design_key((O, T, L, L))
    hash(task.design_key(d1))


def test_design_observe_layout(task):
    d = (pieces.SHAPES["O"], pieces.SHAPES["T"], pieces.SHAPES["L"], pieces.SHAPES["Z"])
    obs = task.design_observe([d, task.null_design()], 1)
    assert obs["x"].dtype == np.float32 and obs["x"].shape == (2, 36 + 3)
    assert obs["mask"].dtype == bool and obs["mask"].shape == (2, 4, 21)
    np.testing.assert_array_equal(obs["x"][0, :9], [1, 1, 0, 1, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(obs["x"][0, 9:18], [1, 1, 1, 0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(obs["x"][:, 36:], [[0, 1, 0], [0, 1, 0]])
    for b in range(4):
        np.testing.assert_array_equal(obs["mask"][0, b], pieces.MOVE_VALID[d[b]])
    with pytest.raises(ValueError):
        task.design_observe([d], 3)


def test_design_apply(task):
    d = task.null_design()
    acts = np.array([[0, 1, 0, 0], [0, 0, 0, 0]])
    out = task.design_apply([d, d], 0, acts)
    assert out[1] == d
    assert out[0][0] == d[0] and out[0][2:] == d[2:]
    assert pieces.to_rows(out[0][1]) == [".##", "##.", "..."]
    assert d == task.null_design()  # inputs untouched
    bad = np.array([[0, 0, 1 + 3 * 5 + 4, 0]])
    with pytest.raises(ValueError, match="design action 20 is not allowed for block 2 of design 0"):
        task.design_apply([d], 0, bad)
    with pytest.raises(ValueError, match="shape"):
        task.design_apply([d], 0, np.zeros((1, 3), dtype=int))
    with pytest.raises(ValueError, match="0..20"):
        task.design_apply([d], 0, np.full((1, 4), 21))


def test_random_design_walk_stays_valid(task):
    rng = np.random.default_rng(0)
    designs = [task.null_design()] * 32
    for step in range(30):
        obs = task.design_observe(designs, step % task.design_steps)
        acts = np.argmax(rng.random(obs["mask"].shape) * obs["mask"], axis=-1)
        designs = task.design_apply(designs, step % task.design_steps, acts)
        for d in designs:
            assert all(pieces.is_block(b) for b in d)
    assert len({task.design_key(d) for d in designs}) > 1


def test_design_json_round_trip(task):
    for seed in range(20):
        rng = np.random.default_rng(seed)
        d = tuple(int(v) for v in rng.choice(pieces.VALID_MASKS, size=4))
        data = task.design_to_json(d)
        assert len(data["blocks"]) == 4 and all(len(rows) == 3 for rows in data["blocks"])
        assert task.design_from_json(data) == d
    assert task.design_to_json((pieces.SHAPES["L"],) * 4)["blocks"][0] == ["#..", "#..", "##."]


@pytest.mark.parametrize(
    "data, message",
    [
        ([["##.", "##.", "..."]] * 4, '"blocks" list'),
        ({"block": []}, '"blocks" list'),
        ({"blocks": "##."}, "must be a list of 4 blocks"),
        ({"blocks": [["##.", "##.", "..."]] * 3}, "exactly 4 blocks; found 3"),
        ({"blocks": [["##.", "##.", "..."]] * 3 + ["##."]}, "block 3: expected a list of 3 row strings; found str"),
        ({"blocks": [["##.", "##.", "..."]] * 3 + [["##.", "##."]]}, "block 3: expected 3 rows; found 2"),
        ({"blocks": [["##.", "##.", "..."], ["##.", 7, "..."]] * 2}, "block 1, row 1: expected a string; found int"),
        ({"blocks": [["##.", "##..", "..."]] + [["##.", "##.", "..."]] * 3}, "block 0, row 1: expected 3 characters; found 4"),
        ({"blocks": [["##.", "##.", "..."]] * 2 + [["##.", "#x.", "..."]] * 2}, "block 2, row 1: only '#'"),
        ({"blocks": [["##.", "##.", "#.."]] + [["##.", "##.", "..."]] * 3}, "block 0: expected exactly 4 filled cells; found 5"),
        ({"blocks": [["##.", "##.", "..."]] * 3 + [["#.#", "...", "#.#"]]}, "block 3: the filled cells are not 4-connected"),
    ],
)
def test_design_from_json_errors(task, data, message):
    with pytest.raises(DesignError) as err:
        task.design_from_json(data)
    assert message in str(err.value)


def test_render_design(task):
    d = (pieces.SHAPES["O"], pieces.SHAPES["T"], pieces.SHAPES["L"], pieces.SHAPES["Z"])
    img = task.render_design(d)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[1] > 3 * img.shape[0]  # four blocks side by side
    # Each block's colour covers exactly 4 cells of the same size.
    colours, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
    assert len(colours) == 7  # background, empty cells, lines, 4 block colours
    per_colour = {tuple(int(v) for v in c): int(n) for c, n in zip(colours, counts)}
    block_counts = [per_colour[c] for c in ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40))]
    assert block_counts == [4 * 24 * 24] * 4
    # 5 empty cells per block, in the light grey.
    assert per_colour[(236, 236, 236)] == 4 * 5 * 24 * 24
    # The first block's top-left cell is filled (O), its bottom-right one is not.
    assert tuple(img[8 + 1 + 5, 8 + 1 + 5]) == (31, 119, 180)
    assert tuple(img[8 + 1 + 2 * 25 + 5, 8 + 1 + 2 * 25 + 5]) == (236, 236, 236)


def test_describe_design(task):
    assert task.describe_design(task.null_design()) == "T T T T"
    d = (pieces.SHAPES["O"], pieces.rotate(pieces.SHAPES["S"], 1), pieces.SHAPES["L"] << 1, pieces.SHAPES["J"])
    assert task.describe_design(d) == "O S L J"


def test_make_policy_and_registry(task):
    pol = task.make_policy((32, 32), seed=0)
    obs = task.design_observe([task.null_design()] * 3, 0)
    import torch

    acts, logp = pol.act("design", obs, False, torch.Generator().manual_seed(0))
    assert acts.shape == (3, 4)
    assert obs["mask"][np.arange(3)[:, None], np.arange(4)[None, :], acts].all()
    env = task.make_control_env(3)
    env.reset(np.arange(3), [task.null_design()] * 3, [0, 1, 2])
    cobs = env.observe(np.arange(3))
    cacts, _ = pol.act("control", cobs, True, torch.Generator().manual_seed(0))
    assert cacts.shape == (3, 1)
    env.step(np.arange(3), cacts)
    assert isinstance(make_task("tetris"), BlockDesignTask)
    assert isinstance(make_task("pattern"), BlockDesignTask)
