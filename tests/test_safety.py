"""Users' files: --overwrite deletes only folders edison made, one writer per run folder, nothing
deleted before the whole input is checked, design files replaced as a complete set, export
replaces only regular files, and task arguments are applied and checked by name."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from edison.cli import main
from edison.core.runfolder import LOCK, MARKER

TINY = ["--steps", "1000", "--set", "batch_size=500", "--set", "minibatch=250", "--set", "epochs=1",
        "--set", "hidden=[16,16]", "--set", "eval_episodes=1", "--set", "top_k=3", "--set", "num_envs=4",
        "--set", "checkpoint_every=1", "--task-arg", "height=8", "--quiet"]
SRC = str(Path(__file__).resolve().parents[1] / "src")


def snapshot(folder: Path) -> dict[str, str]:
    """Every file and folder below ``folder`` (the lock file too), with the files' hashes."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}


def one_error(capsys) -> str:
    msg = capsys.readouterr().err
    assert msg.startswith("edison: error:") and msg.count("\n") == 1, msg
    return msg


def train(out: Path, *extra: str) -> int:
    return main(["train", "--task", "tetris", "--seed", "3", "--out", str(out), *TINY, *extra])


@pytest.fixture(scope="module")
def made_run(tmp_path_factory) -> Path:
    """A run folder made by edison (train tetris)."""
    out = tmp_path_factory.mktemp("made") / "run"
    assert train(out) == 0
    return out


@pytest.fixture
def old_run(made_run, tmp_path) -> Path:
    """A private copy of the edison-made run."""
    run = tmp_path / "old"
    shutil.copytree(made_run, run, symlinks=True)
    return run


def test_a_run_folder_carries_the_marker(made_run):
    marker = json.loads((made_run / MARKER).read_text())
    assert marker["kind"] == "run" and len(marker["id"]) == 32 and marker["created"]


# -- --overwrite deletes only what edison created --------------------------------------------------
def test_overwrite_refuses_a_folder_that_merely_has_a_config_json(tmp_path, capsys):
    x = tmp_path / "x"
    (x / "src").mkdir(parents=True)
    (x / "src" / "main.c").write_text("int main;")
    (x / "config.json").write_text("{}")
    (x / "important.txt").write_text("keep")
    before = snapshot(x)
    assert train(x, "--overwrite") == 2
    msg = one_error(capsys)
    assert "refuses to delete" in msg and "delete it by hand" in msg
    assert snapshot(x) == before


def test_sweep_overwrite_refuses_a_folder_that_merely_has_a_sweep_json(tmp_path, capsys):
    x = tmp_path / "x"
    x.mkdir()
    (x / "sweep.json").write_text("{}")
    (x / "important.txt").write_text("keep")
    before = snapshot(x)
    assert main(["sweep", "--task", "tetris", "--methods", "edison", "--seeds", "1", "--steps", "500",
                 "--out", str(x), "--overwrite"]) == 2
    assert "refuses to delete" in one_error(capsys)
    assert snapshot(x) == before


def test_overwrite_of_a_run_is_not_a_sweep_and_back(old_run, capsys):
    before = snapshot(old_run)
    assert main(["sweep", "--task", "tetris", "--methods", "edison", "--seeds", "1", "--steps", "500",
                 "--out", str(old_run), "--overwrite"]) == 2
    assert "edison run folder, not a sweep folder" in one_error(capsys)
    assert snapshot(old_run) == before


def test_overwrite_refuses_the_current_folder_and_its_parents(old_run, monkeypatch, capsys):
    before = snapshot(old_run)
    monkeypatch.chdir(old_run)
    assert train(Path("."), "--overwrite") == 2
    assert "current folder" in one_error(capsys)
    monkeypatch.chdir(old_run / "designs")
    assert train(Path(".."), "--overwrite") == 2
    assert "current folder or one above it" in one_error(capsys)
    assert snapshot(old_run) == before


def test_overwrite_refuses_a_symbolic_link(old_run, tmp_path, capsys):
    link = tmp_path / "link"
    link.symlink_to(old_run)
    before = snapshot(old_run)
    assert train(link, "--overwrite") == 2
    assert "symbolic link" in one_error(capsys)
    assert snapshot(old_run) == before and link.is_symlink()


def test_an_old_run_without_marker_is_refused_but_resumes(old_run, capsys):
    (old_run / MARKER).unlink()
    (old_run / LOCK).unlink()
    before = snapshot(old_run)
    assert train(old_run, "--overwrite") == 2
    assert "delete it by hand" in one_error(capsys)
    assert snapshot(old_run) == before
    metrics = (old_run / "metrics.csv").read_text()
    assert main(["train", "--resume", str(old_run), "--quiet"]) == 0
    assert (old_run / "metrics.csv").read_text() == metrics
    assert not (old_run / MARKER).exists()  # resuming does not make it removable


def test_overwrite_replaces_an_edison_run(old_run):
    first = json.loads((old_run / MARKER).read_text())
    (old_run / "notes.txt").write_text("inside a run: goes with it")
    assert train(old_run, "--overwrite") == 0
    assert not (old_run / "notes.txt").exists()
    assert json.loads((old_run / MARKER).read_text())["id"] != first["id"]
    assert (old_run / "summary.json").is_file()


# -- one writer per run folder ----------------------------------------------------------------------
HOLD = ("import sys, time\nfrom edison.core.runfolder import lock_folder\n"
        "lock_folder(sys.argv[1])\nprint('locked', flush=True)\ntime.sleep(120)\n")


@pytest.fixture
def holder():
    """Start a second process that locks a folder with the same helper edison uses."""
    procs = []

    def start(folder: Path) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True,
                                env=dict(os.environ, PYTHONPATH=SRC))
        procs.append(proc)
        assert proc.stdout.readline().strip() == "locked"
        return proc

    yield start
    for p in procs:
        p.kill()
        p.wait()


def test_a_locked_run_is_neither_overwritten_nor_resumed(old_run, holder, capsys):
    proc = holder(old_run)
    before = snapshot(old_run)
    assert train(old_run, "--overwrite") == 2
    msg = one_error(capsys)
    assert f"in use by edison process {proc.pid}" in msg
    assert main(["train", "--resume", str(old_run), "--quiet"]) == 2
    assert f"process {proc.pid}" in one_error(capsys)
    assert snapshot(old_run) == before
    proc.kill()
    proc.wait()
    assert main(["train", "--resume", str(old_run), "--quiet"]) == 0  # the kernel dropped the lock


def test_a_training_run_holds_its_folder_until_it_ends(tmp_path, capsys):
    import time

    run = tmp_path / "busy"
    cmd = [sys.executable, "-m", "edison.cli", "train", "--task", "tetris", "--out", str(run), *TINY,
           "--steps", "10000000"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=dict(os.environ, PYTHONPATH=SRC))
    try:
        deadline = time.time() + 60
        while not list((run / "checkpoints").glob("ckpt_*.pt")):  # training has begun
            assert proc.poll() is None and time.time() < deadline
            time.sleep(0.2)
        marker = (run / MARKER).read_text()
        assert json.loads((run / LOCK).read_text())["pid"] == proc.pid
        assert train(run, "--overwrite") == 2
        assert f"in use by edison process {proc.pid}" in one_error(capsys)
        assert main(["train", "--resume", str(run), "--quiet"]) == 2
        assert f"in use by edison process {proc.pid}" in one_error(capsys)
        assert proc.poll() is None and (run / MARKER).read_text() == marker and (run / "config.json").is_file()
    finally:
        proc.kill()
        proc.wait()


def test_a_locked_sweep_is_not_overwritten(tmp_path, holder, capsys):
    from edison.core.runfolder import write_marker

    sweep = tmp_path / "sweep"
    (sweep / "runs").mkdir(parents=True)
    write_marker(sweep, "sweep")
    (sweep / "sweep.json").write_text("{}")
    proc = holder(sweep)
    before = snapshot(sweep)
    assert main(["sweep", "--task", "tetris", "--methods", "edison", "--seeds", "1", "--steps", "500",
                 "--out", str(sweep), "--overwrite"]) == 2
    assert f"process {proc.pid}" in one_error(capsys)
    assert snapshot(sweep) == before


def test_a_sweep_whose_run_is_in_use_is_not_overwritten(tmp_path, old_run, holder, capsys):
    from edison.core.runfolder import write_marker

    sweep = tmp_path / "sweep"
    sweep.mkdir()
    write_marker(sweep, "sweep")
    (sweep / LOCK).touch()
    (sweep / "sweep.json").write_text("{}")
    run = sweep / "runs" / "edison" / "seed0"
    shutil.copytree(old_run, run)
    proc = holder(run)

    def files():  # all but the sweep's own lock, which the second sweep takes before it looks inside
        return {k: v for k, v in snapshot(sweep).items() if k != LOCK}

    before = files()
    assert main(["sweep", "--task", "tetris", "--methods", "edison", "--seeds", "1", "--steps", "500",
                 "--out", str(sweep), "--overwrite"]) == 2
    assert f"process {proc.pid}" in one_error(capsys)
    assert files() == before


# -- nothing deleted before the whole input is checked ------------------------------------------------
@pytest.mark.parametrize("bad,needle", [
    (["--backend", "ray", "--ray-address", "nonsense"], "host:port"),
    (["--set", "batch_size=-1"], "batch_size"),
    (["--method", "greedy"], "greedy"),
    (["--task-arg", "width=2"], "width"),
    (["--set", "no_such_key=1"], "no_such_key"),
])
def test_overwrite_with_bad_input_leaves_the_old_run_byte_identical(old_run, capsys, bad, needle):
    before = snapshot(old_run)
    assert train(old_run, "--overwrite", *bad) == 2
    assert needle in one_error(capsys)
    assert snapshot(old_run) == before


# -- export replaces regular files only ----------------------------------------------------------------
def test_export_overwrite_replaces_a_regular_file_only(robot_design_run, tmp_path, capsys):
    fifo = tmp_path / "pipe.xml"
    os.mkfifo(fifo)
    for extra in ([], ["--overwrite"]):
        assert main(["export", str(robot_design_run), "--out", str(fifo), *extra]) == 2
        msg = one_error(capsys)
        assert "named pipe (FIFO)" in msg and "regular file" in msg and "already exists" not in msg
        assert fifo.is_fifo()
    target = tmp_path / "target.xml"
    target.write_text("keep")
    link = tmp_path / "link.xml"
    link.symlink_to(target)
    assert main(["export", str(robot_design_run), "--out", str(link), "--overwrite"]) == 2
    assert "symbolic link" in one_error(capsys)
    assert link.is_symlink() and target.read_text() == "keep"
    assert main(["export", str(robot_design_run), "--out", str(target), "--overwrite"]) == 0
    assert "<mujoco" in target.read_text()


def test_export_under_a_file_says_the_parent_is_a_file(robot_design_run, tmp_path, capsys):
    blocker = tmp_path / "FILE"
    blocker.write_text("a file")
    assert main(["export", str(robot_design_run), "--out", str(blocker / "x.xml")]) == 2
    msg = one_error(capsys)
    assert "is a file, not a folder" in msg and "--overwrite" not in msg
    assert blocker.read_text() == "a file"


# -- the best designs are replaced as a complete set ---------------------------------------------------
def test_a_failed_render_leaves_the_previous_complete_set_of_designs(old_run):
    import edison.tasks  # noqa: F401
    from edison import training
    from edison.tasks.blocks import TetrisTask

    class SecondRenderFails(TetrisTask):
        calls = 0

        def render_design(self, design):
            SecondRenderFails.calls += 1
            if SecondRenderFails.calls == 2:
                raise RuntimeError("rendering failed")
            return super().render_design(design)

    designs = old_run / "designs"
    trainer = training.resume(old_run, task=SecondRenderFails(height=8))
    assert len(trainer.ranked) == 3 and (designs / "best_3.png").is_file()
    before = snapshot(designs)
    trainer.ranked = trainer.ranked[::-1]  # a new order: every best_k would change
    with pytest.raises(RuntimeError, match="rendering failed"):
        trainer.write_designs()
    assert snapshot(designs) == before

    trainer.ranked = trainer.ranked[:2]  # now the set is smaller: best_3 is stale
    trainer.write_designs()
    assert sorted(p.name for p in designs.iterdir()) == ["best_1.json", "best_1.png", "best_2.json",
                                                        "best_2.png", "eval_design.json"]
    first = json.loads((designs / "best_1.json").read_text())
    assert first["design"] == trainer.task.design_to_json(trainer.ranked[0].design)
    assert (designs / "best_1.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- task arguments: --set task.KEY is the task that trains; unknown ones are refused by name ---------
def test_set_task_argument_is_the_task_that_trains(tmp_path, capsys):
    out = tmp_path / "narrow"
    assert main(["train", "--task", "tetris", "--out", str(out), *TINY, "--set", "task.width=6"]) == 0
    assert json.loads((out / "config.json").read_text())["task_args"] == {"height": 8, "width": 6}
    capsys.readouterr()
    assert main(["eval", str(out), "--episodes", "1"]) == 0  # the policy was trained on 6 columns
    assert json.loads(capsys.readouterr().out)["episodes"] == 1


@pytest.mark.parametrize("args", [["--set", "task.nonsense=1"], ["--task-arg", "nonsense=1"]])
def test_unknown_task_arguments_are_refused_by_name(tmp_path, capsys, args):
    out = tmp_path / "run"
    assert main(["train", "--task", "tetris", "--out", str(out), *TINY, *args]) == 2
    msg = one_error(capsys)
    assert "'nonsense'" in msg and "width, height, max_placements" in msg
    assert not out.exists()


def test_unknown_task_arguments_of_a_robot_task_and_a_sweep(tmp_path, capsys):
    assert main(["train", "--task", "swimmer", "--out", str(tmp_path / "r"), "--task-arg", "legs=3"]) == 2
    assert "'legs'" in (msg := one_error(capsys)) and "skeleton_steps" in msg
    assert main(["sweep", "--task", "tetris", "--methods", "edison", "--seeds", "1", "--out", str(tmp_path / "s"),
                 "--task-arg", "nonsense=1"]) == 2
    assert "'nonsense'" in (msg := one_error(capsys)) and "width" in msg
    assert not (tmp_path / "r").exists() and not (tmp_path / "s").exists()


def test_a_sweep_checks_its_settings_before_it_writes(tmp_path, capsys):
    for bad, needle in ((["--set", "task.nonsense=1"], "'nonsense'"), (["--set", "batch_size=0"], "batch_size")):
        assert main(["sweep", "--task", "tetris", "--methods", "edison", "--seeds", "1",
                     "--out", str(tmp_path / "s"), *bad]) == 2
        assert needle in one_error(capsys)
        assert not (tmp_path / "s").exists()


def test_a_worker_failure_before_the_first_checkpoint_claims_no_checkpoint(tmp_path, capsys, worker_failing_task):
    out = tmp_path / "run"
    assert main(["train", "--task", worker_failing_task, "--workers", "2", "--out", str(out), *TINY]) == 1
    msg = capsys.readouterr().err
    assert msg.startswith("edison: error: rollout worker") and "could not start" in msg
    assert "intact" not in msg and "no checkpoint was written yet" in msg
