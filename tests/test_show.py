"""Pictures and animations of a run's best designs, from tiny real runs (a robot, Tetris, the example task),
and the tasks' frames (ControlEnv.render) they are made of."""

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image, ImageSequence

import edison.tasks  # noqa: F401
from edison.config import Config, resolve
from edison.core.rollout import run_episodes
from edison.core.task import ControlEnv, RenderError, make_task
from edison.runs import load_run
from edison.training import train
from edison.show import show_run
from edison.tasks.blocks.design import played_design
from edison.tasks.blocks.draw import BOARD_COLOURS, PATTERN_COLOURS
from edison.tasks.robots import body as rb
from jumper import JumperEnv, JumperTask

ROBOT = {"steps": 400, "batch_size": 200, "num_envs": 4, "minibatch": 100, "epochs": 1, "eval_episodes": 1,
         "top_k": 2, "restart_min": 1, "workers": 1, "torch_threads": 1}  # tiny runs start their trajectories one by one
ROBOT_ARGS = {"max_episode_steps": 30, "skeleton_steps": 2, "attribute_steps": 1}
TETRIS = {"steps": 1500, "batch_size": 500, "minibatch": 250, "epochs": 2, "hidden": [32, 32], "eval_episodes": 2,
          "top_k": 2, "num_envs": 8}
TETRIS_ARGS = {"height": 8}


def gif_frames(path):
    with Image.open(path) as im:
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]


def png(path):
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB")), im.size


def replay(run, task, result, seed):
    """The best design's return from an independently loaded policy through run_episodes."""
    trainer = load_run(run, task=task)
    design = task.design_from_json(result["designs"][0]["design"])
    env = task.make_control_env(1, result["suite"])
    return float(run_episodes(task, env, trainer.policy, [design], [seed])[0])


# Rendering runs in a fresh interpreter: MuJoCo cannot make a render context in a process where
# one already failed (mujoco imported before MUJOCO_GL was set, say), as it may have in this one.
SHOW_SCRIPT = """
import json, sys
from edison.show import show_run
run = sys.argv[1]
a = show_run(run, top=2, frames=8, fps=10, size=(160, 120), episode_seed=5)
show_run(run, out_dir=run + "/show_all", top=2, frames=1, size=(48, 36))
b = show_run(run, out_dir=run + "/show_all", top=1, frames=40, size=(48, 36), rerank=False)
print(json.dumps([a, b]))
"""


@pytest.fixture(scope="module")
def robot_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("robot") / "run"
    task = make_task("locomotion2d", **ROBOT_ARGS)
    train(resolve(task.train_defaults, {"task": "locomotion2d", "task_args": dict(ROBOT_ARGS), **ROBOT}), run,
          task=task)
    return run


@pytest.fixture(scope="module")
def robot_shows(robot_run):
    done = subprocess.run([sys.executable, "-c", SHOW_SCRIPT, str(robot_run)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_robot_pictures_and_animation(robot_run, robot_shows):
    r = robot_shows[0]
    out = robot_run / "show"
    assert r["out_dir"] == str(out) and r["ranking"] == "re-evaluated"
    assert r["pngs"] == [str(out / "design_1.png"), str(out / "design_2.png")]
    rets = [d["eval_return"] for d in r["designs"]]
    assert rets == sorted(rets, reverse=True)
    # the same design and seed through run_episodes, with the policy resumed separately
    task = make_task("locomotion2d", **ROBOT_ARGS)
    assert r["episode_return"] == replay(robot_run, task, r, 5)
    assert 1 <= r["episode_steps"] <= 30 and r["episode_end"] in ("terminated", "truncated")
    if r["pictures"] != "RobotEnv.render":
        assert r["gif"] is None and r["skipped"]["best.gif"]
        pytest.skip(f"no MuJoCo offscreen rendering here: {r['skipped']['best.gif']}")
    for p in r["pngs"]:
        img, size = png(p)
        assert size == (160, 120)
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10  # a scene, not a blank frame
    frames = gif_frames(r["gif"])
    assert len(frames) == r["frames"] == min(8, r["episode_steps"])
    assert frames[0].shape == (120, 160, 3)
    assert r["frame_ms"] == 100 and r["render_s_per_frame"] > 0 and r["renderer"] == "RobotEnv.render"
    assert not np.array_equal(frames[0], frames[-1])
    with Image.open(r["gif"]) as im:
        assert im.info["duration"] == 100 and im.info["loop"] == 0
    if r["mp4"] is not None:
        with open(r["mp4"], "rb") as f:
            assert f.read(12)[4:8] == b"ftyp"
    else:
        assert r["skipped"]["best.mp4"]
    assert not any(p.name.startswith(".best") for p in out.iterdir())  # no partial video left behind


def test_robot_animation_stops_with_the_episode(robot_run, robot_shows):
    r = robot_shows[1]
    out = robot_run / "show_all"
    assert r["ranking"] == "saved"
    assert not (out / "design_2.png").exists()  # outputs of the earlier call are gone
    saved = json.loads((robot_run / "designs" / "best_1.json").read_text())
    assert r["designs"][0]["design"] == saved["design"]
    if r["gif"] is None:
        pytest.skip(f"no MuJoCo offscreen rendering here: {r['skipped']['best.gif']}")
    assert r["episode_steps"] <= 30 < 40
    assert len(gif_frames(r["gif"])) == r["frames"] == r["episode_steps"]
    assert r["shown_return"] == r["episode_return"]


def test_robot_show_in_this_process_renders_or_says_why(robot_run, tmp_path):
    r = show_run(robot_run, out_dir=tmp_path, top=1, frames=3, size=(64, 48), episode_seed=5)
    assert (tmp_path / "design_1.png").is_file()
    if r["gif"] is None:
        assert "MuJoCo" in r["skipped"]["best.gif"] or "OpenGL" in r["skipped"]["best.gif"]
    else:
        assert len(gif_frames(r["gif"])) == r["frames"] == min(3, r["episode_steps"])
    assert r["episode_return"] == replay(robot_run, make_task("locomotion2d", **ROBOT_ARGS), r, 5)


def test_tetris_pictures_and_board_animation(tmp_path):
    run = tmp_path / "run"
    task = make_task("tetris", **TETRIS_ARGS)
    train(resolve(task.train_defaults, {"task": "tetris", "task_args": dict(TETRIS_ARGS), **TETRIS}), run, task=task)
    r = show_run(run, top=2, frames=6, episode_seed=3)
    assert len(r["pngs"]) == 2 and r["pictures"] == "render_design"
    for p, d in zip(r["pngs"], r["designs"]):
        img, _ = png(p)
        assert np.array_equal(img, task.render_design(task.design_from_json(d["design"])))
    assert r["renderer"] == "TetrisEnv.render"
    frames = gif_frames(r["gif"])
    assert len(frames) == r["frames"] == min(6, r["episode_steps"])
    assert all(f.shape == frames[0].shape for f in frames)
    assert not np.array_equal(frames[0], frames[-1]) or len(frames) == 1
    assert r["episode_return"] == replay(run, make_task("tetris", **TETRIS_ARGS), r, 3)


@pytest.fixture(scope="module")
def jumper_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("jumper") / "run"
    cfg = resolve(JumperTask.train_defaults, {"task": "jumper", "steps": 1000, "batch_size": 500, "minibatch": 250,
                                              "epochs": 1, "hidden": [16], "num_envs": 4, "eval_episodes": 1,
                                              "top_k": 2})
    train(cfg, run, task=JumperTask())
    return run


def test_task_without_frames_gets_pictures_only(jumper_run):
    run = jumper_run
    r = show_run(run, top=5, frames=10)
    assert r["gif"] is None and "no frame renderer" in r["skipped"]["best.gif"]
    assert "JumperEnv" in r["skipped"]["best.gif"] and "render(self, slot)" in r["skipped"]["best.gif"]
    assert not (run / "show" / "best.gif").exists()
    assert 1 <= len(r["pngs"]) <= 5 and all((run / "show" / f"design_{k}.png").is_file()
                                          for k in range(1, len(r["pngs"]) + 1))
    assert r["frames"] == 0 and r["episode_return"] == replay(run, JumperTask(), r, 0)


def test_not_a_run_folder(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        show_run(tmp_path / "missing")
    with pytest.raises(ValueError, match="config.json"):
        show_run(tmp_path)
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ValueError, match="not a folder"):
        show_run(tmp_path / "notes.txt")
    cfg = resolve(JumperTask.train_defaults, {"task": "jumper"})
    (tmp_path / "config.json").write_text(json.dumps(cfg.to_json()))
    with pytest.raises(ValueError, match="no checkpoint"):
        show_run(tmp_path)
    with pytest.raises(ValueError, match="top"):
        show_run(tmp_path, top=0)


# -- a task of one's own: frames through render(slot) alone ----------------------------------------------------
class FramedJumperEnv(JumperEnv):
    """The example's env plus a frame: the line from the start to past the goal, the robot a red square."""

    def render(self, slot):
        img = np.full((12, 6 * (self.goal + self.max_jump + 1), 3), 255, dtype=np.uint8)
        x = 6 * int(self.pos[slot])
        img[3:9, x : x + 6] = (200, 0, 0)
        return img


class FramedJumperTask(JumperTask):
    def make_control_env(self, num_envs, suite="train"):
        return FramedJumperEnv(num_envs, self.goal, self.max_jump, self.max_steps)


def test_a_task_of_ones_own_gets_an_animation_from_render_alone(jumper_run, tmp_path):
    r = show_run(jumper_run, out_dir=tmp_path, top=2, frames=10, fps=20, task=FramedJumperTask())
    assert r["renderer"] == "FramedJumperEnv.render" and r["pictures"] == "render_design"
    frames = gif_frames(tmp_path / "best.gif")
    assert len(frames) == r["frames"] == min(10, r["episode_steps"]) >= 1
    assert frames[0].shape == (12, 6 * (12 + 6 + 1), 3) and r["frame_ms"] == 50
    # where the robot stands: the red square of the last frame is where the episode left it
    env = FramedJumperEnv(1, 12, 6, 20)
    design = JumperTask().design_from_json(r["designs"][0]["design"])
    env.reset([0], [design], [0])
    trainer = load_run(jumper_run, task=JumperTask())
    for _ in range(r["frames"]):
        env.step([0], trainer.policy.act("control", env.observe([0]), True, None)[0])
    red = (frames[-1][6, :, 0] > 150) & (frames[-1][6, :, 1] < 80)
    assert red.any() and np.flatnonzero(red).min() // 6 == min(int(env.pos[0]), 12 + 6)


def test_a_control_env_without_render_says_what_to_implement():
    env = JumperTask().make_control_env(1)
    with pytest.raises(NotImplementedError, match=r"jumper\.JumperEnv has no frame renderer.*render\(self, slot\)"):
        env.render(0)
    assert ControlEnv.picture_at_reset is False and ControlEnv.render_size is None


# -- the block tasks' frames ----------------------------------------------------------------------------------
TETROMINOES = {"blocks": [["###", "#..", "..."], ["##.", "##.", "..."], ["###", ".#.", "..."], ["#..", "###", "..."]]}


def board_cells(task, frame, design_picture):
    """The colour at the centre of every board cell of a Tetris frame, ``[height, width, 3]``, row 0 at the bottom."""
    h, w = task.height, task.width
    px = max(6, min(20, 240 // max(h, w)))
    step = px + 1
    y0 = 22 + design_picture.shape[0] + 8  # below the caption band, the design and the margin
    x0 = (frame.shape[1] - (w * step + 1)) // 2
    ys = y0 + 1 + (h - 1 - np.arange(h)) * step + px // 2
    xs = x0 + 1 + np.arange(w) * step + px // 2
    return frame[ys[:, None], xs[None, :]]


def colour_index(cells, colours):
    match = (cells[..., None, :] == colours[None, None]).all(axis=-1)
    assert match.any(axis=-1).all(), "a cell of another colour"
    return match.argmax(axis=-1)


def test_tetris_frame_shows_the_board_and_the_piece_just_placed():
    task = make_task("tetris", height=8)
    design = task.design_from_json(TETROMINOES)
    assert played_design(design) != design  # the frame shows the design as played, not as given
    picture = task.render_design(played_design(design))
    env = task.make_control_env(2)
    env.reset([0, 1], [design, design], [3, 4])
    empty = env.render(0)
    assert empty.dtype == np.uint8 and empty.ndim == 3 and empty.shape[2] == 3
    assert np.array_equal(empty[22 : 22 + picture.shape[0], 8 : 8 + picture.shape[1]], picture)  # the design on top
    assert (colour_index(board_cells(task, empty, picture), BOARD_COLOURS) == 0).all()
    placed = []
    for t in range(3):
        piece = int(env.current_piece([0])[0])
        action = int(np.flatnonzero(env.observe([0])["mask"][0, 0])[2 * t])
        res = env.step([0], [action])
        assert not res.terminated[0]
        frame = env.render(0)
        assert frame.shape == empty.shape and not np.array_equal(frame, empty)
        idx = colour_index(board_cells(task, frame, picture), BOARD_COLOURS)
        board = env.board[0]
        assert ((idx > 0) == board).all()  # the picture is the board
        new = board & ~np.isin(np.arange(board.size).reshape(board.shape), placed)
        assert (idx[new] == 2 + piece).all() and new.sum() == 4  # the piece just placed, in its block's colour
        assert (idx[board & ~new] == 1).all()  # the pieces placed before, grey
        placed += np.flatnonzero(board).tolist()
    assert np.array_equal(env.render(1), empty)  # another slot, its own board
    with pytest.raises(ValueError, match="slots must lie"):
        env.render(2)


def test_pattern_frame_shows_built_against_target():
    task = make_task("pattern")
    design = task.generator_design()
    env = task.make_control_env(1, "train_targets")
    env.reset([0], [design], [0])
    picture = task.render_design(design)
    s = task.size
    px = max(8, min(32, 240 // s))
    frame = env.render(0)
    y0 = 22 + picture.shape[0] + 8
    x0 = (frame.shape[1] - (s * (px + 1) + 1)) // 2
    centre = 1 + np.arange(s) * (px + 1) + px // 2

    def cells(img):
        return colour_index(img[y0 + centre[:, None], x0 + centre[None, :]], PATTERN_COLOURS)

    target = env.target[0].reshape(s, s)
    assert np.array_equal(cells(frame), np.where(target, 1, 0))  # nothing built: the target, pale
    env.step([0], [int(np.flatnonzero(env.observe([0])["mask"][0, 0])[0])])
    built = env.built[0].reshape(s, s)
    want = np.select([target & built, target & ~built, built & ~target], [2, 1, 3], 0)
    assert built.sum() == 4 and np.array_equal(cells(env.render(0)), want)


# -- the robots' frames ------------------------------------------------------------------------------------------
def test_robot_frame_is_a_picture_of_the_robot_that_follows_it():
    from edison.tasks.robots.render import MujocoUnavailable

    task = make_task("locomotion2d", max_episode_steps=50)
    robot = rb.seed_robot("locomotion2d")
    robot = rb.apply_skeleton(robot, rb.skeleton_mask(robot)[:, rb.ADD].astype(np.int64))
    env = task.make_control_env(1)
    assert env.picture_at_reset
    env.reset([0], [robot], [0])
    env.render_size = (96, 64)
    try:
        first = env.render(0)
    except MujocoUnavailable as err:
        pytest.skip(f"no MuJoCo offscreen rendering here: {err}")
    assert first.dtype == np.uint8 and first.shape == (64, 96, 3) and first.flags.c_contiguous
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 10  # a scene, not a blank frame
    rng = np.random.default_rng(0)
    for _ in range(10):
        env.step([0], rng.uniform(-1, 1, (1, env.max_nodes)))
    later = env.render(0)
    assert later.shape == first.shape and not np.array_equal(later, first)
    env.render_size = None
    assert env.render(0).shape == (240, 320, 3)  # the design pictures' size


def test_robot_frame_of_a_design_that_does_not_build(monkeypatch):
    from edison.tasks.robots import mjcf

    monkeypatch.setattr(mjcf, "compile_mjcf", lambda robot, spec, terrain=None: "<mujoco><worldbody><body")
    task = make_task("locomotion2d")
    env = task.make_control_env(1)
    env.reset([0], [rb.seed_robot("locomotion2d")], [0])
    with pytest.raises(RenderError, match="no simulation to render"):
        env.render(0)
