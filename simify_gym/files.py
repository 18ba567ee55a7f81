"""Small helpers for the project's files: atomic writes and checks of loaded JSON."""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any


def atomic_write(
    path: str | os.PathLike, write: Callable[[Any], None], binary: bool = False
) -> Path:
    """Write a file through a temporary sibling and ``os.replace``: never half a file.

    Args:
        path: The destination; its folder is created if missing.
        write: Called with the open temporary file object.
        binary: Open the temporary file in binary mode.

    Returns:
        The destination path. On any error the destination is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(
            fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})
        ) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; results and plans are for reading
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write text atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda f: f.write(text))


def json_path(path) -> str:
    """A JSON path such as ``objects[2].initial_pose.q`` from a sequence of keys and indices."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "-"


def find_non_finite(data: Any, path: tuple = ()) -> tuple[str, float] | None:
    """The JSON path and value of the first NaN or infinite number in ``data``, else None.

    Python's ``json`` reads and writes NaN, Infinity and overflowing numbers such as 1e400,
    none of which is JSON, and JSON Schema's range checks let NaN through.
    """
    if isinstance(data, float) and not math.isfinite(data):
        return json_path(path), data
    items = (
        data.items()
        if isinstance(data, dict)
        else enumerate(data)
        if isinstance(data, list)
        else ()
    )
    for key, value in items:
        found = find_non_finite(value, (*path, key))
        if found is not None:
            return found
    return None
