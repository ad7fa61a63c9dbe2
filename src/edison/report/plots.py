"""Reading run folders and plotting learning curves.

A run folder, as written by the trainer, holds::

    config.json          resolved config (task, method, p, seed, steps, ...)
    metrics.csv          one row per training iteration, header first; empty cell = no value
    summary.json         final numbers; absent while the run is unfinished
    designs/best_<k>.png pictures of the best designs, rank 1 first (best_1.json beside them)

All figures are drawn on :class:`matplotlib.figure.Figure` objects with the Agg canvas
(headless, no ``pyplot`` global state), so plotting never needs a display and never leaks
figures in long training processes.
"""

from __future__ import annotations

import csv
import json
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 120
X_COLUMN = "env_steps"
MAX_GRID_POINTS = 400

__all__ = [
    "RunData",
    "aggregate",
    "label_colors",
    "moving_average",
    "new_figure",
    "plot_curves",
    "plot_run",
    "read_metrics",
    "read_run",
    "save_figure",
]


# --------------------------------------------------------------------------------------------
# Reading


def _to_float(value: Any) -> float:
    """A number from a CSV cell or JSON value; anything that is not a number becomes NaN."""
    if value is None:
        return float("nan")
    if isinstance(value, (bool, int, float, np.integer, np.floating)):
        return float(value)
    if isinstance(value, str):
        text = value.strip()
        if not text:
            return float("nan")
        try:
            return float(text)
        except ValueError:
            return float("nan")
    return float("nan")


def read_metrics(run_dir: str | Path) -> dict[str, np.ndarray]:
    """Columns of ``run_dir/metrics.csv`` as float arrays of equal length.

    Empty or non-numeric cells, and cells missing from short rows, are NaN. A missing file gives
    an empty dict; a header-only file gives zero-length arrays.
    """
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        return {}
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if not header:
            return {}
        names = [h.strip() for h in header]
        rows = [row for row in reader if any(cell.strip() for cell in row)]
    columns: dict[str, np.ndarray] = {}
    for j, name in enumerate(names):
        if not name or name in columns:
            continue
        columns[name] = np.array(
            [_to_float(row[j]) if j < len(row) else float("nan") for row in rows], dtype=float
        )
    return columns


def _read_json(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError):
        return None
    return data if isinstance(data, dict) else None


def _design_sort_key(path: Path) -> tuple[int, str]:
    m = re.fullmatch(r"best_(\d+)", path.stem)
    return (int(m.group(1)) if m else 1 << 30, path.name)


@dataclass
class RunData:
    """Everything the report needs from one run folder."""

    path: Path
    config: dict[str, Any]
    metrics: dict[str, np.ndarray]
    summary: dict[str, Any] | None
    designs: list[Path] = field(default_factory=list)
    """Pictures of the best designs, rank 1 first (may be empty)."""

    @property
    def finished(self) -> bool:
        """A run is finished once it has written ``summary.json``."""
        return self.summary is not None

    @property
    def seed(self) -> int | None:
        """The seed, from the folder name ``seed<k>`` or else from the config."""
        m = re.fullmatch(r"seed(-?\d+)", self.path.name)
        if m:
            return int(m.group(1))
        seed = self.config.get("seed")
        try:
            return int(seed) if seed is not None else None
        except (TypeError, ValueError):
            return None

    @property
    def n_rows(self) -> int:
        return max((len(v) for v in self.metrics.values()), default=0)

    def column(self, name: str) -> np.ndarray:
        """A metrics column (all-NaN of the right length when the column is absent)."""
        if name in self.metrics:
            return self.metrics[name]
        return np.full(self.n_rows, np.nan)

    def x(self) -> np.ndarray:
        """Env steps per row (falls back to the iteration number when env steps are absent)."""
        if X_COLUMN in self.metrics:
            return self.metrics[X_COLUMN]
        if "iteration" in self.metrics:
            return self.metrics["iteration"]
        return np.arange(self.n_rows, dtype=float)

    def last(self, name: str) -> float:
        """The last finite value of a metrics column, NaN when there is none."""
        y = self.column(name)
        finite = y[np.isfinite(y)]
        return float(finite[-1]) if finite.size else float("nan")

    def final(self, name: str) -> float:
        """The final value: from ``summary.json`` when present there, else the last logged one."""
        if self.summary is not None and name in self.summary:
            value = _to_float(self.summary[name])
            if math.isfinite(value):
                return value
        return self.last(name)


def read_run(run_dir: str | Path) -> RunData:
    """Read one run folder. Missing files give empty config/metrics and ``summary=None``."""
    path = Path(run_dir)
    designs_dir = path / "designs"
    designs = (
        sorted((p for p in designs_dir.glob("best_*.png") if p.is_file()), key=_design_sort_key)
        if designs_dir.is_dir()
        else []
    )
    return RunData(
        path=path,
        config=_read_json(path / "config.json") or {},
        metrics=read_metrics(path),
        summary=_read_json(path / "summary.json"),
        designs=designs,
    )


# --------------------------------------------------------------------------------------------
# Pure numerics


def moving_average(y: Sequence[float] | np.ndarray, window: int = 5) -> np.ndarray:
    """Trailing moving average that ignores NaNs and keeps the length.

    ``out[i]`` is the mean of the finite values among ``y[max(0, i - window + 1) : i + 1]``
    (so the first points average over fewer values), and NaN when that slice holds no finite
    value. ``window <= 1`` returns a float copy of ``y``.
    """
    y = np.asarray(y, dtype=float).ravel()
    if window <= 1 or y.size == 0:
        return y.copy()
    finite = np.isfinite(y)
    values = np.where(finite, y, 0.0)
    csum = np.concatenate([[0.0], np.cumsum(values)])
    ccount = np.concatenate([[0], np.cumsum(finite)])
    hi = np.arange(1, y.size + 1)
    lo = np.maximum(hi - window, 0)
    total = csum[hi] - csum[lo]
    count = ccount[hi] - ccount[lo]
    out = np.full(y.size, np.nan)
    ok = count > 0
    out[ok] = total[ok] / count[ok]
    return out


def aggregate(
    curves: Sequence[tuple[Sequence[float], Sequence[float]]], grid: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over seeds of curves interpolated onto a common x grid.

    Each curve ``(x, y)`` loses its non-finite points, is sorted by x (duplicate x keep their
    last value) and is linearly interpolated onto ``grid`` only inside ``[x_min, x_max]``; grid
    points outside that range are NaN for that curve (no extrapolation). Returns
    ``(nanmean, nanstd)`` over curves per grid point (population std, ``ddof=0``), NaN where no
    curve covers the point.
    """
    grid = np.asarray(grid, dtype=float).ravel()
    stacked = np.full((max(len(curves), 1), grid.size), np.nan)
    for i, (x, y) in enumerate(curves):
        x = np.asarray(x, dtype=float).ravel()
        y = np.asarray(y, dtype=float).ravel()
        n = min(x.size, y.size)
        x, y = x[:n], y[:n]
        keep = np.isfinite(x) & np.isfinite(y)
        x, y = x[keep], y[keep]
        if x.size == 0:
            continue
        order = np.argsort(x, kind="stable")
        x, y = x[order], y[order]
        # keep the last value for repeated x
        last = np.append(x[1:] != x[:-1], True)
        x, y = x[last], y[last]
        inside = (grid >= x[0]) & (grid <= x[-1])
        stacked[i, inside] = np.interp(grid[inside], x, y)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(stacked, axis=0)
        std = np.nanstd(stacked, axis=0)
    return mean, std


# --------------------------------------------------------------------------------------------
# Figures


def new_figure(figsize: tuple[float, float]) -> Figure:
    """A figure on the Agg canvas, independent of pyplot."""
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = DPI) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def label_colors(labels: Sequence[str]) -> dict[str, Any]:
    """A stable colour per label, in the given order (tab10, then tab20 beyond ten labels)."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if len(labels) <= 10 else "tab20"]
    return {label: cmap(i % cmap.N) for i, label in enumerate(labels)}


def _curve(run: RunData, column: str, smooth: int) -> tuple[np.ndarray, np.ndarray]:
    """A run's (x, y) for one column with non-finite points dropped, then smoothed."""
    x, y = run.x(), run.column(column)
    n = min(x.size, y.size)
    x, y = x[:n], y[:n]
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    return x, moving_average(y, smooth)


def _grid(xs: Sequence[np.ndarray]) -> np.ndarray:
    """All x values seen (so every logged point lies on the grid), thinned when there are many."""
    if not xs:
        return np.zeros(0)
    allx = np.unique(np.concatenate(xs))
    if allx.size <= MAX_GRID_POINTS:
        return allx
    lin = np.linspace(allx[0], allx[-1], MAX_GRID_POINTS)
    ends = np.array([x[-1] for x in xs if x.size])  # keep each seed's end point on the grid
    return np.unique(np.concatenate([lin, ends]))


def _no_data(ax, text: str = "no data") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


def plot_curves(
    groups: Mapping[str, Sequence[RunData]],
    column: str,
    ylabel: str,
    path: str | Path,
    smooth: int = 5,
    *,
    title: str | None = None,
    dashed: tuple[str, str] | None = None,
) -> Path:
    """Learning curves of one metrics column, one line per label, saved as a PNG.

    Each seed's curve (NaN rows dropped) is smoothed with :func:`moving_average` over ``smooth``
    points, then the seeds of a label are interpolated onto a common env-steps grid with
    :func:`aggregate` up to the shortest seed's last point; the line is the mean and the band
    ±1 std. Labels without any value for
    the column are left out of the legend; a figure without data says so.

    ``dashed=(column, name)``: a second column drawn the same way as a dashed line in each
    label's colour (no band), e.g. the fraction designed from scratch next to ``p``.
    """
    fig = new_figure((7.0, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    colors = label_colors(list(groups))
    drawn = 0

    def mean_curve(runs, col):
        curves = [_curve(run, col, smooth) for run in runs]
        curves = [c for c in curves if c[0].size]
        if not curves:
            return None
        grid = _grid([c[0] for c in curves])
        # Stop where the shortest seed stops: past it the mean would be over fewer seeds and jump.
        grid = grid[grid <= min(c[0][-1] for c in curves)]
        mean, std = aggregate(curves, grid)
        ok = np.isfinite(mean)
        return (grid, mean, std, ok, len(curves)) if ok.any() else None

    for label, runs in groups.items():
        color = colors[label]
        got = mean_curve(runs, column)
        if got is not None:
            grid, mean, std, ok, n_seeds = got
            legend = f"{label} ({n_seeds} seed{'s' if n_seeds != 1 else ''})"
            marker = "o" if ok.sum() <= 3 else None
            ax.plot(grid[ok], mean[ok], color=color, label=legend, marker=marker, linewidth=1.6)
            sd = np.where(np.isfinite(std), std, 0.0)
            ax.fill_between(grid[ok], (mean - sd)[ok], (mean + sd)[ok], color=color, alpha=0.2,
                            linewidth=0)
            drawn += 1
        if dashed is not None:
            got = mean_curve(runs, dashed[0])
            if got is not None:
                grid, mean, _, ok, _ = got
                ax.plot(grid[ok], mean[ok], color=color, linestyle="--", linewidth=1.3,
                        marker="x" if ok.sum() <= 3 else None, label=f"{label}: {dashed[1]}")
                drawn += 1
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    if title is None:
        title = f"{ylabel}\n(mean ± std over seeds" + (f", smoothed over {smooth})" if smooth > 1 else ")")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if drawn:
        ax.legend(loc="best", fontsize="small")
    else:
        _no_data(ax)
    fig.tight_layout()
    return save_figure(fig, path)


def _plot_series(ax, run: RunData, columns: Sequence[tuple[str, str]], ylabel: str) -> None:
    any_drawn = False
    for column, label in columns:
        if column not in run.metrics:
            continue
        x, y = run.x(), run.column(column)
        n = min(x.size, y.size)
        keep = np.isfinite(x[:n]) & np.isfinite(y[:n])
        if not keep.any():
            continue
        marker = "o" if keep.sum() <= 3 else None
        ax.plot(x[:n][keep], y[:n][keep], label=label, marker=marker, linewidth=1.3)
        any_drawn = True
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if any_drawn:
        ax.legend(loc="best", fontsize="small")
    else:
        _no_data(ax)


def suite_columns(columns) -> list[str]:
    """The per-suite evaluation columns (``eval_<suite>``), not the headline or timing ones."""
    return [c for c in columns if c.startswith("eval_") and c not in ("eval_return", "eval_s")]


def plot_run(run_dir: str | Path) -> Path:
    """Write ``run_dir/curves.png``: a 2x2 overview of a single run, and return its path.

    Panels: eval and top-1 return (plus any ``eval_<suite>`` columns), train return,
    p and fraction of designs from scratch, env steps per second. Raw logged values, NaN rows
    skipped; never fails on missing files or columns.
    """
    run = read_run(run_dir)
    fig = new_figure((11.0, 7.5))
    axes = fig.subplots(2, 2)
    suites = suite_columns(run.metrics)
    _plot_series(
        axes[0, 0], run,
        [("eval_return", "eval return"), ("top1_return", "top-1 return")]
        + [(c, c) for c in suites],
        "return",
    )
    axes[0, 0].set_title("evaluation")
    _plot_series(axes[0, 1], run, [("train_return", "train return")], "return")
    axes[0, 1].set_title("training")
    _plot_series(axes[1, 0], run, [("p", "p"), ("frac_scratch", "frac scratch")], "fraction")
    axes[1, 0].set_ylim(-0.03, 1.03)
    axes[1, 0].set_title("p and designs from scratch")
    _plot_series(axes[1, 1], run, [("env_steps_per_s", "env steps / s")], "env steps / s")
    axes[1, 1].set_title("throughput")
    cfg = run.config
    parts = [str(cfg[k]) for k in ("task", "method") if cfg.get(k) is not None]
    if cfg.get("p") is not None:
        parts.append(f"p={cfg['p']}")
    if run.seed is not None:
        parts.append(f"seed {run.seed}")
    if not run.finished:
        parts.append("(unfinished)")
    fig.suptitle(" · ".join(parts) if parts else run.path.name)
    fig.tight_layout()
    return save_figure(fig, run.path / "curves.png")
