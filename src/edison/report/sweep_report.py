"""A markdown report with figures for a sweep folder.

A sweep folder holds runs at ``SWEEP/runs/<label>/seed<k>/`` (``label`` is the method label,
e.g. ``edison``, ``transform2act``, ``fixed:0.5``, ``exploit``). :func:`write_report` writes
into ``SWEEP/``::

    report.md                 tables per method and per seed, figures embedded
    eval_return.png           learning curves, mean ± std over seeds (smoothed over 5 points)
    top1_return.png
    p.png                     p (the bandits' mean probability of arm 0) and frac_scratch
    eval_<suite>.png          one per extra evaluation suite column in metrics.csv
    best_designs.png          best design of each seed, one row per method

Aggregates in the per-method table are over the *finished* seeds (those with
``summary.json``); a method without any finished seed is summarised from the last logged
values of its unfinished seeds instead, and marked so.

Command line: ``python -m edison.report.sweep_report SWEEP [--threshold T]``.
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.image import imread

from edison.report.plots import RunData, new_figure, plot_curves, read_run, save_figure, suite_columns

__all__ = ["discover_runs", "steps_to_threshold", "write_report", "main"]

_METHOD_ORDER = ("edison", "transform2act", "fixed", "exploit")


# --------------------------------------------------------------------------------------------
# Discovery and per-run numbers


def _label_key(label: str) -> tuple:
    """Known methods first in a fixed order (``fixed:<p>`` by p), then the rest by name."""
    base, _, arg = label.partition(":")
    rank = _METHOD_ORDER.index(base) if base in _METHOD_ORDER else len(_METHOD_ORDER)
    try:
        num = float(arg) if arg else -math.inf
    except ValueError:
        num = math.inf
    return (rank, base if rank == len(_METHOD_ORDER) else "", num, label)


def _seed_key(run: RunData) -> tuple:
    seed = run.seed
    return (seed is None, seed if seed is not None else 0, run.path.name)


def discover_runs(sweep_dir: str | Path) -> dict[str, list[RunData]]:
    """Runs under ``sweep_dir/runs/<label>/seed*/``, grouped by label, seeds in order.

    Raises :class:`ValueError` when there is no run at all.
    """
    sweep_dir = Path(sweep_dir)
    runs_dir = sweep_dir / "runs"
    groups: dict[str, list[RunData]] = {}
    if runs_dir.is_dir():
        for label_dir in runs_dir.iterdir():
            if not label_dir.is_dir():
                continue
            runs = [read_run(d) for d in label_dir.glob("seed*") if d.is_dir()]
            if runs:
                groups[label_dir.name] = sorted(runs, key=_seed_key)
    if not groups:
        raise ValueError(
            f"no runs found in sweep folder {sweep_dir}: expected run folders at "
            f"{runs_dir}/<label>/seed<k>/"
        )
    return {label: groups[label] for label in sorted(groups, key=_label_key)}


def steps_to_threshold(run: RunData, threshold: float) -> float:
    """Env steps at the first metrics row whose ``eval_return >= threshold``; NaN if never."""
    y = run.column("eval_return")
    x = run.x()
    hits = np.flatnonzero(np.isfinite(y) & (y >= threshold))
    if hits.size == 0 or hits[0] >= x.size:
        return float("nan")
    return float(x[hits[0]])


def _wall_s(run: RunData) -> float:
    return run.final("wall_s")


def _steps_per_s(run: RunData) -> float:
    rate = run.final("env_steps_per_s")
    if math.isfinite(rate):
        return rate
    steps, wall = run.final("env_steps"), _wall_s(run)
    return steps / wall if math.isfinite(steps) and math.isfinite(wall) and wall > 0 else math.nan


def _extra_suites(groups: dict[str, list[RunData]]) -> list[str]:
    seen: dict[str, None] = {}
    for runs in groups.values():
        for run in runs:
            for col in suite_columns(run.metrics):
                seen.setdefault(col, None)
    return list(seen)


# --------------------------------------------------------------------------------------------
# Formatting


def fmt(x: float) -> str:
    """3 decimals below 10 in magnitude, 1 decimal otherwise; ``n/a`` when not finite."""
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.3f}" if abs(x) < 10 else f"{x:.1f}"


def fmt_mean_std(values: Sequence[float]) -> str:
    vals = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if vals.size == 0:
        return "n/a"
    mean, std = float(vals.mean()), float(vals.std())
    decimals = 3 if abs(mean) < 10 else 1
    return f"{mean:.{decimals}f} ± {std:.{decimals}f}"


def fmt_steps(x: float) -> str:
    return str(int(round(x))) if x is not None and math.isfinite(x) else "n/a"


def _mean(values: Sequence[float]) -> float:
    vals = [v for v in values if math.isfinite(v)]
    return float(np.mean(vals)) if vals else math.nan


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> list[str]:
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return lines


def _median_steps(steps: Sequence[float]) -> str:
    """Median with "not reached" counted as infinitely many steps."""
    if not steps:
        return "n/a"
    arr = np.array([s if math.isfinite(s) else math.inf for s in steps], dtype=float)
    reached = int(np.isfinite(arr).sum())
    med = float(np.median(arr))
    text = fmt_steps(med) if math.isfinite(med) else "not reached"
    return f"{text} ({reached}/{arr.size} reached)"


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


# --------------------------------------------------------------------------------------------
# Figures


def _plot_best_designs(groups: dict[str, list[RunData]], path: Path) -> Path:
    labels = list(groups)
    n_cols = max(len(runs) for runs in groups.values())
    fig = new_figure((min(2.6 * n_cols, 26.0) + 0.4, 2.8 * len(labels) + 0.4))
    axes = np.atleast_2d(fig.subplots(len(labels), n_cols, squeeze=False))
    for r, label in enumerate(labels):
        runs = groups[label]
        for c in range(n_cols):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(runs):
                ax.axis("off")
                continue
            run = runs[c]
            picture = next((p for p in run.designs if p.name == "best_1.png"), None)
            if picture is None and run.designs:
                picture = run.designs[0]
            message = "no picture"
            if picture is not None:
                try:
                    ax.imshow(imread(picture))
                    message = ""
                except Exception:  # a half-written or corrupt file must not stop the report
                    message = "unreadable picture"
            if message:
                ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes,
                        color="0.4")
            seed = run.seed if run.seed is not None else run.path.name
            status = "" if run.finished else " (unfinished)"
            ax.set_title(f"{label} seed {seed}{status}\ntop-1 {fmt(run.final('top1_return'))}",
                         fontsize="small")
    fig.suptitle("best design per seed (rank 1)")
    fig.tight_layout()
    return save_figure(fig, path)


# --------------------------------------------------------------------------------------------
# Report


def write_report(sweep_dir: str | Path, threshold: float | None = None) -> Path:
    """Write ``report.md`` and its figures into ``sweep_dir``; return the path of report.md.

    ``threshold``: when given, a column with the median env steps to reach an eval return of
    at least ``threshold`` (first metrics row with ``eval_return >= threshold``), where a seed
    that never reaches it counts as "not reached" (infinitely many steps) in the median.
    """
    sweep_dir = Path(sweep_dir)
    groups = discover_runs(sweep_dir)
    suites = _extra_suites(groups)

    # figures
    figures: list[tuple[str, str]] = []
    curve_specs = [("eval_return", "eval return (designed from scratch)", None),
                   ("top1_return", "top-1 return (best buffered design)", None),
                   ("p", "designing from scratch: p (solid), fraction of trajectories (dashed)",
                    ("frac_scratch", "fraction from scratch"))]
    curve_specs += [(s, f"eval return ({s[len('eval_'):].replace('_', ' ')})", None) for s in suites]
    for column, ylabel, dashed in curve_specs:
        name = f"{_safe_name(column)}.png"
        plot_curves(groups, column, ylabel, sweep_dir / name, dashed=dashed)
        figures.append((ylabel, name))
    _plot_best_designs(groups, sweep_dir / "best_designs.png")

    tasks = sorted({str(r.config["task"]) for runs in groups.values() for r in runs
                    if r.config.get("task") is not None})
    task = ", ".join(tasks) if tasks else sweep_dir.name

    # per-method table
    header = ["method", "seeds finished / total", "final eval return", "top-1 return"]
    header += [f"final {s}" for s in suites]
    if threshold is not None:
        header.append(f"median env steps to eval return ≥ {fmt(threshold)}")
    header += ["mean wall time per run (s)", "mean env steps / s"]
    method_rows = []
    partial = False
    for label, runs in groups.items():
        finished = [r for r in runs if r.finished]
        used = finished or runs
        mark = "" if finished else " †"
        partial = partial or not finished
        row: list[object] = [
            label + mark,
            f"{len(finished)}/{len(runs)}",
            fmt_mean_std([r.final("eval_return") for r in used]),
            fmt_mean_std([r.final("top1_return") for r in used]),
        ]
        row += [fmt_mean_std([r.final(s) for r in used]) for s in suites]
        if threshold is not None:
            row.append(_median_steps([steps_to_threshold(r, threshold) for r in used]))
        row += [fmt(_mean([_wall_s(r) for r in used])), fmt(_mean([_steps_per_s(r) for r in used]))]
        method_rows.append(row)

    # per-seed table
    has_design_text = any(r.summary and r.summary.get("best_design") for runs in groups.values()
                          for r in runs)
    seed_header = ["method", "seed", "status", "final eval return", "top-1 return"]
    if threshold is not None:
        seed_header.append(f"env steps to ≥ {fmt(threshold)}")
    seed_header += ["env steps", "wall_s"]
    # A run is a function of its config, workers and torch threads included ("auto" sizes them to
    # the cores the run was given), so the same seed with other counts is another run.
    has_cores = any("workers" in r.config for runs in groups.values() for r in runs)
    if has_cores:
        seed_header.append("workers × torch threads")
    if has_design_text:
        seed_header.append("best design")
    seed_rows = []
    for label, runs in groups.items():
        for r in runs:
            row = [label, r.seed if r.seed is not None else r.path.name,
                   "finished" if r.finished else "unfinished",
                   fmt(r.final("eval_return")), fmt(r.final("top1_return"))]
            if threshold is not None:
                s = steps_to_threshold(r, threshold)
                row.append(fmt_steps(s) if math.isfinite(s) else "not reached")
            row += [fmt_steps(r.final("env_steps")), fmt(_wall_s(r))]
            if has_cores:
                cores = r.config.get("workers"), r.config.get("torch_threads", 1)
                row.append("–" if cores[0] is None else f"{cores[0]} × {cores[1]}")
            if has_design_text:
                row.append((r.summary or {}).get("best_design") or "")
            seed_rows.append(row)

    n_runs = sum(len(runs) for runs in groups.values())
    n_finished = sum(r.finished for runs in groups.values() for r in runs)
    lines = [f"# Sweep report: {task}", ""]
    lines.append(f"Sweep folder `{sweep_dir.name}`: {len(groups)} method(s), {n_runs} run(s), "
                 f"{n_finished} finished.")
    lines.append("")
    lines.append("## Results per method")
    lines.append("")
    lines.append("Mean ± std over finished seeds (std over seeds, ddof 0). Final values are from "
                 "`summary.json`.")
    lines.append("")
    lines += _table(header, method_rows)
    if partial:
        lines += ["", "† no finished seed: values are the last logged ones of unfinished runs."]
    if threshold is not None:
        lines += ["", f"A seed reaches the threshold at the first evaluation with eval return ≥ "
                      f"{fmt(threshold)}; seeds that never do count as not reached in the median."]
    lines += ["", "## Results per seed", ""]
    lines.append("Unfinished runs show their last logged values.")
    lines.append("")
    lines += _table(seed_header, seed_rows)
    lines += ["", "## Learning curves", ""]
    lines.append("Mean over seeds with a ±1 std band; each seed smoothed with a trailing moving "
                 "average over 5 points before averaging.")
    lines.append("")
    for ylabel, name in figures:
        lines += [f"![{ylabel}]({name})", ""]
    lines += ["## Best designs", "", "![best designs](best_designs.png)", ""]

    report = sweep_dir / "report.md"
    report.write_text("\n".join(lines))
    return report


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Write report.md and figures for a sweep folder.")
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument("--threshold", type=float, default=None,
                        help="eval return for the steps-to-threshold column")
    args = parser.parse_args(argv)
    print(write_report(args.sweep_dir, threshold=args.threshold))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
