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

Control-only training (``config.design`` set, or ``design=`` here): every trajectory is the
control episode of that one design; no design steps, no design-policy update, no bandits.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import json
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from edison.config import WHERE_IT_RUNS, Config, ConfigError, resolve_auto
from edison.core.checkpoint import (
    CheckpointError,
    OutputError,
    remove_stale_temporaries,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from edison.core.jsonfile import read_json
from edison.core.evaluate import Evaluator, RankedDesign
from edison.core.runfolder import FolderLock, is_fresh, lock_folder, write_marker
from edison.core.ppo import PPOSettings, StageBatch, gae, ppo_update
from edison.core.rollout import RolloutBatch, batch_stats
from edison.core.task import DesignError, DesignTask, check_portable, make_task, read_design_file
from edison.core.workers import (BACKENDS, Sampler, Snapshot, WorkerError, make_sampler, make_scheduler, merge_shards,
                                  shard_sizes, workers_in_process)

PPO_STATS = ["policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac", "explained_variance", "grad_norm"]
#: Columns whose values depend on the machine's speed; everything else is reproducible by seed.
TIMING_COLUMNS = ["wall_s", "env_steps_per_s", "sample_s", "update_s", "eval_s"]


def _rng_state(rng: np.random.Generator) -> dict:
    return rng.bit_generator.state


def _set_rng_state(rng: np.random.Generator, state: dict) -> None:
    rng.bit_generator.state = state


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=False, allow_nan=True) + "\n").encode("utf-8")


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def build_optimizer(cfg: Config, policy: Any) -> torch.optim.Adam:
    """One Adam over two parameter groups, the actors (``lr``) and the critics (``critic_lr``)."""
    return torch.optim.Adam(
        [
            {"params": policy.actor_parameters(), "lr": cfg.lr},
            {"params": policy.critic_parameters(), "lr": cfg.critic_lr},
        ],
        eps=cfg.adam_eps,
        fused=True,  # one kernel over all parameters: 5x faster than the per-tensor loop on CPU
    )


def format_duration(seconds: float) -> str:
    """``42s``, ``7m05s``, ``3h12m``, ``2d04h``."""
    s = int(round(max(seconds, 0.0)))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    if s < 86400:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 86400}d{s % 86400 // 3600:02d}h"


def to_cpu(obj: Any) -> Any:
    """``obj`` (nested dicts, lists, tuples of tensors and plain values) with every tensor on the CPU."""
    if isinstance(obj, torch.Tensor):
        return obj.cpu()
    if isinstance(obj, dict):
        return {k: to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_cpu(v) for v in obj)
    return obj


def learner_device(cfg: Config) -> torch.device:
    """The device of the PPO update; :class:`ConfigError` (one line) where it is not available."""
    if cfg.learner_device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("learner_device 'cuda' needs a CUDA GPU, and torch finds none on this machine "
                          f"(torch {torch.__version__}, CUDA build {torch.version.cuda or 'none'}); "
                          "use --set learner_device=cpu")
    return torch.device(cfg.learner_device)


class Learner:
    """Where the PPO update runs: the policy it updates and the optimiser (Adam) with its state.

    Not ``separate`` (the default on the CPU), the learner's policy *is* the sampling policy.
    ``separate``, it is a copy on ``device``: before each update the sampling policy's buffers
    (the normalisation statistics, which change only there) are copied in, after it the
    parameters are copied back, so that the CPU policy samples with the updated weights. The
    copy does the same arithmetic on the CPU, so a separate learner on ``cpu`` gives the same run
    as the default (tests use it to check the device path without a GPU).
    """

    def __init__(self, cfg: Config, policy: torch.nn.Module, device: torch.device | str = "cpu",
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


def ppo_settings(cfg: Config) -> PPOSettings:
    return PPOSettings(cfg.epochs, cfg.minibatch, cfg.clip, cfg.vf_coef, cfg.ent_coef, cfg.max_grad_norm,
                       cfg.target_kl, clip_critic_grad=cfg.clip_critic_grad, by_stage=cfg.minibatch_by_stage,
                       drop_partial=cfg.drop_partial_minibatch)


class Trainer:
    """One training run. ``Trainer(config, run_dir).run()`` trains and writes the run folder."""

    def __init__(self, config: Config, run_dir: str | Path, task: DesignTask | None = None, progress: bool = False,
                 backend: str = "local", ray_address: str | None = None, design: Any = None,
                 separate_learner: bool | None = None):
        """``design``: train only the controller, on this design (the task's design object, or a
        design file as written in a run's ``designs/``); it is stored in the config.
        ``separate_learner``: a learner copy of the policy even on the CPU (see :class:`Learner`)."""
        if backend not in BACKENDS:
            raise ConfigError(f"unknown backend {backend!r}; choose one of: {', '.join(BACKENDS)}")
        self.backend, self.ray_address = backend, ray_address
        self._task_given = task is not None
        self.run_dir = Path(run_dir)
        self.progress = progress
        if task is None:
            try:
                task = make_task(config.task, **config.task_args)
            except ValueError as e:
                raise ConfigError(str(e)) from None
        self.task = task
        if design is not None:
            if isinstance(design, (str, Path)):
                design = read_design_file(task, design)
            # through JSON text, so the config in the checkpoint equals the one read from config.json
            config = config.model_copy(update={"design": json.loads(json.dumps(task.design_to_json(design)))})
        self.cfg = cfg = resolve_auto(Config.build(config.to_json()))  # "auto" sizes become this machine's numbers
        device = learner_device(cfg)
        try:  # the scheduler reads the fixed design (control-only training) from the config
            self.scheduler = make_scheduler(cfg, task)
        except DesignError as e:
            raise ConfigError(f"config design: {e}") from None
        self.fixed_design = self.scheduler.fixed_design
        self.buffer, self.bandits = self.scheduler.buffer, self.scheduler.bandits
        if not workers_in_process(backend, cfg.workers):
            # Worker processes build the task afresh from its name and arguments: the same task, or an error.
            try:
                check_portable(cfg.task, cfg.task_args, task)
            except ValueError as e:
                raise ConfigError(str(e)) from None
        torch.set_num_threads(cfg.torch_threads)
        self.policy = task.make_policy(cfg.hidden, cfg.seed)  # samples and evaluates, on the CPU
        self.learner = Learner(cfg, self.policy, device, separate_learner)
        self.optimizer = self.learner.optimizer
        # Trajectories draw their random streams per (seed, iteration, worker): see core/workers.py.
        self.ppo_rng = np.random.default_rng([cfg.seed, 1])  # minibatch order
        self.sampler: Sampler | None = None  # started at the first sample()
        self.evaluator = self.make_evaluator(cfg.eval_episodes)
        self.settings = ppo_settings(cfg)
        self.iteration = 0
        self.env_steps = 0
        self.reeval_steps = 0  # control steps of buffer re-evaluation (not in env_steps)
        self.times = {"wall_s": 0.0, "sample_s": 0.0, "update_s": 0.0, "eval_s": 0.0}
        self.metrics: list[dict[str, Any]] = []
        self.ranked: list[RankedDesign] = []
        self.eval_design: Any = None
        self.columns = self._columns()
        self._writer = None
        self.log = logging.getLogger(f"edison.run.{id(self)}")

    @property
    def reevaluates(self) -> bool:
        """Whether the run re-evaluates its buffer (not with a fixed design: the buffer is idle)."""
        return self.cfg.reeval_every > 0 and self.fixed_design is None

    def make_evaluator(self, episodes: int) -> Evaluator:
        return Evaluator(self.task, episodes, self.cfg.top_k, self.cfg.seed,
                         rank_by="score" if self.reevaluates else "value", fixed_design=self.fixed_design)

    def reevaluate(self) -> int:
        """One round of buffer re-evaluation with the current policy; returns its control steps."""
        cfg = self.cfg
        steps = self.evaluator.reevaluate(self.policy, self.buffer, cfg.reeval_top, cfg.reeval_episodes,
                                          self.iteration)
        self.reeval_steps += steps
        self.log.info("iteration %d: re-evaluated the %d best buffered designs, %d episodes each (%d control steps)",
                      self.iteration, min(cfg.reeval_top, len(self.buffer)), cfg.reeval_episodes, steps)
        return steps

    # -- the loop ------------------------------------------------------------------------------
    def run(self, stop_after: int | None = None) -> dict[str, Any] | None:
        """Train until ``steps``; returns the summary. ``stop_after`` stops (as if interrupted)
        after that many iterations in total, leaving a checkpoint, and returns None.

        A write that fails (disk full, folder not writable) stops the run with an
        :class:`OutputError` naming the newest intact checkpoint; nothing written before is
        damaged, since every file is replaced atomically."""
        try:
            with self.locked():
                return self._run(stop_after)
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

    def _run(self, stop_after: int | None) -> dict[str, Any] | None:
        self._open_outputs()
        cfg = self.cfg
        bar = self._progress_bar()
        started, session_steps = time.perf_counter(), 0  # the env-steps rate of this session (for the ETA)
        try:
            while self.env_steps < cfg.steps:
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
                session_steps += batch.env_steps
                eta = self._eta(session_steps, time.perf_counter() - started)
                self._log_row(row, eta)
                if bar is not None:
                    bar.update(batch.env_steps)
                    bar.set_postfix_str(self._postfix(row, eta), refresh=False)
                if self.iteration % cfg.checkpoint_every == 0 or final:
                    self.checkpoint()
                if stop_after is not None and self.iteration >= stop_after and not final:
                    if self.iteration % cfg.checkpoint_every != 0:
                        self.checkpoint()
                    return None
        finally:
            if bar is not None:
                bar.close()
            self.close()
            self._close_outputs()
        return self.finish()

    def sample(self) -> RolloutBatch:
        """Collect one batch of whole trajectories on the workers, then record every finished
        trajectory in the buffer and the bandits (worker after worker, in trajectory order)."""
        cfg = self.cfg
        if self.sampler is None:
            self.sampler = make_sampler(cfg.to_json(), cfg.workers, self.backend, task=self.task,
                                        ray_address=self.ray_address)
        restarts = self.sampler.restarts
        snap = Snapshot(self.iteration, self.policy.state_dict(), self.buffer.state_dict(self.task.design_to_json),
                        self.bandits.state_dict())
        batch = merge_shards(self.sampler.collect(snap, shard_sizes(cfg.batch_size, cfg.workers)))
        if self.sampler.restarts > restarts:
            self.log.warning("iteration %d: %d rollout worker(s) replaced; their shards were collected again",
                             self.iteration, self.sampler.restarts - restarts)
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
        lr.before_update()
        ppo = ppo_update(lr.policy, lr.optimizer, stages, batch.stage_of, batch.index_in_stage,
                         batch.logp, adv, returns, batch.values, self.settings, self.ppo_rng)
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
        self.run_dir.mkdir(parents=True, exist_ok=True)
        stale = remove_stale_temporaries(self.run_dir)  # left by a writer killed mid-write
        self.write_config()
        handler = logging.FileHandler(self.run_dir / "train.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(message)s"))
        self.log.handlers = [handler]
        self.log.setLevel(logging.INFO)
        self.log.propagate = False
        try:
            from tensorboardX import SummaryWriter

            self._writer = SummaryWriter(str(self.run_dir / "tb"), purge_step=self.env_steps + 1 if self.env_steps else None)
        except ImportError:  # TensorBoard logging is optional
            self._writer = None
        self.log.info("start at iteration %d (%d env steps): %s", self.iteration, self.env_steps,
                      json.dumps(self.cfg.to_json()))
        if self.fixed_design is not None:
            self.log.info("control only, on the fixed design %s: no design steps, no design-policy update, "
                          "bandits unused, the buffer holds only this design", self.task.describe_design(self.fixed_design))
        for p in stale:
            self.log.info("removed %s, a file whose writer was killed mid-write", p.relative_to(self.run_dir))

    def _close_outputs(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        for h in self.log.handlers:
            h.close()
        self.log.handlers = []

    def _log_row(self, row: dict[str, Any], eta: float = float("nan")) -> None:
        self.metrics.append(row)
        self._write_csv()
        if self._writer is not None:
            for k, v in row.items():
                if k != "iteration" and isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v)):
                    self._writer.add_scalar(f"edison/{k}", v, global_step=self.env_steps)
        self.log.info("iter %d steps %d train %.3f eval %s top1 %s p %.3f eta %s", row["iteration"], row["env_steps"],
                      row["train_return"], _fmt(row.get("eval_return")), _fmt(row.get("top1_return")), row["p"],
                      format_duration(eta) if math.isfinite(eta) else "?")

    def _write_csv(self) -> None:
        out = io.StringIO()
        w = csv.writer(out)
        w.writerow(self.columns)
        for r in self.metrics:
            w.writerow([_fmt(r.get(c)) for c in self.columns])
        atomic_write_text(self.run_dir / "metrics.csv", out.getvalue())

    def _progress_bar(self):
        if not self.progress:
            return None
        from tqdm import tqdm

        return tqdm(total=self.cfg.steps, initial=min(self.env_steps, self.cfg.steps), unit="step",
                    desc=f"{self.cfg.task}/{self.cfg.label}/s{self.cfg.seed}", dynamic_ncols=True)

    def _eta(self, session_steps: int, seconds: float) -> float:
        """Seconds left at this session's env-steps rate so far (evaluation and checkpoints included)."""
        left = max(self.cfg.steps - self.env_steps, 0)
        return left * seconds / session_steps if session_steps > 0 else float("nan")

    @staticmethod
    def _postfix(row: dict[str, Any], eta: float = float("nan")) -> str:
        parts = [f"train {row['train_return']:.3g}"]
        if "eval_return" in row:
            parts.append(f"eval {row['eval_return']:.3g}")
        if "top1_return" in row:
            parts.append(f"top1 {row['top1_return']:.3g}")
        parts.append(f"p {row['p']:.2f}")
        if math.isfinite(eta):
            parts.append(f"eta {format_duration(eta)}")
        return " ".join(parts)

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
            "ranked": [{"design": self.task.design_to_json(r.design), "buffer_value": r.buffer_value,
                        "eval_return": r.eval_return, "score": r.score} for r in self.ranked],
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
        self.metrics = list(state["metrics"])
        self.ranked = []
        for r in state["ranked"]:
            d = t.design_from_json(r["design"])
            self.ranked.append(RankedDesign(d, t.design_key(d), r["buffer_value"], r["eval_return"], r.get("score")))
        self.eval_design = None if state["eval_design"] is None else t.design_from_json(state["eval_design"])

    def checkpoint(self) -> Path:
        path = save_checkpoint(self.run_dir, self.iteration, self.state_dict(), self.cfg.keep_checkpoints)
        self.write_designs()
        self.log.info("checkpoint %s", path.name)
        return path

    @staticmethod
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

    @classmethod
    def resume(cls, run_dir: str | Path, checkpoint: str | Path | None = None, progress: bool = False,
               task: DesignTask | None = None, backend: str = "local", ray_address: str | None = None,
               steps: int | None = None, learner_device: str | None = None,
               separate_learner: bool | None = None) -> "Trainer":
        """Rebuild a run from its folder and its newest (or the given) checkpoint. ``steps`` sets a
        new total of env steps (the run then trains on to it; ``run()`` writes it into
        ``config.json``); fewer than the checkpoint has done raise :class:`ConfigError`.

        ``steps`` is the one setting a checkpoint may differ in from ``config.json``: a run
        extended from an older checkpoint trains on to the total of ``config.json``.
        ``learner_device`` moves the PPO update (checkpoints hold CPU tensors, so a run started
        with its learner on a GPU continues on the CPU, and the other way round); the run's
        ``config.json`` then says the new device."""
        run_dir = Path(run_dir)
        cfg_path = run_dir / "config.json"
        cfg = cls.read_config(run_dir)
        if steps is not None:
            cfg.steps = steps
        if checkpoint is None:
            found = list_checkpoints(run_dir)
            if not found:
                raise CheckpointError(f"{run_dir} has no checkpoint to resume from; start it again with --overwrite")
            checkpoint = found[-1]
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
        done = state.get("env_steps")
        if steps is not None and isinstance(done, int) and steps < done:
            raise ConfigError(f"--steps {steps} is fewer than the {done} env steps the run has already done "
                              f"(iteration {state.get('iteration')}); give --steps {done} or more")
        if learner_device is not None:
            cfg = Config.build({**cfg.to_json(), "learner_device": learner_device}, "--set")
        trainer = cls(cfg, run_dir, task=task, progress=progress, backend=backend, ray_address=ray_address,
                      separate_learner=separate_learner)
        _check_network(trainer.policy.state_dict(), state.get("policy"), checkpoint)
        try:
            trainer.load_state_dict(state)
        except (KeyError, ValueError, RuntimeError, TypeError) as e:
            first = (str(e).strip().splitlines() or [""])[0]
            raise CheckpointError(f"checkpoint {checkpoint} does not match this run ({type(e).__name__}: "
                                  f"{first})") from None
        return trainer

    # -- the end -------------------------------------------------------------------------------
    def finish(self) -> dict[str, Any]:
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
        try:
            from edison.report import plot_run

            plot_run(self.run_dir)
        except ImportError:
            pass
        return summary


def _config_difference(written: dict[str, Any] | None, on_disk: dict[str, Any]) -> str:
    if written is None:
        return "the checkpoint's config is not a valid config"
    keys = [k for k in on_disk if written.get(k) != on_disk[k]]
    return "; ".join(f"{k} is {json.dumps(written.get(k))} in the checkpoint, {json.dumps(on_disk[k])} in config.json"
                     for k in keys)


def _check_network(current: dict[str, Any], saved: Any, checkpoint: Any) -> None:
    """The checkpoint's policy has this run's parameters, each of this run's shape."""
    if not isinstance(saved, dict):
        raise CheckpointError(f"checkpoint {checkpoint} holds no policy weights; it is not a run's checkpoint")
    where = f"checkpoint {checkpoint} belongs to another network (a run of another task or config)"
    for name, value in current.items():
        if name not in saved:
            raise CheckpointError(f"{where}: it has no parameter {name!r}, which this run's network has")
        old = saved[name]
        if torch.is_tensor(value) and torch.is_tensor(old) and old.shape != value.shape:
            raise CheckpointError(f"{where}: parameter {name!r} has shape {list(old.shape)} there, "
                                  f"{list(value.shape)} in this run's network")
    extra = [k for k in saved if k not in current]
    if extra:
        raise CheckpointError(f"{where}: its parameter {extra[0]!r} is not in this run's network")


def train(config: Config, run_dir: str | Path, task: DesignTask | None = None, progress: bool = False,
          backend: str = "local", ray_address: str | None = None, design: Any = None,
          overwrite: bool = False) -> dict:
    """Train one run into ``run_dir`` and return its summary (the Python entry point).

    ``design`` (a design, or a design file): train only the controller, on that design.
    ``run_dir`` must be new or empty, as ``edison train --out`` wants it: a folder that holds
    another run raises :class:`~edison.core.runfolder.FolderError` (continue that run with
    :meth:`Trainer.resume`); ``overwrite=True`` replaces a run folder edison made."""
    from edison.core.runfolder import claim

    trainer = Trainer(config, run_dir, task=task, progress=progress, backend=backend, ray_address=ray_address,
                      design=design)
    with claim(Path(run_dir), overwrite, "run"):
        return trainer.run()
