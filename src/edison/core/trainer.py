"""The training loop: the paper's Algorithm 3, top to bottom.

    for each iteration:
        collect whole trajectories until the batch is full; per trajectory
            the meta-controller picks an arm: design from scratch (d_null) or from a buffered design,
            the design policy runs the design steps, the control policy the control episode,
            (d_T, G) goes into the design buffer, (arm, G) into the bandits
        GAE through design and control steps; PPO updates both policies and the critics
        every reeval_every iterations: re-evaluate the reeval_top best buffered designs
            deterministically (their scores rank the best designs, their values are replaced)
        evaluate deterministically (from scratch, and the top-k buffered designs)
        log metrics; checkpoint everything needed to continue exactly

A run lives in a folder: ``config.json``, ``metrics.csv``, ``tb/`` (TensorBoard), ``checkpoints/``,
``designs/`` (best designs, JSON + PNG), ``summary.json``, ``curves.png``, ``train.log``, and
``.edison-run`` (the marker of a folder this trainer created) and ``.lock`` (held while it
writes: see :mod:`edison.core.runfolder`).

Control-only training (``cfg.design`` set): every trajectory is the control episode of that one
design; no design steps, no design-policy update, no bandits.

The trainer is given its parts; :mod:`edison.training` builds it from a config (and continues a
run from its folder).
"""

from __future__ import annotations

import copy
import dataclasses
import io
import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from edison.core.checkpoint import (
    OutputError,
    atomic_write_bytes,
    atomic_write_json,
    check_policy_state,
    list_checkpoints,
    mismatch,
    remove_stale_temporaries,
    save_checkpoint,
)
from edison.core import interrupt
from edison.core.evaluate import RankedDesign, ranked_from_json, ranked_to_json, run_evaluator
from edison.core.ppo import PPOBatch, PPOSettings, StageBatch, gae, ppo_update
from edison.core.rollout import RolloutBatch, batch_stats
from edison.core.runfolder import FolderLock, is_fresh, lock_folder, write_marker
from edison.core.runlog import RunLogger
from edison.core.task import DesignTask
from edison.core.workers import (Sampler, SamplerFactory, Snapshot, WorkerError, WorkerSettings, local_sampler,
                                 make_scheduler, merge_shards, shard_sizes)

PPO_STATS = ["policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac", "explained_variance", "grad_norm"]
#: Columns whose values depend on the machine's speed; everything else is reproducible by seed.
TIMING_COLUMNS = ["wall_s", "env_steps_per_s", "sample_s", "update_s", "eval_s"]


def _rng_state(rng: np.random.Generator) -> dict:
    return rng.bit_generator.state


def _set_rng_state(rng: np.random.Generator, state: dict) -> None:
    rng.bit_generator.state = state


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=False, allow_nan=True) + "\n").encode("utf-8")


def build_optimizer(cfg: Any, policy: Any) -> torch.optim.Adam:
    """One Adam over two parameter groups, the actors (``lr``) and the critics (``critic_lr``)."""
    return torch.optim.Adam(
        [
            {"params": policy.actor_parameters(), "lr": cfg.lr},
            {"params": policy.critic_parameters(), "lr": cfg.critic_lr},
        ],
        eps=cfg.adam_eps,
        fused=True,  # one kernel over all parameters instead of a loop over the tensors
    )


def to_cpu(obj: Any) -> Any:
    """``obj`` (nested dicts, lists, tuples of tensors and plain values) with every tensor on the CPU."""
    if isinstance(obj, torch.Tensor):
        return obj.cpu()
    if isinstance(obj, dict):
        return {k: to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_cpu(v) for v in obj)
    return obj


class Learner:
    """Where the PPO update runs: the policy it updates and the optimiser (Adam) with its state.

    Not ``separate`` (the default on the CPU), the learner's policy *is* the sampling policy.
    ``separate``, it is a copy on ``device``: before each update the sampling policy's buffers
    (the normalisation statistics, which change only there) are copied in, after it the
    parameters are copied back, so that the CPU policy samples with the updated weights. The
    copy does the same arithmetic on the CPU, so a separate learner on ``cpu`` gives the same run
    as the default (tests use it to check the device path without a GPU).
    """

    def __init__(self, cfg: Any, policy: torch.nn.Module, device: torch.device | str = "cpu",
                 separate: bool | None = None):
        self.device = torch.device(device)
        self.separate = self.device.type != "cpu" if separate is None else bool(separate)
        self.sampling_policy = policy
        self.policy = copy.deepcopy(policy).to(self.device) if self.separate else policy
        self.optimizer = build_optimizer(cfg, self.policy)

    def before_update(self) -> None:
        if self.separate:
            with torch.no_grad():
                for mine, theirs in zip(self.policy.buffers(), self.sampling_policy.buffers()):
                    mine.copy_(theirs)

    def after_update(self) -> None:
        if self.separate:
            with torch.no_grad():
                for theirs, mine in zip(self.sampling_policy.parameters(), self.policy.parameters()):
                    theirs.copy_(mine)

    def tensor(self, x: Any) -> torch.Tensor:
        return torch.as_tensor(x).to(self.device)

    def optimizer_state(self) -> dict[str, Any]:
        """The optimiser's state with CPU tensors (checkpoints load on any device)."""
        return to_cpu(self.optimizer.state_dict())

    def load(self, policy_state: dict[str, Any], optimizer_state: dict[str, Any]) -> None:
        """Load a checkpoint's policy (into the sampling policy, and the copy) and optimiser state."""
        self.sampling_policy.load_state_dict(policy_state)
        if self.separate:
            self.policy.load_state_dict(self.sampling_policy.state_dict())
        self.optimizer.load_state_dict(optimizer_state)  # moved to the parameters' device by torch


def ppo_settings(cfg: Any) -> PPOSettings:
    return PPOSettings(cfg.epochs, cfg.minibatch, cfg.clip, cfg.vf_coef, cfg.ent_coef, cfg.max_grad_norm,
                       cfg.target_kl, clip_critic_grad=cfg.clip_critic_grad, by_stage=cfg.minibatch_by_stage,
                       drop_partial=cfg.drop_partial_minibatch, shards=cfg.torch_threads)


class Trainer:
    """One training run: ``trainer.run()`` trains to ``cfg.steps`` env steps and writes the run folder.

    ``cfg``: the run's settings, every ``"auto"`` resolved (an :class:`edison.config.Config`: the
    trainer reads its fields by name, and saves ``cfg.to_json()`` as ``config.json`` and in every
    checkpoint); a ``cfg.design`` the task cannot read raises :class:`~edison.core.task.DesignError`.
    ``samplers`` builds the rollout sampler when the first batch is collected (the backend: see
    :data:`~edison.core.workers.SamplerFactory`); ``logger`` takes the metrics and messages
    (default: a :class:`~edison.core.runlog.RunLogger` of ``run_dir`` without progress bar);
    ``reporter``, if given, is called with the run folder when the run has finished (the curves);
    ``device`` is where the PPO update runs and ``separate_learner`` gives it a copy of the policy
    even on the CPU (see :class:`Learner`).
    """

    def __init__(self, cfg: Any, run_dir: str | Path, task: DesignTask, samplers: SamplerFactory = local_sampler,
                 logger: RunLogger | None = None, reporter: Callable[[Path], None] | None = None,
                 device: torch.device | str = "cpu", separate_learner: bool | None = None):
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.task = task
        # the scheduler reads the fixed design (control-only training) from the settings
        self.scheduler = make_scheduler(cfg, task)
        self.fixed_design = self.scheduler.fixed_design
        self.buffer, self.bandits = self.scheduler.buffer, self.scheduler.bandits
        torch.set_num_threads(cfg.torch_threads)
        self.policy = task.make_policy(cfg.hidden, cfg.seed)  # samples and evaluates, on the CPU
        self.learner = Learner(cfg, self.policy, device, separate_learner)
        self.optimizer = self.learner.optimizer
        # Trajectories draw their random streams per (seed, iteration, worker): see core/workers.py.
        self.ppo_rng = np.random.default_rng([cfg.seed, 1])  # minibatch order
        self.samplers = samplers
        self.worker_settings = WorkerSettings.of(cfg)
        self.sampler: Sampler | None = None  # started at the first sample()
        self.evaluator = run_evaluator(task, cfg, self.fixed_design)
        self.settings = ppo_settings(cfg)
        self.iteration = 0
        self.env_steps = 0
        self.reeval_steps = 0  # control steps of buffer re-evaluation (not in env_steps)
        self.times = {"wall_s": 0.0, "sample_s": 0.0, "update_s": 0.0, "eval_s": 0.0}
        self.ranked: list[RankedDesign] = []
        self.eval_design: Any = None
        self.columns = self._columns()
        self.logger = RunLogger(self.run_dir) if logger is None else logger
        self.reporter = reporter

    @property
    def metrics(self) -> list[dict[str, Any]]:
        """Every iteration's row of metrics so far."""
        return self.logger.rows

    @property
    def reevaluates(self) -> bool:
        """Whether the run re-evaluates its buffer (not with a fixed design: the buffer is idle)."""
        return self.cfg.reeval_every > 0 and self.fixed_design is None

    def reevaluate(self) -> int:
        """One round of buffer re-evaluation with the current policy; returns its control steps."""
        cfg = self.cfg
        steps = self.evaluator.reevaluate(self.policy, self.buffer, cfg.reeval_top, cfg.reeval_episodes,
                                          self.iteration, deterministic=cfg.reeval_deterministic)
        self.reeval_steps += steps
        self.logger.info("iteration %d: re-evaluated the %d best buffered designs, %d episodes each%s (%d control "
                         "steps)", self.iteration, min(cfg.reeval_top, len(self.buffer)), cfg.reeval_episodes,
                         "" if cfg.reeval_deterministic else " with mode and with sampled actions", steps)
        return steps

    # -- the loop ------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Train until ``cfg.steps``; returns the summary.

        A write that fails (disk full, folder not writable) stops the run with an
        :class:`OutputError` naming the newest intact checkpoint; nothing written before is
        damaged, since every file is replaced atomically. One Ctrl-C stops it with
        ``KeyboardInterrupt``, even one that Python drops in a finalizer (see
        :mod:`edison.core.interrupt`)."""
        try:
            with interrupt.remembered(), self.locked():
                return self._run()
        except OSError as e:
            raise self._output_error(e) from None
        except WorkerError as e:
            first, _, detail = str(e).partition("\n")
            if detail.strip():  # the worker's traceback: for the log, not the one-line message
                try:
                    with open(self.run_dir / "train.log", "a", encoding="utf-8") as f:
                        f.write(f"{first}\n{detail.rstrip()}\n")
                    first += f" (the worker's traceback is in {self.run_dir / 'train.log'})"
                except OSError:
                    pass
            raise WorkerError(f"{first}; {self._where_to_continue()}") from None

    def locked(self) -> FolderLock:
        """Create the run folder if needed and lock it for writing (``with trainer.locked(): ...``);
        a folder this creates (or finds empty) gets the run marker. Another process writing the
        folder raises :class:`~edison.core.runfolder.FolderBusy`."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        lock = lock_folder(self.run_dir, "run")
        try:
            if is_fresh(self.run_dir):
                write_marker(self.run_dir, "run")
        except BaseException:
            lock.release()
            raise
        return lock

    def _where_to_continue(self) -> str:
        found = list_checkpoints(self.run_dir)
        if found:
            return f"the last checkpoint, {found[-1]}, is intact; continue with `edison train --resume {self.run_dir}`"
        return f"no checkpoint was written yet; start again with `edison train --resume {self.run_dir}`"

    def _output_error(self, e: OSError) -> "OutputError":
        found = list_checkpoints(self.run_dir)
        last = (f"the last good checkpoint, {found[-1]}, is intact: make room (or fix the folder) and continue "
                f"with `edison train --resume {self.run_dir}`") if found else "no checkpoint was written yet"
        what = f"{e.strerror or e}" + (f": {e.filename}" if e.filename else "")
        return OutputError(f"cannot write the run's files ({what}); {last}")

    def _run(self) -> dict[str, Any]:
        self._open_outputs()
        try:
            while self.env_steps < self.cfg.steps:
                self.step()
        finally:
            self.close()
            self.logger.close()
        return self.finish()

    def step(self) -> dict[str, Any]:
        """One iteration: sample a batch, update, re-evaluate the buffer and evaluate when due,
        log the iteration's row of metrics (returned), checkpoint when due."""
        cfg = self.cfg
        interrupt.check()
        self.iteration += 1
        t0 = time.perf_counter()
        batch = self.sample()
        t1 = time.perf_counter()
        ppo = self.update(batch)
        t2 = time.perf_counter()
        self.env_steps += batch.env_steps
        final = self.env_steps >= cfg.steps
        row: dict[str, Any] = {"iteration": self.iteration, "env_steps": self.env_steps}
        row.update(batch_stats(batch))
        row.update({k: ppo.get(k, float("nan")) for k in PPO_STATS})
        row.update(self.bandits.stats() if self._bandit_columns() else {})
        row["p"] = self.scheduler.p
        # Rounds at multiples of reeval_every only (not at the last iteration): a round changes
        # the buffer, so a run extended with --resume --steps stays the run trained in one go.
        if self.reevaluates and self.iteration % cfg.reeval_every == 0:
            self.reevaluate()
        row["reeval_steps"] = self.reeval_steps
        row["buffer_size"] = len(self.buffer)
        row["buffer_effective"] = self.buffer.effective_size()
        row["buffer_best_value"] = float(self.buffer.values().max())
        if self.iteration % cfg.eval_every == 0 or final:
            ev, self.eval_design, self.ranked = self.evaluator.evaluate(self.policy, self.buffer)
            row.update(ev)
        t3 = time.perf_counter()
        self.times["sample_s"] += t1 - t0
        self.times["update_s"] += t2 - t1
        self.times["eval_s"] += t3 - t2
        self.times["wall_s"] += t3 - t0
        row.update({"wall_s": self.times["wall_s"], "sample_s": t1 - t0, "update_s": t2 - t1,
                    "eval_s": t3 - t2, "env_steps_per_s": batch.env_steps / max(t2 - t0, 1e-9)})
        self.logger.record(row, batch.env_steps)
        if self.iteration % cfg.checkpoint_every == 0 or final:
            self.checkpoint()
        return row

    def sample(self) -> RolloutBatch:
        """Collect one batch of whole trajectories on the workers, then record every finished
        trajectory in the buffer and the bandits (worker after worker, in trajectory order), unless
        the sampler's one worker has recorded them there already."""
        cfg = self.cfg
        if self.sampler is None:
            self.sampler = self.samplers(self.worker_settings, cfg.workers, self.task, self.scheduler)
        restarts, records = self.sampler.restarts, self.sampler.records
        snap = Snapshot(self.iteration, self.policy.state_dict(),
                        None if records else self.buffer.state_dict(self.task.design_to_json),
                        None if records else self.bandits.state_dict())
        batch = merge_shards(self.sampler.collect(snap, shard_sizes(cfg.batch_size, cfg.workers)))
        if self.sampler.restarts > restarts:
            self.logger.warning("iteration %d: %d rollout worker(s) replaced; their shards were collected again",
                                self.iteration, self.sampler.restarts - restarts)
        if records:
            return batch
        trajectories = [dataclasses.replace(t, outcome=self.scheduler.record(t.arm, t.design, t.ret))
                        for t in batch.trajectories]
        return batch._replace(trajectories=trajectories)

    def close(self) -> None:
        """Stop the rollout workers (a later sample() starts them again)."""
        if self.sampler is not None:
            self.sampler.close()
            self.sampler = None

    def update(self, batch) -> dict[str, float]:
        """GAE through design and control steps, then PPO on the batch; returns PPO statistics."""
        cfg = self.cfg
        adv, returns = gae(batch.rewards, batch.values, batch.next_values, batch.terminated, batch.ends,
                           cfg.gamma, cfg.lam)
        lr = self.learner
        stages = {
            s: StageBatch({k: lr.tensor(v) for k, v in batch.stage_obs[s].items()}, lr.tensor(batch.stage_actions[s]))
            for s in batch.stages  # in the order batch.stage_of indexes
        }
        samples = PPOBatch(stages=stages, stage_of=batch.stage_of, index_in_stage=batch.index_in_stage,
                           old_logp=batch.logp, advantages=adv, returns=returns, values=batch.values)
        lr.before_update()
        ppo = ppo_update(lr.policy, lr.optimizer, samples, self.settings, self.ppo_rng)
        lr.after_update()
        if hasattr(self.policy, "update_normalizers"):  # running observation statistics
            for s in batch.stages:
                self.policy.update_normalizers(s, batch.stage_obs[s])
        return ppo

    # -- outputs -------------------------------------------------------------------------------
    def _columns(self) -> list[str]:
        evals = ["eval_return"] + [f"eval_{s}" for s in self.task.eval_suites() if s != "eval"]
        bandit = ["arm0_count", "arm1_count", "arm0_value", "arm1_value"] if self._bandit_columns() else []
        return (["iteration", "env_steps", "reeval_steps", "wall_s", "env_steps_per_s", "train_return",
                 "train_return_max"]
                + evals + ["top1_return", "topk_mean", "p", "frac_scratch", "buffer_size", "buffer_effective",
                           "buffer_best_value", "trajectories", "unique_designs", "distinct_share", "failed_designs",
                           "unstable_episodes"] + PPO_STATS + bandit + ["sample_s", "update_s", "eval_s"])

    def _bandit_columns(self) -> bool:
        return self.cfg.method == "edison" and self.fixed_design is None

    def write_config(self) -> None:
        atomic_write_json(self.run_dir / "config.json", self.cfg.to_json())

    def _open_outputs(self) -> None:
        cfg = self.cfg
        self.run_dir.mkdir(parents=True, exist_ok=True)
        stale = remove_stale_temporaries(self.run_dir)  # left by a writer killed mid-write
        self.write_config()
        self.logger.open(self.columns, self.env_steps, cfg.steps, f"{cfg.task}/{cfg.label}/s{cfg.seed}")
        self.logger.info("start at iteration %d (%d env steps): %s", self.iteration, self.env_steps,
                         json.dumps(cfg.to_json()))
        if self.fixed_design is not None:
            self.logger.info("control only, on the fixed design %s: no design steps, no design-policy update, "
                             "bandits unused, the buffer holds only this design",
                             self.task.describe_design(self.fixed_design))
        for p in stale:
            self.logger.info("removed %s, a file whose writer was killed mid-write", p.relative_to(self.run_dir))


    def write_designs(self) -> None:
        """Best designs (re-evaluated top-k, best first) as JSON and PNG, plus the eval design.

        Every file is made in memory first (a failing render changes nothing), then each is
        replaced atomically, and only then are the files of ranks beyond the new set removed: a
        crash at any point leaves every file complete."""
        import matplotlib.image

        files: dict[str, bytes] = {}
        for rank, r in enumerate(self.ranked, start=1):
            files[f"best_{rank}.json"] = _json_bytes({
                "rank": rank, "eval_return": r.eval_return, "buffer_value": r.buffer_value, "reeval_score": r.score,
                "description": self.task.describe_design(r.design), "design": self.task.design_to_json(r.design),
            })
            png = io.BytesIO()
            matplotlib.image.imsave(png, self.task.render_design(r.design), format="png")
            files[f"best_{rank}.png"] = png.getvalue()
        if self.eval_design is not None:
            files["eval_design.json"] = _json_bytes({
                "description": self.task.describe_design(self.eval_design),
                "design": self.task.design_to_json(self.eval_design),
            })
        d = self.run_dir / "designs"
        d.mkdir(parents=True, exist_ok=True)
        for name, data in files.items():
            atomic_write_bytes(d / name, data)
        for old in d.glob("best_*"):
            if old.name not in files and old.is_file():
                old.unlink()

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "config": self.cfg.to_json(),
            "env_steps": self.env_steps,
            "reeval_steps": self.reeval_steps,
            "times": dict(self.times),
            "policy": self.policy.state_dict(),
            "optimizer": self.learner.optimizer_state(),
            "buffer": self.buffer.state_dict(self.task.design_to_json),
            "bandits": self.bandits.state_dict(),
            "ppo_rng": _rng_state(self.ppo_rng),
            "metrics": self.metrics,
            "ranked": ranked_to_json(self.task, self.ranked),
            "eval_design": None if self.eval_design is None else self.task.design_to_json(self.eval_design),
        }


    def load_state_dict(self, state: dict[str, Any]) -> None:
        t = self.task
        self.iteration = int(state["iteration"])
        self.env_steps = int(state["env_steps"])
        self.reeval_steps = int(state.get("reeval_steps", 0))
        self.times = dict(state["times"])
        self.learner.load(state["policy"], state["optimizer"])
        self.buffer.load_state_dict(state["buffer"], t.design_from_json)
        self.bandits.load_state_dict(state["bandits"])
        _set_rng_state(self.ppo_rng, state["ppo_rng"])
        self.logger.rows = list(state["metrics"])
        self.ranked = ranked_from_json(t, state["ranked"])
        self.eval_design = None if state["eval_design"] is None else t.design_from_json(state["eval_design"])

    def restore(self, state: dict[str, Any], checkpoint: Any) -> None:
        """Continue from the state read from ``checkpoint``; :class:`CheckpointError` where it is the
        state of another network or does not fit this run."""
        check_policy_state(self.policy.state_dict(), state.get("policy"), checkpoint)
        try:
            self.load_state_dict(state)
        except (KeyError, ValueError, RuntimeError, TypeError) as e:
            raise mismatch(checkpoint, e) from None

    def checkpoint(self) -> Path:
        path = save_checkpoint(self.run_dir, self.iteration, self.state_dict(), self.cfg.keep_checkpoints)
        self.write_designs()
        self.logger.info("checkpoint %s", path.name)
        return path

    # -- the end -------------------------------------------------------------------------------
    def finish(self) -> dict[str, Any]:
        """Write ``summary.json``, the best designs and (with a reporter) the curves; returns the summary."""
        last_eval = next((r for r in reversed(self.metrics) if "eval_return" in r), {})
        train_time = self.times["sample_s"] + self.times["update_s"]
        summary = {
            "task": self.cfg.task,
            "method": self.cfg.label,
            "seed": self.cfg.seed,
            "iterations": self.iteration,
            "env_steps": self.env_steps,
            "reeval_steps": self.reeval_steps,
            "control_only": self.fixed_design is not None,
            "wall_s": self.times["wall_s"],
            "env_steps_per_s": self.env_steps / max(train_time, 1e-9),
            "sample_share": self.times["sample_s"] / max(train_time, 1e-9),
            "eval_return": last_eval.get("eval_return", float("nan")),
            "top1_return": last_eval.get("top1_return", float("nan")),
            "best_design": self.task.describe_design(self.ranked[0].design) if self.ranked else None,
            "eval_design": self.task.describe_design(self.eval_design) if self.eval_design is not None else None,
        }
        for k, v in last_eval.items():
            if k.startswith("eval_") and k not in summary and k != "eval_s":
                summary[k] = v
        atomic_write_json(self.run_dir / "summary.json", summary)
        self.write_designs()
        if self.reporter is not None:
            self.reporter(self.run_dir)
        return summary
