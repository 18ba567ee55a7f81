"""Atomic checkpoints of a search run.

A checkpoint is a pickle of ``{"format": FORMAT, "state": state}``. It is written to a
temporary file in the same folder, flushed to disk and then renamed over the old one
(``os.replace``), so a crash or a full disk never leaves a half-written checkpoint in place of
a good one.

Checkpoints are pickles: load only files you wrote yourself.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

from simify_scene.files import atomic_write_bytes

#: The format tag stored in, and required of, every checkpoint.
FORMAT = "simify-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint file is missing, truncated, corrupt or not a simify checkpoint."""


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> None:
    """Pickle ``state`` to ``path`` atomically.

    Args:
        path: Checkpoint file; its folder must exist.
        state: Picklable dict (numpy arrays and plain values).

    Raises:
        TypeError: If ``state`` is not a dict.
        pickle.PicklingError: If ``state`` cannot be pickled (nothing is written then).
    """
    if not isinstance(state, dict):
        raise TypeError(f"checkpoint state must be a dict, got {type(state).__name__}")
    data = pickle.dumps({"format": FORMAT, "state": state}, protocol=pickle.HIGHEST_PROTOCOL)
    atomic_write_bytes(path, data)


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Args:
        path: Checkpoint file.

    Returns:
        The ``state`` dict that was saved.

    Raises:
        CheckpointError: Naming the file and the reason, if it is missing or unreadable,
            truncated or corrupt (unpickling fails), or not a ``simify-checkpoint/1`` file.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path}: file does not exist")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"checkpoint {path}: cannot be read ({e})") from e
    if not data:
        raise CheckpointError(f"checkpoint {path}: file is empty (truncated)")
    try:
        payload = pickle.loads(data)
    except Exception as e:  # EOFError, UnpicklingError, ValueError, ... all mean corrupt
        raise CheckpointError(
            f"checkpoint {path}: truncated or corrupt, unpickling failed ({type(e).__name__}: {e})"
        ) from e
    if not isinstance(payload, dict) or "format" not in payload:
        raise CheckpointError(f"checkpoint {path}: not a simify checkpoint (no format tag)")
    if payload["format"] != FORMAT:
        raise CheckpointError(
            f"checkpoint {path}: format {payload['format']!r} is not supported"
            f" (expected {FORMAT!r})"
        )
    state = payload.get("state")
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path}: state is missing or not a dict")
    return state
