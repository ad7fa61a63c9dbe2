"""A run folder read back: its config, its checkpoints, and the trained run without its training.

:func:`load_run` gives what the commands that use a trained run need (``edison eval``,
``edison show``): the task, the policy with a checkpoint's weights, the design buffer, the ranked
best designs and an evaluator with the run's settings. It only reads the folder: it takes no
lock (a run may go on training meanwhile) and starts no rollout workers.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from edison.config import WHERE_IT_RUNS, Config, ConfigError, resolve_auto
from edison.core.buffer import DesignBuffer
from edison.core.checkpoint import CheckpointError, check_policy_state, list_checkpoints, load_checkpoint, mismatch
from edison.core.evaluate import Evaluator, RankedDesign, ranked_from_json, run_evaluator
from edison.core.jsonfile import read_json
from edison.core.meta import DesignScheduler
from edison.core.task import DesignError, DesignTask, make_task
from edison.core.workers import make_scheduler


def read_config(run_dir: str | Path) -> Config:
    """The config a run folder was started with."""
    cfg_path = Path(run_dir) / "config.json"
    if not cfg_path.is_file():
        raise ConfigError(f"{run_dir} has no config.json: it is not an edison run folder")
    data = read_json(cfg_path, "run config", ConfigError)
    try:
        return Config.from_json(data)
    except ConfigError as e:
        raise ConfigError(f"run config {cfg_path}: {e}") from None


def newest_checkpoint(run_dir: str | Path) -> Path:
    found = list_checkpoints(Path(run_dir))
    if not found:
        raise CheckpointError(f"{run_dir} has no checkpoint to resume from; start it again with --overwrite")
    return found[-1]


def read_checkpoint(checkpoint: str | Path, cfg: Config, cfg_path: Path) -> dict[str, Any]:
    """The state in ``checkpoint``, which must have been written by the run of ``cfg`` (read from
    ``cfg_path``); a checkpoint may differ from it in ``steps`` and where the run computed."""
    state = load_checkpoint(Path(checkpoint))
    try:  # compared with defaults filled in, so runs from before a setting existed still load
        written = Config.from_json(state.get("config")).to_json()
        written["steps"] = cfg.steps
    except (ConfigError, TypeError):
        written = None
    if written is not None:  # where it computed is no part of a run's identity
        written = {k: v for k, v in written.items() if k not in WHERE_IT_RUNS}
    mine = {k: v for k, v in cfg.to_json().items() if k not in WHERE_IT_RUNS}
    if written != mine:
        raise CheckpointError(f"{checkpoint} was written by a different config than {cfg_path}: "
                              f"{_config_difference(written, mine)}")
    return state


def _config_difference(written: dict[str, Any] | None, on_disk: dict[str, Any]) -> str:
    if written is None:
        return "the checkpoint's config is not a valid config"
    keys = [k for k in on_disk if written.get(k) != on_disk[k]]
    return "; ".join(f"{k} is {json.dumps(written.get(k))} in the checkpoint, {json.dumps(on_disk[k])} in config.json"
                     for k in keys)


def build_task(cfg: Config) -> DesignTask:
    """The config's task, built by name and arguments; :class:`ConfigError` where it cannot be."""
    try:
        return make_task(cfg.task, **cfg.task_args)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def run_scheduler(cfg: Config, task: DesignTask) -> DesignScheduler:
    """The run's design scheduler in its initial state; :class:`ConfigError` for a fixed design
    (``cfg.design``) the task cannot read."""
    try:
        return make_scheduler(cfg, task)
    except DesignError as e:
        raise ConfigError(f"config design: {e}") from None


@dataclass
class LoadedRun:
    """A trained run as a checkpoint left it (see :func:`load_run`)."""

    run_dir: Path
    config: Config
    checkpoint: Path
    task: DesignTask
    policy: Any  # with the checkpoint's weights and normalisation statistics
    buffer: DesignBuffer
    ranked: list[RankedDesign]  # the best designs of the checkpoint's last evaluation, best first
    eval_design: Any  # the design of that evaluation's from-scratch episodes
    fixed_design: Any  # control-only training: the run's one design
    iteration: int
    env_steps: int
    evaluator: Evaluator  # with the run's own settings

    def make_evaluator(self, episodes: int | None = None, top_k: int | None = None) -> Evaluator:
        """An evaluator with the run's settings, but ``episodes`` per design or ``top_k`` designs."""
        return run_evaluator(self.task, self.config, self.fixed_design, episodes=episodes, top_k=top_k)


def load_run(run_dir: str | Path, checkpoint: str | Path | None = None, task: DesignTask | None = None) -> LoadedRun:
    """The run in ``run_dir`` at its newest checkpoint (or ``checkpoint``); ``task``: the task
    object, for a run of a task that is not found by name.

    Raises :class:`ConfigError` for a folder without a usable ``config.json`` and
    :class:`CheckpointError` for a missing, unreadable or foreign checkpoint. Torch computes with
    the run's ``torch_threads``, as in training, so evaluations repeat the run's own numbers."""
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    checkpoint = newest_checkpoint(run_dir) if checkpoint is None else Path(checkpoint)
    state = read_checkpoint(checkpoint, cfg, run_dir / "config.json")
    cfg = resolve_auto(cfg)
    if task is None:
        task = build_task(cfg)
    scheduler = run_scheduler(cfg, task)
    torch.set_num_threads(cfg.torch_threads)
    policy = task.make_policy(cfg.hidden, cfg.seed)
    check_policy_state(policy.state_dict(), state.get("policy"), checkpoint)
    try:
        policy.load_state_dict(state["policy"])
        scheduler.buffer.load_state_dict(state["buffer"], task.design_from_json)
        ranked = ranked_from_json(task, state["ranked"])
        eval_design = None if state["eval_design"] is None else task.design_from_json(state["eval_design"])
        iteration, env_steps = int(state["iteration"]), int(state["env_steps"])
    except (KeyError, ValueError, RuntimeError, TypeError) as e:
        raise mismatch(checkpoint, e) from None
    fixed = scheduler.fixed_design
    return LoadedRun(run_dir, cfg, checkpoint, task, policy, scheduler.buffer, ranked, eval_design, fixed,
                     iteration, env_steps, run_evaluator(task, cfg, fixed))
