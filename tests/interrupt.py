"""Runs stopped part-way, as an interrupted run stops: for the tests of resuming."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def processes_naming(text: str) -> list[int]:
    """The processes on this machine whose command line holds ``text`` (from ``/proc``)."""
    out = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and text in (proc / "cmdline").read_bytes().decode(errors="replace"):
                out.append(int(proc.name))
        except OSError:
            continue
    return out


class _Stopped(Exception):
    pass


def run_until(trainer: Any, iterations: int) -> dict[str, Any] | None:
    """``trainer.run()``, stopped after ``iterations`` iterations in all (counting those of the
    checkpoint it resumed from) with a checkpoint of the last one, as if the process had been
    killed right after writing it: no summary, the rollout workers stopped, the folder unlocked.
    Returns None, or the summary where the run ends first."""
    step = trainer.step

    def step_then_stop() -> dict[str, Any]:
        row = step()
        if trainer.iteration >= iterations and trainer.env_steps < trainer.cfg.steps:
            if trainer.iteration % trainer.cfg.checkpoint_every != 0:
                trainer.checkpoint()
            raise _Stopped
        return row

    trainer.step = step_then_stop
    try:
        return trainer.run()
    except _Stopped:
        return None
    finally:
        del trainer.step
