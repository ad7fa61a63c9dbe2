"""Rollout workers: shards merge losslessly, every backend gives the same run, dead workers are replaced."""

from __future__ import annotations

import csv
import logging
import os
import signal
import threading
import time

import numpy as np
import pytest
import torch

import edison.tasks  # noqa: F401
from edison.config import resolve
from edison.core.task import make_task
from edison import training
from edison.core.trainer import TIMING_COLUMNS
from interrupt import run_until
from edison.core.workers import (InlineSampler, ProcessSampler, Snapshot, WorkerError, WorkerSettings, local_sampler,
                                 merge_shards, shard_sizes)

SMALL = {"steps": 3000, "batch_size": 1000, "minibatch": 250, "epochs": 2, "hidden": [32, 32], "num_envs": 8,
         "eval_episodes": 2, "top_k": 2, "checkpoint_every": 1}


def cfg(**kw):
    user = {"task": "tetris", **SMALL, **kw}
    return resolve(make_task("tetris").train_defaults, user)


def rows(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


def snapshot(trainer, iteration=1):
    return Snapshot(iteration, trainer.policy.state_dict(), trainer.buffer.state_dict(trainer.task.design_to_json),
                    trainer.bandits.state_dict())


def test_shard_sizes_split_the_batch():
    assert shard_sizes(10, 3) == [4, 3, 3] and sum(shard_sizes(2048, 7)) == 2048 and shard_sizes(5, 1) == [5]


def test_merged_shards_keep_every_transition_in_place(tmp_path):
    c = cfg(workers=3)
    t = training.start(c, tmp_path / "r")
    with InlineSampler(WorkerSettings.of(c), 3, t.task) as sampler:
        shards = sampler.collect(snapshot(t), shard_sizes(c.batch_size, 3))
    merged = merge_shards(shards)
    assert merged.env_steps == sum(s.batch.env_steps for s in shards) >= c.batch_size
    assert len(merged.trajectories) == sum(len(s.batch.trajectories) for s in shards)
    i = 0
    for s in shards:
        b = s.batch
        for j in range(len(b.rewards)):
            stage = b.stages[b.stage_of[j]]
            assert merged.stages[merged.stage_of[i]] == stage and merged.rewards[i] == b.rewards[j]
            for k, v in b.stage_obs[stage].items():
                np.testing.assert_array_equal(merged.stage_obs[stage][k][merged.index_in_stage[i]], v[b.index_in_stage[j]])
            np.testing.assert_array_equal(merged.stage_actions[stage][merged.index_in_stage[i]],
                                          b.stage_actions[stage][b.index_in_stage[j]])
            i += 1
    assert i == len(merged.rewards) and merged.ends[-1]
    # different workers draw different streams
    assert shards[0].batch.trajectories[0].design != shards[1].batch.trajectories[0].design or \
        not np.array_equal(shards[0].batch.rewards[:50], shards[1].batch.rewards[:50])


def test_worker_processes_give_the_inline_run_and_resume_exactly(tmp_path):
    training.start(cfg(workers=2), tmp_path / "inline", backend="inline").run()
    run_until(training.start(cfg(workers=2), tmp_path / "proc", backend="local"), 1)
    training.resume(tmp_path / "proc", backend="local").run()
    a, b = rows(tmp_path / "inline"), rows(tmp_path / "proc")
    assert len(a) == 3 and a == b
    training.start(cfg(workers=1), tmp_path / "one").run()
    assert rows(tmp_path / "one") != a  # the worker count is part of the run


def test_a_killed_worker_is_replaced_and_its_shard_collected_again(tmp_path, caplog):
    c = cfg(workers=2, batch_size=40000)  # long enough (seconds) for the kill to land mid-collection
    t = training.start(c, tmp_path / "r")
    snap = snapshot(t)
    sizes = shard_sizes(c.batch_size, 2)
    with InlineSampler(WorkerSettings.of(c), 2, t.task) as inline:
        expected = inline.collect(snap, sizes)
    sampler = ProcessSampler(WorkerSettings.of(c), 2)
    try:
        victim = sampler.pids()[1]
        killer = threading.Timer(0.3, os.kill, (victim, signal.SIGKILL))
        killer.start()
        with caplog.at_level(logging.WARNING, logger="edison.workers"):
            t0 = time.perf_counter()
            got = sampler.collect(snap, sizes)
        killer.join()
        assert time.perf_counter() - t0 > 0.3  # the kill landed during the collection
        assert sampler.restarts == 1 and sampler.pids()[1] != victim
        assert any("rollout worker 1 died" in r.message for r in caplog.records)
        for e, g in zip(expected, got):  # nothing lost, nothing twice: the very same shards
            assert g.batch.env_steps == e.batch.env_steps
            np.testing.assert_array_equal(g.batch.rewards, e.batch.rewards)
            assert [x.key for x in g.batch.trajectories] == [x.key for x in e.batch.trajectories]
        again = sampler.collect(snap, sizes)  # the replacement keeps working
        np.testing.assert_array_equal(again[1].batch.rewards, expected[1].batch.rewards)
    finally:
        sampler.close()


def _sigint_of(pid: int) -> tuple[bool, bool]:
    """Whether process ``pid`` ignores SIGINT and whether its main thread blocks it (``/proc``)."""
    status = dict(line.split(":", 1) for line in open(f"/proc/{pid}/status") if ":" in line)
    bit = 1 << (signal.SIGINT - 1)
    return bool(int(status["SigIgn"], 16) & bit), bool(int(status["SigBlk"], 16) & bit)


@pytest.fixture
def spawned(monkeypatch):
    """Runs ``hooks["before"]()`` as each spawned worker process is about to be started and
    ``hooks["after"](popen)`` just after, with SIGINT's Python handler as under a terminal;
    yields the hooks and the list of the processes started."""
    from multiprocessing.context import SpawnProcess

    started, original = [], SpawnProcess._Popen
    hooks = {"before": lambda: None, "after": lambda popen: None}

    def popen(process_obj):
        hooks["before"]()
        out = original(process_obj)
        started.append(process_obj)
        hooks["after"](out)
        return out

    monkeypatch.setattr(SpawnProcess, "_Popen", staticmethod(popen))
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as under a terminal
    try:
        yield hooks, started
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_worker_ignores_a_ctrl_c_from_its_first_instant_and_leaves_it_unblocked(spawned):
    hooks, started = spawned
    hooks["after"] = lambda popen: os.kill(popen.pid, signal.SIGINT)  # while its interpreter starts
    sampler = ProcessSampler(WorkerSettings.of(cfg(workers=2)), 2)
    try:
        assert [p.pid for p in started] == sampler.pids()
        for pid in sampler.pids():  # both survived their Ctrl-C, and ignore SIGINT without blocking it
            assert _sigint_of(pid) == (True, False)
        assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])  # the driver's mask as it was
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        sampler.close()


def test_a_ctrl_c_while_a_worker_process_starts_stops_the_sampler_and_that_worker(spawned):
    hooks, started = spawned
    hooks["before"] = lambda: os.kill(os.getpid(), signal.SIGINT)  # a Ctrl-C as the first worker starts
    with pytest.raises(KeyboardInterrupt):
        ProcessSampler(WorkerSettings.of(cfg(workers=2)), 2)
    assert len(started) == 1  # the second worker was never started
    assert not started[0].is_alive()  # stopped by close() (told to, or killed while it still starts up)
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_worker_that_cannot_start_says_why():
    settings = WorkerSettings.of(cfg(workers=2))
    settings.task = "no-such-task"
    with pytest.raises(WorkerError, match="could not start: ValueError: unknown task .no-such-task"):
        local_sampler(settings, 2)


def test_one_worker_in_this_process_records_into_the_run_once_and_as_a_replay_would(tmp_path):
    t = training.start(cfg(workers=1), tmp_path / "count")
    recorded = []
    record = t.scheduler.record
    t.scheduler.record = lambda arm, design, ret: recorded.append(ret) or record(arm, design, ret)
    batch = t.sample()
    assert t.sampler.records
    t.close()
    assert len(recorded) == len(batch.trajectories) > 0  # each trajectory once
    assert recorded == [tr.ret for tr in batch.trajectories]
    # the same run as with a copy of the scheduler in the worker, replayed into the run's afterwards
    shared = training.start(cfg(workers=1), tmp_path / "shared")
    copied = training.start(cfg(workers=1), tmp_path / "copied")
    copied.samplers = lambda settings, workers, task, scheduler: InlineSampler(settings, workers, task)
    shared.run()
    copied.run()
    assert rows(tmp_path / "shared") == rows(tmp_path / "copied") and len(rows(tmp_path / "shared")) == 3
    assert shared.buffer.state_dict(shared.task.design_to_json) == copied.buffer.state_dict(copied.task.design_to_json)
    assert shared.bandits.state_dict() == copied.bandits.state_dict()


def test_a_collect_request_carries_the_policy_state_exactly():
    from edison.core.workers import _request, _snapshot

    state = make_task("locomotion3d").make_policy([16, 16], 0).state_dict()  # float32 and float64 tensors
    state = {**state, "own_array": np.arange(3), "bf16": torch.ones(2, dtype=torch.bfloat16), "step": 7}
    got = _snapshot(_request(Snapshot(4, state, None, None)))
    assert got.iteration == 4 and list(got.policy) == list(state)
    for k, v in state.items():
        assert type(got.policy[k]) is type(v), k  # a policy's own array stays an array
        if isinstance(v, torch.Tensor):
            assert got.policy[k].dtype == v.dtype and torch.equal(got.policy[k], v)
    np.testing.assert_array_equal(got.policy["own_array"], state["own_array"])
