"""Third-party tasks: a task installed as its own package reaches the CLI, sweeps and worker
processes by entry point or import path; workers never build a silently different task."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from edison.config import ConfigError, resolve
from edison.core.task import make_task, register_task, task_names
from edison import training
from edison.core.trainer import TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--set", "batch_size=400", "--set", "minibatch=200", "--set", "epochs=1", "--set", "hidden=[16,16]",
         "--set", "num_envs=4", "--set", "eval_episodes=2", "--set", "top_k=2"]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """``edison_jumper``, a package of its own holding the example task, installed with pip into
    a folder of its own, declaring the task as an entry point of group ``edison.tasks``."""
    src = tmp_path_factory.mktemp("pkg")
    (src / "edison_jumper").mkdir()
    shutil.copy(ROOT / "examples" / "jumper.py", src / "edison_jumper" / "__init__.py")
    (src / "pyproject.toml").write_text(
        '[build-system]\nrequires = ["setuptools>=64"]\nbuild-backend = "setuptools.build_meta"\n'
        '[project]\nname = "edison-jumper"\nversion = "0.1"\n'
        '[project.entry-points."edison.tasks"]\njumper-plugin = "edison_jumper:JumperTask"\n'
        '[tool.setuptools]\npackages = ["edison_jumper"]\n')
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--no-index", "--disable-pip-version-check", "--target", str(target), str(src)],
                   check=True, capture_output=True)
    assert (target / "edison_jumper" / "__init__.py").is_file()
    return target


def _env(site: Path) -> dict[str, str]:
    paths = [str(site), *(p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p)]
    return dict(os.environ, PYTHONPATH=os.pathsep.join(paths))


def _edison(site: Path, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "edison.cli", *args], env=_env(site), cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def test_an_installed_task_trains_with_worker_processes_by_its_entry_point(site, tmp_path):
    out = tmp_path / "r"
    r = _edison(site, "train", "--task", "jumper-plugin", "--task-arg", "goal=8", "--steps", "800", "--workers", "2",
                "--out", str(out), "--quiet", *SMALL)
    assert r.returncode == 0, r.stderr
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["task"] == "jumper-plugin" and cfg["workers"] == 2 and cfg["task_args"] == {"goal": 8}
    assert json.loads((out / "summary.json").read_text())["env_steps"] >= 800
    ev = _edison(site, "eval", str(out))
    assert ev.returncode == 0, ev.stderr


def test_an_import_path_names_a_task_without_any_registration(site, tmp_path):
    out = tmp_path / "r"
    r = _edison(site, "train", "--task", "edison_jumper:JumperTask", "--steps", "400", "--out", str(out), "--quiet",
                *SMALL)
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "config.json").read_text())["task"] == "edison_jumper:JumperTask"


def test_a_sweep_runs_an_installed_task(site, tmp_path):
    out = tmp_path / "s"
    r = _edison(site, "sweep", "--task", "jumper-plugin", "--methods", "edison,transform2act", "--seeds", "1",
                "--steps", "400", "--out", str(out), "--jobs", "2", *SMALL)
    assert r.returncode == 0, r.stdout + r.stderr
    for label in ("edison", "transform2act"):
        assert (out / "runs" / label / "seed0" / "summary.json").is_file()
    assert "2 run(s), 2 finished" in (out / "report.md").read_text()


def test_an_unknown_task_says_how_to_plug_one_in(site, tmp_path):
    r = _edison(site, "train", "--task", "nosuchtask", "--out", str(tmp_path / "r"), "--quiet")
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "unknown task 'nosuchtask'" in r.stderr and "edison.tasks" in r.stderr and "module:Class" in r.stderr
    assert "jumper-plugin" in r.stderr and "tetris" in r.stderr  # what is installed is listed
    r = _edison(site, "train", "--task", "edison_jumper:Nope", "--out", str(tmp_path / "r"), "--quiet")
    assert r.returncode == 2 and "has no 'Nope'" in r.stderr


def test_workers_refuse_a_task_they_would_build_differently(tmp_path):
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        from jumper import JumperTask
    finally:
        sys.path.remove(str(ROOT / "examples"))
    register_task("jumper-local", JumperTask)
    assert "jumper-local" in task_names()
    small = {"batch_size": 400, "minibatch": 200, "epochs": 1, "hidden": [16, 16], "num_envs": 4}
    # Registered in this process only: worker processes could not find it.
    cfg = resolve({}, {"task": "jumper-local", "steps": 400, "workers": 2, **small})
    with pytest.raises(ConfigError, match="registered in this process only"):
        training.start(cfg, tmp_path / "a", task=JumperTask())
    assert not (tmp_path / "a").exists()
    # The same task inline is fine: the workers use the object itself.
    training.start(cfg, tmp_path / "b", task=JumperTask(), backend="inline")
    # By import path, but the object has other settings than its task_args say.
    cfg = resolve({}, {"task": "jumper:JumperTask", "steps": 400, "workers": 2, **small})
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        with pytest.raises(ConfigError, match="goal=8 here, 12 there"):
            training.start(cfg, tmp_path / "c", task=JumperTask(goal=8))
        training.start(resolve({}, {"task": "jumper:JumperTask", "steps": 400, "workers": 2, "task_args": {"goal": 8},
                             **small}), tmp_path / "d", task=JumperTask(goal=8))
        with pytest.raises(ConfigError, match="would build a TetrisTask"):
            training.start(resolve({}, {"task": "tetris", "steps": 400, "workers": 2, **small}), tmp_path / "e",
                    task=JumperTask())
    finally:
        sys.path.remove(str(ROOT / "examples"))


def test_builtin_tasks_are_entry_points_and_load_lazily():
    code = ("import sys, edison.tasks; assert 'torch_geometric' not in sys.modules and 'mujoco' not in sys.modules;"
            "from edison.core.task import task_factory; f = task_factory('tetris', portable=True);"
            "print(f.__name__)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "TetrisTask", r.stderr
    assert make_task("tetris", width=8).width == 8


def test_ray_workers_build_an_installed_task(site, tmp_path):
    """A local Ray cluster started for the run: its workers are fresh processes too, and find the
    task through the same entry point (on a real cluster, install the task's package on every node)."""
    out = tmp_path / "r"
    env = dict(_env(site), RAY_USAGE_STATS_ENABLED="0", RAY_worker_niceness="0")
    r = subprocess.run([sys.executable, "-m", "edison.cli", "train", "--task", "jumper-plugin", "--task-arg", "goal=8",
                        "--steps", "800", "--workers", "2", "--backend", "ray", "--out", str(out), "--quiet", *SMALL],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    local = tmp_path / "local"
    r = _edison(site, "train", "--task", "jumper-plugin", "--task-arg", "goal=8", "--steps", "800", "--workers", "2",
                "--out", str(local), "--quiet", *SMALL)
    assert r.returncode == 0, r.stderr

    def rows(d):
        with open(d / "metrics.csv") as fh:
            return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(fh)]

    assert rows(out) == rows(local)  # the same task on both backends: the same run
