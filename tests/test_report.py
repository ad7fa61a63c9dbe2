"""Tests of the reporting module: numerics, run reading and the sweep report."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread, imsave

from edison.report import aggregate, moving_average, plot_run, read_run, write_report
from edison.report.plots import read_metrics

COLUMNS = ["iteration", "env_steps", "wall_s", "env_steps_per_s", "train_return", "eval_return",
           "top1_return", "p", "frac_scratch", "buffer_size"]


# --------------------------------------------------------------------------------------------
# helpers


def make_run(root: Path, label: str, seed: int, eval_returns, *, steps_per_row=1000,
             finished=True, picture=True, extra=None, summary_extra=None, method=None,
             config_extra=None) -> Path:
    """A fake run folder at root/runs/<label>/seed<seed>/ with real CSV/JSON/PNG files.

    ``eval_returns``: one value per row, None for an empty cell.
    """
    d = root / "runs" / label / f"seed{seed}"
    d.mkdir(parents=True)
    method = method or label.split(":")[0]
    p = float(label.split(":")[1]) if ":" in label else None
    (d / "config.json").write_text(json.dumps(
        {"task": "blocks", "method": method, "p": p, "seed": seed, "steps": 10000, **(config_extra or {})}))
    extra = extra or {}
    header = COLUMNS + list(extra)
    n = len(eval_returns)
    with (d / "metrics.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for i, ev in enumerate(eval_returns):
            row = [i, (i + 1) * steps_per_row, (i + 1) * 2.0, 500.0, 0.5 * i,
                   "" if ev is None else ev, (max((e for e in eval_returns[: i + 1] if e is not None), default=0.0)),
                   0.5 if p is None else p, 0.3, 10 * (i + 1)]
            row += ["" if extra[k][i] is None else extra[k][i] for k in extra]
            w.writerow(row)
    finals = [e for e in eval_returns if e is not None]
    if finished:
        summary = {"eval_return": finals[-1] if finals else None,
                   "top1_return": max(finals) if finals else None,
                   "env_steps": n * steps_per_row, "wall_s": n * 2.0, "env_steps_per_s": 500.0}
        summary.update(summary_extra or {})
        (d / "summary.json").write_text(json.dumps(summary))
    if picture:
        (d / "designs").mkdir()
        rng = np.random.default_rng(seed)
        imsave(d / "designs" / "best_1.png", rng.random((8, 8, 3)))
        imsave(d / "designs" / "best_2.png", rng.random((8, 8, 3)))
        (d / "designs" / "best_1.json").write_text("{}")
    return d


def assert_png(path: Path) -> None:
    assert path.is_file() and path.stat().st_size > 0, path
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 10 and img.shape[1] > 10


# --------------------------------------------------------------------------------------------
# moving_average


def test_moving_average_trailing_values():
    y = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    out = moving_average(y, window=3)
    np.testing.assert_allclose(out, [1.0, 1.5, 2.0, 3.0, 4.0, 5.0])
    assert out.shape == (6,)


def test_moving_average_ignores_nans_and_keeps_length():
    y = [1.0, np.nan, 3.0, np.nan, np.nan, np.nan, 7.0]
    out = moving_average(y, window=3)
    expected = [1.0, 1.0, 2.0, 3.0, 3.0, np.nan, 7.0]
    np.testing.assert_allclose(out, expected, equal_nan=True)
    assert len(out) == len(y)


def test_moving_average_window_one_and_empty_and_pure():
    y = np.array([3.0, np.nan, 1.0])
    before = y.copy()
    np.testing.assert_allclose(moving_average(y, 1), y, equal_nan=True)
    moving_average(y, 5)
    np.testing.assert_array_equal(np.isnan(y), np.isnan(before))
    assert moving_average([], 5).shape == (0,)
    np.testing.assert_allclose(moving_average([2.0, 4.0], 5), [2.0, 3.0])


# --------------------------------------------------------------------------------------------
# aggregate


def test_aggregate_same_grid():
    grid = np.array([0.0, 1.0, 2.0])
    mean, std = aggregate([([0, 1, 2], [1, 2, 3]), ([0, 1, 2], [3, 4, 5])], grid)
    np.testing.assert_allclose(mean, [2, 3, 4])
    np.testing.assert_allclose(std, [1, 1, 1])


def test_aggregate_different_x_interpolates_and_does_not_extrapolate():
    a = ([0.0, 10.0], [0.0, 10.0])             # y = x up to 10
    b = ([0.0, 5.0, 20.0], [2.0, 2.0, 2.0])    # constant 2 up to 20
    grid = [0.0, 5.0, 10.0, 15.0, 20.0, 25.0]
    mean, std = aggregate([a, b], grid)
    np.testing.assert_allclose(mean, [1.0, 3.5, 6.0, 2.0, 2.0, np.nan], equal_nan=True)
    np.testing.assert_allclose(std, [1.0, 1.5, 4.0, 0.0, 0.0, np.nan], equal_nan=True)


def test_aggregate_drops_nans_and_handles_empty_curves():
    a = ([0.0, 1.0, 2.0, 3.0], [0.0, np.nan, 2.0, np.nan])  # finite points (0,0), (2,2)
    empty = ([1.0, 2.0], [np.nan, np.nan])
    mean, std = aggregate([a, empty], [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(mean, [0.0, 1.0, 2.0, np.nan], equal_nan=True)
    np.testing.assert_allclose(std, [0.0, 0.0, 0.0, np.nan], equal_nan=True)
    mean, std = aggregate([], [0.0, 1.0])
    assert np.isnan(mean).all() and np.isnan(std).all()


def test_aggregate_unsorted_input():
    mean, _ = aggregate([([2.0, 0.0], [4.0, 0.0])], [0.0, 1.0, 2.0])
    np.testing.assert_allclose(mean, [0.0, 2.0, 4.0])


# --------------------------------------------------------------------------------------------
# reading runs


def test_read_metrics_and_run(tmp_path):
    d = make_run(tmp_path, "edison", 0, [None, 1.0, None, 3.0])
    m = read_metrics(d)
    assert set(COLUMNS) <= set(m)
    assert all(v.dtype == float and v.shape == (4,) for v in m.values())
    np.testing.assert_allclose(m["eval_return"], [np.nan, 1.0, np.nan, 3.0], equal_nan=True)
    run = read_run(d)
    assert run.finished and run.seed == 0 and run.config["task"] == "blocks"
    assert [p.name for p in run.designs] == ["best_1.png", "best_2.png"]
    assert run.summary["eval_return"] == 3.0
    unfinished = read_run(make_run(tmp_path, "edison", 1, [1.0], finished=False, picture=False))
    assert unfinished.summary is None and not unfinished.finished and unfinished.designs == []


def test_plot_run_writes_curves(tmp_path):
    d = make_run(tmp_path, "edison", 0, [None, 1.0, None, 3.0, 4.0, 4.5],
                 extra={"eval_heldout_targets": [None, 0.5, None, 1.0, 1.5, 2.0]})
    path = plot_run(d)
    assert path == d / "curves.png"
    assert_png(path)
    # single row, all-NaN eval and no files at all must not fail
    assert_png(plot_run(make_run(tmp_path, "exploit", 0, [None], finished=False)))
    empty = tmp_path / "bare"
    empty.mkdir()
    assert_png(plot_run(empty))


# --------------------------------------------------------------------------------------------
# sweep report


def build_sweep(root: Path) -> Path:
    sweep = root / "sweep"
    # edison: 3 finished seeds, final eval 4, 6, 8; threshold 5 reached at 3000, 2000, never
    make_run(sweep, "edison", 0, [1.0, None, 5.5, None, 4.0],
             extra={"eval_heldout_targets": [0.5, None, 1.0, None, 2.0]},
             summary_extra={"eval_heldout_targets": 2.0, "best_design": "3 blocks | tower"},
             config_extra={"workers": 2, "torch_threads": 2})
    make_run(sweep, "edison", 1, [2.0, 6.0, 6.0, 6.0, 6.0],
             extra={"eval_heldout_targets": [0.5, 1.0, 1.0, 1.0, 4.0]},
             summary_extra={"eval_heldout_targets": 4.0}, config_extra={"workers": 1, "torch_threads": 1})
    make_run(sweep, "edison", 2, [1.0, 2.0, 3.0, 4.0, 4.9],
             extra={"eval_heldout_targets": [0.0, 0.0, 0.0, 0.0, 0.0]},
             summary_extra={"eval_heldout_targets": 0.0})
    # edison seed 3 unfinished: counted in totals, curves drawn, not in the method aggregates
    make_run(sweep, "edison", 3, [100.0, 100.0], finished=False)
    # fixed:0.5: single metrics row, missing pictures
    make_run(sweep, "fixed:0.5", 0, [20.0], picture=False)
    make_run(sweep, "fixed:0.5", 1, [30.0], picture=False)
    # exploit: all-NaN eval column, unfinished only
    make_run(sweep, "exploit", 0, [None, None, None], finished=False)
    # transform2act: one finished seed
    make_run(sweep, "transform2act", 0, [1.0, 2.0, 12.0])
    return sweep


def test_write_report(tmp_path):
    sweep = build_sweep(tmp_path)
    report = write_report(sweep, threshold=5.0)
    assert report == sweep / "report.md"
    text = report.read_text()

    assert text.startswith("# Sweep report: blocks")
    lines = text.splitlines()
    method_row = {}
    for line in lines:
        for label in ("edison", "fixed:0.5", "exploit †", "transform2act"):
            if line.startswith(f"| {label} |") and label not in method_row:
                method_row[label] = line
    # edison: finals 4, 6, 4.9 -> mean 4.967, std 0.818; top-1 5.5, 6, 4.9 -> 5.467 ± 0.450
    ed = method_row["edison"]
    assert "| 3/4 |" in ed
    assert f"{np.mean([4, 6, 4.9]):.3f} ± {np.std([4, 6, 4.9]):.3f}" in ed
    assert "4.967 ± 0.818" in ed
    assert "5.467 ± 0.450" in ed
    assert "2.000 ± 1.633" in ed  # eval_heldout_targets finals 2, 4, 0
    # threshold 5: seeds reach at 3000, 2000, never -> median of (2000, 3000, inf) = 3000
    assert "3000 (2/3 reached)" in ed
    assert "10.0" in ed and "500.0" in ed  # wall 5 rows * 2 s, env steps / s
    fx = method_row["fixed:0.5"]
    assert "| 2/2 |" in fx and "25.0 ± 5.0" in fx and "1000 (2/2 reached)" in fx
    assert "| 0/1 |" in method_row["exploit †"]
    assert "not reached (0/1 reached)" in method_row["exploit †"]
    assert "12.0 ± 0.0" in method_row["transform2act"] and "3000 (1/1 reached)" in method_row["transform2act"]
    # method order: edison, transform2act, fixed, exploit
    order = [text.index(f"| {k} |") for k in ("edison", "transform2act", "fixed:0.5", "exploit †")]
    assert order == sorted(order)

    # per-seed table
    per_seed = lines[lines.index("## Results per seed"):]
    seed_lines = [l for l in per_seed if l.startswith("| edison | ")]
    assert len(seed_lines) == 4
    assert "| 3 | unfinished |" in seed_lines[3]
    assert "| 0 | finished |" in seed_lines[0] and "| 3000 |" in seed_lines[0]
    assert "not reached" in seed_lines[2]
    assert "3 blocks \\| tower" in seed_lines[0]
    # the cores a run used, which its config records: runs with other counts are other runs
    assert "| 2 × 2 |" in seed_lines[0] and "| 1 × 1 |" in seed_lines[1] and "| – |" in seed_lines[2]
    assert any(l.startswith("| exploit | 0 | unfinished |") for l in per_seed)

    # images embedded with relative paths, and valid
    for name in ("eval_return.png", "top1_return.png", "p.png", "eval_heldout_targets.png",
                 "best_designs.png"):
        assert f"]({name})" in text
        assert_png(sweep / name)


def test_steps_to_threshold_median_counts_not_reached(tmp_path):
    sweep = tmp_path / "s"
    make_run(sweep, "edison", 0, [1.0, 9.0])   # reaches 8 at 2000
    make_run(sweep, "edison", 1, [1.0, 2.0])   # never
    make_run(sweep, "edison", 2, [1.0, 3.0])   # never
    text = write_report(sweep, threshold=8.0).read_text()
    assert "| not reached (1/3 reached) |" in text
    make_run(sweep, "edison", 3, [8.0, 8.0])   # reaches at 1000 -> median of (1000, 2000, inf, inf)
    text = write_report(sweep, threshold=8.0).read_text()
    assert "| not reached (2/4 reached) |" in text
    make_run(sweep, "edison", 4, [8.0, 8.0])   # (1000, 1000, 2000, inf, inf) -> 2000
    text = write_report(sweep, threshold=8.0).read_text()
    assert "| 2000 (3/5 reached) |" in text


def test_write_report_without_threshold_omits_column(tmp_path):
    sweep = build_sweep(tmp_path)
    text = write_report(sweep).read_text()
    assert "median env steps" not in text and "reached" not in text
    assert "4.967 ± 0.818" in text


def test_write_report_minimal_sweep(tmp_path):
    sweep = tmp_path / "s"
    make_run(sweep, "edison", 0, [None], finished=False, picture=False)
    text = write_report(sweep, threshold=1.0).read_text()
    assert "| edison † | 0/1 |" in text and "unfinished" in text
    for name in ("eval_return.png", "top1_return.png", "p.png", "best_designs.png"):
        assert_png(sweep / name)
    assert not (sweep / "eval_heldout_targets.png").exists()


def test_write_report_empty_sweep_raises(tmp_path):
    with pytest.raises(ValueError, match="no runs"):
        write_report(tmp_path)
    (tmp_path / "runs" / "edison").mkdir(parents=True)
    with pytest.raises(ValueError, match="no runs"):
        write_report(tmp_path)


def test_the_p_figure_shows_the_fraction_designed_from_scratch(tmp_path):
    from edison.report.plots import plot_curves

    def p_figure(root, frac, dashed):
        run = make_run(root, "edison", 0, [1.0, 2.0, 3.0, 4.0])
        text = (run / "metrics.csv").read_text().splitlines()
        i = text[0].split(",").index("frac_scratch")
        rows = [r.split(",") for r in text[1:]]
        for r in rows:
            r[i] = str(frac)
        (run / "metrics.csv").write_text("\n".join([text[0]] + [",".join(r) for r in rows]) + "\n")
        out = plot_curves({"edison": [read_run(run)]}, "p", "p", root / "p.png",
                          dashed=("frac_scratch", "fraction from scratch") if dashed else None)
        return imread(out)

    a, b = p_figure(tmp_path / "a", 0.1, True), p_figure(tmp_path / "b", 0.9, True)
    assert a.shape == b.shape and not np.array_equal(a, b)  # the dashed curve is drawn from frac_scratch
    c, d = p_figure(tmp_path / "c", 0.1, False), p_figure(tmp_path / "d", 0.9, False)
    assert np.array_equal(c, d)
