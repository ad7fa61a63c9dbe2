"""The Ray backend: rollout workers as Ray actors, sweep runs as Ray actors too.

Ray is an optional dependency (``pip install "edison[ray]"``); nothing else in edison imports it.

- :class:`RaySampler` holds one actor per rollout worker (one CPU each). Every iteration the
  snapshot is put in the object store once and every actor collects its shard from it (see
  ``edison.core.workers``: same seed and worker count, same run as the local backend). An actor
  that dies is replaced and its shard collected again.
- :class:`RemoteRuns` runs each ``edison train`` command of a sweep as a Ray actor in a scratch
  folder on whichever node Ray picks and returns the run folder as a tar archive, which the sweep
  unpacks into its own output folder. An unfinished run folder travels the other way, so a sweep
  resumed on Ray continues its runs from their checkpoints; a sweep stopped with Ctrl-C stops
  its runs on the cluster and unpacks where each had come.
"""

from __future__ import annotations

import io
import logging
import os
import shutil
import signal
import socket
import tarfile
import threading
from pathlib import Path
from typing import Any, Sequence

from edison.core.workers import RolloutWorker, Sampler, SamplerFactory, Shard, Snapshot, WorkerError, WorkerSettings

log = logging.getLogger("edison.workers")


def require_ray():
    try:
        import ray
    except ImportError:
        raise WorkerError('the ray backend needs Ray: pip install "edison[ray]" (or pip install ray)') from None
    return ray


def check_ray(address: str | None) -> None:
    """Ray is installed, and ``address`` (where given) is host:port with a cluster answering:
    else :class:`WorkerError`, before anything is started or written."""
    require_ray()
    if address is not None:
        check_address(address)


def connect(address: str | None, num_cpus: int | None = None) -> bool:
    """Connect to the cluster at ``address`` (or start a local one). Returns whether this call
    connected (and so should disconnect)."""
    ray = require_ray()
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"ignore_reinit_error": True, "logging_level": logging.WARNING,
                              "log_to_driver": False}
    if address:
        check_address(address)
        kwargs["address"] = address
    else:
        # A cluster started here: its workers at normal priority (Ray's default niceness is 15,
        # which starves them next to any other busy process).
        os.environ.setdefault("RAY_worker_niceness", "0")
        if num_cpus is not None:
            kwargs["num_cpus"] = num_cpus
    # Workers import edison from the same installation as the driver: no runtime_env upload.
    # ray.init makes SIGTERM exit the process; where a handler was set before (a run's, which
    # stops it as a Ctrl-C does), it is kept.
    term = signal.getsignal(signal.SIGTERM) if threading.current_thread() is threading.main_thread() else None
    try:
        ray.init(**kwargs)
    except (ConnectionError, RuntimeError, ValueError) as e:
        where = address or "a new local cluster"
        raise WorkerError(f"cannot connect to the Ray cluster at {where}: {e}. Start one with "
                          "`ray start --head` and pass its address (host:port) with --ray-address") from None
    finally:
        if callable(term):
            signal.signal(signal.SIGTERM, term)
    return True


def check_address(address: str, timeout: float = 5.0) -> None:
    """Fail fast with a clear message when ``address`` is not host:port or nothing listens there
    (Ray itself retries for minutes)."""
    if address == "auto" or "://" in address:
        return
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise WorkerError(f"--ray-address must be host:port (got {address!r}), e.g. 127.0.0.1:6379")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as e:
        raise WorkerError(f"no Ray cluster answers at {address} ({e.strerror or e}). Start one with "
                          "`ray start --head` and pass the address it prints with --ray-address") from None


class _RayWorker:
    """The actor: a :class:`RolloutWorker` with one torch thread."""

    def __init__(self, settings: WorkerSettings, index: int):
        import torch

        torch.set_num_threads(1)
        self.worker = RolloutWorker(settings, index)

    def pid(self) -> int:
        return os.getpid()

    def collect(self, snap: Snapshot, size: int) -> Shard:
        return self.worker.collect(snap, size)


class RaySampler(Sampler):
    """One Ray actor per rollout worker."""

    def __init__(self, settings: WorkerSettings, workers: int, address: str | None = None,
                 max_restarts: int = 3):
        self.ray = require_ray()
        self._owns = connect(address, num_cpus=None)
        self.settings = settings
        self.workers = workers
        self.max_restarts = max_restarts
        self.restarts = 0
        self._cls = self.ray.remote(num_cpus=1, max_restarts=0)(_RayWorker)
        self._actors = [self._new(w) for w in range(workers)]
        try:
            self.ray.get([a.pid.remote() for a in self._actors])  # built, or the construction error
        except self.ray.exceptions.RayActorError as e:
            self.close()
            raise WorkerError(f"a Ray rollout worker could not start: {e}") from None

    def _new(self, w: int):
        return self._cls.remote(self.settings, w)

    def pids(self) -> list[int]:
        return self.ray.get([a.pid.remote() for a in self._actors])

    def collect(self, snap: Snapshot, sizes: Sequence[int]) -> list[Shard]:
        ray = self.ray
        ref = ray.put(snap)
        pending = {w: self._actors[w].collect.remote(ref, sizes[w]) for w in range(self.workers)}
        shards: dict[int, Shard] = {}
        deaths = 0
        while pending:
            retry = {}
            for w, fut in pending.items():
                try:
                    shards[w] = ray.get(fut)
                except ray.exceptions.RayActorError as e:  # the actor's process died
                    deaths += 1
                    log.warning("Ray rollout worker %d died in iteration %d (%s); replacing it and collecting "
                                "its shard again", w, snap.iteration, type(e).__name__)
                    if deaths > self.max_restarts * self.workers:
                        raise WorkerError(f"Ray rollout workers died {deaths} times in iteration "
                                          f"{snap.iteration}; giving up") from None
                    try:
                        ray.kill(self._actors[w])
                    except Exception:  # noqa: BLE001 - already gone
                        pass
                    self._actors[w] = self._new(w)
                    self.restarts += 1
                    retry[w] = self._actors[w].collect.remote(ref, sizes[w])
                except ray.exceptions.RayTaskError as e:
                    raise WorkerError(f"Ray rollout worker {w} failed in iteration {snap.iteration}: {e}") from None
            pending = retry
        return [shards[w] for w in range(self.workers)]

    def close(self) -> None:
        for a in getattr(self, "_actors", []):
            try:
                self.ray.kill(a)
            except Exception:  # noqa: BLE001
                pass
        self._actors = []
        if getattr(self, "_owns", False):
            self.ray.shutdown()
            self._owns = False


def ray_sampler(address: str | None = None) -> SamplerFactory:
    """The sampler factory of backend ``ray``: the workers as actors on the cluster at ``address``
    (or on a local one started for the run)."""
    def factory(settings: WorkerSettings, workers: int, task: Any = None, scheduler: Any = None) -> Sampler:
        return RaySampler(settings, workers, address)

    return factory


# -- sweep runs as Ray actors ---------------------------------------------------------------------
def pack(folder: Path) -> bytes:
    """A run folder as a gzipped tar archive (paths relative to the folder), without its lock
    file (which belongs to the machine where it was taken)."""
    from edison.core.runfolder import LOCK

    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for p in sorted(folder.rglob("*")):
            if p.name == LOCK:
                continue
            tar.add(p, arcname=str(p.relative_to(folder)), recursive=False)
    return buf.getvalue()


def unpack(data: bytes, folder: Path) -> None:
    """Unpack an archive made by :func:`pack` into ``folder`` (refusing paths that leave it)."""
    folder.mkdir(parents=True, exist_ok=True)
    root = folder.resolve()
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        for m in tar.getmembers():
            target = (folder / m.name).resolve()
            if root != target and root not in target.parents:
                raise ValueError(f"archive member {m.name!r} would leave {folder}")
        tar.extractall(folder, filter="data")


class _RemoteRun:
    """One ``edison train`` command on the cluster (a Ray actor with one CPU, two threads: one
    runs the command, the other may stop it), in a scratch folder on whichever node Ray picks."""

    def __init__(self):
        import threading

        self._lock = threading.Lock()
        self._proc = None
        self._stopped = False

    def run(self, argv: list[str], folder_archive: bytes | None) -> tuple[int, bytes, str]:
        """Run ``edison train`` (argv after ``train``, with ``{RUN}`` for the run folder) in a
        scratch folder; returns (exit code, the run folder packed, the command's output)."""
        import subprocess
        import sys
        import tempfile

        with tempfile.TemporaryDirectory(prefix="edison-run-") as tmp:
            run = Path(tmp) / "run"
            if folder_archive is not None:
                unpack(folder_archive, run)
            cmd = [sys.executable, "-m", "edison.cli", "train"] + [a.replace("{RUN}", str(run)) for a in argv]
            env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
            with self._lock:
                if self._stopped:  # stopped before it started: the folder stays as it was
                    return 130, b"", ""
                self._proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                              env=env)
            output, _ = self._proc.communicate()
            data = pack(run) if run.exists() else b""
            return self._proc.returncode, data, output.replace(str(run), "{RUN}")

    def stop(self) -> None:
        """Stop the command as a Ctrl-C would (``edison train`` takes a SIGTERM as one), or keep
        it from starting."""
        import signal

        with self._lock:
            self._stopped = True
            if self._proc is not None and self._proc.poll() is None:
                self._proc.send_signal(signal.SIGTERM)


class RemoteRuns:
    """A sweep's ``edison train`` runs on the cluster at ``address``: :meth:`submit` one, :meth:`wait`
    for it (its run folder is unpacked here), :meth:`stop` them all. A run whose node dies is
    started again from the folder it was submitted with (twice at most). With ``gpus`` (runs
    whose PPO update is on ``cuda``) each run holds that many of the cluster's GPUs: Ray places
    it on a node that has them and shows it those alone (``CUDA_VISIBLE_DEVICES``); a cluster
    with fewer is a :class:`WorkerError` before any run starts."""

    def __init__(self, address: str | None, gpus: float = 0):
        import threading

        self.ray = require_ray()
        connect(address)
        if gpus > 0:
            have = self.ray.cluster_resources().get("GPU", 0)
            if have < gpus:
                raise WorkerError(f"runs with learner_device=cuda take {gpus:g} GPU each, and the Ray cluster at "
                                  f"{address or 'this machine'} has {have:g}: start its GPU nodes with "
                                  "`ray start --num-gpus N ...`, or leave learner_device=cuda out to update on CPUs")
        self._actor = self.ray.remote(num_cpus=1, num_gpus=gpus, max_concurrency=2, max_restarts=2,
                                      max_task_retries=2)(_RemoteRun)
        self._lock = threading.Lock()
        self._running: dict[Any, Any] = {}  # the result ref of each run not collected yet: its actor
        self._stopping = False

    def submit(self, argv: list[str], folder: Path) -> Any:
        """Start ``edison train argv`` on the cluster from ``folder`` (its contents travel along
        where it holds an unfinished run); None once :meth:`stop` was called."""
        archive = pack(folder) if folder.exists() and any(folder.iterdir()) else None
        with self._lock:
            if self._stopping:
                return None
            actor = self._actor.remote()
            ref = actor.run.remote(argv, archive)
            self._running[ref] = actor
        return ref

    def wait(self, ref: Any, folder: Path) -> tuple[int, str]:
        """The run's exit code and output, once it ends; its run folder replaces ``folder``."""
        try:
            code, data, output = self.ray.get(ref)
        finally:
            with self._lock:
                actor = self._running.pop(ref, None)
            if actor is not None:
                self.ray.kill(actor)
        if data:
            tmp = folder.with_name(folder.name + ".incoming")
            shutil.rmtree(tmp, ignore_errors=True)
            unpack(data, tmp)
            shutil.rmtree(folder, ignore_errors=True)
            tmp.rename(folder)
        return code, output.replace("{RUN}", str(folder))

    def stop(self, log=print) -> None:
        """Submit no more runs and stop the running ones (each once, as a Ctrl-C would); their
        :meth:`wait` then returns with the folder each had reached."""
        with self._lock:
            self._stopping = True
            actors = list(self._running.values())
        if actors:
            log(f"interrupted: stopping {len(actors)} run{'s' if len(actors) > 1 else ''} on Ray "
                "(the same command resumes)")
        for actor in actors:
            actor.stop.remote()
