"""``edison train`` processes started by a sweep or an experiment grid, and stopped with it.

Each run starts in a process group of its own, so a Ctrl-C at the terminal reaches the command
that started it alone. That command cancels the runs not started yet and calls
:meth:`TrainProcesses.stop`: every running run gets one SIGTERM, which ``edison train`` takes as
a Ctrl-C (it stops and can resume from its last checkpoint) even where a shell started the
command in the background with SIGINT ignored, and the command waits for them. Without this the
Ctrl-C reached the runs directly, the command took their exit as a failed run and started the
next waiting one. A command killed outright (SIGKILL, the out-of-memory killer) cannot pass
anything on: each run gets a SIGTERM when the command dies (:func:`follow_parent`: from the
kernel on Linux, from a thread of its own watching for it elsewhere), so no run trains on unseen.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Callable, NamedTuple, Sequence

import numpy as np

from edison.core.runlog import format_duration

__all__ = ["RunRef", "TrainProcesses", "follow_parent", "progress_line", "steps_done", "watch_parent"]

#: set by :class:`TrainProcesses` in a run's environment: the pid of the command that started it
PARENT_ENV = "EDISON_STOPS_WITH"


class TrainProcesses:
    """The ``edison train`` processes a command runs, from any number of threads."""

    def __init__(self, python: str = sys.executable):
        self.python = python
        self._lock = threading.Lock()
        self._procs: dict[subprocess.Popen, tuple[RunRef, tuple[float, int]] | None] = {}  # -> run, start
        self._stopping = False

    def start(self, args: Sequence[str], log: IO, env: dict[str, str], cores: tuple[int, ...] | None = None,
              run: RunRef | None = None) -> subprocess.Popen | None:
        """Start ``edison train args`` (output to the open file ``log``) on ``cores`` (None: any);
        None once the command is stopping. ``run`` names it in :meth:`running`. The calling thread
        must outlive the run (as one that then calls :meth:`wait` does): Linux's parent-death
        signal follows the thread."""
        started = None if run is None else (run, (time.time(), steps_done(run.folder)))
        with self._lock:
            if self._stopping:
                return None
            # Outside the terminal's foreground group a read from the terminal would stop the run
            # (SIGTTIN): its stdin is /dev/null.
            group = {"process_group": 0} if os.name == "posix" else {}  # a group of its own
            proc = subprocess.Popen([self.python, "-m", "edison.cli", "train", *args], stdin=subprocess.DEVNULL,
                                    stdout=log, stderr=subprocess.STDOUT, env={**env, PARENT_ENV: str(os.getpid())},
                                    **group)
            self._procs[proc] = started
        if cores is not None:  # before the run has imported anything, let alone sized itself
            try:
                os.sched_setaffinity(proc.pid, cores)
            except OSError:  # already gone: its exit status says why
                pass
        return proc

    def wait(self, proc: subprocess.Popen) -> int:
        """Wait for a run started here; its exit status."""
        try:
            return proc.wait()
        finally:
            with self._lock:
                self._procs.pop(proc, None)

    def running(self) -> dict[RunRef, tuple[float, int]]:
        """The named runs training now: their start times and env steps then (for
        :func:`progress_line`)."""
        with self._lock:
            return dict(v for v in self._procs.values() if v is not None)

    def stop(self, log: Callable[[str], None] = print) -> None:
        """Start no more runs; stop the running ones as a Ctrl-C would (one SIGTERM each) and wait
        for them. A second Ctrl-C while waiting kills them. Either way each resumes from its last
        checkpoint."""
        with self._lock:
            self._stopping = True
            live = [p for p in self._procs if p.poll() is None]
        if not live:
            return
        log(f"interrupted: stopping {len(live)} running run{'s' if len(live) > 1 else ''} "
            "(the same command resumes; Ctrl-C again to kill them)")
        for p in live:
            try:
                p.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
        try:
            for p in live:
                p.wait()
        except KeyboardInterrupt:
            for p in live:
                p.kill()
            for p in live:
                p.wait()
            raise


def follow_parent() -> None:
    """In a run :class:`TrainProcesses` started (``edison train`` calls this first): get a SIGTERM,
    which the run takes as a Ctrl-C, when the command that started it dies, and one at once if
    that command is gone already. On Linux the kernel sends it (the parent-death signal); on
    other POSIX systems a thread of the run watches for the parent's end (:func:`watch_parent`).
    In a run started any other way, nothing."""
    parent = os.environ.pop(PARENT_ENV, None)  # not for the run's own worker processes
    if parent is None or os.name != "posix":
        return
    if not (sys.platform.startswith("linux") and _parent_death_signal()):
        watch_parent(int(parent))
    elif str(os.getppid()) != parent:  # the command died before the request was made
        os.kill(os.getpid(), signal.SIGTERM)


def _parent_death_signal() -> bool:
    """Ask Linux for a SIGTERM when this process's parent (strictly: the thread that started it)
    ends; False where the request cannot be made."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def watch_parent(parent: int, every: float = 1.0) -> threading.Thread:
    """A daemon thread that sends this process a SIGTERM once its parent is no longer ``parent``
    (checked every ``every`` seconds, first at once): an orphan is handed to another process,
    so its parent pid changes when the parent dies."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every)
        os.kill(os.getpid(), signal.SIGTERM)

    thread = threading.Thread(target=watch, name="edison-watch-parent", daemon=True)
    thread.start()
    return thread


class RunRef(NamedTuple):
    """A run a command trains: its name in progress lines, its folder and its env-step budget."""

    key: str
    folder: Path
    steps: int


def steps_done(folder: Path) -> int:
    """The env steps a run folder's ``metrics.csv`` has reached (0 before its first iteration)."""
    from edison.report.plots import read_metrics

    try:
        steps = read_metrics(folder).get("env_steps", np.zeros(0))
    except OSError:  # being replaced
        return 0
    steps = steps[np.isfinite(steps)]
    return int(steps[-1]) if steps.size else 0


def progress_line(running: dict[RunRef, tuple[float, int]], waiting: Sequence[RunRef], now: float) -> str:
    """One line on a sweep or grid at work: each running run's env steps against its budget, the
    env steps left (``waiting``: the runs not started yet, some perhaps part-trained) and the time
    they take at the running runs' rates since they started (``running``: run -> (start time, its
    env steps then)). Each run's steps are what its ``metrics.csv`` says, so the line reads the
    runs' folders only."""
    parts, rate = [], 0.0
    left = sum(r.steps - min(steps_done(r.folder), r.steps) for r in waiting)
    for r, (t0, steps0) in running.items():
        steps = min(steps_done(r.folder), r.steps)
        parts.append(f"{r.key} {steps:,}/{r.steps:,}")
        left += r.steps - steps
        if now > t0 and steps > steps0:
            rate += (steps - steps0) / (now - t0)
    when = f"about {format_duration(left / rate)} at the current rate" if rate > 0 else "time left not known yet"
    return f"progress: {', '.join(parts)}; {left:,} env steps to go, {when}"
