"""Rollout workers: where trajectories are collected, in this process, in worker processes or on Ray.

An iteration's batch is split into one *shard* per worker. Every worker holds its own task, its
own vectorised control env and its own copy of the policy and of the design scheduler (buffer +
bandits). For each iteration the driver sends every worker the same snapshot (policy weights and
normalisation statistics, buffer and bandit states); worker ``w`` collects ``shard_sizes[w]``
steps with random streams derived from ``(seed, iteration, w)`` alone. The driver then replays
the finished trajectories into its own buffer and bandits worker after worker, in trajectory
order, and concatenates the shards.

Consequences:

- a shard depends only on the snapshot and ``(seed, iteration, w)``: the same seed and worker
  count give the same run on every backend, however the workers are scheduled;
- a shard is accepted whole or not at all: a worker that dies is replaced and its shard is
  collected again from the same snapshot, so no trajectory is lost or counted twice;
- within a shard the worker's scheduler copy learns from the worker's own finished
  trajectories, as one sequential sampler would; across workers it does so once per iteration.

A single worker in this process needs no copy: it samples with the run's own scheduler and
records into it (the driver's replay would record the same trajectories in the same order into
the same state), so the snapshot then carries the policy only (:attr:`Sampler.records`).

Samplers: :class:`InlineSampler` (workers are objects in this process, run one after another),
:class:`ProcessSampler` (one process per worker, in parallel on the cores) and, above the core,
``edison.distributed.RaySampler`` (Ray actors, on a cluster). The trainer builds its sampler with
a :data:`SamplerFactory` it is given: :func:`local_sampler` (one worker in this process, more in
processes), :func:`inline_sampler` or one that starts Ray actors. Workers outside this process
rebuild the run's task and scheduler from :class:`WorkerSettings`.
"""

from __future__ import annotations

import copy
import logging
import multiprocessing as mp
import pickle
import traceback
from multiprocessing import resource_tracker
from dataclasses import dataclass, fields, replace
from typing import Any, Callable, Sequence

import numpy as np
import torch

from edison.core import interrupt
from edison.core.bandit import BanditPopulation
from edison.core.buffer import DesignBuffer
from edison.core.meta import DesignScheduler
from edison.core.rollout import RolloutBatch, cat_obs, collect
from edison.core.task import DesignTask, make_task

log = logging.getLogger("edison.workers")


class WorkerError(RuntimeError):
    """A rollout worker failed in a way that replacing it does not fix (an error in the task or
    the policy, or too many deaths in a row)."""


@dataclass
class WorkerSettings:
    """The run settings a rollout worker is built from: its task (by name and arguments), its
    policy, its control env and its copy of the scheduler. Picklable: worker processes and Ray
    actors receive it."""

    task: str
    task_args: dict[str, Any]
    seed: int
    hidden: list[int]
    num_envs: int
    restart_min: int
    method: str
    p: float | None
    design: Any  # the fixed design, as JSON (control-only training), or None
    buffer_size: int
    buffer_temperature: float
    buffer_ema: float
    bandits: int
    bandit_window: int

    @classmethod
    def of(cls, settings: Any) -> "WorkerSettings":
        """The worker settings among a run's settings (an object with attributes of these names)."""
        return cls(**{f.name: copy.deepcopy(getattr(settings, f.name)) for f in fields(cls)})


def make_scheduler(cfg: Any, task: DesignTask) -> DesignScheduler:
    """The run's design scheduler in its initial state: the buffer holds only the null design
    (or, for control-only training, only the run's fixed design ``cfg.design``). A null design that
    cannot be played (``task.is_finished`` false: empty blocks still to be built) has no return to
    be valued by, so the buffer starts empty instead: with value 0 it would outrank every design of
    a task whose returns are negative, for good, and every reuse would rebuild it from scratch."""
    buffer = DesignBuffer(cfg.buffer_size, cfg.buffer_temperature, cfg.buffer_ema, task.design_key)
    fixed = getattr(cfg, "design", None)
    fixed = None if fixed is None else task.design_from_json(fixed)
    start = task.null_design() if fixed is None else fixed
    if task.is_finished(start):
        buffer.insert(start, 0.0)  # B <- {(d_null, 0)}
    bandits = BanditPopulation(cfg.bandits, cfg.bandit_window, np.random.default_rng([cfg.seed, 2]))
    return DesignScheduler(cfg.method, cfg.p, buffer, bandits, task.null_design(), fixed_design=fixed)


def shard_sizes(batch_size: int, workers: int) -> list[int]:
    """``batch_size`` split as evenly as possible, the first workers taking the remainder."""
    base, extra = divmod(batch_size, workers)
    return [base + (1 if w < extra else 0) for w in range(workers)]


def shard_streams(seed: int, iteration: int, worker: int) -> tuple[np.random.Generator, torch.Generator]:
    """The random streams of one shard: trajectory choices / env seeds, and action sampling."""
    rng = np.random.default_rng([seed, 3, iteration, worker])
    torch_seed = int(np.random.SeedSequence([seed, 4, iteration, worker]).generate_state(1, np.uint64)[0] >> 1)
    return rng, torch.Generator().manual_seed(torch_seed)


@dataclass
class Snapshot:
    """What every worker needs at the start of an iteration (picklable)."""

    iteration: int
    policy: dict[str, Any]  # state_dict (weights and normalisation statistics)
    buffer: dict[str, Any] | None  # DesignBuffer.state_dict (designs as JSON); None for a sampler that records
    bandits: dict[str, Any] | None


@dataclass
class Shard:
    worker: int
    iteration: int
    batch: RolloutBatch


class RolloutWorker:
    """One worker: a task, its control env, a policy and a scheduler, built from the settings.
    Given the run's ``scheduler``, the worker samples with it and records into it, instead of a
    copy loaded from each snapshot."""

    def __init__(self, settings: WorkerSettings, index: int, task: DesignTask | None = None,
                 scheduler: DesignScheduler | None = None):
        self.settings = settings
        self.index = index
        if task is None:  # a fresh process: found by import path or entry point, as check_portable ensured
            task = make_task(settings.task, **settings.task_args)
        self.task = task
        self.policy = self.task.make_policy(settings.hidden, settings.seed)
        self.env = self.task.make_control_env(settings.num_envs, "train")
        self.records = scheduler is not None
        self.scheduler = make_scheduler(settings, self.task) if scheduler is None else scheduler

    def collect(self, snap: Snapshot, size: int) -> Shard:
        t = self.task
        self.policy.load_state_dict(snap.policy)
        if not self.records:
            self.scheduler.buffer.load_state_dict(snap.buffer, t.design_from_json)
            self.scheduler.bandits.load_state_dict(snap.bandits)
        rng, gen = shard_streams(self.settings.seed, snap.iteration, self.index)
        batch = collect(t, self.env, self.policy, self.scheduler, size, rng, gen, self.settings.restart_min)
        return Shard(self.index, snap.iteration, batch)


def merge_shards(shards: Sequence[Shard]) -> RolloutBatch:
    """The shards' batches one after another (worker order), as one batch."""
    batches = [s.batch for s in sorted(shards, key=lambda s: s.worker)]
    if len(batches) == 1:
        return batches[0]
    stages = batches[0].stages
    offsets = {s: 0 for s in stages}
    index_parts = []
    for b in batches:
        if b.stages != stages:
            raise ValueError("shards of one iteration must have the same stages")
        stage_rows = np.array([offsets[s] for s in stages], dtype=np.int64)
        index_parts.append(b.index_in_stage + stage_rows[b.stage_of])
        for s in stages:
            offsets[s] += len(b.stage_actions[s])
    cat = lambda name: np.concatenate([getattr(b, name) for b in batches])  # noqa: E731
    return RolloutBatch(
        stages=stages,
        stage_obs={s: cat_obs([b.stage_obs[s] for b in batches if len(b.stage_actions[s])]) for s in stages},
        stage_actions={s: np.concatenate([b.stage_actions[s] for b in batches if len(b.stage_actions[s])])
                       if offsets[s] else batches[0].stage_actions[s] for s in stages},
        stage_of=cat("stage_of"),
        index_in_stage=np.concatenate(index_parts),
        rewards=cat("rewards"),
        values=cat("values"),
        next_values=cat("next_values"),
        terminated=cat("terminated"),
        ends=cat("ends"),
        logp=cat("logp"),
        trajectories=[tr for b in batches for tr in b.trajectories],
        env_steps=sum(b.env_steps for b in batches),
        failures={k: sum(b.failures.get(k, 0) for b in batches) for k in batches[0].failures},
    )


class Sampler:
    """Collects the shards of one iteration on ``workers`` workers."""

    workers: int
    #: worker replacements so far (a dead worker's shard is collected again)
    restarts: int = 0
    #: whether the workers record their finished trajectories in the run's own scheduler (which
    #: the driver then leaves as it is), rather than in copies loaded from each snapshot
    records: bool = False

    def collect(self, snap: Snapshot, sizes: Sequence[int]) -> list[Shard]:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self) -> "Sampler":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class InlineSampler(Sampler):
    """Workers as objects in this process, one after another. With one worker this is plain
    sequential sampling; with ``n`` it gives exactly the shards ``n`` parallel workers give.
    One worker given the run's ``scheduler`` records into it (see :attr:`Sampler.records`)."""

    def __init__(self, settings: WorkerSettings, workers: int, task: DesignTask | None = None,
                 scheduler: DesignScheduler | None = None):
        self.workers = workers
        shared = scheduler if workers == 1 else None
        self._workers = [RolloutWorker(settings, w, task, shared) for w in range(workers)]
        self.records = shared is not None

    def collect(self, snap: Snapshot, sizes: Sequence[int]) -> list[Shard]:
        return [w.collect(snap, n) for w, n in zip(self._workers, sizes)]


# -- worker processes ---------------------------------------------------------------------------
# Messages go through the pipe pickled by value. ``Connection.send`` would pickle tensors with
# torch's multiprocessing reductions: into shared memory, handed over by a server thread and
# released by finalizers, whose state a Ctrl-C can leave half done.
def _send(conn, obj: Any) -> None:
    conn.send_bytes(_pickled(obj))


def _pickled(obj: Any) -> bytes:
    return pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)


def _receive(conn) -> Any:
    return pickle.loads(conn.recv_bytes())


#: tensor dtypes NumPy holds: policy tensors of these travel as arrays
_NUMPY_DTYPES = {torch.float64, torch.float32, torch.float16, torch.int64, torch.int32, torch.int16, torch.int8,
                 torch.uint8, torch.bool}


def _request(snap: Snapshot) -> bytes:
    """A collect request's snapshot, pickled once for every worker; the policy's tensors travel
    as NumPy arrays (a copy of their bytes, several times faster than pickling tensors), named so
    that only they become tensors again (a policy's own arrays stay arrays)."""
    as_arrays = [k for k, v in snap.policy.items() if isinstance(v, torch.Tensor) and v.dtype in _NUMPY_DTYPES]
    policy = {**snap.policy, **{k: snap.policy[k].numpy() for k in as_arrays}}
    return _pickled((replace(snap, policy=policy), as_arrays))


def _snapshot(request: bytes) -> Snapshot:
    snap, as_arrays = pickle.loads(request)
    snap.policy.update({k: torch.from_numpy(snap.policy[k]) for k in as_arrays})
    return snap


def _process_main(conn, settings: WorkerSettings, index: int) -> None:
    """A worker process: build once, then answer collect requests until told to stop."""
    interrupt.unblock_ignored()  # Ctrl-C is the driver's to handle: it stops the workers
    torch.set_num_threads(1)
    try:
        worker = RolloutWorker(settings, index)
    except BaseException:  # noqa: BLE001 - reported to the driver, which raises it
        _send(conn, ("error", traceback.format_exc()))
        return
    _send(conn, ("ready", None))
    while True:
        try:
            msg = _receive(conn)
        except (EOFError, OSError):
            return
        if msg is None:
            return
        request, size = msg
        try:
            snap = _snapshot(request)
            reply = _pickled(("ok", worker.collect(snap, size)))
        except BaseException:  # noqa: BLE001 - reported to the driver, which raises it
            reply = _pickled(("error", traceback.format_exc()))
        conn.send_bytes(reply)


def _last_line(text: str) -> str:
    lines = [ln for ln in str(text).strip().splitlines() if ln.strip()]
    return lines[-1] if lines else ""


class ProcessSampler(Sampler):
    """One worker process per worker (``spawn``ed, one torch thread each), collecting in parallel.

    A worker process that dies (killed, out of memory) is replaced by a new one and its shard
    collected again from the same snapshot; the event is logged and counted in ``restarts``. An
    exception inside a worker is raised here as :class:`WorkerError` with the worker's traceback.
    """

    #: seconds between the driver's checks for a dropped Ctrl-C while it waits for a worker
    POLL_S = 0.2

    def __init__(self, settings: WorkerSettings, workers: int, max_restarts: int = 3):
        self.settings = settings
        self.workers = workers
        self.max_restarts = max_restarts
        self.restarts = 0
        self._ctx = mp.get_context("spawn")
        self._procs: list[Any] = [None] * workers
        self._conns: list[Any] = [None] * workers
        try:
            for w in range(workers):
                self._start(w)
            for w in range(workers):
                self._wait_ready(w)
        except BaseException:
            self.close()
            raise

    def _start(self, w: int) -> None:
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(target=_process_main, args=(child, self.settings, w), daemon=True,
                              name=f"edison-rollout-{w}")
        # The new interpreter starts with SIGINT blocked and ignores it before unblocking it, so a
        # Ctrl-C (which reaches the whole process group) cannot interrupt it even while it starts
        # up; the driver stops its workers itself. One that reaches the driver meanwhile is raised
        # here once the worker is recorded, for close() to stop.
        # (The first start of a spawned process also starts multiprocessing's resource tracker,
        # which unblocks SIGINT after it: started here first, it is left running for the next.)
        resource_tracker.ensure_running()
        with interrupt.held():
            p.start()
            child.close()
            self._procs[w], self._conns[w] = p, parent

    def _wait_ready(self, w: int) -> None:
        status, payload = self._recv(w)
        if status == "error":
            raise WorkerError(f"rollout worker {w} could not start: {_last_line(payload)}\n{payload}")
        if status == "dead":
            raise WorkerError(f"rollout worker {w} died while starting (exit code {self._procs[w].exitcode})")

    def _recv(self, w: int) -> tuple[str, Any]:
        """Worker ``w``'s next reply, or ``("dead", None)``. Waits in short polls, so that a Ctrl-C
        that Python dropped on the way still stops the run (:func:`edison.core.interrupt.check`)."""
        conn = self._conns[w]
        try:
            while not conn.poll(self.POLL_S):
                interrupt.check()
            return _receive(conn)
        except (EOFError, OSError, ConnectionError):
            return "dead", None

    def pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def collect(self, snap: Snapshot, sizes: Sequence[int]) -> list[Shard]:
        pending = list(range(self.workers))
        shards: dict[int, Shard] = {}
        deaths = 0
        request = _request(snap)
        while pending:
            sent = []
            interrupt.check()
            for w in pending:
                try:
                    _send(self._conns[w], (request, sizes[w]))
                    sent.append(w)
                except (BrokenPipeError, OSError):
                    pass  # found dead below
            retry = []
            for w in pending:
                status, payload = self._recv(w) if w in sent else ("dead", None)
                if status == "ok":
                    shards[w] = payload
                elif status == "error":
                    raise WorkerError(f"rollout worker {w} failed in iteration {snap.iteration}: "
                                      f"{_last_line(payload)}\n{payload}")
                else:
                    deaths += 1
                    code = self._procs[w].exitcode if self._procs[w] is not None else None
                    log.warning("rollout worker %d died in iteration %d (exit code %s); replacing it and "
                                "collecting its shard again", w, snap.iteration, code)
                    if deaths > self.max_restarts * self.workers:
                        raise WorkerError(f"rollout workers died {deaths} times in iteration {snap.iteration}; "
                                          "giving up (is the machine out of memory?)")
                    self._replace(w)
                    retry.append(w)
            pending = retry
        return [shards[w] for w in range(self.workers)]

    def _replace(self, w: int) -> None:
        p = self._procs[w]
        if p is not None and p.is_alive():
            p.kill()
        if p is not None:
            p.join(timeout=5)
        try:
            self._conns[w].close()
        except OSError:
            pass
        self.restarts += 1
        self._start(w)
        self._wait_ready(w)

    def close(self) -> None:
        for w, conn in enumerate(self._conns):
            if conn is None:
                continue
            try:
                _send(conn, None)
            except (BrokenPipeError, OSError):
                pass
        for w, p in enumerate(self._procs):
            if p is None:
                continue
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
                p.join(timeout=5)
            try:
                self._conns[w].close()
            except OSError:
                pass
        self._procs = [None] * self.workers
        self._conns = [None] * self.workers


#: Builds a run's sampler from the worker settings, the worker count, the run's task and its scheduler.
SamplerFactory = Callable[[WorkerSettings, int, DesignTask, DesignScheduler], Sampler]


def local_sampler(settings: WorkerSettings, workers: int, task: DesignTask | None = None,
                  scheduler: DesignScheduler | None = None) -> Sampler:
    """Backend ``local``: one worker runs in this process (on ``task``), more run in worker
    processes, which build the task afresh from its name and arguments."""
    if workers == 1:
        return InlineSampler(settings, 1, task, scheduler)
    return ProcessSampler(settings, workers)


def inline_sampler(settings: WorkerSettings, workers: int, task: DesignTask | None = None,
                   scheduler: DesignScheduler | None = None) -> Sampler:
    """Backend ``inline``: every worker in this process, one after another (the shards of as many
    worker processes; for debugging)."""
    return InlineSampler(settings, workers, task, scheduler)
