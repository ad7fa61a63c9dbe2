"""Reading the JSON files a user hands edison (design files, a run's ``config.json``, its best
designs): every way such a file can be unreadable becomes one error that names the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["read_json"]


def read_json(path: str | Path, what: str, error: type[Exception] = ValueError) -> Any:
    """The JSON value in ``path``, else ``error`` with a one-line message that names ``what``
    (``"design file"``, ``"run config"``, ...) and the file: it cannot be read, is not UTF-8
    text, is not JSON, nests deeper than Python can follow or holds an integer too long to read."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise error(f"cannot read {what} {path}: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{what} {path} is not UTF-8 text (byte {e.start} is {raw[e.start]:#04x}); "
                    "save it as UTF-8") from None
    try:
        return json.loads(text)
    except RecursionError:
        raise error(f"{what} {path} is nested too deeply to read (lists or objects inside each other "
                    "hundreds of levels deep); it is not a file edison wrote") from None
    except json.JSONDecodeError as e:
        raise error(f"{what} {path} is not valid JSON ({e})") from None
    except ValueError as e:  # an integer of more digits than Python reads
        raise error(f"{what} {path} holds a number too long to read ({str(e).split(':')[0]})") from None
