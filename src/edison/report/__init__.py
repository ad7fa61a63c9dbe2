"""Reporting: learning-curve figures for single runs and markdown reports for sweeps."""

from edison.report.plots import RunData, aggregate, moving_average, plot_curves, plot_run, read_metrics, read_run
from edison.report.sweep_report import write_report

__all__ = [
    "RunData",
    "aggregate",
    "moving_average",
    "plot_curves",
    "plot_run",
    "read_metrics",
    "read_run",
    "write_report",
]
