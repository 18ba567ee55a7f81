"""Which kind of output folder this is, and reading files that must stay inside it.

Every file the viewer reads is found through :func:`inside`: a path that a JSON file names is
resolved (symbolic links included) and refused when it leaves the folders the viewer was given.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from simify.view.errors import ViewError

SCENE, SEARCH, EXECUTION, PIPELINE = "scene", "search", "execution", "pipeline"
#: The file that marks each kind of folder, checked in this order.
MARKERS = (
    (PIPELINE, "pipeline.json"),
    (SCENE, "scene.json"),
    (EXECUTION, "execution.json"),
    (SEARCH, "plan.json"),
    (SEARCH, "run.json"),
    (SEARCH, "history.csv"),
)
#: Sub-folders of a ``simify run`` folder (simify.pipeline.OUTPUTS), in the order they run.
PIPELINE_PARTS = ((SCENE, "scene"), (SEARCH, "search"), (EXECUTION, "execution"))


def folder_kind(folder: str | Path) -> str:
    """The kind of an output folder: ``scene``, ``search``, ``execution`` or ``pipeline``.

    Args:
        folder: A folder written by ``simify real2sim``, ``optimize``, ``execute`` or ``run``.

    Returns:
        One of :data:`SCENE`, :data:`SEARCH`, :data:`EXECUTION`, :data:`PIPELINE`.

    Raises:
        ViewError: The folder is missing, empty or holds none of the marker files.
    """
    root = Path(folder)
    if not root.exists():
        raise ViewError(root, "no such folder")
    if not root.is_dir():
        raise ViewError(root, "not a folder (give the output folder, not a file in it)")
    for kind, marker in MARKERS:
        if (root / marker).is_file():
            return kind
    if not any(root.iterdir()):
        raise ViewError(root, "the folder is empty")
    names = ", ".join(sorted({m for _, m in MARKERS}))
    raise ViewError(root, f"not an output folder of simify: it holds none of {names}")


def inside(roots: Iterable[Path], path: str | Path, named_in: str | Path) -> Path:
    """``path`` resolved, if it lies in one of ``roots``.

    Args:
        roots: The folders the viewer may read (each resolved).
        path: A path, relative to the first root or absolute, as a file names it.
        named_in: The file that names ``path`` (for the error message).

    Raises:
        ViewError: The path leaves every root.
    """
    roots = [Path(r).resolve() for r in roots]
    candidate = Path(path)
    if not candidate.is_absolute():
        candidate = roots[0] / candidate
    resolved = candidate.resolve()
    if not any(resolved == r or resolved.is_relative_to(r) for r in roots):
        raise ViewError(
            named_in, f"names {path}, outside the folder given ({roots[0]}); it is not read"
        )
    return resolved


def member(root: Path, *parts: str) -> Path:
    """The file ``root/parts...``, resolved; refused where a link takes it out of ``root``.

    Raises:
        ViewError: The path leaves ``root``.
    """
    return inside([root], Path(*parts), root)


def read_json(path: Path, *, required: bool = True) -> Any:
    """A JSON file's content; None for a missing file that is not ``required``.

    Raises:
        ViewError: The file is missing (and required), unreadable or not valid JSON.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        if not required:
            return None
        raise ViewError(path, "missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ViewError(path, f"cannot be read: {exc}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ViewError(
            path, f"not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}"
        ) from None


def read_csv_rows(path: Path) -> list[dict[str, float]]:
    """The rows of a numeric CSV file (``history.csv``), each a dict of floats; [] if missing.

    Raises:
        ViewError: A cell that is not a number.
    """
    if not path.is_file():
        return []
    rows = []
    with path.open(newline="", encoding="utf-8") as handle:
        for line, row in enumerate(csv.DictReader(handle), start=2):
            try:
                rows.append({key: float(value) for key, value in row.items()})
            except (TypeError, ValueError):
                raise ViewError(path, f"line {line}: not a row of numbers: {row}") from None
    return rows


def field(data: Any, path: str, file: Path) -> Any:
    """``data[key1][key2]...`` for ``path`` ``"key1.key2"``, naming the file when it is missing.

    Raises:
        ViewError: A key is missing or a value is not an object.
    """
    value = data
    for key in path.split("."):
        if not isinstance(value, dict) or key not in value:
            raise ViewError(file, f"{path}: missing")
        value = value[key]
    return value
