"""Control-only training of a fixed design (``edison train --design FILE``): no design stage, the
design policy untouched, the buffer holding only that design, resume exact, bad files refused."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

import edison.tasks  # noqa: F401  (registers the built-in tasks)
from edison.cli import main
from edison.config import Config
from edison.core.checkpoint import list_checkpoints, load_checkpoint
from edison import training
from edison.core.trainer import TIMING_COLUMNS
from interrupt import run_until

TETRIS = ["--steps", "3000", "--set", "batch_size=500", "--set", "minibatch=250", "--set", "epochs=2",
          "--set", "hidden=[32,32]", "--set", "eval_episodes=2", "--set", "top_k=2", "--set", "num_envs=8",
          "--set", "checkpoint_every=1", "--task-arg", "height=8", "--quiet"]
OOOT = {"blocks": [["##.", "##.", "..."]] * 3 + [["###", ".#.", "..."]]}
ROBOT = ["--steps", "3000", "--quiet"]
for kv in ("batch_size=600", "num_envs=4", "minibatch=200", "epochs=1", "eval_episodes=1", "top_k=2",
           "checkpoint_every=1"):
    ROBOT += ["--set", kv]
for kv in ("max_episode_steps=30", "skeleton_steps=2", "attribute_steps=1"):
    ROBOT += ["--task-arg", kv]


def rows(run_dir: Path):
    with open(run_dir / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


def design_params(policy, stages) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in policy.state_dict().items()
            if any(f".{s}." in f".{k}." for s in stages)}


def check_control_only(run: Path, design_json, design_stages):
    cfg = Config.from_json(json.loads((run / "config.json").read_text()))
    assert cfg.design == design_json  # the design is part of the run's config
    fresh = training.start(cfg, run / "fresh")  # the policy as it was before training (same seed)
    before = design_params(fresh.policy, design_stages)
    assert before and all(any(f".{s}." in f".{k}." for s in design_stages) for k in before)
    state = load_checkpoint(list_checkpoints(run)[-1])
    after = design_params_from_state(state["policy"], design_stages)
    assert after.keys() == before.keys()
    for k in before:
        assert torch.equal(before[k], after[k]), f"design parameter {k} changed"
    control = [k for k in state["policy"] if ".control." in f".{k}." and k.startswith("actors.")]
    assert any(not torch.equal(state["policy"][k], fresh.policy.state_dict()[k]) for k in control)
    entries = state["buffer"]["entries"]
    assert [e["design"] for e in entries] == [design_json]  # the buffer holds that design only
    assert entries[0]["count"] > 1
    best = json.loads((run / "designs" / "best_1.json").read_text())
    assert best["design"] == design_json and not (run / "designs" / "best_2.json").exists()
    assert json.loads((run / "designs" / "eval_design.json").read_text())["design"] == design_json
    summary = json.loads((run / "summary.json").read_text())
    assert summary["control_only"] is True and summary["eval_return"] == summary["top1_return"]
    r = rows(run)
    assert all(float(x["frac_scratch"]) == 0.0 and x["p"] == "" for x in r)
    assert all(float(x["unique_designs"]) == 1.0 and float(x["buffer_size"]) == 1.0 for x in r)
    assert all(int(x["reeval_steps"]) == 0 for x in r)
    assert "arm0_count" not in r[0]
    assert "control only, on the fixed design" in (run / "train.log").read_text()
    return cfg


def design_params_from_state(state, stages):
    return {k: v for k, v in state.items() if any(f".{s}." in f".{k}." for s in stages)}


def test_tetris_control_only_on_a_design_file(tmp_path):
    design = tmp_path / "ooot.json"
    design.write_text(json.dumps({"rank": 1, "design": OOOT}))  # the form a run writes in designs/
    run = tmp_path / "run"
    assert main(["train", "--task", "tetris", "--design", str(design), "--out", str(run), *TETRIS]) == 0
    cfg = check_control_only(run, OOOT, ["design"])
    # no design steps: every collected step is a control step, every trajectory that design
    t = training.start(cfg, tmp_path / "probe")
    b = t.sample()
    assert b.stages == ("control",) and len(b.stage_actions["control"]) == b.env_steps == len(b.rewards)
    assert {tr.key for tr in b.trajectories} == {t.task.design_key(t.task.design_from_json(OOOT))}
    assert sum(tr.length for tr in b.trajectories) == b.env_steps
    t.close()
    # an interrupted run resumed from its checkpoint ends as the uninterrupted one
    part = tmp_path / "part"
    run_until(training.start(cfg, part), 2)
    assert main(["train", "--resume", str(part), "--quiet"]) == 0
    assert rows(part) == rows(run)
    assert json.loads((part / "config.json").read_text())["design"] == OOOT


def test_python_api_takes_a_design(tmp_path):
    from edison.config import resolve
    from edison.core.task import make_task
    from edison.training import train

    task = make_task("tetris", height=8)
    cfg = resolve(task.train_defaults, {"task": "tetris", "task_args": {"height": 8}, "steps": 1000,
                                        "batch_size": 500, "minibatch": 250, "epochs": 1, "hidden": [32, 32],
                                        "eval_episodes": 2, "num_envs": 8})
    d = task.design_from_json(OOOT)
    s = train(cfg, tmp_path / "r", task=task, design=d)
    assert s["control_only"] and s["best_design"] == task.describe_design(d)
    assert json.loads((tmp_path / "r" / "config.json").read_text())["design"] == OOOT


@pytest.mark.parametrize("text,needle", [("{", "not valid JSON"), (json.dumps({"blocks": []}), "4 blocks"),
                                         (json.dumps({"spec": "x"}), '"blocks"')])
def test_bad_design_files_are_one_line_errors(tmp_path, capsys, text, needle):
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    out = tmp_path / "run"
    assert main(["train", "--task", "tetris", "--design", str(bad), "--out", str(out), *TETRIS]) == 2
    msg = capsys.readouterr().err
    assert msg.startswith("edison: error: design file") and needle in msg and msg.count("\n") == 1, msg
    assert not out.exists()
    assert main(["train", "--task", "tetris", "--design", str(tmp_path / "none.json"), "--out", str(out),
                 *TETRIS]) == 2
    assert "cannot read design file" in capsys.readouterr().err and not out.exists()


def test_resume_refuses_a_new_design(tmp_path, capsys):
    assert main(["train", "--resume", str(tmp_path), "--design", "x.json"]) == 2
    msg = capsys.readouterr().err
    assert "drop --design" in msg and "config.json" in msg


def test_locomotion2d_control_only(tmp_path):
    first = tmp_path / "codesign"  # a robot design as a run writes it
    assert main(["train", "--task", "locomotion2d", "--out", str(first), *ROBOT[:1], "600", *ROBOT[2:]]) == 0
    best = json.loads((first / "designs" / "best_1.json").read_text())["design"]
    run = tmp_path / "run"
    assert main(["train", "--task", "locomotion2d", "--design", str(first / "designs" / "best_1.json"),
                 "--out", str(run), *ROBOT]) == 0
    cfg = check_control_only(run, best, ["skeleton", "attribute"])
    assert json.loads((run / "summary.json").read_text())["env_steps"] >= 3000
    part = tmp_path / "part"
    run_until(training.start(cfg, part), 2)
    assert main(["train", "--resume", str(part), "--quiet"]) == 0
    assert rows(part) == rows(run)
