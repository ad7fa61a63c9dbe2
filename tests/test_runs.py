"""A trained run read back without its training (load_run, which eval and show use): the newest
checkpoint's policy, buffer and ranking, read while another process holds the folder's lock."""

import json
import subprocess
import sys

import pytest
import torch

from edison import training
from edison.cli import main
from edison.core.checkpoint import list_checkpoints, load_checkpoint
from edison.core.runfolder import FolderBusy
from edison.runs import load_run

TINY = ["--steps", "1500", "--set", "batch_size=500", "--set", "minibatch=250", "--set", "epochs=2",
        "--set", "hidden=[32,32]", "--set", "eval_episodes=2", "--set", "top_k=2", "--set", "num_envs=8",
        "--set", "checkpoint_every=1", "--task-arg", "height=8", "--quiet"]
HOLD = ("import sys\nfrom edison.core.runfolder import lock_folder\nlock_folder(sys.argv[1])\n"
        "print('held', flush=True)\nsys.stdin.read()\n")


def test_a_run_loads_and_evaluates_while_another_process_writes_its_folder(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--task", "tetris", "--seed", "2", "--out", str(run), *TINY]) == 0
    summary = json.loads((run / "summary.json").read_text())
    capsys.readouterr()
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(run)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderBusy):  # the lock is really held: training cannot write the folder
            training.resume(run).run()
        loaded = load_run(run)
        state = load_checkpoint(list_checkpoints(run)[-1])
        assert (loaded.iteration, loaded.env_steps) == (state["iteration"], state["env_steps"])
        weights = loaded.policy.state_dict()
        assert weights.keys() == state["policy"].keys()
        assert all(torch.equal(weights[k], state["policy"][k]) for k in weights)
        task = loaded.task
        assert [task.design_to_json(e.design) for e in loaded.buffer.entries] == \
            [e["design"] for e in state["buffer"]["entries"]]
        best = json.loads((run / "designs" / "best_1.json").read_text())
        assert task.design_to_json(loaded.ranked[0].design) == best["design"]
        assert loaded.ranked[0].eval_return == best["eval_return"]
        # eval at the last checkpoint repeats the run's own last evaluation
        assert main(["eval", str(run)]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["iteration"] == loaded.iteration and out["episodes"] == 2
        assert (out["eval_return"], out["top1_return"]) == (summary["eval_return"], summary["top1_return"])
    finally:
        holder.stdin.close()
        holder.wait()
