"""``edison train`` processes started by a sweep or an experiment grid, and stopped with it.

Each run starts in a process group of its own, so a Ctrl-C at the terminal reaches the command
that started it alone. That command cancels the runs not started yet and calls
:meth:`TrainProcesses.stop`: every running run gets one SIGTERM, which ``edison train`` takes as
a Ctrl-C (it stops and can resume from its last checkpoint) even where a shell started the
command in the background with SIGINT ignored, and the command waits for them. Without this the
Ctrl-C reached the runs directly, the command took their exit as a failed run and started the
next waiting one.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from typing import IO, Callable, Sequence

__all__ = ["TrainProcesses"]


class TrainProcesses:
    """The ``edison train`` processes a command runs, from any number of threads."""

    def __init__(self, python: str = sys.executable):
        self.python = python
        self._lock = threading.Lock()
        self._procs: set[subprocess.Popen] = set()
        self._stopping = False

    @property
    def stopping(self) -> bool:
        """Whether :meth:`stop` was called: no run starts after it."""
        return self._stopping

    def start(self, args: Sequence[str], log: IO, env: dict[str, str],
              cores: tuple[int, ...] | None = None) -> subprocess.Popen | None:
        """Start ``edison train args`` (output to the open file ``log``) on ``cores`` (None: any);
        None once the command is stopping."""
        with self._lock:
            if self._stopping:
                return None
            # Outside the terminal's foreground group a read from the terminal would stop the run
            # (SIGTTIN): its stdin is /dev/null.
            proc = subprocess.Popen([self.python, "-m", "edison.cli", "train", *args], stdin=subprocess.DEVNULL,
                                    stdout=log, stderr=subprocess.STDOUT, env=env, process_group=0)
            self._procs.add(proc)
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
                self._procs.discard(proc)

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
