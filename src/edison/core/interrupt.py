"""A Ctrl-C that Python would lose, remembered until the run can act on it.

Python raises ``KeyboardInterrupt`` wherever the main thread happens to be when SIGINT arrives.
Where that is inside a finalizer (an object's ``__del__``, a weakref callback, run by the
garbage collector at any bytecode), Python prints "Exception ignored in ..." and drops the
exception: the run goes on as if nothing happened, and the protocol the finalizer was part of may
be left half done. While :func:`remembered` is active a Ctrl-C is also recorded, a dropped one is
not printed, and :func:`check` (called where the run waits and between its phases) raises it
again; so one Ctrl-C always stops the run, with the same ``KeyboardInterrupt`` as always.

A SIGTERM (what ``kill``, a batch scheduler or the experiment runner sends) stops the run the same
way, where nothing else handles it: without this it would end the process at once, between a
checkpoint and the next, with the worker processes and the run folder's lock left to chance.

:func:`held` keeps a Ctrl-C back while a worker process is started (which must begin with SIGINT
neither caught nor lost) and acts on it once the start is done.

Neither signal interrupts an import. A ``KeyboardInterrupt`` raised while a module is being
imported leaves it half made; in a compiled module's initialisation (matplotlib's ``ft2font``,
first imported when a run draws its best designs) it turns into an ``ImportError`` that is no
longer a Ctrl-C, and Python may die at exit with a fatal error. A signal that lands inside an
import is remembered and sent again every few hundredths of a second until the import is done.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from contextlib import contextmanager
from typing import Any, Iterator

_pending = False  # a Ctrl-C arrived while remembered() was active
_installed = False  # remembered() is active
_deferred = 0  # a signal that landed inside an import, to be sent again (0: none)
RETRY_S = 0.05  # how soon a signal that landed inside an import is sent again


def _importing(frame: Any) -> bool:
    """Whether ``frame`` (where a signal handler found the main thread) is inside an import."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _later(signum: int) -> None:
    """Remember ``signum`` and send it again in :data:`RETRY_S` seconds, if by then it is still
    due: neither acted on (:func:`check`) nor the block ended."""
    global _deferred
    _deferred = signum

    def again() -> None:
        if _installed and _deferred == signum:
            os.kill(os.getpid(), signum)

    timer = threading.Timer(RETRY_S, again)
    timer.daemon = True
    timer.start()


def pending() -> bool:
    """Whether a Ctrl-C arrived (inside :func:`remembered`) and has not been acted on."""
    return _pending or bool(_deferred)


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a Ctrl-C arrived (inside :func:`remembered`): the one Python
    raised may have been dropped in a finalizer."""
    if _deferred:  # one that landed inside an import: its handler runs here and now
        signal.raise_signal(_deferred)
    if _pending:
        raise KeyboardInterrupt


@contextmanager
def remembered() -> Iterator[None]:
    """Remember every Ctrl-C for :func:`check` while the block runs: every ``KeyboardInterrupt``
    that SIGINT's handler raises (Python's ``default_int_handler`` or a user's handler, which still
    runs). Only in the main thread and only where SIGINT has a Python handler: where it is ignored
    (a background job) or left to the system, nothing changes. A SIGTERM left to the system raises
    ``KeyboardInterrupt`` too (remembered the same way) while the block runs."""
    global _installed, _pending
    previous = signal.getsignal(signal.SIGINT)
    term = signal.getsignal(signal.SIGTERM)
    catch_int = callable(previous)  # not ignored, not left to the system
    catch_term = term == signal.SIG_DFL  # an ignored SIGTERM, or someone else's handler, stays as it is
    if _installed or threading.current_thread() is not threading.main_thread() or not (catch_int or catch_term):
        yield  # an outer block remembers already, or there is nothing to remember here
        return
    hook = sys.unraisablehook

    def on_sigint(signum, frame):
        global _deferred, _pending
        if _importing(frame):
            return _later(signum)
        _deferred = 0
        try:
            previous(signum, frame)
        except KeyboardInterrupt:
            _pending = True
            raise

    def on_sigterm(signum, frame):
        global _deferred, _pending
        if _importing(frame):
            return _later(signum)
        _pending, _deferred = True, 0
        raise KeyboardInterrupt

    def on_unraisable(info):
        if _pending and info.exc_type is KeyboardInterrupt:
            return  # this Ctrl-C is remembered; check() raises it where the run can stop cleanly
        hook(info)

    if catch_int:
        signal.signal(signal.SIGINT, on_sigint)
    if catch_term:
        signal.signal(signal.SIGTERM, on_sigterm)
    sys.unraisablehook = on_unraisable
    _installed, _pending, _deferred = True, False, 0
    try:
        yield
    finally:
        _installed, _pending, _deferred = False, False, 0
        sys.unraisablehook = hook
        if catch_int:
            signal.signal(signal.SIGINT, previous)
        if catch_term:
            signal.signal(signal.SIGTERM, term)


@contextmanager
def held() -> Iterator[None]:
    """Hold SIGINT back while the block runs, then act on a Ctrl-C that arrived meanwhile as
    SIGINT's handler would have (for Python's, ``KeyboardInterrupt`` as the block ends).

    For a block that starts a process: SIGINT is blocked in this thread, and a process started
    here inherits the blocked mask, so a Ctrl-C (which reaches the whole process group) waits
    until that process has set its own disposition (:func:`unblock_ignored` drops it there). In
    the block SIGINT's Python handler only records it: a ``KeyboardInterrupt`` raised half way
    through starting a process would leave that process running unrecorded. Outside the main
    thread, or where SIGINT is ignored, the block just runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    if previous == signal.SIG_IGN:
        yield
        return
    arrived: list[Any] = []
    if callable(previous):
        signal.signal(signal.SIGINT, lambda signum, frame: arrived.append(frame))
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a pending SIGINT is delivered now
        if callable(previous):
            signal.signal(signal.SIGINT, previous)  # runs the recording handler first, if it is due
            if arrived:
                previous(signal.SIGINT, arrived[0])


def unblock_ignored() -> None:
    """In a process started inside :func:`held`: ignore SIGINT, dropping one that waits, and
    unblock it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
