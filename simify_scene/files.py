"""The project's files: one atomic writer, one JSON converter and checks of loaded JSON."""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write(
    path: str | os.PathLike, write: Callable[[Any], None], binary: bool = False
) -> Path:
    """Write a file through a temporary sibling and ``os.replace``: never half a file.

    The temporary file is flushed and fsynced before the rename, and the folder after it where
    the platform allows, so neither a crash nor a full disk leaves a half-written file (or none)
    in place of a good one. Plans, summaries, histories, checkpoints, ``execution.json`` and the
    search's pictures go through here (see docs/design.md, "Files").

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
    _fsync_folder(path.parent)
    return path


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (not possible on every platform)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write text atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda f: f.write(text))


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write bytes atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda f: f.write(data), binary=True)


def to_jsonable(value: Any, *, nonfinite_as_none: bool = False) -> Any:
    """Plain JSON values from numpy scalars and arrays, paths and tuples, nested anywhere.

    Args:
        value: What to convert.
        nonfinite_as_none: Write NaN and infinities as ``null`` (a summary's missing numbers);
            by default they are kept, so that a validator can name them.

    Returns:
        Dicts (string keys), lists, strings, numbers, booleans and None; anything else as its
        ``str``.
    """
    if isinstance(value, dict):
        return {
            str(k): to_jsonable(v, nonfinite_as_none=nonfinite_as_none) for k, v in value.items()
        }
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, nonfinite_as_none=nonfinite_as_none) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist(), nonfinite_as_none=nonfinite_as_none)
    if isinstance(value, np.generic):
        return to_jsonable(value.item(), nonfinite_as_none=nonfinite_as_none)
    if isinstance(value, float):
        return None if nonfinite_as_none and not math.isfinite(value) else value
    if value is None or isinstance(value, (bool, int, str)):
        return value
    return str(value)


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
