"""The log of a run: ``metrics.csv``, TensorBoard scalars, ``train.log`` and the progress bar.

:class:`RunLogger` receives one row of metrics per iteration and writes it everywhere at once:
``metrics.csv`` (every row so far, replaced atomically), ``tb/`` (one scalar per number, at the
row's env steps; only where ``tensorboardX`` is installed), a line in ``train.log`` and, with
``progress``, the progress bar. Other messages of the run go to ``train.log`` through
:meth:`RunLogger.info` and :meth:`RunLogger.warning`.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import time
from pathlib import Path
from typing import Any, Sequence

from edison.core.checkpoint import atomic_write_text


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


def fmt(v: Any) -> str:
    """A metric as ``metrics.csv`` writes it: empty for missing and NaN, ``repr`` for floats."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def eta(total_steps: int, env_steps: int, session_steps: int, seconds: float) -> float:
    """Seconds left to ``total_steps`` at the rate of ``session_steps`` env steps in ``seconds``
    (NaN before the first step)."""
    left = max(total_steps - env_steps, 0)
    return left * seconds / session_steps if session_steps > 0 else float("nan")


def postfix(row: dict[str, Any], eta_s: float = float("nan")) -> str:
    """The progress bar's summary of a row: returns, ``p`` and the time left."""
    parts = [f"train {row['train_return']:.3g}"]
    if "eval_return" in row:
        parts.append(f"eval {row['eval_return']:.3g}")
    if "top1_return" in row:
        parts.append(f"top1 {row['top1_return']:.3g}")
    parts.append(f"p {row['p']:.2f}")
    if math.isfinite(eta_s):
        parts.append(f"eta {format_duration(eta_s)}")
    return " ".join(parts)


class RunLogger:
    """Where a run's metrics and messages go (see the module docstring).

    ``rows`` holds every row so far (a resumed run starts with its checkpoint's rows), in the
    order ``metrics.csv`` lists them. Before :meth:`open` and after :meth:`close`, rows are still
    kept and ``metrics.csv`` still written, but messages go nowhere.
    """

    def __init__(self, run_dir: str | Path, progress: bool = False):
        self.run_dir = Path(run_dir)
        self.progress = progress
        self.columns: list[str] = []
        self.rows: list[dict[str, Any]] = []
        self.total_steps = 0
        self._log = logging.getLogger(f"edison.run.{id(self)}")
        self._tb = None
        self._bar = None
        self._started = time.perf_counter()
        self._session_steps = 0  # env steps since open(): the rate of the time-left estimate

    def open(self, columns: Sequence[str], env_steps: int, total_steps: int, desc: str) -> None:
        """Start logging: ``train.log`` appended to, TensorBoard events after ``env_steps``
        (a resumed run's later events, from a run that went further before it was stopped, are
        purged), the progress bar from ``env_steps`` to ``total_steps``."""
        self.columns = list(columns)
        self.total_steps = total_steps
        handler = logging.FileHandler(self.run_dir / "train.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(message)s"))
        self._log.handlers = [handler]
        self._log.setLevel(logging.INFO)
        self._log.propagate = False
        try:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(str(self.run_dir / "tb"), purge_step=env_steps + 1 if env_steps else None)
        except ImportError:  # TensorBoard logging is optional
            self._tb = None
        if self.progress:
            from tqdm import tqdm

            self._bar = tqdm(total=total_steps, initial=min(env_steps, total_steps), unit="step", desc=desc,
                             dynamic_ncols=True)
        self._started, self._session_steps = time.perf_counter(), 0

    def info(self, msg: str, *args: Any) -> None:
        self._log.info(msg, *args)

    def warning(self, msg: str, *args: Any) -> None:
        self._log.warning(msg, *args)

    def record(self, row: dict[str, Any], batch_steps: int) -> None:
        """One iteration's row (``row["env_steps"]``: the run's env steps after it, of which
        ``batch_steps`` were this iteration's)."""
        self.rows.append(row)
        self.write_csv()
        steps = row["env_steps"]
        if self._tb is not None:
            for k, v in row.items():
                if k != "iteration" and isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v)):
                    self._tb.add_scalar(f"edison/{k}", v, global_step=steps)
        self._session_steps += batch_steps
        left = eta(self.total_steps, steps, self._session_steps, time.perf_counter() - self._started)
        self._log.info("iter %d steps %d train %.3f eval %s top1 %s p %.3f eta %s", row["iteration"], steps,
                       row["train_return"], fmt(row.get("eval_return")), fmt(row.get("top1_return")), row["p"],
                       format_duration(left) if math.isfinite(left) else "?")
        if self._bar is not None:
            self._bar.update(batch_steps)
            self._bar.set_postfix_str(postfix(row, left), refresh=False)

    def write_csv(self) -> None:
        out = io.StringIO()
        w = csv.writer(out)
        w.writerow(self.columns)
        for r in self.rows:
            w.writerow([fmt(r.get(c)) for c in self.columns])
        atomic_write_text(self.run_dir / "metrics.csv", out.getvalue())

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None
        for h in self._log.handlers:
            h.close()
        self._log.handlers = []
