"""Training-loop properties on the small example task: determinism, exact resume, methods."""

import csv
import shutil

import numpy as np
import pytest
import torch

from edison.config import resolve
from edison.core.checkpoint import CheckpointError, list_checkpoints
from edison import training
from edison.core.trainer import TIMING_COLUMNS
from edison.training import train
from interrupt import run_until
from jumper import JumperTask

SMALL = {"steps": 6000, "batch_size": 1000, "minibatch": 250, "epochs": 3, "hidden": [32, 32],
         "num_envs": 8, "eval_episodes": 2, "top_k": 2, "checkpoint_every": 1, "keep_checkpoints": 10}


def cfg(**kw):
    user = {"task": "jumper", **SMALL, **kw}
    return resolve(JumperTask.train_defaults, user)


def rows(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


def test_same_seed_same_metrics_other_seed_differs(tmp_path):
    train(cfg(seed=3), tmp_path / "a", task=JumperTask())
    train(cfg(seed=3), tmp_path / "b", task=JumperTask())
    train(cfg(seed=4), tmp_path / "c", task=JumperTask())
    a, b, c = rows(tmp_path / "a"), rows(tmp_path / "b"), rows(tmp_path / "c")
    assert len(a) >= 5
    assert a == b
    assert a != c


def test_resume_at_any_checkpoint_is_exact(tmp_path):
    full = tmp_path / "full"
    summary = train(cfg(seed=1), full, task=JumperTask())
    expect = rows(full)
    n = len(expect)
    assert n >= 5
    for stop in (1, 3, n - 1):
        run = tmp_path / f"stop{stop}"
        assert run_until(training.start(cfg(seed=1), run, task=JumperTask()), stop) is None
        assert len(rows(run)) == stop and not (run / "summary.json").exists()
        resumed = training.resume(run, task=JumperTask()).run()
        assert rows(run) == expect, f"resume after iteration {stop} diverged"
        assert resumed["eval_return"] == summary["eval_return"]
        assert resumed["top1_return"] == summary["top1_return"]
        assert (run / "designs" / "best_1.json").read_text() == (full / "designs" / "best_1.json").read_text()


def test_resume_from_an_older_checkpoint_replays_the_same_run(tmp_path):
    run = tmp_path / "r"
    train(cfg(seed=2), run, task=JumperTask())
    expect = rows(run)
    older = list_checkpoints(run)[1]
    training.resume(run, checkpoint=older, task=JumperTask()).run()
    assert rows(run) == expect


def test_corrupt_newest_checkpoint_is_reported_and_the_previous_one_still_works(tmp_path):
    run = tmp_path / "r"
    run_until(training.start(cfg(seed=5), run, task=JumperTask()), 3)
    ckpts = list_checkpoints(run)
    newest = ckpts[-1]
    data = newest.read_bytes()
    newest.write_bytes(data[: len(data) // 2])  # a torn file (as if not written atomically)
    with pytest.raises(CheckpointError, match="corrupt"):
        training.resume(run, task=JumperTask())
    assert newest.read_bytes() == data[: len(data) // 2]  # the failed resume changed nothing
    t = training.resume(run, checkpoint=ckpts[-2], task=JumperTask())
    assert t.iteration == 2


def test_interrupted_checkpoint_write_leaves_the_previous_checkpoint(tmp_path):
    run = tmp_path / "r"
    run_until(training.start(cfg(seed=5), run, task=JumperTask()), 2)
    # A crash during a write leaves only a temporary sibling, never a half-written checkpoint.
    (run / "checkpoints" / ".ckpt_000003.pt.tmp999").write_bytes(b"partial")
    t = training.resume(run, task=JumperTask())
    assert t.iteration == 2


@pytest.mark.parametrize("method,p,scratch", [("transform2act", None, 1.0), ("exploit", None, 0.0),
                                              ("fixed", 1.0, 1.0), ("fixed", 0.0, 0.0)])
def test_methods_choose_their_arms(tmp_path, method, p, scratch):
    train(cfg(method=method, p=p, steps=2000), tmp_path / "r", task=JumperTask())
    r = rows(tmp_path / "r")
    assert all(float(x["frac_scratch"]) == scratch for x in r)
    assert all(float(x["p"]) == scratch for x in r)


def test_fixed_p_draws_match_p(tmp_path):
    train(cfg(method="fixed", p=0.3, steps=4000), tmp_path / "r", task=JumperTask())
    fr = np.mean([float(x["frac_scratch"]) for x in rows(tmp_path / "r")])
    assert 0.15 < fr < 0.45


def test_run_folder_contents(tmp_path):
    run = tmp_path / "r"
    s = train(cfg(seed=0, steps=2000), run, task=JumperTask())
    for key in ("eval_return", "top1_return", "env_steps", "wall_s", "env_steps_per_s"):
        assert key in s
    assert s["env_steps"] >= 2000
    for name in ("config.json", "metrics.csv", "summary.json", "curves.png", "designs/best_1.json",
                 "designs/best_1.png", "train.log"):
        assert (run / name).is_file(), name
    assert any((run / "tb").iterdir())
    header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    for col in ("env_steps", "wall_s", "env_steps_per_s", "train_return", "eval_return", "top1_return", "p",
                "frac_scratch", "buffer_size", "approx_kl", "clip_frac", "explained_variance", "entropy"):
        assert col in header, col


def test_example_task_trains(tmp_path):
    """The example task learns: stepping only gives 1 - 12 * 0.02 = 0.76; good designs jump."""
    task = JumperTask()
    s = train(resolve(task.train_defaults, {"task": "jumper", "seed": 0}), tmp_path / "r", task=task)
    assert s["eval_return"] >= 0.86
    assert s["top1_return"] >= 0.88
    assert s["best_design"] != "jump 1"


class TwoStageJumper(JumperTask):
    """Odd design steps belong to a second design stage with its own actor and critic."""

    def design_stage(self, step):
        return "design" if step % 2 == 0 else "refine"

    def make_policy(self, hidden, seed):
        from edison.models.mlp import MLPPolicy, StageSpec

        design = StageSpec(self.max_jump + self.design_steps, 1, 3)
        control = StageSpec(self.goal + 1 + self.max_jump + 1, 1, 2)
        return MLPPolicy(design, control, hidden, seed, more_stages={"refine": design})


def test_tasks_can_name_several_design_stages(tmp_path):
    from edison.core.rollout import collect
    from edison.core.task import task_stages

    task = TwoStageJumper()
    assert task_stages(task) == ("design", "refine", "control")
    t = training.start(cfg(seed=0), tmp_path / "x", task=task)
    b = collect(task, task.make_control_env(4, "train"), t.policy, t.scheduler, 200, np.random.default_rng(0),
                torch.Generator().manual_seed(0))
    n_traj = len(b.trajectories)
    assert b.stages == ("design", "refine", "control")
    assert len(b.stage_actions["design"]) == 3 * n_traj and len(b.stage_actions["refine"]) == 2 * n_traj
    assert (b.stage_of[:5] == [0, 1, 0, 1, 0]).all()  # a trajectory's design steps, in order
    full = tmp_path / "full"
    train(cfg(seed=0), full, task=TwoStageJumper())
    part = tmp_path / "part"
    run_until(training.start(cfg(seed=0), part, task=TwoStageJumper()), 2)
    training.resume(part, task=TwoStageJumper()).run()
    assert rows(part) == rows(full)
    old = t.policy.actors["refine"][0].weight.detach().clone()
    assert not (training.resume(full, task=TwoStageJumper()).policy.actors["refine"][0].weight == old).all()


def test_free_slots_start_trajectories_together(tmp_path):
    from edison.core.rollout import collect

    t = training.start(cfg(seed=0, num_envs=8), tmp_path / "x", task=JumperTask())
    sizes = []
    act = t.policy.act

    def spy(stage, obs, deterministic, generator):
        if stage == "design":
            sizes.append(len(obs["x"]))
        return act(stage, obs, deterministic, generator)

    t.policy.act = spy
    b = collect(t.task, t.task.make_control_env(8, "train"), t.policy, t.scheduler, 2000, np.random.default_rng(0),
                torch.Generator().manual_seed(0), restart_min=4)
    starts = sizes[:: t.task.design_steps]
    assert starts[0] == 8 and min(starts[1:]) >= 1 and np.median(starts[1:]) >= 4
    assert sum(starts) == len(b.trajectories)  # every started trajectory finished, none lost
    assert b.env_steps >= 2000 and b.ends[-1]


class RecordingEnv:
    """A control env that remembers the observation taken of each slot right after its episode
    was truncated (the rollout's bootstrap observation), in the order they were taken."""

    def __init__(self, env):
        self.env, self.num_envs, self.cut, self.final_obs = env, env.num_envs, set(), []

    def reset(self, slots, designs, seeds):
        return self.env.reset(slots, designs, seeds)

    def step(self, slots, actions):
        res = self.env.step(slots, actions)
        self.cut = set(np.asarray(slots)[res.truncated & ~res.terminated].tolist())
        return res

    def observe(self, slots):
        obs = self.env.observe(slots)
        if self.cut and set(np.asarray(slots).tolist()) == self.cut:
            self.final_obs += [{k: v[j : j + 1] for k, v in obs.items()} for j in range(len(slots))]
            self.cut = set()
        return obs


def test_values_are_the_critic_of_each_observation_and_truncations_bootstrap(tmp_path):
    """The rollout computes values after collecting, in large batches: each transition's value is
    still the critic's value of its own observation (checked one observation at a time), and a
    truncated episode's last transition bootstraps from its final observation's value."""
    from edison.core.rollout import collect

    t = training.start(cfg(seed=0, num_envs=8), tmp_path / "x", task=JumperTask(max_steps=3))  # most episodes truncate
    env = RecordingEnv(t.task.make_control_env(8, "train"))
    b = collect(t.task, env, t.policy, t.scheduler, 600, np.random.default_rng(0), torch.Generator().manual_seed(0))
    picks = np.random.default_rng(1).choice(len(b.values), size=40, replace=False)
    for i in picks:
        stage = b.stages[b.stage_of[i]]
        r = b.index_in_stage[i]
        one = {k: v[r : r + 1] for k, v in b.stage_obs[stage].items()}
        np.testing.assert_allclose(b.values[i], t.policy.value(stage, one)[0], rtol=1e-6, atol=1e-6)
    inside = ~b.ends
    np.testing.assert_array_equal(b.next_values[:-1][inside[:-1]], b.values[1:][inside[:-1]])
    cut = np.flatnonzero(b.ends & ~b.terminated)
    assert len(cut) == len(env.final_obs) > 0
    want = [t.policy.value("control", o)[0] for o in env.final_obs]
    np.testing.assert_allclose(b.next_values[cut], want, rtol=1e-6, atol=1e-6)
    assert not np.allclose(b.next_values[cut], 0.0)


def test_resume_takes_checkpoints_from_before_a_setting_existed_but_not_other_configs(tmp_path):
    import json

    run = tmp_path / "r"
    run_until(training.start(cfg(seed=0), run, task=JumperTask()), 1)
    ck = list_checkpoints(run)[-1]
    state = torch.load(ck, weights_only=True)
    del state["config"]["workers"]  # written before the setting existed: its default applies
    torch.save(state, ck)
    on_disk = json.loads((run / "config.json").read_text())
    del on_disk["workers"]
    (run / "config.json").write_text(json.dumps(on_disk))
    assert training.resume(run, task=JumperTask()).iteration == 1
    state["config"]["seed"] = 1
    torch.save(state, ck)
    with pytest.raises(CheckpointError, match="different config"):
        training.resume(run, task=JumperTask())


def test_reevaluation_scores_are_deterministic_returns_and_rank_the_best_designs(tmp_path):
    from edison.core.rollout import run_episodes

    t = training.start(cfg(seed=0, reeval_top=6, reeval_episodes=2, top_k=3, reeval_deterministic=True),
                       tmp_path / "x", task=JumperTask())
    designs = [1, 2, 3, 4, 5, 6]
    for d, v in zip(designs, [6.0, 5.0, 4.0, 3.0, 2.0, 1.0]):  # values that say nothing of the designs
        t.buffer.insert(d, v)
    env = t.task.make_control_env(12, "train")
    rets, lengths = run_episodes(t.task, env, t.policy, [d for d in designs for _ in range(2)], [0, 1] * 6,
                                 with_lengths=True)
    truth = rets.reshape(6, 2).mean(axis=1)  # the jumper ignores seeds: these are the designs' returns
    assert len(set(truth.round(6))) > 1
    steps = t.reevaluate()
    assert steps == t.reeval_steps == int(lengths.sum())
    scored = {e.key: e.score for e in t.buffer.entries}
    np.testing.assert_allclose([scored[d] for d in designs], truth)
    assert {e.key: e.value for e in t.buffer.entries if e.key in designs} == pytest.approx(dict(zip(designs, truth)))
    want = sorted(designs, key=lambda d: (-truth[d - 1], designs.index(d)))
    assert [e.key for e in t.buffer.top(3, by="score")] == want[:3]
    assert t.evaluator.rank_by == "score"
    _, _, ranked = t.evaluator.evaluate(t.policy, t.buffer)
    assert sorted(r.key for r in ranked) == sorted(want[:3])


def test_reevaluation_scores_with_mode_actions_and_values_with_sampled_ones_and_repeats_exactly(tmp_path):
    """By default a round scores each design with mode actions (what the top-k evaluation
    measures) and replaces its value with the mean of episodes with sampled actions (the kind of
    episode a buffer value comes from), from a generator seeded by (seed, iteration): the same
    round every time. With reeval_deterministic the value is the score, in one pass."""
    from edison.core.rollout import run_episodes

    designs = [2, 3, 4, 5, 6]

    def round_of(folder, **kw):
        t = training.start(cfg(seed=0, reeval_top=5, reeval_episodes=8, **kw), tmp_path / folder, task=JumperTask())
        for d in designs:
            t.buffer.insert(d, 1.0)
        t.iteration = 3
        steps = t.reevaluate()
        got = {e.key: (e.score, e.value) for e in t.buffer.entries if e.score is not None}
        return t, got, steps

    t, got, steps = round_of("a")
    assert round_of("b")[1:] == (got, steps)  # the same round every time
    seeds = [int(x) for x in np.random.default_rng([0, 5, 3]).integers(0, 2**31 - 1, 8)]
    gen = torch.Generator().manual_seed(int(np.random.default_rng([0, 6, 3]).integers(0, 2**62)))
    env = t.task.make_control_env(40, "train")  # the round's designs in its order (equal values: insertion order)
    batch = ([d for d in designs for _ in seeds], seeds * 5)
    mode, mode_len = run_episodes(t.task, env, t.policy, *batch, with_lengths=True)
    sampled, sampled_len = run_episodes(t.task, env, t.policy, *batch, torch_gen=gen, with_lengths=True,
                                        deterministic=False)
    mode, sampled = mode.reshape(5, 8).mean(axis=1), sampled.reshape(5, 8).mean(axis=1)
    assert not np.allclose(mode, sampled)  # the two kinds of episode differ on these designs
    np.testing.assert_allclose([got[d][0] for d in designs], mode)
    np.testing.assert_allclose([got[d][1] for d in designs], sampled)
    assert steps == mode_len.sum() + sampled_len.sum()
    _, one, one_steps = round_of("c", reeval_deterministic=True)
    np.testing.assert_allclose([one[d] for d in designs], np.stack([mode, mode], axis=1))
    assert one_steps == mode_len.sum()


def test_runs_stored_before_sampled_reevaluation_resume_with_mode_actions():
    from edison.config import Config

    data = cfg(seed=0).to_json()
    assert data["reeval_deterministic"] is False
    del data["reeval_deterministic"]  # a config.json written before the setting existed
    assert Config.from_json(data).reeval_deterministic is True
    assert Config.build(data).reeval_deterministic is False  # a new config takes the default


def test_a_design_found_after_the_latest_round_can_be_the_best_design(tmp_path):
    """The top-k candidates are the best scored designs and the best-valued unscored ones: a
    design that entered the buffer after the round is evaluated, and wins if it is the best."""
    t = training.start(cfg(seed=0, reeval_top=3, reeval_episodes=2, top_k=2), tmp_path / "x", task=JumperTask())
    designs = [1, 2, 3, 4, 5, 6]
    truth = dict(zip(designs, t.evaluator.design_returns(t.policy, designs)))  # the top-k evaluation's own measure
    order = sorted(designs, key=lambda d: truth[d])
    best, worst3 = order[-1], order[:3]
    assert truth[best] > max(truth[d] for d in worst3)
    for d in designs:  # the three truly worst hold the highest values: the round scores them
        if d != best:
            t.buffer.insert(d, 10.0 + worst3.index(d) if d in worst3 else 1.0)
    t.reevaluate()
    assert sorted(e.key for e in t.buffer.entries if e.score is not None) == sorted(worst3)
    t.buffer.insert(best, 5.0)  # found after the round: no score
    cands = t.evaluator.candidates(t.buffer)
    scored = sorted(worst3, key=lambda d: -t.buffer.entries[t.buffer._index[d]].score)[:2]
    unscored = sorted((d for d in designs if d not in worst3), key=lambda d: -t.buffer.entries[t.buffer._index[d]].value)
    assert [e.key for e in cands] == scored + unscored[:2] and unscored[0] == best
    metrics, _, ranked = t.evaluator.evaluate(t.policy, t.buffer)
    assert len(ranked) == 2 and ranked[0].key == best
    assert metrics["top1_return"] == pytest.approx(truth[best])
    want = sorted((truth[e.key] for e in cands), reverse=True)[:2]
    assert [r.eval_return for r in ranked] == pytest.approx(want)
    # without re-evaluation the candidates are the top_k by value
    t.evaluator.rank_by = "value"
    assert [e.key for e in t.evaluator.candidates(t.buffer)] == [e.key for e in t.buffer.top(2)]


def test_reeval_every_sets_the_rounds_and_zero_turns_it_off(tmp_path):
    train(cfg(seed=0, reeval_every=2), tmp_path / "on", task=JumperTask())
    r = rows(tmp_path / "on")
    steps = [int(x["reeval_steps"]) for x in r]
    assert steps[0] == 0 and steps[1] > 0
    for i in range(1, len(steps)):  # grows at iterations 2, 4, ... only
        grows = (i + 1) % 2 == 0
        assert (steps[i] > steps[i - 1]) == grows, steps
    s = __import__("json").loads((tmp_path / "on" / "summary.json").read_text())
    assert s["reeval_steps"] == steps[-1]
    best = __import__("json").loads((tmp_path / "on" / "designs" / "best_1.json").read_text())
    assert best["reeval_score"] is not None
    train(cfg(seed=0, reeval_every=0), tmp_path / "off", task=JumperTask())
    off = rows(tmp_path / "off")
    assert all(int(x["reeval_steps"]) == 0 for x in off)
    assert training.start(cfg(reeval_every=0), tmp_path / "y", task=JumperTask()).evaluator.rank_by == "value"
    for x in r:  # the diversity columns
        assert 0 < float(x["distinct_share"]) <= 1 and 1 <= float(x["buffer_effective"]) <= float(x["buffer_size"])


def test_a_separate_learner_copy_gives_the_default_run_to_the_last_digit(tmp_path):
    """The device path (a learner copy of the policy and Adam, batches moved to it, weights shipped
    back) run on the CPU: the same metrics, checkpoints and designs as the default."""
    train(cfg(seed=5), tmp_path / "default", task=JumperTask())
    tr = training.start(cfg(seed=5, learner_device="cpu"), tmp_path / "copy", task=JumperTask(), separate_learner=True)
    assert tr.learner.separate and tr.learner.policy is not tr.policy
    tr.run()
    assert rows(tmp_path / "copy") == rows(tmp_path / "default")
    a = torch.load(list_checkpoints(tmp_path / "default")[-1], weights_only=True)
    b = torch.load(list_checkpoints(tmp_path / "copy")[-1], weights_only=True)
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k
    for i, st in a["optimizer"]["state"].items():
        for k, v in st.items():
            assert v.device.type == "cpu" and torch.equal(v, b["optimizer"]["state"][i][k]), (i, k)


def test_a_run_resumes_across_learners(tmp_path):
    full = tmp_path / "full"
    train(cfg(seed=6), full, task=JumperTask())
    run = tmp_path / "r"
    run_until(training.start(cfg(seed=6), run, task=JumperTask(), separate_learner=True), 2)
    training.resume(run, task=JumperTask(), learner_device="cpu").run()  # and back to the default learner
    assert rows(run) == rows(full)
    run2 = tmp_path / "r2"
    run_until(training.start(cfg(seed=6), run2, task=JumperTask()), 2)
    training.resume(run2, task=JumperTask(), separate_learner=True).run()
    assert rows(run2) == rows(full)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_a_cuda_learner_without_cuda_is_one_line_before_anything_is_written(tmp_path, capsys):
    from edison.cli import main

    out = tmp_path / "run"
    assert main(["train", "--task", "tetris", "--steps", "2000", "--set", "learner_device=cuda", "--out", str(out),
                 "--quiet"]) == 2
    msg = capsys.readouterr().err
    assert "learner_device 'cuda' needs a CUDA GPU" in msg and msg.count("\n") == 1, msg
    assert not out.exists()


def test_auto_sizes_are_written_as_numbers_and_resume_with_them(tmp_path, monkeypatch):
    import json

    import edison.config as config_module

    monkeypatch.setattr(config_module, "available_cores", lambda: 1)
    run = tmp_path / "r"
    run_until(training.start(cfg(seed=7, workers="auto", torch_threads="auto"), run, task=JumperTask()), 1)
    on_disk = json.loads((run / "config.json").read_text())
    assert (on_disk["workers"], on_disk["torch_threads"]) == (1, 1)
    monkeypatch.setattr(config_module, "available_cores", lambda: 64)  # another machine: the run keeps its numbers
    tr = training.resume(run, task=JumperTask())
    assert (tr.cfg.workers, tr.cfg.torch_threads) == (1, 1)


def test_the_log_and_progress_line_give_the_time_left(tmp_path):
    from edison.core.runlog import eta, format_duration, postfix

    assert [format_duration(s) for s in (0.4, 42, 425, 11520, 187200)] == ["0s", "42s", "7m05s", "3h12m", "2d04h"]
    assert eta(2000, 500, 500, 10.0) == 30.0  # 1500 steps left at 50 steps/s
    assert "eta 30s" in postfix({"train_return": 1.0, "p": 0.5}, 30.0)
    tr = training.start(cfg(seed=8, steps=2000), tmp_path / "r", task=JumperTask())
    tr.run()
    lines = [ln for ln in (tmp_path / "r" / "train.log").read_text().splitlines() if " iter " in ln]
    assert lines and all(" eta " in ln for ln in lines) and lines[-1].endswith("eta 0s")
