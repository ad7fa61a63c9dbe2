"""Run and sweep folders: which ones edison may delete, and one writer at a time.

A folder that edison creates as a run (the :class:`~edison.core.trainer.Trainer`) or a sweep gets
a marker file, ``.edison-run`` (``{"kind": "run" | "sweep", "id": <uuid>, "created": <UTC time>}``).
``--overwrite`` deletes only a folder with the marker of the right kind: never one without it
(a user's folder that merely holds a ``config.json``, or a run of an edison from before the
marker), never the current folder or one above it, never through a symbolic link.

A writer holds an exclusive lock on ``.lock`` inside its folder for as long as it writes
(``fcntl.flock``, non-blocking: a second writer fails at once); the file holds the holder's pid,
so the error names it. The kernel drops the lock when its process ends, however it ends, so a
lock file left by a killed run is no obstacle. Overwriting keeps the locked ``.lock`` and
deletes everything else, so the folder is never unlocked between the check and the new run.
"""

from __future__ import annotations

import datetime
import errno
import json
import os
import shutil
import socket
import uuid
from pathlib import Path

MARKER = ".edison-run"
LOCK = ".lock"
KINDS = ("run", "sweep")

try:
    import fcntl
except ImportError:  # not POSIX: no locking
    fcntl = None


class FolderError(ValueError):
    """A folder edison refuses to write or delete; the message says why and what to do."""


class FolderBusy(FolderError):
    """The folder is locked by another writer."""


# -- the marker -----------------------------------------------------------------------------------
def read_marker(folder: Path) -> dict | None:
    """The folder's marker, or None if it has none (or one that is not edison's)."""
    try:
        data = json.loads((Path(folder) / MARKER).read_text())
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(data, dict) or data.get("kind") not in KINDS or not isinstance(data.get("id"), str):
        return None
    return data


def is_fresh(folder: Path) -> bool:
    """Whether ``folder`` is missing or holds nothing but a lock file."""
    folder = Path(folder)
    if not folder.is_dir():
        return not folder.exists()
    return all(p.name == LOCK for p in folder.iterdir())


def write_marker(folder: Path, kind: str) -> dict:
    """Mark ``folder`` as created by edison as a ``kind`` (run or sweep)."""
    from edison.core.checkpoint import atomic_write_json

    assert kind in KINDS
    marker = {"kind": kind, "id": uuid.uuid4().hex,
              "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    atomic_write_json(Path(folder) / MARKER, marker)
    return marker


# -- the lock -------------------------------------------------------------------------------------
class FolderLock:
    """An exclusive lock on ``folder/.lock``, held by this process (re-entrant: taking it again
    in the same process counts up; it is released when every holder has released it)."""

    _held: dict[str, "FolderLock"] = {}

    def __init__(self, key: str, fd: int | None):
        self.key, self.fd, self.count = key, fd, 1

    def release(self) -> None:
        self.count -= 1
        if self.count > 0:
            return
        FolderLock._held.pop(self.key, None)
        if self.fd is not None:
            try:
                fcntl.flock(self.fd, fcntl.LOCK_UN)
            finally:
                os.close(self.fd)
            self.fd = None

    def __enter__(self) -> "FolderLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text())
        return f"edison process {int(info['pid'])} on {info['host']} (since {info['since']})"
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return "another process"


def lock_folder(folder: Path, what: str = "run") -> FolderLock:
    """Lock ``folder`` (which must exist) for writing; :class:`FolderBusy` names the holder if
    another process has it."""
    folder = Path(folder)
    key = str(folder.resolve())
    held = FolderLock._held.get(key)
    if held is not None:
        held.count += 1
        return held
    if fcntl is None:
        lock = FolderLock(key, None)
    else:
        path = folder / LOCK
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise FolderBusy(f"{folder} is in use by {_holder(path)}, which is writing this {what}; wait for it "
                             "to finish or stop it first") from None
        except BaseException:
            os.close(fd)
            raise
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "since": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
        os.ftruncate(fd, 0)
        os.write(fd, (json.dumps(info) + "\n").encode())
        lock = FolderLock(key, fd)
    FolderLock._held[key] = lock
    return lock


# -- claiming an output folder ----------------------------------------------------------------------
def os_reason(e: OSError) -> str:
    """Why a path cannot be used, for a message that says what to change."""
    if e.errno == errno.ENAMETOOLONG:
        return "a name in it is too long: a file or folder name has at most 255 bytes"
    return str(e.strerror or e)


def check_path(path: Path, flag: str = "--out") -> None:
    """``path`` can be looked up (its names are not too long, ...); else :class:`FolderError`."""
    try:
        os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        pass
    except OSError as e:
        raise FolderError(f"{flag} {path} cannot be used ({os_reason(e)}); choose another {flag}") from None


def check_out(out: Path, overwrite: bool, kind: str = "run") -> None:
    """Whether ``out`` may become a new ``kind`` folder (``--out``); reads only. Raises
    :class:`FolderError` saying why not."""
    out = Path(out)
    flag = "--out"
    check_path(out, flag)
    if out.is_symlink():
        if overwrite:
            raise FolderError(f"{flag} {out} is a symbolic link; --overwrite does not delete through links: "
                              "give the folder's real path, or remove the link")
        if not out.exists():
            raise FolderError(f"{flag} {out} is a broken symbolic link; remove it or choose another {flag}")
    if not out.exists():
        for parent in out.parents:
            if parent.exists() or parent.is_symlink():
                if not parent.is_dir():
                    raise FolderError(f"{flag} {out} cannot be created: {parent} is not a folder")
                break
        return
    if not out.is_dir():
        raise FolderError(f"{flag} {out} exists and is not a folder; choose another {flag}")
    if is_fresh(out):
        return
    resume = (f"pass --resume {out} to continue it, " if kind == "run" else
              "run the same sweep command to continue it, ")
    if not overwrite:
        raise FolderError(f"{flag} {out} already exists; {resume}--overwrite to replace it, or choose another {flag}")
    here = Path.cwd().resolve()
    real = out.resolve()
    if real == here or real in here.parents:
        raise FolderError(f"--overwrite refuses to delete {out}: it is the current folder or one above it")
    marker = read_marker(out)
    if marker is None:
        own = (out / "config.json").is_file() or (out / "sweep.json").is_file()
        if own:
            raise FolderError(f"--overwrite refuses to delete {out}: it has no {MARKER} marker, so it was not "
                              "created by this edison (an older edison, or by hand); if it is an old run to "
                              "discard, delete it by hand, or choose another --out")
        raise FolderError(f"--overwrite refuses to delete {out}: it does not look like an edison run or sweep "
                          f"folder (no {MARKER} marker); choose another --out")
    if marker["kind"] != kind:
        raise FolderError(f"--overwrite refuses to delete {out}: it is an edison {marker['kind']} folder, "
                          f"not a {kind} folder")


def _inner_locks(folder: Path) -> list[FolderLock]:
    """Lock every run folder below ``folder`` (a sweep's runs); FolderBusy if one is in use."""
    taken = []
    try:
        for p in sorted(folder.rglob(LOCK)):
            if p.parent != folder and p.is_file() and not p.is_symlink():
                taken.append(lock_folder(p.parent))
    except BaseException:
        for lock in taken:
            lock.release()
        raise
    return taken


def claim(out: Path, overwrite: bool, kind: str = "run") -> FolderLock:
    """Make ``out`` ready for a new ``kind`` and return its lock (held; release it when done).

    Checks as :func:`check_out`, creates the folder if needed and locks it, checks again under the
    lock (the folder may have changed meanwhile) and, with ``overwrite``, deletes everything in it
    but the lock file. Call it last, once every other input has been checked."""
    out = Path(out)
    check_out(out, overwrite, kind)
    before = read_marker(out) if out.is_dir() else None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FolderError(f"cannot create --out {out}: {e.strerror or e}") from None
    lock = lock_folder(out, kind)
    try:
        check_out(out, overwrite, kind)
        if not is_fresh(out):
            if read_marker(out) != before:
                raise FolderError(f"{out} changed while it was being checked; run the command again")
            inner = _inner_locks(out)
            try:
                for p in out.iterdir():
                    if p.name == LOCK:
                        continue
                    if p.is_dir() and not p.is_symlink():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
            finally:
                for i in inner:
                    i.release()
    except BaseException:
        lock.release()
        raise
    return lock
