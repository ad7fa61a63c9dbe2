"""Sweeps: every (method, seed) pair as its own run, in parallel processes, then one report.

Layout: ``OUT/sweep.json`` (what was asked), ``OUT/runs/<method label>/seed<k>/`` (ordinary run
folders), ``OUT/report.md`` and its plots. Running the same sweep command again continues it:
finished runs are kept, interrupted runs resume from their checkpoints, missing runs start.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NamedTuple

from edison.core import interrupt
from edison.core.checkpoint import atomic_write_json, list_checkpoints
from edison.core.checks import check_int
from edison.core.meta import parse_method
from edison.core.runfolder import check_path, claim, is_fresh, lock_folder, write_marker
from edison.launch import RunRef, TrainProcesses, progress_line


def run_folder(out: Path, label: str, seed: int) -> Path:
    return out / "runs" / label / f"seed{seed}"


class SweepRun(NamedTuple):
    """One (method, seed) pair of a sweep: ``label`` names it in folders and reports, ``method``
    and ``p`` are what ``edison train`` gets."""

    label: str
    method: str
    p: float | None
    seed: int

    @property
    def key(self) -> str:
        return f"{self.label}/seed{self.seed}"


def plan(methods: str, seeds: int) -> list[SweepRun]:
    """Every (method, seed) pair; validates the method list."""
    labels = [m.strip() for m in methods.split(",") if m.strip()]
    if not labels:
        raise ValueError("--methods is empty; give e.g. edison,transform2act,fixed:0.5,exploit")
    if len(set(labels)) != len(labels):
        raise ValueError(f"--methods lists a method twice: {methods}")
    check_int("--seeds", seeds, 1)
    out = []
    for label in labels:
        name, p = parse_method(label)
        for s in range(seeds):
            out.append(SweepRun(label, name, p, s))
    return out


@dataclass(frozen=True)
class _Sweep:
    """What a sweep asked for, checked: its task, runs, budget and settings, and each run's env
    steps (for the progress lines)."""

    task: str
    runs: list[SweepRun]
    steps: int | None
    out: Path
    overrides: tuple[str, ...]
    task_args: tuple[tuple[str, Any], ...]
    budgets: dict[SweepRun, int]

    def folder(self, run: SweepRun) -> Path:
        return run_folder(self.out, run.label, run.seed)

    def run_ref(self, run: SweepRun) -> RunRef:
        return RunRef(run.key, self.folder(run), self.budgets[run])

    def train_args(self, run: SweepRun, where: str) -> list[str]:
        """The arguments of ``edison train`` for one run: resume its folder if it has a
        checkpoint, else start it; ``where`` is the run folder's path as the command will see it."""
        if list_checkpoints(self.folder(run)):
            return ["--resume", where, "--quiet"]
        cmd = ["--task", self.task, "--method", run.method, "--seed", str(run.seed), "--out", where, "--quiet",
               "--overwrite"]
        if run.p is not None:
            cmd += ["--p", repr(run.p)]
        if self.steps is not None:
            cmd += ["--steps", str(self.steps)]
        for o in self.overrides:
            cmd += ["--set", o]
        for k, v in self.task_args:
            cmd += ["--task-arg", f"{k}={json.dumps(v)}"]
        return cmd


def run_sweep(task: str, methods: str, seeds: int, steps: int | None, out: Path, jobs: int | None = None,
              overrides: list[str] = (), task_args: list[tuple[str, Any]] = (), overwrite: bool = False,
              threshold: float | None = None,
              backend: str = "local", ray_address: str | None = None, progress_every: float = 600.0) -> Path:
    """Run every (method, seed) pair not finished yet, then write the report. ``backend="local"``
    runs ``jobs`` runs at a time as processes here, and every ``progress_every`` seconds without a
    run finishing prints how far the running runs are and the time left
    (:func:`edison.launch.progress_line`); ``"ray"`` submits every run as a Ray actor to the
    cluster (which schedules them on its CPUs) and unpacks each run folder here when it ends."""
    from edison.config import resolve
    from edison.core.task import make_task
    from edison.core.workers import WorkerError

    out = Path(out)
    check_path(out)
    if not progress_every > 0:
        raise ValueError(f"progress_every must be > 0 seconds (got {progress_every})")
    runs = plan(methods, seeds)
    budgets = {}  # each run's env steps, for the progress lines
    devices = set()  # where the runs' PPO updates go
    # Fail fast, before the folder is touched, on a bad task, task argument, --set value or backend.
    built = make_task(task, **dict(task_args))
    for run in runs:
        user = {"task": task, "method": run.method, "p": run.p, "seed": run.seed, "task_args": dict(task_args)}
        if steps is not None:
            user["steps"] = steps
        cfg = resolve(getattr(built, "train_defaults", {}), user, list(overrides))
        budgets[run] = cfg.steps
        devices.add(cfg.learner_device)
        if cfg.task_args != dict(task_args):
            make_task(task, **cfg.task_args)
    if backend not in ("local", "ray"):
        raise ValueError(f"unknown backend {backend!r}; choose local or ray")
    if backend == "ray":
        from edison.distributed import check_ray

        try:
            check_ray(ray_address)
        except WorkerError as e:
            raise ValueError(str(e)) from None
    elif "cuda" in devices:  # else every run would fail on it in turn (a Ray cluster's GPUs are checked there)
        from edison.training import check_learner_device

        check_learner_device(cfg)
    spec = {"task": task, "methods": methods, "seeds": seeds, "steps": steps, "overrides": list(overrides),
            "task_args": [list(kv) for kv in task_args]}
    spec_path = out / "sweep.json"
    if spec_path.is_file() and not overwrite:
        from edison.core.jsonfile import read_json

        old = read_json(spec_path, "sweep spec")
        if old != spec:
            raise ValueError(f"{out} holds a different sweep ({old}); pass --overwrite or choose another --out")
        lock = lock_folder(out, "sweep")  # the same sweep again: continue it
    else:
        lock = claim(out, overwrite, "sweep")  # checked; with --overwrite the old sweep is deleted
    with lock:
        if is_fresh(out):
            write_marker(out, "sweep")
        sweep = _Sweep(task, runs, steps, out, tuple(overrides), tuple(tuple(kv) for kv in task_args), budgets)
        return _run(sweep, jobs, threshold, backend, ray_address, progress_every,
                    lambda: atomic_write_json(spec_path, spec), gpus=1 if "cuda" in devices else 0)


def _run(sweep: _Sweep, jobs: int | None, threshold: float | None, backend: str, ray_address: str | None,
         progress_every: float, write_spec: Callable[[], None], gpus: float = 0) -> Path:
    """The sweep's runs; ``write_spec()`` once the backend is ready (a cluster refused leaves no
    spec behind that would hold the folder to this sweep)."""
    from edison.report import write_report

    out, runs = sweep.out, sweep.runs
    todo = [(r, sweep.run_ref(r)) for r in runs if not (sweep.folder(r) / "summary.json").is_file()]
    if backend == "ray":
        jobs = max(len(todo), 1)  # all submitted; the cluster runs as many at once as it has CPUs
        where = "on Ray"
    else:
        jobs = jobs or os.cpu_count() or 1
        where = f"{jobs} in parallel"
    print(f"sweep {sweep.task}: {len(runs)} runs, {len(runs) - len(todo)} already finished, {where}", flush=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    failures = []

    def one(r: SweepRun, run: RunRef) -> tuple[str, int | None, float]:
        folder = run.folder
        folder.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        log_path = folder.parent / f"seed{r.seed}.log"
        if backend == "ray":
            ref = remote.submit(sweep.train_args(r, "{RUN}"), folder)
            if ref is None:  # the sweep was interrupted before this run started
                return run.key, None, 0.0
            rc, output = remote.wait(ref, folder)
            with open(log_path, "a") as log:
                log.write(output)
        else:
            with open(log_path, "a") as log:
                proc = procs.start(sweep.train_args(r, str(folder)), log, env, run=run)
                if proc is None:  # the sweep was interrupted before this run started
                    return run.key, None, 0.0
                rc = procs.wait(proc)
        return run.key, rc, time.time() - t0

    procs = TrainProcesses()
    # A SIGTERM (`kill`) stops the sweep as a Ctrl-C does, where nothing else handles it.
    with interrupt.remembered(), ThreadPoolExecutor(max_workers=jobs) as pool:
        if backend == "ray":  # connected inside: a SIGTERM stops the sweep, not Ray's exit
            from edison.distributed import RemoteRuns

            remote = RemoteRuns(ray_address, gpus=gpus)
        write_spec()
        ref_of = {pool.submit(one, r, ref): ref for r, ref in todo}
        pending, finished = set(ref_of), 0
        try:
            while pending:
                done, pending = wait(pending, timeout=progress_every, return_when=FIRST_COMPLETED)
                if not done:
                    now_running = procs.running()  # local runs only
                    if now_running:
                        waiting = [ref_of[f] for f in pending if not f.running()]  # not started yet
                        print(progress_line(now_running, waiting, time.time()), flush=True)
                    continue
                for fut in done:
                    name, rc, dt = fut.result()
                    finished += 1
                    status = "done" if rc == 0 else f"FAILED (exit {rc}; see its .log)"
                    print(f"[{finished}/{len(todo)}] {name} {status} in {dt:.0f}s", flush=True)
                    if rc != 0:
                        failures.append(name)
        except BaseException:  # Ctrl-C (or an error here): start nothing more, stop what runs
            for fut in ref_of:
                fut.cancel()
            (remote if backend == "ray" else procs).stop(lambda line: print(line, flush=True))
            raise
    if failures and len(failures) == len(runs):  # nothing to report on
        raise SweepFailed(_failed(failures, len(runs), out))
    path = write_report(out, threshold=threshold)
    print(f"report: {path}", flush=True)
    if failures:
        raise SweepFailed(_failed(failures, len(runs), out) + f"; the report holds the other runs ({path})")
    return path


class SweepFailed(RuntimeError):
    """Runs of a sweep failed (their logs say why); the others finished."""


def _failed(names: list[str], total: int, out: Path) -> str:
    return (f"{len(names)} of {total} runs failed: {', '.join(sorted(names))} (each run's log: "
            f"{out}/runs/<label>/seed<k>.log); the same sweep command runs them again")
