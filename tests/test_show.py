"""Pictures and animations of a run's best designs, from tiny real runs (a robot, Tetris, the example task)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image, ImageSequence

import edison.tasks  # noqa: F401
from edison.config import Config, resolve
from edison.core.rollout import run_episodes
from edison.core.task import make_task
from edison.runs import load_run
from edison.training import train
from edison.show import show_run
from jumper import JumperTask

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
    if not r["pictures"].startswith("mujoco"):
        assert r["gif"] is None and r["skipped"]["best.gif"]
        pytest.skip(f"no MuJoCo offscreen rendering here: {r['skipped']['best.gif']}")
    for p in r["pngs"]:
        img, size = png(p)
        assert size == (160, 120)
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10  # a scene, not a blank frame
    frames = gif_frames(r["gif"])
    assert len(frames) == r["frames"] == min(8, r["episode_steps"])
    assert frames[0].shape == (120, 160, 3)
    assert r["frame_ms"] == 100 and r["render_s_per_frame"] > 0
    assert not np.array_equal(frames[0], frames[-1])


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
    assert r["renderer"] == "board drawing"
    frames = gif_frames(r["gif"])
    assert len(frames) == r["frames"] == min(6, r["episode_steps"])
    assert all(f.shape == frames[0].shape for f in frames)
    assert not np.array_equal(frames[0], frames[-1]) or len(frames) == 1
    assert r["episode_return"] == replay(run, make_task("tetris", **TETRIS_ARGS), r, 3)


def test_task_without_frames_gets_pictures_only(tmp_path):
    run = tmp_path / "run"
    cfg = resolve(JumperTask.train_defaults, {"task": "jumper", "steps": 1000, "batch_size": 500, "minibatch": 250,
                                              "epochs": 1, "hidden": [16], "num_envs": 4, "eval_episodes": 1,
                                              "top_k": 2})
    train(cfg, run, task=JumperTask())
    r = show_run(run, top=5, frames=10)
    assert r["gif"] is None and "no frame renderer" in r["skipped"]["best.gif"]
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
