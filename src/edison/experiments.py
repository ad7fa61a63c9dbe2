"""Experiment grids: many ``edison train`` runs, resumable, with small artifacts kept apart.

An :class:`Experiment` is a named list of :class:`Cell` s, one cell per run: a task, a method
label (the name shown in reports; it may carry extra ``--set`` overrides, e.g. an ablation), a
seed and a budget. :func:`run_experiment` trains every cell that is not finished yet, two (or
``jobs``) at a time, each as its own ``edison train`` process:

* the run folder (checkpoints included) lives under ``scratch/<task>/<label>/seed<k>/``; a run
  that was interrupted resumes there from its newest checkpoint;
* once a run has finished, its small artifacts (``config.json``, ``metrics.csv``,
  ``summary.json``, ``curves.png``, ``designs/*.json`` and ``*.png``; no checkpoints) are copied
  to ``results/<task>/runs/<label>/seed<k>/``. A cell is finished when that copy holds
  ``summary.json``: running the same experiment again skips it, so an interrupted grid goes on
  where it stopped and nothing finished is redone;
* each run going at a time is pinned to its own share of the cores (:func:`core_groups`), so
  its ``auto`` workers and threads size themselves to that share (one core each for two runs on
  a 2-core machine, eight each on 16);
* a copy whose ``config.json`` says it was trained otherwise (another budget, another method, or
  before a later setting existed: :data:`edison.config.OLDER_RUNS`) is refused, not mixed in;
* optionally each finished run's artifacts are committed to git at once (``commit=True``);
* while runs train, a line every ten minutes (``progress_every``) says each running run's env
  steps so far and about how long the rest of the grid takes at their rates.

:func:`write_experiment_report` writes ``results/report.md`` (the exact command at its top, a
table per task with mean ± std over seeds and a verdict against a reference method, the budget
as a share of the paper's 50M steps) and one ordinary sweep report per task
(``results/<task>/report.md``), over whatever part of the grid has finished.
"""

from __future__ import annotations

import json
import math
import os
import queue
import shutil
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from edison.config import OLDER_RUNS, Config, cpu_affinity, parse_value, with_older_runs
from edison.core import interrupt
from edison.core.checks import check_int
from edison.core.meta import parse_method
from edison import launch
from edison.launch import RunRef, TrainProcesses

__all__ = [
    "Arm",
    "Cell",
    "Experiment",
    "PAPER_STEPS",
    "compare",
    "grid",
    "is_finished",
    "run_experiment",
    "write_experiment_report",
]

PAPER_STEPS = 50_000_000
"""The paper's budget per robot run (env steps)."""

ARTIFACTS = ("config.json", "metrics.csv", "summary.json", "curves.png")
DESIGN_SUFFIXES = (".json", ".png")


@dataclass(frozen=True)
class Arm:
    """One method of a grid: ``label`` names it in folders and reports, ``method`` is an edison
    method (``edison``, ``fixed:0.5``, ``transform2act``, ``exploit``), ``sets`` extra
    ``--set key=value`` overrides (e.g. ``("reeval_every=0",)`` for an ablation)."""

    label: str
    method: str
    sets: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        parse_method(self.method)  # raises ValueError naming the bad method
        if not self.label or "/" in self.label or self.label.startswith("."):
            raise ValueError(f"arm label {self.label!r} must be a plain folder name")


@dataclass(frozen=True)
class Cell:
    """One run of a grid."""

    task: str
    arm: Arm
    seed: int
    steps: int
    task_args: tuple[tuple[str, Any], ...] = ()

    @property
    def label(self) -> str:
        return self.arm.label

    @property
    def key(self) -> str:
        """``task/label/seed<k>``: unique in a grid, and the run's place under scratch/results."""
        return f"{self.task}/{self.label}/seed{self.seed}"

    def result_dir(self, results: Path) -> Path:
        return Path(results) / self.task / "runs" / self.label / f"seed{self.seed}"

    def scratch_dir(self, scratch: Path) -> Path:
        return Path(scratch) / self.task / self.label / f"seed{self.seed}"

    def run_ref(self, scratch: Path) -> RunRef:
        """The cell's run where it trains, as progress lines name it (:func:`edison.launch.progress_line`)."""
        return RunRef(self.key, self.scratch_dir(scratch), self.steps)

    def train_args(self, folder: Path, learner_device: str | None = None) -> list[str]:
        """``edison train`` arguments: resume ``folder`` when it holds a run, else start it;
        ``learner_device`` (where the PPO update runs, which changes no setting of the cell)
        for the new run or the resumed one alike."""
        where = [] if learner_device is None else ["--set", f"learner_device={learner_device}"]
        if (folder / "config.json").is_file():
            return ["--resume", str(folder), "--quiet", *where]
        name, p = parse_method(self.arm.method)
        args = ["--task", self.task, "--method", name, "--seed", str(self.seed), "--steps", str(self.steps),
                "--out", str(folder), "--quiet"]
        if p is not None:
            args += ["--p", repr(p)]
        for s in self.arm.sets:
            args += ["--set", s]
        for k, v in self.task_args:
            args += ["--task-arg", f"{k}={json.dumps(v)}"]
        return args + where

    @property
    def identity(self) -> tuple:
        """What makes two cells the same run (their labels and grids aside): task, method,
        overrides, seed, budget and task arguments."""
        return (self.task, self.arm.method, self.arm.sets, self.seed, self.steps, self.task_args)

    def expected_config(self) -> dict[str, Any]:
        """What a finished run's ``config.json`` must say for it to count as this cell."""
        name, p = parse_method(self.arm.method)
        out: dict[str, Any] = {"task": self.task, "method": name, "seed": self.seed, "steps": self.steps}
        if p is not None:
            out["p"] = p
        # Settings added after some runs were trained: a run from before one of them trained
        # otherwise than this cell would, so it is not this cell's run.
        sets = {k.strip(): v for k, _, v in (s.partition("=") for s in self.arm.sets)}
        for key in OLDER_RUNS:
            out[key] = parse_value(sets[key]) if key in sets else Config.model_fields[key].default
        return out


@dataclass(frozen=True)
class Experiment:
    """A named grid of runs with a one-paragraph description for its report."""

    name: str
    title: str
    description: str
    cells: tuple[Cell, ...]
    reference: str | None = None
    """The arm label others are compared with in the report (e.g. ``transform2act``)."""
    p_sweep: bool = False
    """Also draw each task's final returns against p (the ``fixed:p`` arms) with the bandit's."""
    p_time: str | None = None
    """Also draw this arm's p and fraction designed from scratch over env steps, per task."""

    def __post_init__(self) -> None:
        keys = [c.key for c in self.cells]
        if len(set(keys)) != len(keys):
            dup = sorted({k for k in keys if keys.count(k) > 1})
            raise ValueError(f"experiment {self.name!r} lists a run twice: {', '.join(dup)}")

    @property
    def tasks(self) -> list[str]:
        return list(dict.fromkeys(c.task for c in self.cells))

    def labels(self, task: str) -> list[str]:
        return list(dict.fromkeys(c.label for c in self.cells if c.task == task))

    def total_steps(self) -> int:
        return sum(c.steps for c in self.cells)


def grid(tasks: Iterable[str], arms: Sequence[Arm], seeds: int | Sequence[int],
         steps: int | dict[str, int], task_args: dict[str, dict[str, Any]] | None = None) -> tuple[Cell, ...]:
    """Every (task, arm, seed), in that order; ``steps`` per task when a dict."""
    seed_list = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    if not seed_list:
        raise ValueError("a grid needs at least one seed")
    labels = [a.label for a in arms]
    if len(set(labels)) != len(labels):
        raise ValueError(f"arm labels must differ: {labels}")
    cells = []
    for task in tasks:
        n = check_int(f"steps for {task}", steps[task] if isinstance(steps, dict) else steps, 1)
        targs = tuple(sorted((task_args or {}).get(task, {}).items()))
        for arm in arms:
            for s in seed_list:
                cells.append(Cell(task=task, arm=arm, seed=int(s), steps=int(n), task_args=targs))
    return tuple(cells)


# --------------------------------------------------------------------------------------------
# Running


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError):
        return None
    return data if isinstance(data, dict) else None


def _check_matches(cell: Cell, folder: Path) -> None:
    """A finished copy must be of this cell: a grid run again with other settings must not
    silently mix old runs into the new report."""
    cfg = _read_json(folder / "config.json") or {}
    cfg = with_older_runs(cfg)  # as Config.from_json reads it
    want = cell.expected_config()
    bad = {k: (cfg.get(k), v) for k, v in want.items() if cfg.get(k) != v}
    if bad:
        diff = ", ".join(f"{k}: {a!r} there, {b!r} here" for k, (a, b) in sorted(bad.items()))
        raise ValueError(f"{folder} holds a different run ({diff}); use another results folder or remove it")


def is_finished(cell: Cell, results: Path) -> bool:
    """True when the cell's artifacts (with ``summary.json``) are in ``results``."""
    folder = cell.result_dir(results)
    if not (folder / "summary.json").is_file():
        return False
    _check_matches(cell, folder)
    return True


def copy_artifacts(run_dir: Path, dest: Path) -> Path:
    """Copy a finished run's small artifacts into ``dest`` (replaced as a whole: written beside
    it, then renamed, so a crash leaves the old copy or the new one)."""
    run_dir, dest = Path(run_dir), Path(dest)
    tmp = dest.with_name(f".{dest.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "designs").mkdir(parents=True)
    for name in ARTIFACTS:
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, tmp / name)
    designs = run_dir / "designs"
    if designs.is_dir():
        for p in sorted(designs.iterdir()):
            if p.is_file() and p.suffix in DESIGN_SUFFIXES:
                shutil.copy2(p, tmp / "designs" / p.name)
    if dest.exists():
        old = dest.with_name(f".{dest.name}.old")
        if old.exists():
            shutil.rmtree(old)
        dest.rename(old)
        tmp.rename(dest)
        shutil.rmtree(old)
    else:
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp.rename(dest)
    return dest


def _git_commit(paths: Sequence[Path], message: str, log: Callable[[str], None]) -> None:
    """Commit ``paths`` (only them) in the repository that holds them; retried if git is busy."""
    cwd = Path(paths[0]).resolve().parent
    for attempt in range(5):
        add = subprocess.run(["git", "add", "--", *map(str, paths)], cwd=cwd, capture_output=True, text=True)
        if add.returncode == 0:
            done = subprocess.run(["git", "commit", "-q", "-m", message, "--", *map(str, paths)], cwd=cwd,
                                  capture_output=True, text=True)
            if done.returncode == 0:
                return
            err = done.stderr or done.stdout
        else:
            err = add.stderr
        if "index.lock" not in err:
            log(f"git commit failed: {err.strip()}")
            return
        time.sleep(1.0 + attempt)
    log("git commit failed: the repository stayed locked")


def core_groups(cores: Sequence[int], jobs: int) -> list[tuple[int, ...]] | None:
    """``jobs`` disjoint shares of ``cores``, as equal as possible (the first ones one core larger),
    one per run going at a time; None when there are fewer cores than jobs (no pinning)."""
    check_int("jobs", jobs, 1)
    cores = sorted(cores)
    if len(cores) < jobs:
        return None
    size, extra = divmod(len(cores), jobs)
    out, start = [], 0
    for j in range(jobs):
        n = size + (1 if j < extra else 0)
        out.append(tuple(cores[start:start + n]))
        start += n
    return out


def shared_run(cell: Cell, shared: Sequence[tuple[Experiment, Path]]) -> Path | None:
    """The artifacts of a finished run of another grid that is this very run, if any."""
    for other, folder in shared:
        for c in other.cells:
            if c.identity != cell.identity:
                continue
            try:
                if is_finished(c, folder):
                    return c.result_dir(folder)
            except ValueError:  # that folder holds some other run: not this one
                continue
    return None


def cell_status(cell: Cell, results: Path, shared: Sequence[tuple[Experiment, Path]] = ()) -> tuple[str, Path | None]:
    """``("finished", None)`` when the cell's artifacts are in ``results``, ``("to copy", folder)``
    when another grid in ``shared`` has finished this very run in ``folder``, else
    ``("to run", None)``. ValueError when ``results`` holds another run in the cell's place."""
    if is_finished(cell, results):
        return "finished", None
    source = shared_run(cell, shared)
    return ("to run", None) if source is None else ("to copy", source)


def run_experiment(exp: Experiment, results: Path, scratch: Path, jobs: int = 2, commit: bool = False,
                   log: Callable[[str], None] = print, python: str = sys.executable,
                   shared: Sequence[tuple[Experiment, Path]] = (), progress_every: float = 600.0,
                   learner_device: str | None = None) -> list[str]:
    """Train every unfinished cell (``jobs`` at a time), copy each finished run's artifacts into
    ``results`` and (``commit``) commit them; returns the keys of the cells that failed. Every
    ``progress_every`` seconds without a run finishing, one :func:`edison.launch.progress_line` is logged.
    ``learner_device`` (``"cpu"``, ``"cuda"``; None: each run's own, ``cpu`` for a new one) is
    where the runs started or resumed here run their PPO updates.

    ``shared`` lists other grids with their results folders: a cell that is the same run as a
    finished cell of one of them (same task, method, overrides, seed, budget and task arguments;
    :attr:`Cell.identity`) takes a copy of its artifacts instead of training again."""
    results, scratch = Path(results), Path(scratch)
    check_int("jobs", jobs, 1)
    if not progress_every > 0:
        raise ValueError(f"progress_every must be > 0 seconds (got {progress_every})")
    todo = []
    for c in exp.cells:
        status, source = cell_status(c, results, shared)
        if status == "to run":
            todo.append(c)
        if status != "to copy":
            continue
        dest = copy_artifacts(source, c.result_dir(results))
        where = os.path.relpath(source, results.parent)
        log(f"{c.key}: the same run as {where}, copied")
        if commit:
            _git_commit([dest], f"{exp.title}: {c.key} is the same run as {where} (copied, not retrained)", log)
    # Seed-major: every method's first seed before any second seed, so a grid cut short compares alike.
    todo.sort(key=lambda c: c.seed)
    done_steps = sum(c.steps for c in exp.cells if c not in todo)
    log(f"{exp.name}: {len(exp.cells)} runs, {len(exp.cells) - len(todo)} finished, {len(todo)} to go "
        f"({sum(c.steps for c in todo):,} env steps; {done_steps:,} done), {jobs} at a time")
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    # Each run at a time gets its own share of the cores, so that its "auto" workers and threads
    # (resolved from its CPU affinity) fill its share and the runs do not oversubscribe the machine.
    shares: queue.Queue = queue.Queue()
    groups = core_groups(cpu_affinity() or [], jobs)  # no affinity on this platform: runs share every core
    for g in groups or [None] * jobs:
        shares.put(g)
    if groups is not None and jobs > 1 and todo:
        log("cores per run: " + ", ".join(",".join(map(str, g)) for g in groups))
    procs = TrainProcesses(python)

    def one(cell: Cell) -> tuple[Cell, int, float]:
        folder = cell.scratch_dir(scratch)
        folder.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        if not (folder / "summary.json").is_file():
            share = shares.get()
            try:
                with open(folder.parent / f"seed{cell.seed}.log", "a") as fh:
                    proc = procs.start(cell.train_args(folder, learner_device), fh, env, share, run=cell.run_ref(scratch))
                    if proc is None:  # the grid was interrupted before this run started
                        return cell, None, 0.0
                    rc = procs.wait(proc)
            finally:
                shares.put(share)
            if rc != 0:
                return cell, rc, time.time() - t0
        dest = copy_artifacts(folder, cell.result_dir(results))
        if commit:
            _git_commit([dest], f"{exp.title}: {cell.task} {cell.label} seed {cell.seed} finished "
                                f"({cell.steps:,} env steps)", log)
        return cell, 0, time.time() - t0

    failed = []
    # A SIGTERM (`kill`) stops the grid as a Ctrl-C does, where nothing else handles it.
    with interrupt.remembered(), ThreadPoolExecutor(max_workers=jobs) as pool:
        cell_of = {pool.submit(one, c): c for c in todo}
        pending = set(cell_of)
        finished = 0
        try:
            while pending:
                done, pending = wait(pending, timeout=progress_every, return_when=FIRST_COMPLETED)
                if not done:
                    waiting = [cell_of[f].run_ref(scratch) for f in pending if not f.running()]  # not started yet
                    now_running = procs.running()
                    if now_running:
                        log(launch.progress_line(now_running, waiting, time.time()))
                    continue
                for fut in sorted(done, key=lambda f: cell_of[f].key):
                    cell, rc, dt = fut.result()
                    finished += 1
                    status = "done" if rc == 0 else f"FAILED (exit {rc}; see {cell.scratch_dir(scratch).parent}/seed{cell.seed}.log)"
                    log(f"[{finished}/{len(todo)}] {cell.key} {status} in {dt:.0f}s")
                    if rc != 0:
                        failed.append(cell.key)
        except BaseException:  # Ctrl-C (or an error here): start nothing more, stop what runs
            for fut in pending:
                fut.cancel()
            procs.stop(log)
            raise
    return failed


# --------------------------------------------------------------------------------------------
# Reporting


def _fmt(x: float) -> str:
    if x is None or not math.isfinite(x):
        return "–"
    return f"{x:.3g}" if abs(x) < 10 else f"{x:.1f}"


def _mean_std(values: Sequence[float]) -> tuple[float, float, int]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.std()), int(v.size)


def compare(a: Sequence[float], b: Sequence[float]) -> str:
    """``"better"``, ``"worse"`` or ``"no difference"`` for method ``a`` against ``b``: a
    difference of means within the larger of the two seeds' spreads (std) is no difference;
    fewer than two seeds on either side is ``"too few seeds"``."""
    ma, sa, na = _mean_std(a)
    mb, sb, nb = _mean_std(b)
    if na < 2 or nb < 2:
        return "too few seeds"
    if abs(ma - mb) <= max(sa, sb):
        return "no difference"
    return "better" if ma > mb else "worse"


def _final(folder: Path, column: str) -> float:
    from edison.report.plots import read_run

    return read_run(folder).final(column)


def _task_rows(exp: Experiment, task: str, results: Path, columns: Sequence[str]) -> list[list[str]]:
    cells = [c for c in exp.cells if c.task == task]
    ref = exp.reference
    values: dict[str, dict[str, list[float]]] = {}
    counts: dict[str, tuple[int, int]] = {}
    for label in exp.labels(task):
        mine = [c for c in cells if c.label == label]
        fin = [c for c in mine if (c.result_dir(results) / "summary.json").is_file()]
        counts[label] = (len(fin), len(mine))
        values[label] = {col: [_final(c.result_dir(results), col) for c in fin] for col in columns}
    rows = []
    for label in exp.labels(task):
        n_fin, n_all = counts[label]
        row = [label, f"{n_fin}/{n_all}"]
        for col in columns:
            m, s, n = _mean_std(values[label][col])
            row.append(f"{_fmt(m)} ± {_fmt(s)}" if n else "–")
        if ref is not None and ref in values and label != ref:
            row.append(", ".join(f"{col}: {compare(values[label][col], values[ref][col])}" for col in columns))
        else:
            row.append("reference" if label == ref else "")
        rows.append(row)
    return rows


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows]
    return out


def _p_sweep_figure(exp: Experiment, task: str, results: Path, column: str, path: Path) -> Path | None:
    """Final ``column`` against p for the ``fixed:p`` arms, the bandit (``edison``) as a band."""
    from edison.report.plots import new_figure, save_figure

    ps, means, stds, seeds = [], [], [], []
    bandit: list[float] = []
    for label in exp.labels(task):
        cells = [c for c in exp.cells if c.task == task and c.label == label
                 and (c.result_dir(results) / "summary.json").is_file()]
        vals = [_final(c.result_dir(results), column) for c in cells]
        name, p = parse_method(cells[0].arm.method) if cells else (None, None)
        if name == "fixed" and not cells[0].arm.sets and vals:
            m, s, _ = _mean_std(vals)
            ps.append(p), means.append(m), stds.append(s), seeds.append(vals)
        elif name == "edison" and not cells[0].arm.sets:
            bandit = vals
    if not ps:
        return None
    counts = sorted({len(v) for v in seeds})
    n_seeds = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    fig = new_figure((6.0, 4.6))
    ax = fig.add_subplot(1, 1, 1)
    # every seed's value too: with few seeds a mean hides runs that top out and runs that do not
    px = [p for p, v in zip(ps, seeds) for _ in v]
    ax.scatter(px, [x for v in seeds for x in v], s=14, color="0.45", alpha=0.7, zorder=3, label="each seed")
    order = np.argsort(ps)
    ps, means, stds = (np.asarray(v, dtype=float)[order] for v in (ps, means, stds))
    ax.errorbar(ps, means, yerr=stds, marker="o", capsize=3,
                label=f"fixed p (mean ± std over {n_seeds} seeds per p)")
    m, s, n = _mean_std(bandit)
    if n:
        ax.axhline(m, color="C3", label=f"edison bandit ({n} seeds)")
        ax.axhspan(m - s, m + s, color="C3", alpha=0.15, linewidth=0)
    ax.set_xlabel("p (probability of designing from scratch)")
    ax.set_ylabel(f"final {column.replace('_', ' ')}")
    ax.set_title(f"{task}: final {column.replace('_', ' ')} against p")
    ax.grid(True, alpha=0.3)
    # below the axes: inside, "best" still covered a seed's point when the points fill the panel
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize="small")
    fig.tight_layout()
    return save_figure(fig, path)


def _p_time_figure(exp: Experiment, results: Path, path: Path, label: str = "edison") -> Path | None:
    """The bandits' mean p and the fraction actually designed from scratch against env steps,
    one panel per task, for the arm ``label``."""
    from edison.report.plots import aggregate, new_figure, read_run, save_figure

    tasks = [t for t in exp.tasks if label in exp.labels(t)]
    if not tasks:
        return None
    fig = new_figure((4.2 * len(tasks), 3.6))
    drawn = 0
    legend = False
    for j, task in enumerate(tasks):
        ax = fig.add_subplot(1, len(tasks), j + 1)
        runs = [read_run(c.result_dir(results)) for c in exp.cells if c.task == task and c.label == label]
        runs = [r for r in runs if r.n_rows]
        for column, color, name in (("p", "C0", "bandits' mean p"), ("frac_scratch", "C1", "fraction from scratch")):
            curves = []
            for r in runs:
                x, y = r.x(), r.column(column)
                ok = np.isfinite(x) & np.isfinite(y)
                if ok.any():
                    curves.append((x[ok], y[ok]))
            if not curves:
                continue
            grid_x = np.linspace(0, min(c[0][-1] for c in curves), 100)
            mean, std = aggregate(curves, grid_x)
            ax.plot(grid_x, mean, color=color, label=name)
            ax.fill_between(grid_x, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
            drawn += 1
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{task} ({len(runs)} seeds)", fontsize="small")
        ax.set_xlabel("env steps")
        ax.grid(True, alpha=0.3)
        if j == 0:
            ax.set_ylabel("p")
        if ax.get_lines() and not legend:  # on the first panel with curves (a task may have none yet)
            ax.legend(loc="best", fontsize="small")
            legend = True
    if not drawn:
        return None
    fig.tight_layout()
    return save_figure(fig, path)


def write_experiment_report(exp: Experiment, results: Path, command: str,
                            columns: Sequence[str] = ("eval_return", "top1_return"),
                            per_task_reports: bool = True, out: Path | None = None) -> Path:
    """``out/report.md`` (``out`` defaults to ``results``) over the finished part of the grid
    whose runs are in ``results``, plus a sweep report per task (in ``results``)."""
    from edison.report import write_report

    results = Path(results)
    out = Path(out) if out is not None else results
    out.mkdir(parents=True, exist_ok=True)
    rel = os.path.relpath(results, out)

    def link(p: str) -> str:
        return p if rel == "." else f"{rel}/{p}"

    done = [c for c in exp.cells if (c.result_dir(results) / "summary.json").is_file()]
    spent = [json.loads((c.result_dir(results) / "summary.json").read_text()) for c in done]  # their summaries
    n_fin = len(spent)
    steps = sorted({c.steps for c in exp.cells})
    lines = [f"# {exp.title}", "", "```", command, "```", "", exp.description, ""]
    lines.append(f"Grid: {len(exp.cells)} runs, {n_fin} finished. Budget per run: "
                 + ", ".join(f"{s:,} env steps ({100 * s / PAPER_STEPS:.2g} % of the paper's 50M)" for s in steps)
                 + f"; {exp.total_steps():,} env steps in all.")
    if spent:
        lines.append("")
        lines.append(("Finished so far" if n_fin < len(exp.cells) else "All runs")
                     + f": {sum(int(r.get('env_steps', 0)) for r in spent):,} env steps and "
                     f"{sum(int(r.get('reeval_steps', 0)) for r in spent):,} control steps of buffer re-evaluation, "
                     f"{sum(float(r.get('wall_s', 0.0)) for r in spent) / 3600:.1f} hours of training (the runs' own "
                     "wall times summed; a run copied from another grid counts here too).")
    lines.append("")
    lines.append("Values: mean ± std over the finished seeds (std with ddof 0) of the final from-scratch "
                 "evaluation (`eval_return`: the design policy's greedy design, then greedy control) and of the "
                 "top-1 design score (`top1_return`: the best re-evaluated buffered design). "
                 + (f"Verdicts compare each method with `{exp.reference}`: a difference of means within the "
                    "larger seed std is \"no difference\"." if exp.reference else ""))
    lines.append("")
    header = ["method", "seeds finished"] + [f"final {c}" for c in columns] + ["against " + (exp.reference or "–")]
    for task in exp.tasks:
        lines += [f"## {task}", ""]
        lines += _table(header, _task_rows(exp, task, results, columns))
        lines.append("")
        if exp.p_sweep:
            for col in columns:
                fig = _p_sweep_figure(exp, task, results, col, out / f"{task}_{col}_vs_p.png")
                if fig is not None:
                    lines += [f"![{task} {col} against p]({fig.name})", ""]
        task_dir = results / task
        # A task none of whose runs has finished gets no per-task report, and one left in its
        # folder (e.g. from runs since moved away) is not linked.
        finished = any(c.task == task for c in done)
        if per_task_reports and finished:
            write_report(task_dir)
        if finished and (task_dir / "report.md").is_file():
            lines += [f"Curves, per-seed numbers and best designs: [{task}/report.md]({link(task + '/report.md')})",
                      "", f"![{task} eval return]({link(task + '/eval_return.png')})", ""]
    if exp.p_time is not None:
        fig = _p_time_figure(exp, results, out / "p_over_time.png", label=exp.p_time)
        if fig is not None:
            lines += ["## p over time", "",
                      f"`{exp.p_time}`: the bandits' mean probability of designing from scratch and the fraction "
                      "of each iteration's trajectories that did, mean ± std over seeds.", "",
                      f"![p over time]({fig.name})", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
