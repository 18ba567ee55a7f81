"""Write a ``simify-scene/1`` directory atomically, and only if it loads.

Built-in scenes and real2sim's exports both end here: the folder is assembled under a temporary
name beside its destination, loaded back with :func:`simify_scene.scene_format.load_scene` (so a
scene that its own loader would refuse is never written), and renamed into place at the end.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import trimesh

from simify_scene.errors import SceneError
from simify_scene.scene_format import load_scene


def write_scene_dir(
    out_dir: str | os.PathLike,
    scene: Mapping[str, Any],
    meshes: Mapping[str, trimesh.Trimesh],
    parts: Mapping[str, Sequence[trimesh.Trimesh]] | None = None,
    overwrite: bool = True,
    extra: Callable[[Path], None] | None = None,
) -> Path:
    """Write ``scene.json`` and its mesh files as a scene directory.

    Args:
        out_dir: The scene folder to create.
        scene: The content of ``scene.json``; its objects name their files in ``visual_mesh``
            and ``collision_mesh``.
        meshes: Visual meshes by file name (in the object's own frame).
        parts: Convex collision parts by file name, written as one OBJ with a group per part.
        overwrite: Replace an existing folder (else raise ``FileExistsError``).
        extra: Called with the temporary folder to add more files (a report, stage outputs)
            that then appear atomically with the scene.

    Returns:
        The scene folder.

    Raises:
        FileExistsError: ``out_dir`` exists and ``overwrite`` is false.
        simify_scene.errors.SceneError: The assembled scene does not load; nothing is written.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir}: exists; choose another folder or allow overwriting")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}-", dir=out_dir.parent))
    try:
        for name, mesh in meshes.items():
            mesh.export(tmp / name)
        for name, convex in (parts or {}).items():
            group = trimesh.Scene()
            for i, part in enumerate(convex):
                group.add_geometry(part, geom_name=f"part_{i}")
            group.export(tmp / name)
        (tmp / "scene.json").write_text(json.dumps(scene, indent=2) + "\n")
        if extra is not None:
            extra(tmp)
        try:
            load_scene(tmp)  # refuse to write what the loader would refuse to read
        except SceneError as exc:
            where = out_dir / Path(exc.file).relative_to(tmp)
            raise SceneError(where, exc.field, f"{exc.reason} (nothing was written)") from None
        os.chmod(tmp, 0o755)  # mkdtemp makes it private
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
