"""Slow learning checks (``pytest -m slow``): full default budgets on the block tasks."""

import pytest

import edison.tasks  # noqa: F401
from edison.config import resolve
from edison.core.task import make_task
from edison.training import train

pytestmark = pytest.mark.slow


def run(tmp_path, task_name, **user):
    task = make_task(task_name)
    cfg = resolve(task.train_defaults, {"task": task_name, **user})
    return train(cfg, tmp_path / "run", task=task)


def test_tetris_edison_reaches_120(tmp_path):
    s = run(tmp_path, "tetris", method="edison", seed=0, steps=150_000)
    assert s["eval_return"] >= 120
    assert s["top1_return"] >= 120


def test_pattern_edison_matches_targets(tmp_path):
    s = run(tmp_path, "pattern", method="edison", seed=0)
    assert s["eval_train_targets"] >= 0.9
