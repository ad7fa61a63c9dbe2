"""The command line: a tiny run end to end, and every error path (exit code 2, nothing damaged)."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from edison.cli import main

TINY = ["--steps", "1500", "--set", "batch_size=500", "--set", "minibatch=250", "--set", "epochs=2",
        "--set", "hidden=[32,32]", "--set", "eval_episodes=2", "--set", "top_k=2", "--set", "num_envs=8",
        "--set", "checkpoint_every=1", "--task-arg", "height=8", "--quiet"]


def snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    assert main(["train", "--task", "tetris", "--seed", "1", "--out", str(out), *TINY]) == 0
    return out


def test_train_writes_a_complete_run_folder(run_dir):
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in ("eval_return", "top1_return", "env_steps", "wall_s", "env_steps_per_s"):
        assert isinstance(summary[key], (int, float))
    assert summary["env_steps"] >= 1500
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["task"] == "tetris" and cfg["batch_size"] == 500 and cfg["task_args"] == {"height": 8}
    assert (run_dir / "designs" / "best_1.png").stat().st_size > 0
    assert json.loads((run_dir / "designs" / "best_1.json").read_text())["design"]["blocks"]


def test_eval_prints_json(run_dir, capsys):
    assert main(["eval", str(run_dir), "--episodes", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 2 and "eval_return" in out and len(out["top_designs"]) >= 1
    assert out["top_designs"][0]["eval_return"] == out["top1_return"]


def test_resume_of_a_finished_run_changes_no_metrics(run_dir):
    before = (run_dir / "metrics.csv").read_text()
    assert main(["train", "--resume", str(run_dir), "--quiet"]) == 0
    assert (run_dir / "metrics.csv").read_text() == before


def test_cli_resume_is_exact(tmp_path, run_dir):
    from edison import training
    from edison.core.trainer import TIMING_COLUMNS
    from interrupt import run_until
    from edison.config import Config
    import csv

    cfg = Config.from_json(json.loads((run_dir / "config.json").read_text()))
    part = tmp_path / "part"
    import edison.tasks  # noqa: F401

    run_until(training.start(cfg, part), 1)
    assert main(["train", "--resume", str(part), "--quiet"]) == 0

    def rows(d):
        with open(d / "metrics.csv") as f:
            return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]

    assert rows(part) == rows(run_dir)


def err(capsys):
    return capsys.readouterr().err


@pytest.mark.parametrize("args,needle", [
    (["--task", "nope"], "unknown task 'nope'"),
    (["--task", "tetris", "--method", "greedy"], "unknown method 'greedy'"),
    (["--task", "tetris", "--method", "fixed", "--p", "1.5"], "p must be in [0, 1]"),
    (["--task", "tetris", "--method", "fixed:-0.1"], "p must be in [0, 1]"),
    (["--task", "tetris", "--method", "fixed"], "needs p"),
    (["--task", "tetris", "--method", "edison", "--p", "0.5"], "only used by method 'fixed'"),
    (["--task", "tetris", "--set", "batch_size=-4"], "batch_size must be >= 1"),
    (["--task", "tetris", "--set", "no_such_key=1"], "cannot --set 'no_such_key'"),
    (["--task", "tetris", "--task-arg", "width=2"], "width"),
    (["--task", "tetris", "--task-arg", "colour=3"], "bad arguments for task 'tetris'"),
])
def test_bad_train_input_exits_2_and_writes_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "run"
    assert main(["train", *args, "--out", str(out), "--quiet"]) == 2
    msg = err(capsys)
    assert msg.startswith("edison: error:") and needle in msg and msg.count("\n") == 1
    assert not out.exists()


def test_existing_folder_needs_resume_or_overwrite(run_dir, capsys):
    before = snapshot(run_dir)
    assert main(["train", "--task", "tetris", "--out", str(run_dir), *TINY]) == 2
    msg = err(capsys)
    assert "--resume" in msg and "--overwrite" in msg
    assert snapshot(run_dir) == before


def test_overwrite_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    other = tmp_path / "precious"
    other.mkdir()
    (other / "thesis.tex").write_text("do not delete")
    assert main(["train", "--task", "tetris", "--out", str(other), "--overwrite", *TINY]) == 2
    assert "does not look like an edison run" in err(capsys)
    assert (other / "thesis.tex").read_text() == "do not delete"


def test_corrupt_checkpoint_exits_2_and_damages_nothing(tmp_path, run_dir, capsys):
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(run_dir, run)
    newest = sorted((run / "checkpoints").glob("ckpt_*.pt"))[-1]
    newest.write_bytes(newest.read_bytes()[:100])
    before = snapshot(run)
    assert main(["train", "--resume", str(run), "--quiet"]) == 2
    msg = err(capsys)
    assert "corrupt" in msg and newest.name in msg
    assert snapshot(run) == before
    assert main(["eval", str(run)]) == 2
    assert snapshot(run) == before


def test_resume_of_a_folder_that_is_not_a_run(tmp_path, capsys):
    assert main(["train", "--resume", str(tmp_path)]) == 2
    assert "not an edison run folder" in err(capsys)


def test_resume_with_a_broken_config(tmp_path, run_dir, capsys):
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(run_dir, run)
    (run / "config.json").write_text("{ not json")
    assert main(["train", "--resume", str(run)]) == 2
    assert "config" in err(capsys)


def test_sweep_bad_methods_exit_2(tmp_path, capsys):
    assert main(["sweep", "--task", "tetris", "--methods", "edison,fixed:7", "--seeds", "1",
                 "--out", str(tmp_path / "s")]) == 2
    assert "p must be in [0, 1]" in err(capsys)
    assert not (tmp_path / "s").exists()
    assert main(["sweep", "--task", "tetris", "--methods", "edison", "--seeds", "1", "--out", str(tmp_path / "s"),
                 "--progress-every", "0"]) == 2
    assert "progress_every must be > 0 seconds (got 0.0)" in err(capsys)
    assert not (tmp_path / "s").exists()
    if not torch.cuda.is_available():  # refused at once, not run by run
        assert main(["sweep", "--task", "tetris", "--methods", "edison", "--seeds", "2", "--out", str(tmp_path / "s"),
                     "--set", "learner_device=cuda"]) == 2
        assert "learner_device 'cuda' needs a CUDA GPU" in err(capsys)
        assert not (tmp_path / "s").exists()


def test_sweep_runs_every_pair_reports_and_continues(tmp_path):
    out = tmp_path / "sweep"
    args = ["sweep", "--task", "tetris", "--methods", "edison,transform2act", "--seeds", "2", "--jobs", "2",
            "--out", str(out), "--steps", "1000"]
    for a in TINY[2:]:
        if a != "--quiet":
            args.append(a)
    r = subprocess.run([sys.executable, "-m", "edison.cli", *args, "--progress-every", "0.2"], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    # While runs train, the sweep says how far each is (its own metrics.csv) and what is left.
    progress = [line for line in r.stdout.splitlines() if line.startswith("progress: ")]
    assert progress, r.stdout
    for line in progress:
        shown = dict(part.rsplit(" ", 1) for part in line[len("progress: "):].split("; ")[0].split(", "))
        assert set(shown) <= {f"{m}/seed{s}" for m in ("edison", "transform2act") for s in (0, 1)}, line
        assert all(int(v.split("/")[0].replace(",", "")) <= 1000 and v.endswith("/1,000") for v in shown.values())
        assert " env steps to go, " in line
    for label in ("edison", "transform2act"):
        for s in (0, 1):
            summary = json.loads((out / "runs" / label / f"seed{s}" / "summary.json").read_text())
            assert summary["method"] == label and summary["seed"] == s
    report = (out / "report.md").read_text()
    assert "edison" in report and "transform2act" in report
    for png in ("eval_return.png", "top1_return.png", "p.png", "best_designs.png"):
        assert (out / png).stat().st_size > 0
    before = snapshot(out / "runs")
    r = subprocess.run([sys.executable, "-m", "edison.cli", *args], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and "4 already finished" in r.stdout
    assert snapshot(out / "runs") == before
    (out / "report.md").unlink()
    assert main(["report", str(out)]) == 0
    assert (out / "report.md").read_text() == report
    # A run that fails (here: its folder damaged) is named, with where its log is; the others still report.
    broken = out / "runs" / "transform2act" / "seed1"
    (broken / "summary.json").unlink()
    (broken / "config.json").write_text("{ not json")
    (out / "report.md").unlink()
    r = subprocess.run([sys.executable, "-m", "edison.cli", *args], capture_output=True, text=True, timeout=600)
    assert r.returncode == 1, r.stdout + r.stderr
    assert r.stderr.startswith("edison: error: 1 of 4 runs failed: transform2act/seed1 (each run's log: ") \
        and "Traceback" not in r.stderr, r.stderr
    assert "the same sweep command runs them again; the report holds the other runs" in r.stderr
    assert "config" in (broken.parent / "seed1.log").read_text()
    assert "edison" in (out / "report.md").read_text()


def test_eval_a_given_design_file_and_bad_design_files(run_dir, tmp_path, capsys):
    good = tmp_path / "oooo.json"
    good.write_text(json.dumps({"blocks": [["##.", "##.", "..."]] * 4}))
    assert main(["eval", str(run_dir), "--episodes", "2", "--design", str(good),
                 "--design", str(run_dir / "designs" / "best_1.json")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [g["description"] for g in out["given_designs"]][0] == "O O O O"
    assert out["given_designs"][1]["eval_return"] == out["top1_return"]
    # Only the given designs: the same returns, without the run's own designs.
    assert main(["eval", str(run_dir), "--episodes", "2", "--design", str(good),
                 "--design", str(run_dir / "designs" / "best_1.json"), "--designs-only"]) == 0
    only = json.loads(capsys.readouterr().out)
    assert only["given_designs"] == out["given_designs"]
    assert "top_designs" not in only and "eval_return" not in only and only["iteration"] == out["iteration"]
    assert main(["eval", str(run_dir), "--designs-only"]) == 2
    assert "--designs-only evaluates only the --design files" in err(capsys)
    bad = tmp_path / "bad.json"
    for text, needle in [("{", "not valid JSON"), (json.dumps({"blocks": [["###", "##.", "..."]] * 4}), "block 0"),
                         (json.dumps({"blocks": []}), "4 blocks")]:
        bad.write_text(text)
        assert main(["eval", str(run_dir), "--design", str(bad)]) == 2
        msg = err(capsys)
        assert msg.startswith("edison: error: design file") and needle in msg, msg
    assert main(["eval", str(run_dir), "--design", str(tmp_path / "missing.json")]) == 2
    assert "cannot read design file" in err(capsys)


@pytest.fixture(scope="module")
def robot_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("robot") / "run"
    args = ["train", "--task", "locomotion2d", "--seed", "0", "--out", str(out), "--steps", "400", "--quiet",
            "--workers", "1"]
    for kv in ("batch_size=200", "num_envs=4", "minibatch=100", "epochs=1", "eval_episodes=1", "top_k=2"):
        args += ["--set", kv]
    for kv in ("max_episode_steps=30", "skeleton_steps=2", "attribute_steps=1"):
        args += ["--task-arg", kv]
    assert main(args) == 0
    return out


def test_export_writes_mjcf_that_mujoco_loads(robot_run, tmp_path, capsys):
    import mujoco

    out = tmp_path / "best.xml"
    assert main(["export", str(robot_run), "--out", str(out)]) == 0
    model = mujoco.MjModel.from_xml_path(str(out))
    best = json.loads((robot_run / "designs" / "best_1.json").read_text())
    assert model.nu == len(best["design"]["bodies"]) - 1  # one motor per non-root body
    before = out.read_bytes()
    assert main(["export", str(robot_run), "--out", str(out)]) == 2
    assert "--overwrite" in err(capsys)
    assert out.read_bytes() == before
    assert main(["export", str(robot_run), "--out", str(out), "--overwrite"]) == 0


def test_export_of_a_block_run_is_refused(run_dir, tmp_path, capsys):
    assert main(["export", str(run_dir), "--out", str(tmp_path / "x.xml")]) == 2
    assert "robot" in err(capsys)
    assert not (tmp_path / "x.xml").exists()
