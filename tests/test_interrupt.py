"""One Ctrl-C stops a run, even where Python drops the KeyboardInterrupt it raised (in a finalizer)."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import pytest

import edison.tasks  # noqa: F401
from edison import training
from edison.config import resolve
from edison.core import interrupt
from edison.core.task import make_task
from edison.core.workers import ProcessSampler, Snapshot, WorkerSettings, shard_sizes


class _DropsCtrlC:
    """Its finalizer is where the Ctrl-C lands: Python raises KeyboardInterrupt inside ``__del__``,
    prints it as "Exception ignored" (through ``sys.unraisablehook``) and drops it."""

    def __del__(self):
        os.kill(os.getpid(), signal.SIGINT)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:  # SIGINT's handler runs here, between two bytecodes
            pass


def drop_ctrl_c() -> None:
    _DropsCtrlC()  # freed at once: its __del__ runs here


@pytest.fixture(autouse=True)
def ctrl_c_raises():
    """SIGINT raises KeyboardInterrupt, as in a terminal, whatever these tests inherit (a shell
    starts a background job with SIGINT ignored)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.fixture
def unraisable(monkeypatch):
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", seen.append)
    return seen


def test_python_drops_a_ctrl_c_that_lands_in_a_finalizer(unraisable):
    drop_ctrl_c()  # no exception here: that is the trouble
    assert [u.exc_type for u in unraisable] == [KeyboardInterrupt]
    interrupt.check()  # outside remembered(): nothing remembered, nothing raised


def test_a_dropped_ctrl_c_is_remembered_and_raised_at_the_next_check(unraisable):
    with interrupt.remembered():
        drop_ctrl_c()
        assert interrupt.pending()
        with pytest.raises(KeyboardInterrupt):
            interrupt.check()
    assert unraisable == []  # not printed: the run stops on it instead
    assert not interrupt.pending() and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert sys.unraisablehook == unraisable.append  # the hooks are given back


def test_an_ordinary_ctrl_c_is_raised_as_always_and_other_hooks_still_see_other_errors(unraisable):
    with interrupt.remembered():
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        with interrupt.remembered():  # nested: the outer block remembers
            assert signal.getsignal(signal.SIGINT) is not signal.default_int_handler

        class Fails:
            def __del__(self):
                raise RuntimeError("not a Ctrl-C")

        Fails()
    assert [u.exc_type for u in unraisable] == [RuntimeError]


def test_an_ignored_ctrl_c_or_a_handler_that_does_not_raise_stays_as_it_was():
    calls = []
    for handler in (signal.SIG_IGN, lambda *_: calls.append(1)):
        previous = signal.signal(signal.SIGINT, handler)
        try:
            with interrupt.remembered():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.1)
                assert not interrupt.pending()
                interrupt.check()
        finally:
            signal.signal(signal.SIGINT, previous)
    assert calls == [1]


def test_a_sigterm_stops_the_block_as_a_ctrl_c_would_and_an_ignored_one_stays_ignored():
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as in a background job: SIGTERM still stops it
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupt.remembered():
                assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)
                pytest.fail("SIGTERM did not stop the block")
        assert not interrupt.pending() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        with interrupt.remembered():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.1)
            assert not interrupt.pending()
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


_SLOW_MODULE = """
import os, signal, time
os.kill(os.getpid(), signal.{signal})
deadline = time.monotonic() + 0.5
while time.monotonic() < deadline:  # the handler runs here, inside the import
    pass
DONE = True
"""


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_a_signal_that_lands_inside_an_import_stops_the_block_once_the_import_is_done(tmp_path, monkeypatch, name):
    # Raised inside an import, the KeyboardInterrupt would leave the module half made (in a compiled
    # module's initialisation, an ImportError instead of a Ctrl-C): it waits for the import.
    module = f"slow_import_{name.lower()}"
    (tmp_path / f"{module}.py").write_text(_SLOW_MODULE.format(signal=name))
    monkeypatch.syspath_prepend(str(tmp_path))
    previous = signal.getsignal(signal.SIGTERM)
    try:
        with interrupt.remembered():
            try:
                __import__(module)
                imported = time.monotonic()
                assert interrupt.pending()  # remembered while the import ran
                time.sleep(5)
                pytest.fail(f"{name} did not stop the block after the import")
            except KeyboardInterrupt:
                stopped = time.monotonic()
        assert sys.modules[module].DONE  # the import was not cut short
        assert stopped - imported < 1.0  # and the signal was acted on right after it
        assert not interrupt.pending()
        assert signal.getsignal(signal.SIGTERM) is previous
    finally:
        sys.modules.pop(module, None)


def test_a_signal_that_lands_inside_an_import_is_acted_on_at_the_next_check(tmp_path, monkeypatch):
    module = "slow_import_checked"
    (tmp_path / f"{module}.py").write_text(_SLOW_MODULE.format(signal="SIGTERM"))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(interrupt, "RETRY_S", 60.0)  # not sent again in time: check() acts on it
    try:
        with interrupt.remembered():
            __import__(module)
            assert interrupt.pending()
            with pytest.raises(KeyboardInterrupt):
                interrupt.check()
            assert interrupt.pending()  # as for any remembered one, until the block ends
        assert sys.modules[module].DONE and not interrupt.pending()
    finally:
        sys.modules.pop(module, None)


_ORPHAN = """
import os, sys, time
from edison.core import interrupt
from edison.launch import watch_parent
watch_parent(os.getppid(), every=0.05)
try:
    with interrupt.remembered():
        print("ready", flush=True)
        time.sleep(60)
    sys.exit(1)
except KeyboardInterrupt:
    open(sys.argv[1], "w").write("stopped")
    sys.exit(130)
"""


@pytest.mark.skipif(os.name != "posix", reason="POSIX process parents")
def test_a_run_whose_parent_is_killed_gets_a_sigterm_from_its_watching_thread(tmp_path):
    # The watcher is what a run uses where Linux's parent-death signal is not there (macOS, BSD):
    # its parent, killed outright, passes nothing on, yet the child stops as on a Ctrl-C.
    import subprocess

    marker = tmp_path / "stopped"
    parent = subprocess.Popen([sys.executable, "-c", (
        "import subprocess, sys, time\n"
        f"child = subprocess.Popen([sys.executable, '-c', {_ORPHAN!r}, {str(marker)!r}], stdout=subprocess.PIPE, text=True)\n"
        "assert child.stdout.readline() == 'ready\\n'\n"
        "print(child.pid, flush=True)\n"
        "time.sleep(60)\n")], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        time.sleep(0.3)
        assert not marker.exists()  # it trains on while its parent lives
        parent.kill()
        parent.wait()
        deadline = time.time() + 10
        while not marker.exists():
            assert time.time() < deadline, "the orphan did not stop"
            time.sleep(0.05)
        while os.path.exists(f"/proc/{child}") and time.time() < deadline:
            time.sleep(0.05)
        assert marker.read_text() == "stopped"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def test_a_dropped_ctrl_c_stops_a_sampler_that_waits_for_its_workers(tmp_path, unraisable):
    user = {"task": "tetris", "steps": 3000, "batch_size": 1000, "hidden": [16, 16], "num_envs": 4, "workers": 2}
    c = resolve(make_task("tetris").train_defaults, user)
    t = training.start(c, tmp_path / "r")
    snap = Snapshot(1, t.policy.state_dict(), t.buffer.state_dict(t.task.design_to_json), t.bandits.state_dict())
    sampler = ProcessSampler(WorkerSettings.of(c), 2)
    pids = sampler.pids()
    previous = signal.signal(signal.SIGUSR1, lambda *_: drop_ctrl_c())

    def wake(sig):
        for pid in pids:
            os.kill(pid, sig)

    # A sampler that misses the Ctrl-C returns when the workers go on after 20 s (instead of hanging).
    resume = threading.Timer(20, wake, (signal.SIGCONT,))
    # The Ctrl-C is dropped while the driver waits: in a finalizer, run by another signal's handler.
    drop = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGUSR1))
    try:
        wake(signal.SIGSTOP)  # the workers never reply
        with interrupt.remembered():
            resume.start()
            drop.start()
            t0 = time.perf_counter()
            with pytest.raises(KeyboardInterrupt):
                sampler.collect(snap, shard_sizes(c.batch_size, 2))
            assert time.perf_counter() - t0 < 5
        assert unraisable == []
    finally:
        drop.cancel()
        resume.cancel()
        wake(signal.SIGCONT)
        signal.signal(signal.SIGUSR1, previous)
        sampler.close()
    assert all(p is None for p in sampler._procs)
