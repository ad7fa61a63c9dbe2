"""Training runs from configs: :func:`start` a run, :func:`resume` one from its folder, or :func:`train`.

The core's :class:`~edison.core.trainer.Trainer` runs with the parts it is given; here they are
made from a :class:`~edison.config.Config` and the choices of the command line: the task (built
from the config's name and arguments unless given), the sampler of the backend (``local``,
``inline`` or ``ray``), the run logger (with or without progress bar), the curves drawn when the
run ends (``curves.png``) and the learner's device.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from edison.config import Config, ConfigError, resolve_auto
from edison.core.runfolder import claim
from edison.core.runlog import RunLogger
from edison.core.task import DesignError, DesignTask, check_portable, read_design_file
from edison.core.trainer import Trainer
from edison.core.workers import SamplerFactory, inline_sampler, local_sampler
from edison.runs import build_task, newest_checkpoint, read_checkpoint, read_config

__all__ = ["BACKENDS", "read_config", "resume", "start", "train"]

BACKENDS = ("local", "inline", "ray")


def cuda_missing() -> str | None:
    """Why torch finds no CUDA GPU here ("torch finds none on this machine (...)"), or None."""
    if torch.cuda.is_available():
        return None
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    shown = "" if visible is None else f", CUDA_VISIBLE_DEVICES={visible!r}"
    return (f"torch finds none on this machine (torch {torch.__version__}, CUDA build "
            f"{torch.version.cuda or 'none'}{shown})")


def check_learner_device(cfg: Config) -> torch.device:
    """The device of the PPO update; :class:`ConfigError` (one line) where it is not available."""
    if cfg.learner_device == "cuda" and (why := cuda_missing()):
        raise ConfigError(f"learner_device 'cuda' needs a CUDA GPU, and {why}; use --set learner_device=cpu")
    return torch.device(cfg.learner_device)


def in_process(backend: str, workers: int) -> bool:
    """Whether a backend runs every worker in this process (so it can use the run's task object)."""
    return backend == "inline" or (backend == "local" and workers == 1)


def sampler_factory(backend: str, ray_address: str | None = None) -> SamplerFactory:
    """``local``: one worker in this process, more in worker processes; ``inline``: every worker
    in this process, one after another (the same shards, for debugging); ``ray``: the workers as
    Ray actors (``ray_address`` of a running cluster, or a local one started for the run)."""
    if backend == "ray":
        from edison.distributed import ray_sampler

        return ray_sampler(ray_address)
    if backend == "inline":
        return inline_sampler
    if backend == "local":
        return local_sampler
    raise ConfigError(f"unknown backend {backend!r}; choose one of: {', '.join(BACKENDS)}")


def plot_curves(run_dir: Path) -> None:
    """The finished run's ``curves.png`` (none where the plotting libraries are missing)."""
    try:
        from edison.report import plot_run

        plot_run(run_dir)
    except ImportError:
        pass


def start(config: Config, run_dir: str | Path, task: DesignTask | None = None, progress: bool = False,
          backend: str = "local", ray_address: str | None = None, design: Any = None,
          separate_learner: bool | None = None) -> Trainer:
    """The trainer of a new run of ``config`` in ``run_dir`` (nothing is written before ``run()``).

    ``design``: train only the controller, on this design (the task's design object, or a design
    file as written in a run's ``designs/``); it is stored in the config. ``separate_learner``: a
    learner copy of the policy even on the CPU (see :class:`~edison.core.trainer.Learner`). A
    setting that cannot be used here raises :class:`ConfigError`."""
    samplers = sampler_factory(backend, ray_address)
    if task is None:
        task = build_task(config)
    if design is not None:
        if isinstance(design, (str, Path)):
            design = read_design_file(task, design)
        # through JSON text, so the config in the checkpoint equals the one read from config.json
        config = config.model_copy(update={"design": json.loads(json.dumps(task.design_to_json(design)))})
    cfg = resolve_auto(Config.build(config.to_json()))  # "auto" sizes become this machine's numbers
    device = check_learner_device(cfg)
    try:
        trainer = Trainer(cfg, run_dir, task, samplers=samplers, logger=RunLogger(run_dir, progress),
                          reporter=plot_curves, device=device, separate_learner=separate_learner)
    except DesignError as e:  # the config's fixed design, which the trainer's scheduler reads first
        raise ConfigError(f"config design: {e}") from None
    if not in_process(backend, cfg.workers):
        # Worker processes build the task afresh from its name and arguments: the same task, or an error.
        try:
            check_portable(cfg.task, cfg.task_args, task)
        except ValueError as e:
            raise ConfigError(str(e)) from None
    return trainer


def resume(run_dir: str | Path, checkpoint: str | Path | None = None, progress: bool = False,
           task: DesignTask | None = None, backend: str = "local", ray_address: str | None = None,
           steps: int | None = None, learner_device: str | None = None,
           separate_learner: bool | None = None) -> Trainer:
    """The trainer of the run in ``run_dir``, at its newest (or the given) checkpoint. ``steps``
    sets a new total of env steps (the run then trains on to it; ``run()`` writes it into
    ``config.json``); fewer than the checkpoint has done raise :class:`ConfigError`.

    ``steps`` is the one setting a checkpoint may differ in from ``config.json``: a run
    extended from an older checkpoint trains on to the total of ``config.json``.
    ``learner_device`` moves the PPO update (checkpoints hold CPU tensors, so a run started
    with its learner on a GPU continues on the CPU, and the other way round); the run's
    ``config.json`` then says the new device."""
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    if steps is not None:
        cfg.steps = steps
    if checkpoint is None:
        checkpoint = newest_checkpoint(run_dir)
    state = read_checkpoint(checkpoint, cfg, run_dir / "config.json")
    done = state.get("env_steps")
    if steps is not None and isinstance(done, int) and steps < done:
        raise ConfigError(f"--steps {steps} is fewer than the {done} env steps the run has already done "
                          f"(iteration {state.get('iteration')}); give --steps {done} or more")
    if learner_device is not None:
        cfg = Config.build({**cfg.to_json(), "learner_device": learner_device}, "--set")
    trainer = start(cfg, run_dir, task=task, progress=progress, backend=backend, ray_address=ray_address,
                    separate_learner=separate_learner)
    trainer.restore(state, checkpoint)
    return trainer


def train(config: Config, run_dir: str | Path, task: DesignTask | None = None, progress: bool = False,
          backend: str = "local", ray_address: str | None = None, design: Any = None,
          overwrite: bool = False) -> dict:
    """Train one run into ``run_dir`` and return its summary (the Python entry point).

    ``design`` (a design, or a design file): train only the controller, on that design.
    ``run_dir`` must be new or empty, as ``edison train --out`` wants it: a folder that holds
    another run raises :class:`~edison.core.runfolder.FolderError` (continue that run with
    :func:`resume`); ``overwrite=True`` replaces a run folder edison made."""
    trainer = start(config, run_dir, task=task, progress=progress, backend=backend, ray_address=ray_address,
                    design=design)
    with claim(Path(run_dir), overwrite, "run"):
        return trainer.run()
