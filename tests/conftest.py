import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))  # the example task, written against the public API


@pytest.fixture
def robot_design_run(tmp_path) -> Path:
    """A robot run folder as export reads it: config.json and designs/best_1.json."""
    from edison.tasks.robots import body as rb

    run = tmp_path / "robot"
    (run / "designs").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"task": "swimmer", "task_args": {}, "seed": 0}))
    robot = rb.seed_robot("swimmer")
    robot = rb.apply_skeleton(robot, rb.skeleton_mask(robot)[:, rb.ADD].astype("int64"))
    (run / "designs" / "best_1.json").write_text(json.dumps({"rank": 1, "design": rb.to_json(robot)}))
    return run


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small tensors: one thread is fastest and steadiest on a shared machine."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def worker_failing_task(tmp_path, monkeypatch) -> str:
    """The import path of a Tetris task that runs in the driver but fails to build its control env
    in a spawned worker process (to test a worker that fails at start)."""
    (tmp_path / "worker_failing_task.py").write_text(
        "import multiprocessing\n"
        "from edison.tasks.blocks.tetris import TetrisTask\n"
        "class WorkerFailingTetris(TetrisTask):\n"
        "    def make_control_env(self, num_envs, suite='train'):\n"
        "        if multiprocessing.parent_process() is not None:\n"
        "            raise RuntimeError('no env in a worker')\n"
        "        return super().make_control_env(num_envs, suite)\n")
    monkeypatch.syspath_prepend(str(tmp_path))  # spawned workers start with the same sys.path
    return "worker_failing_task:WorkerFailingTetris"
