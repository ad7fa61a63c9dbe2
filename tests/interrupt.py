"""Runs stopped part-way, as an interrupted run stops: for the tests of resuming."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any, Callable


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


def as_in_a_terminal() -> None:
    """``preexec_fn`` for a command that is to see a Ctrl-C: SIGINT at its default, as under a
    terminal, even where the tests run as a background job (which a shell starts with SIGINT
    ignored, inherited by every child)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def as_in_a_background_job() -> None:
    """``preexec_fn`` for a command started as a shell's background job: SIGINT ignored."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def signalled(cmd: list[str], ready: Callable[[], bool], send: Callable[[subprocess.Popen], None], *,
              settle: float = 0.0, timeout: float = 240, leftovers: str | None = None,
              **popen: Any) -> tuple[int, str, str]:
    """Start ``cmd`` in a session of its own, wait (at most ``timeout`` s) until ``ready()`` holds
    while it runs, ``settle`` seconds more, then ``send(proc)`` (a signal); returns its exit code,
    stdout and stderr once it ends. Whatever is left going after is killed: its process group and
    (``leftovers``) the processes whose command line names that string, which fail the call when
    the command has ended by itself: nothing it started may outlive it."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            **popen)
    try:
        deadline = time.time() + timeout
        while not ready():
            if proc.poll() is not None:
                out, err = proc.communicate()
                raise AssertionError(f"ended (exit {proc.returncode}) before it was ready:\n{out}{err}")
            assert time.time() < deadline, f"not ready after {timeout} s"
            time.sleep(0.2)
        time.sleep(settle)
        send(proc)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        left = processes_naming(leftovers) if leftovers else []
        for pid in left:
            os.kill(pid, signal.SIGKILL)
    assert not left, f"processes naming {leftovers} outlived the command: {left}"
    return proc.returncode, out, err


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
