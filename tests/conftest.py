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
