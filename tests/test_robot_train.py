"""A tiny training run per robot task through the ordinary trainer (GNN policy, MuJoCo)."""

import csv
import json
import math

import pytest

import edison.tasks  # noqa: F401
from edison.config import resolve
from edison.core.task import make_task
from edison import training
from edison.core.trainer import TIMING_COLUMNS
from edison.training import train
from interrupt import run_until

TINY = {"steps": 400, "batch_size": 200, "num_envs": 4, "minibatch": 100, "epochs": 1, "eval_episodes": 1,
        "top_k": 2, "checkpoint_every": 1, "workers": 1, "torch_threads": 1}  # not "auto": the same run everywhere
TASK_ARGS = {"max_episode_steps": 30, "skeleton_steps": 2, "attribute_steps": 1}


def config(name, **kw):
    task = make_task(name, **TASK_ARGS)
    return task, resolve(task.train_defaults, {"task": name, "task_args": dict(TASK_ARGS), **TINY, **kw})


def rows(run):
    with open(run / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


@pytest.mark.parametrize("name", ["swimmer", "locomotion2d", "locomotion3d", "gapcrosser"])
def test_tiny_training_run(tmp_path, name):
    task, cfg = config(name)
    s = train(cfg, tmp_path / "run", task=task)
    assert s["env_steps"] >= 400 and s["iterations"] >= 2
    for key in ("eval_return", "top1_return", "env_steps_per_s"):
        assert math.isfinite(s[key]), key
    r = rows(tmp_path / "run")
    assert all(math.isfinite(float(x["value_loss"])) for x in r)
    best = json.loads((tmp_path / "run" / "designs" / "best_1.json").read_text())
    robot = task.design_from_json(best["design"])
    assert task.design_key(robot) is not None
    assert (tmp_path / "run" / "designs" / "best_1.png").stat().st_size > 0


def test_robot_run_is_deterministic_and_resumes_exactly(tmp_path):
    task, cfg = config("locomotion2d", seed=3, steps=600)
    train(cfg, tmp_path / "a", task=task)
    train(cfg, tmp_path / "b", task=make_task("locomotion2d", **TASK_ARGS))
    assert rows(tmp_path / "a") == rows(tmp_path / "b")
    run_until(training.start(cfg, tmp_path / "c", task=make_task("locomotion2d", **TASK_ARGS)), 1)
    training.resume(tmp_path / "c", task=make_task("locomotion2d", **TASK_ARGS)).run()
    assert rows(tmp_path / "c") == rows(tmp_path / "a")


def test_a_separate_learner_copy_gives_the_default_robot_run(tmp_path):
    """The graph policy's normalisation statistics live in the sampling policy; a learner copy
    gets them before each update and ships its weights back after: the same run, digit for digit."""
    task, cfg = config("locomotion2d", seed=4, steps=600, epochs=2)
    train(cfg, tmp_path / "a", task=task)
    run_until(training.start(cfg, tmp_path / "b", task=make_task("locomotion2d", **TASK_ARGS), separate_learner=True), 1)
    training.resume(tmp_path / "b", task=make_task("locomotion2d", **TASK_ARGS), separate_learner=True).run()
    assert rows(tmp_path / "b") == rows(tmp_path / "a")
