"""A process that dies halfway through writing a file, as a crash would: for the crash tests.

The tests start edison in a fresh interpreter that calls :func:`kill_during` before the command
runs (see :func:`command`)."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

from edison.core import checkpoint


def kill_during(name: str) -> None:
    """From now on, this process kills itself (SIGKILL) halfway through writing a checkpoint file
    named ``name``: half the data is in the writer's temporary file, fsynced; the file itself is
    untouched."""
    write = checkpoint.atomic_write_bytes

    def dying(path: Path, data: bytes) -> None:
        path = Path(path)
        if path.name != name:
            return write(path, data)
        tmp = checkpoint.temporary_path(path)
        tmp.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            f.write(data[: len(data) // 2])
            f.flush()
            os.fsync(f.fileno())
            os.kill(os.getpid(), signal.SIGKILL)

    checkpoint.atomic_write_bytes = dying


def command(name: str, *args: str) -> list[str]:
    """``python -m edison.cli ARGS`` in a process that is killed halfway through writing ``name``."""
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import killing_writer; "
            f"killing_writer.kill_during({name!r}); from edison.cli import main; sys.exit(main(sys.argv[1:]))")
    return [sys.executable, "-c", code, *args]
