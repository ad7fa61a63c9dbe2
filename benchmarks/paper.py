"""The EDiSon paper's experiments, one command each.

    python benchmarks/paper.py main        # Fig. 3/14: 4 robot tasks, edison / fixed:0.5 / transform2act
    python benchmarks/paper.py blocks      # Fig. 15: tetris and pattern, 4 methods, 5 seeds
    python benchmarks/paper.py psweep      # Fig. 6/16: fixed p = 0, 0.1, ..., 1 and the bandit
    python benchmarks/paper.py ablations   # Fig. 7/18: without bandit / exploitation / exploration / re-evaluation
    python benchmarks/paper.py ptime       # Fig. 17: p over time, from the main comparison's runs

Each writes ``report.md`` and plots into ``benchmarks/results/paper/<experiment>/`` (the exact
command at its top) and resumes an interrupted grid: finished runs (their small artifacts in
that folder) are not redone, interrupted ones resume from their checkpoints in ``--scratch``.
A run that another experiment has already finished with the same settings (task, method,
overrides, seed, budget) is copied from there, not trained again: the ablations' edison, p = 0.5,
p = 1 (transform2act) and p = 0 (exploit) arms on the block tasks are the block grid's runs.
``--commit`` commits each finished run's artifacts as soon as it finishes. ``--dry-run`` lists
the grid (finished, to copy from another experiment, to run) and trains nothing;
``--report-only`` rebuilds the report from what has finished. ``--tasks`` and ``--methods``
choose which of the grid's runs to train (or list); the report always covers the whole grid
(all its tasks and methods, with the ``--seeds`` and ``--steps`` given), so training a part of
it never drops the other parts' results from the report. Ctrl-C (or ``kill``) stops the
grid: the running runs stop as on a Ctrl-C (resumable from their last checkpoints) and the
waiting ones do not start. ``--learner-device cuda`` runs the PPO updates of the runs it
starts or resumes on a GPU (no setting of a run changes, so finished runs still count).

``--jobs`` splits the cores among the runs going at once, and a robot run's ``auto`` workers and
torch threads take its share: on two cores ``--jobs 2`` gives each run 1 × 1, ``--jobs 1`` 2 × 2.
A run is a function of its config, those counts included, so to train a committed run again
exactly, give it the share its ``config.json`` (and its report's per-seed table) records.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
from pathlib import Path

from edison.experiments import Arm, Experiment, grid, run_experiment, write_experiment_report

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results" / "paper"
ROBOTS = ("swimmer", "locomotion2d", "locomotion3d", "gapcrosser")
BLOCKS = ("tetris", "pattern")
BLOCK_STEPS = {"tetris": 300_000, "pattern": 150_000}
ROBOT_STEPS = 2_000_000
#: The robot task of the p sweep and the ablations: Swimmer is in both of the paper's figures (Fig. 16b, 18)
#: and the cheapest robot to train here.
ABLATION_ROBOT = "swimmer"

EDISON = Arm("edison", "edison")
T2A = Arm("transform2act", "transform2act")
FIXED_HALF = Arm("fixed:0.5", "fixed:0.5")
EXPLOIT = Arm("exploit", "exploit")


def _steps(tasks, robot_steps: int, block_steps: dict[str, int], override: int | None) -> dict[str, int]:
    if override is not None:
        return {t: override for t in tasks}
    return {t: block_steps[t] if t in block_steps else robot_steps for t in tasks}


def experiments(seeds: int | None = None, steps: int | None = None, tasks: list[str] | None = None) -> dict[str, Experiment]:
    """The five experiments; ``seeds``/``steps``/``tasks`` override the defaults (a smaller grid)."""

    def pick(default):
        chosen = [t for t in default if tasks is None or t in tasks]
        return chosen or list(default)

    main_tasks = pick(ROBOTS)
    main = Experiment(
        name="main", reference="transform2act", p_time="edison",
        title="Main comparison (paper Fig. 3 / 14)",
        description="Robot co-design on the four MuJoCo tasks: EDiSon's bandits against a fixed p = 0.5 and "
                    "Transform2Act (always designing from scratch).",
        cells=grid(main_tasks, [EDISON, FIXED_HALF, T2A], seeds or 3, _steps(main_tasks, ROBOT_STEPS, {}, steps)))
    block_tasks = pick(BLOCKS)
    blocks = Experiment(
        name="blocks", reference="transform2act",
        title="Block tasks (paper Fig. 15)",
        description="Tetris and Pattern Matching: EDiSon, fixed p = 0.5, Transform2Act and exploitation only.",
        cells=grid(block_tasks, [EDISON, FIXED_HALF, T2A, EXPLOIT], seeds or 5,
                   _steps(block_tasks, ROBOT_STEPS, BLOCK_STEPS, steps)))
    sweep_tasks = pick(BLOCKS + (ABLATION_ROBOT,))
    fixed = [Arm(f"fixed:{p / 10:.1f}", f"fixed:{p / 10:.1f}") for p in range(11)]
    psweep = Experiment(
        name="psweep", reference="edison", p_sweep=True,
        title="Fixed-p sweep (paper Fig. 6 / 16)",
        description="A fixed probability p of designing from scratch, p = 0, 0.1, ..., 1, against the bandit.",
        cells=grid(sweep_tasks, fixed + [EDISON], seeds or 3, _steps(sweep_tasks, ROBOT_STEPS, BLOCK_STEPS, steps)))
    abl_tasks = pick(BLOCKS + (ABLATION_ROBOT,))
    ablations = Experiment(
        name="ablations", reference="edison",
        title="Ablations (paper Fig. 7 / 18)",
        description="EDiSon without the bandit (fixed p = 0.5), without exploitation (p = 1: always from scratch), "
                    "without exploration (p = 0: always from the buffer) and without re-evaluating the buffer.",
        cells=grid(abl_tasks, [EDISON, Arm("no-bandit", "fixed:0.5"), Arm("no-exploitation", "transform2act"),
                               Arm("no-exploration", "exploit"),
                               Arm("no-reevaluation", "edison", ("reeval_every=0",))],
                   seeds or 3, _steps(abl_tasks, ROBOT_STEPS, BLOCK_STEPS, steps)))
    ptime = Experiment(
        name="ptime", p_time="edison", reference=None,
        title="p over time (paper Fig. 17)",
        description="How often EDiSon designs from scratch as training goes on, per task, from the main "
                    "comparison's runs (`python benchmarks/paper.py main` trains them).",
        cells=tuple(c for c in main.cells if c.label == "edison"))
    return {e.name: e for e in (main, blocks, psweep, ablations, ptime)}


def grid_command(args: argparse.Namespace, out: Path) -> str:
    """The command that trains the grid a report covers, as the report quotes it: the options
    that shape the grid (experiment, seeds, steps) and a results folder other than the default
    (relative to the repository where it lies inside it). ``--tasks`` and ``--methods`` pick the
    part of the grid to train, and the report covers all of it, so they stay out; so do where
    checkpoints go, how many runs go at a time, where they update and whether runs are
    committed, which change no setting (and no machine's paths belong in a report)."""
    parts = ["python", "benchmarks/paper.py", args.experiment]
    for flag in ("seeds", "steps"):
        if getattr(args, flag) is not None:
            parts += [f"--{flag}", str(getattr(args, flag))]
    if args.results is not None and out.resolve() != (RESULTS / args.experiment).resolve():
        try:
            shown = str(out.resolve().relative_to(ROOT.parent))
        except ValueError:
            shown = str(out)
        parts += ["--results", shown]
    return " ".join(shlex.quote(p) for p in parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("experiment", choices=["main", "blocks", "psweep", "ablations", "ptime"])
    ap.add_argument("--seeds", type=int, default=None, help="seeds per method (default: the experiment's)")
    ap.add_argument("--steps", type=int, default=None, help="env steps per run, every task (default: per task)")
    ap.add_argument("--tasks", default=None,
                    help="comma-separated subset of the experiment's tasks to train (the report covers all)")
    ap.add_argument("--methods", default=None,
                    help="comma-separated subset of the experiment's method labels to train (the report covers all)")
    ap.add_argument("--jobs", type=int, default=2, help="runs at a time (default 2: both cores of a small machine)")
    ap.add_argument("--results", type=Path, default=None,
                    help="artifacts and report folder (default benchmarks/results/paper/<experiment>)")
    ap.add_argument("--scratch", type=Path, default=None,
                    help="full run folders with checkpoints (default runs/paper/<experiment>)")
    ap.add_argument("--commit", action="store_true", help="git-commit each finished run's artifacts")
    ap.add_argument("--learner-device", choices=["cpu", "cuda"], default=None,
                    help="where the runs started or resumed now run their PPO updates (default: a new run's "
                         "cpu, a resumed run's own); rollouts sample on the CPU cores either way")
    ap.add_argument("--progress-every", type=float, default=600.0, metavar="SECONDS",
                    help="seconds between progress lines while runs train (default 600)")
    ap.add_argument("--dry-run", action="store_true",
                    help="list the grid: what is finished, what is copied from another experiment, "
                         "what is left to run; train nothing")
    ap.add_argument("--report-only", action="store_true", help="rebuild the report from finished runs")
    args = ap.parse_args(argv)
    if args.seeds is not None and args.seeds < 1:
        ap.error(f"--seeds must be >= 1 (got {args.seeds})")
    if args.steps is not None and args.steps < 1:
        ap.error(f"--steps must be >= 1 (got {args.steps})")
    if not args.progress_every > 0:
        ap.error(f"--progress-every must be > 0 seconds (got {args.progress_every})")
    if args.learner_device == "cuda" and not (args.dry_run or args.report_only):
        from edison.training import cuda_missing

        if why := cuda_missing():  # else every run of the grid would fail on it, one by one
            ap.error(f"--learner-device cuda needs a CUDA GPU, and {why}; leave it out to update on the CPU")
    tasks = [t.strip() for t in args.tasks.split(",")] if args.tasks else None
    whole = experiments(args.seeds, args.steps)[args.experiment]  # what the report covers
    exp = whole  # what this command trains: the cells of the tasks and methods asked for
    if tasks is not None:
        if set(tasks) - set(whole.tasks):
            ap.error(f"--tasks {args.tasks}: {args.experiment} runs on {', '.join(whole.tasks)}")
        exp = dataclasses.replace(exp, cells=tuple(c for c in exp.cells if c.task in tasks))
    if args.methods:
        labels = [m.strip() for m in args.methods.split(",")]
        known = {c.label for c in exp.cells}
        if set(labels) - known:
            ap.error(f"--methods {args.methods}: {args.experiment} has {', '.join(sorted(known))}")
        exp = dataclasses.replace(exp, cells=tuple(c for c in exp.cells if c.label in labels))
    out = args.results or RESULTS / exp.name
    command = grid_command(args, out)
    source = out
    if exp.name == "ptime":
        # A view of the main comparison: its runs are trained (and found) there.
        source = (args.results.parent / "main") if args.results else RESULTS / "main"
    scratch = args.scratch or Path("runs") / "paper" / ("main" if exp.name == "ptime" else exp.name)
    # A run another experiment has finished with the same settings is copied, not redone
    # (e.g. the block tasks' edison and fixed:0.5 runs in the ablations and the p sweep).
    everything = experiments()
    shared = [(everything[name], source.parent / name) for name in everything
              if name not in (exp.name, "ptime")]
    if args.dry_run:
        from edison.experiments import cell_status

        counts = {"finished": 0, "to copy": 0, "to run": 0, "other": 0}
        train_steps = 0
        for c in exp.cells:
            why = ""
            try:
                status, copy_from = cell_status(c, source, shared)
                if copy_from is not None:
                    why = f"  (the same run as {os.path.relpath(copy_from, source.parent)})"
            except ValueError as err:  # the folder holds another run (e.g. from an older version)
                status, why = "other", f"  ({err})"
            counts[status] += 1
            train_steps += c.steps if status == "to run" else 0
            print(f"{status:<8}  {c.key}  {c.steps:,} steps"
                  + (f"  --set {' '.join(c.arm.sets)}" if c.arm.sets else "") + why)
        print(f"{len(exp.cells)} runs, {exp.total_steps():,} env steps: "
              + ", ".join(f"{n} {k}" for k, n in counts.items() if n)
              + f" ({train_steps:,} env steps to train)")
        return 0
    failed = []
    if not args.report_only:
        try:
            failed = run_experiment(exp, source, scratch, jobs=args.jobs, commit=args.commit, shared=shared,
                                    progress_every=args.progress_every, learner_device=args.learner_device)
        except ValueError as err:  # a results folder holding other runs: say so, train nothing
            print(f"paper.py {exp.name}: {err}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"paper.py {exp.name}: interrupted; the same command resumes the grid "
                  "(finished runs are kept, stopped ones continue from their checkpoints)", file=sys.stderr)
            return 130
    report = write_experiment_report(whole, source, command, out=out, per_task_reports=exp.name != "ptime")
    print(f"report: {report}")
    if failed:
        print(f"{len(failed)} runs failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
