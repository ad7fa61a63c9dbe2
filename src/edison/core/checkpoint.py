"""Atomic checkpoints and files: a crash mid-write always leaves the previous version usable.

Every file is written to a temporary sibling, flushed and fsynced, then renamed over the target
(``os.replace`` is atomic on POSIX). Checkpoints are numbered by iteration
(``checkpoints/ckpt_000012.pt``); the newest ``keep`` are kept.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import re
from pathlib import Path
from typing import Any

import torch

FORMAT = "edison-checkpoint"
VERSION = 1
_NAME = re.compile(r"^ckpt_(\d{6,})\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read or does not belong to this run."""


class OutputError(RuntimeError):
    """The run's folder cannot be written (disk full, not writable); the message names the last
    intact checkpoint."""


def temporary_path(path: Path) -> Path:
    """The temporary sibling this process writes ``path`` into: ``.NAME.tmpPID``."""
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    try:  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, allow_nan=True) + "\n")


def checkpoint_path(run_dir: Path, iteration: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"ckpt_{iteration:06d}.pt"


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Delete the temporary files that writers killed mid-write left behind (see
    :func:`temporary_path`; those whose process is gone), anywhere under ``folder``. Returns what
    was removed."""
    removed = []
    for p in Path(folder).rglob(".*.tmp*"):
        pid = p.name.rpartition(".tmp")[2]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
            continue  # its writer is still running
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        p.unlink(missing_ok=True)
        removed.append(p)
    return removed


def list_checkpoints(run_dir: Path) -> list[Path]:
    """Checkpoints of a run, oldest first."""
    d = Path(run_dir) / "checkpoints"
    if not d.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in d.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def save_checkpoint(run_dir: Path, iteration: int, state: dict[str, Any], keep: int) -> Path:
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "version": VERSION, "iteration": iteration, **state}, buf)
    path = checkpoint_path(run_dir, iteration)
    atomic_write_bytes(path, buf.getvalue())
    for old in list_checkpoints(run_dir)[:-keep]:
        old.unlink()
    return path


def _unreadable(path: Path, err: Exception) -> str:
    first = (str(err).strip().splitlines() or [""])[0]
    return (f"checkpoint {path} is corrupt or unreadable ({type(err).__name__}: {first}); "
            "move it aside to resume from the previous checkpoint")


def load_checkpoint(path: Path) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist; give an existing checkpoint file "
                              "(a run keeps them in its checkpoints/ folder)")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a file; give a checkpoint file such as "
                              "checkpoints/ckpt_000001.pt")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        if str(err).startswith("Weights only load failed"):  # it names Python objects beyond tensors and plain data
            raise CheckpointError(
                f"checkpoint {path} holds something other than edison's checkpoint data (Python objects, which "
                "could run code when loaded), so it is not loaded; move it out of the checkpoints folder") from None
        raise CheckpointError(_unreadable(path, err)) from None
    except Exception as err:  # torch raises many kinds for truncated/garbled files
        raise CheckpointError(_unreadable(path, err)) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an edison checkpoint; move it out of the checkpoints folder")
    if state.get("version") != VERSION:
        raise CheckpointError(f"{path} has checkpoint version {state.get('version')}, this edison reads {VERSION}")
    return state


def check_policy_state(current: dict[str, Any], saved: Any, checkpoint: Any) -> None:
    """The checkpoint's policy weights ``saved`` have the parameters of the policy whose state is
    ``current``, each of its shape; else :class:`CheckpointError` naming the first that differs."""
    if not isinstance(saved, dict):
        raise CheckpointError(f"checkpoint {checkpoint} holds no policy weights; it is not a run's checkpoint")
    where = f"checkpoint {checkpoint} belongs to another network (a run of another task or config)"
    for name, value in current.items():
        if name not in saved:
            raise CheckpointError(f"{where}: it has no parameter {name!r}, which this run's network has")
        old = saved[name]
        if torch.is_tensor(value) and torch.is_tensor(old) and old.shape != value.shape:
            raise CheckpointError(f"{where}: parameter {name!r} has shape {list(old.shape)} there, "
                                  f"{list(value.shape)} in this run's network")
    extra = [k for k in saved if k not in current]
    if extra:
        raise CheckpointError(f"{where}: its parameter {extra[0]!r} is not in this run's network")


def mismatch(checkpoint: Any, err: Exception) -> CheckpointError:
    """The error of a checkpoint whose state does not load into this run (``err`` from loading it)."""
    first = (str(err).strip().splitlines() or [""])[0]
    return CheckpointError(f"checkpoint {checkpoint} does not match this run ({type(err).__name__}: {first})")
