"""The Ray backend on a real local cluster (`ray start --head` on 127.0.0.1, stopped afterwards)."""

from __future__ import annotations

import csv
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import edison.tasks  # noqa: F401
from edison.config import resolve
from edison.core.task import make_task
from edison import training
from edison.core.trainer import TIMING_COLUMNS
from edison.core.workers import InlineSampler, Snapshot, WorkerSettings, shard_sizes

import ray  # the ray extra is part of the test setup (scripts/setup.sh): a missing Ray fails here

SMALL = ["--set", "batch_size=1000", "--set", "minibatch=250", "--set", "epochs=2", "--set", "hidden=[32,32]",
         "--set", "num_envs=8", "--set", "eval_episodes=2", "--set", "top_k=2", "--set", "checkpoint_every=1"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A head node on this machine; yields its address. Ray clusters require an auth token: this
    one's is set in the environment, which the driver and every edison command inherit. It
    declares one GPU (a resource Ray hands out; there is no such device here), for the runs that
    ask for one."""
    ray_bin = str(Path(sys.executable).with_name("ray"))
    port = _free_port()
    tmp = tmp_path_factory.mktemp("ray")
    old_token = os.environ.get("RAY_AUTH_TOKEN")
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_worker_niceness="0")  # Ray starts workers at nice 15
    subprocess.run([ray_bin, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                    "--num-cpus", "2", "--num-gpus", "1", "--include-dashboard", "false", "--disable-usage-stats",
                    "--temp-dir", str(tmp)], check=True, env=env, capture_output=True)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        if ray.is_initialized():
            ray.shutdown()
        subprocess.run([ray_bin, "stop", "--force"], env=env, capture_output=True)
        if old_token is None:
            os.environ.pop("RAY_AUTH_TOKEN", None)
        else:
            os.environ["RAY_AUTH_TOKEN"] = old_token


def edison(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "edison.cli", *args], capture_output=True, text=True, cwd=cwd)


def rows(run_dir):
    with open(Path(run_dir) / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


def test_training_on_ray_gives_the_local_run(cluster, tmp_path):
    common = ["train", "--task", "tetris", "--steps", "3000", "--workers", "2", "--quiet", *SMALL]
    r = edison(*common, "--out", str(tmp_path / "ray"), "--backend", "ray", "--ray-address", cluster)
    assert r.returncode == 0, r.stderr
    r = edison(*common, "--out", str(tmp_path / "local"))
    assert r.returncode == 0, r.stderr
    a, b = rows(tmp_path / "ray"), rows(tmp_path / "local")
    assert len(a) == 3 and a == b
    assert json.loads((tmp_path / "ray" / "config.json").read_text())["workers"] == 2


def test_a_killed_ray_worker_is_replaced_and_its_shard_collected_again(cluster, tmp_path):
    from edison.distributed import RaySampler

    c = resolve(make_task("tetris").train_defaults,
                {"task": "tetris", "steps": 3000, "batch_size": 40000, "hidden": [32, 32], "num_envs": 8, "workers": 2})
    t = training.start(c, tmp_path / "r")
    snap = Snapshot(1, t.policy.state_dict(), t.buffer.state_dict(t.task.design_to_json), t.bandits.state_dict())
    sizes = shard_sizes(c.batch_size, 2)
    with InlineSampler(WorkerSettings.of(c), 2, t.task) as inline:
        expected = inline.collect(snap, sizes)
    sampler = RaySampler(WorkerSettings.of(c), 2, cluster)
    try:
        victim = sampler.pids()[0]
        killer = threading.Timer(0.5, os.kill, (victim, signal.SIGKILL))
        killer.start()
        t0 = time.perf_counter()
        got = sampler.collect(snap, sizes)
        killer.join()
        assert time.perf_counter() - t0 > 0.5  # the kill landed during the collection
        assert sampler.restarts == 1 and sampler.pids()[0] != victim
        for e, g in zip(expected, got):
            assert g.batch.env_steps == e.batch.env_steps
            np.testing.assert_array_equal(g.batch.rewards, e.batch.rewards)
            assert [x.key for x in g.batch.trajectories] == [x.key for x in e.batch.trajectories]
    finally:
        sampler.close()
        ray.shutdown()


def test_a_sweep_on_ray_collects_its_runs_and_reports(cluster, tmp_path):
    out = tmp_path / "sweep"
    args = ["sweep", "--task", "tetris", "--methods", "edison,transform2act", "--seeds", "2", "--steps", "2000",
            "--out", str(out), *SMALL]
    r = edison(*args, "--backend", "ray", "--ray-address", cluster)
    assert r.returncode == 0, r.stderr + r.stdout
    assert "on Ray" in r.stdout
    for label in ("edison", "transform2act"):
        for seed in (0, 1):
            run = out / "runs" / label / f"seed{seed}"
            assert (run / "summary.json").is_file() and (run / "curves.png").is_file()
            assert json.loads((run / "config.json").read_text())["seed"] == seed
    assert (out / "report.md").is_file()
    # the same run as a local one
    r = edison("train", "--task", "tetris", "--method", "transform2act", "--seed", "1", "--steps", "2000",
               "--quiet", "--out", str(tmp_path / "local"), *SMALL)
    assert r.returncode == 0, r.stderr
    assert rows(out / "runs" / "transform2act" / "seed1") == rows(tmp_path / "local")
    # a sweep run again finds everything finished
    r = edison(*args, "--backend", "ray", "--ray-address", cluster)
    assert r.returncode == 0 and "4 already finished" in r.stdout


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_a_ray_sweep_updating_on_cuda_gives_each_run_a_gpu_of_the_cluster(cluster, tmp_path):
    # Ray places the run on the cluster's one GPU and shows it that one alone; torch finds no CUDA
    # device behind it here, so the run stops at once, its error naming the GPU it was given.
    out = tmp_path / "sweep"
    r = edison("sweep", "--task", "tetris", "--methods", "edison", "--seeds", "1", "--steps", "2000",
               "--out", str(out), *SMALL, "--set", "learner_device=cuda", "--backend", "ray", "--ray-address", cluster)
    assert r.returncode == 1 and "edison: error: 1 of 1 runs failed: edison/seed0 (each run's log" in r.stderr, r.stderr
    log = (out / "runs" / "edison" / "seed0.log").read_text()
    assert "learner_device 'cuda' needs a CUDA GPU" in log and "CUDA_VISIBLE_DEVICES='0'" in log, log


def test_runs_asking_for_more_gpus_than_the_cluster_has_are_refused_before_any_starts(cluster):
    from edison.core.workers import WorkerError
    from edison.distributed import RemoteRuns

    with pytest.raises(WorkerError, match=r"take 2 GPU each, and the Ray cluster at 127\.0\.0\.1:\d+ has 1: start"):
        RemoteRuns(cluster, gpus=2)


def test_an_unreachable_cluster_is_a_clear_error(tmp_path):
    r = edison("train", "--task", "tetris", "--steps", "1000", "--quiet", "--out", str(tmp_path / "x"),
               "--backend", "ray", "--ray-address", f"127.0.0.1:{_free_port()}", *SMALL)
    assert r.returncode != 0
    assert "edison: error:" in r.stderr and "ray start --head" in r.stderr


def test_ctrl_c_on_a_ray_sweep_stops_its_runs_and_brings_their_folders_back(cluster, tmp_path):
    """Ctrl-C on a sweep whose runs are on the cluster: each running run is stopped once (it can
    resume), its folder comes back here with the checkpoints it had, the waiting run never runs."""
    from interrupt import as_in_a_terminal, processes_naming, signalled

    from edison.core.checkpoint import list_checkpoints

    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "edison.cli", "sweep", "--task", "tetris", "--methods", "edison", "--seeds", "3",
           "--steps", "10000000", "--out", str(out), *SMALL, "--backend", "ray", "--ray-address", cluster]

    def two_trained() -> bool:  # the two runs the cluster's 2 CPUs hold have checkpoints in their scratch folders
        folders = {Path(a) for pid in processes_naming("edison-run-") for a in _cmdline(pid) if "edison-run-" in a}
        return sum(bool(list_checkpoints(f)) for f in folders) >= 2

    rc, stdout, stderr = signalled(cmd, two_trained, lambda proc: os.killpg(proc.pid, signal.SIGINT),
                                   leftovers="edison-run-",  # no run goes on training on the cluster
                                   preexec_fn=as_in_a_terminal)
    assert rc == 130, (stdout, stderr)
    assert "interrupted: stopping 3 runs on Ray" in stdout, stdout
    assert stderr.strip().splitlines()[-1] == "edison: interrupted; run the same sweep command to continue it", stderr
    back = [out / "runs" / "edison" / f"seed{seed}" for seed in range(3)]
    trained = [r for r in back if list_checkpoints(r)]
    assert len(trained) == 2, [sorted(p.name for p in r.iterdir()) if r.exists() else None for r in back]
    for r in trained:
        assert json.loads((r / "config.json").read_text())["steps"] == 10_000_000
        assert not (r / "summary.json").exists()
        log = (r.parent / f"{r.name}.log").read_text()
        assert log.count("edison: interrupted; continue with `edison train --resume") == 1, log


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def test_sigterm_stops_a_run_with_ray_workers_as_ctrl_c_does(cluster, tmp_path):
    """ray.init makes SIGTERM exit the driver at once; a run keeps its own handling (stop as on
    a Ctrl-C, with the message saying how to continue)."""
    from interrupt import signalled

    from edison.core.checkpoint import list_checkpoints

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "edison.cli", "train", "--task", "tetris", "--steps", "10000000", "--workers", "2",
           "--quiet", "--out", str(out), *SMALL, "--backend", "ray", "--ray-address", cluster]
    rc, _, err = signalled(cmd, lambda: bool(list_checkpoints(out)), lambda proc: os.kill(proc.pid, signal.SIGTERM))
    assert rc == 130, err
    assert err.strip().splitlines()[-1] == f"edison: interrupted; continue with `edison train --resume {out}`", err
