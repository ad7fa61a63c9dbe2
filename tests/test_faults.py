"""Crashes and bad disks: a driver killed at any moment resumes to the very same run, a sweep
killed mid-way resumes only its unfinished runs, a failing write stops cleanly with the last
checkpoint intact."""

from __future__ import annotations

import csv
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from edison.core.checkpoint import list_checkpoints, load_checkpoint
from edison.core.trainer import TIMING_COLUMNS
from interrupt import processes_naming
from killing_writer import command as killed_while_writing

SMALL = ["--set", "batch_size=1000", "--set", "minibatch=250", "--set", "epochs=2", "--set", "hidden=[32,32]",
         "--set", "num_envs=8", "--set", "eval_episodes=2", "--set", "top_k=2", "--set", "checkpoint_every=1",
         "--set", "keep_checkpoints=2"]
STEPS = "8000"


def train_args(out: Path, *extra: str) -> list[str]:
    return ["train", "--task", "tetris", "--steps", STEPS, "--seed", "5", "--quiet", "--out", str(out), *SMALL, *extra]


def train_cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "edison.cli", *train_args(out, *extra)]


def resume_cmd(out: Path) -> list[str]:
    return [sys.executable, "-m", "edison.cli", "train", "--resume", str(out), "--quiet"]


def rows(run_dir: Path):
    with open(run_dir / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("faults") / "uninterrupted"
    subprocess.run(train_cmd(out), check=True, capture_output=True)
    return out


def _run_killed(cmd: list[str], delay: float) -> int:
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        proc.wait(timeout=delay)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    return proc.returncode


def test_driver_killed_at_random_moments_resumes_to_the_same_run(reference, tmp_path):
    out = tmp_path / "killed"
    # 1) killed halfway through writing its second checkpoint
    rc = _run_killed(killed_while_writing("ckpt_000002.pt", *train_args(out)), 600)
    assert rc == -signal.SIGKILL
    assert [p.name for p in list_checkpoints(out)] == ["ckpt_000001.pt"]
    assert any(p.name.startswith(".ckpt_000002.pt.tmp") for p in (out / "checkpoints").iterdir())
    # 2) then SIGKILLed at random moments (seeded), resuming each time, until the run ends
    rng = np.random.default_rng(0)
    kills, resumes = 1, 0
    while not (out / "summary.json").is_file():
        assert resumes < 30, "the run does not finish"
        delay = float(rng.uniform(0.5, 5.0)) if kills < 6 else 600.0
        rc = _run_killed(resume_cmd(out), delay)
        resumes += 1
        if rc == -signal.SIGKILL:
            kills += 1
            load_checkpoint(list_checkpoints(out)[-1])  # the newest checkpoint is always whole
        else:
            assert rc == 0
    assert kills >= 4
    assert rows(out) == rows(reference)
    a, b = (json.loads((d / "summary.json").read_text()) for d in (out, reference))
    for k in ("env_steps", "iterations", "eval_return", "top1_return", "best_design"):
        assert a[k] == b[k]
    assert not list((out / "checkpoints").glob(".*.tmp*"))  # stale temporaries cleaned up
    print(f"driver kills: {kills} ({kills - 1} at random moments, 1 mid-checkpoint), {resumes} resumes")


def test_killed_before_the_first_checkpoint_starts_over(reference, tmp_path):
    out = tmp_path / "early"
    assert _run_killed(killed_while_writing("ckpt_000001.pt", *train_args(out)), 600) == -signal.SIGKILL
    assert not list_checkpoints(out)
    r = subprocess.run(resume_cmd(out), capture_output=True, text=True)
    assert r.returncode == 0 and "no checkpoint yet" in r.stderr
    assert rows(out) == rows(reference)


def test_a_failing_write_stops_with_a_clear_error_and_the_checkpoint_intact(tmp_path):
    # A first run of 2 iterations gives the sizes of checkpoints 1 and 2 (the same run up to there:
    # "2000" and "8000" steps pickle to the same length).
    probe = tmp_path / "probe"
    subprocess.run(train_cmd(probe, "--steps", "2000"), check=True, capture_output=True)
    s1, s2 = (p.stat().st_size for p in list_checkpoints(probe))
    assert s2 > s1
    limit = (s1 + s2) // 2  # checkpoint 1 fits, checkpoint 2 does not: the kernel refuses it mid-write

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out = tmp_path / "full"
    r = subprocess.run(train_cmd(out), capture_output=True, text=True, preexec_fn=small_files)
    assert r.returncode == 1, r.stderr
    first = out / "checkpoints" / "ckpt_000001.pt"
    assert "edison: error: cannot write the run's files (File too large" in r.stderr
    assert f"the last good checkpoint, {first}, is intact" in r.stderr and "edison train --resume" in r.stderr
    assert "Traceback" not in r.stderr
    assert list_checkpoints(out) == [first] and first.stat().st_size == s1
    load_checkpoint(first)
    assert not list((out / "checkpoints").glob(".*.tmp*"))  # no half-written temporary left
    # with room again, the run continues from checkpoint 1 and ends as if nothing happened
    r = subprocess.run(resume_cmd(out), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "summary.json").read_text())["env_steps"] >= 8000


def test_an_output_folder_that_cannot_be_created_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    r = subprocess.run(train_cmd(blocker / "run"), capture_output=True, text=True)
    assert r.returncode != 0 and "edison: error:" in r.stderr and "Traceback" not in r.stderr


def test_a_killed_sweep_resumes_only_its_unfinished_runs(tmp_path):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "edison.cli", "sweep", "--task", "tetris", "--methods", "transform2act,edison",
           "--seeds", "1", "--steps", STEPS, "--jobs", "1", "--out", str(out), *SMALL]
    first = out / "runs" / "transform2act" / "seed0"
    second = out / "runs" / "edison" / "seed0"
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 300
        while not (list_checkpoints(second) and (first / "summary.json").is_file()):
            assert time.time() < deadline and proc.poll() is None, "the sweep did not get going"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep, at once
        proc.wait()
    # Its running run (in a process group of its own) gets a SIGTERM from the kernel and stops.
    deadline = time.time() + 60
    while processes_naming(str(second)):
        assert time.time() < deadline, "the killed sweep's run trains on"
        time.sleep(0.1)
    assert "edison: interrupted; continue with" in (second.parent / "seed0.log").read_text()
    assert not (second / "summary.json").is_file()
    done_at = (first / "summary.json").stat().st_mtime_ns
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "1 already finished" in r.stdout
    assert (first / "summary.json").stat().st_mtime_ns == done_at  # the finished run was left alone
    log = (second / "train.log").read_text()
    assert "start at iteration 0 " in log and any(
        line.split("start at iteration ")[1].split()[0] != "0" for line in log.splitlines() if "start at iteration" in line)
    ref = tmp_path / "ref"
    subprocess.run([sys.executable, "-m", "edison.cli", "train", "--task", "tetris", "--method", "edison", "--seed", "0",
                    "--steps", STEPS, "--quiet", "--out", str(ref), *SMALL], check=True, capture_output=True)
    assert rows(second) == rows(ref)
    assert (out / "report.md").is_file()
