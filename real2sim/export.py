"""The export stage: reconstructed objects -> a ``simify-scene/1`` directory.

Each object's mesh and convex parts arrive in the world frame (table top at z = 0); the scene
stores them in the object's own frame, centred on its bounding box, with that centre as the
initial pose. The folder is written by :func:`simify_scene.scene_writer.write_scene_dir`:
assembled under a temporary name, loaded back, then renamed, so a failed export leaves nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from simify_scene.scene_format import FORMAT
from simify_scene.scene_writer import write_scene_dir

TABLE_MARGIN = 0.15  # m of table beyond everything seen on it
TABLE_THICKNESS = 0.05


@dataclass
class ExportObject:
    """One reconstructed object, ready for the scene.

    Attributes:
        number: Its number from segmentation (1-based).
        name: Its name in the scene (unique).
        role: ``movable``, ``static`` or ``target``.
        mesh: Watertight visual mesh, world frame.
        parts: Convex collision parts, world frame.
        mass: Mass in kg (static objects: ignored).
        friction: Friction coefficient.
        restitution: Restitution coefficient.
        description: Free text for scene.json.
        provenance: What made it (fit type, residual, backends), for scene.json.
    """

    number: int
    name: str
    role: str
    mesh: trimesh.Trimesh
    parts: list[trimesh.Trimesh]
    mass: float
    friction: float
    restitution: float
    description: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)


def table_block(
    objects: Sequence[ExportObject],
    table_extent: np.ndarray,
    friction: float = 0.6,
    restitution: float = 0.0,
) -> dict:
    """A box table centred on the world origin covering the table seen and every object."""
    corners = [np.asarray(table_extent, dtype=np.float64).reshape(2, 2)]
    corners += [o.mesh.bounds[:, :2] for o in objects]
    reach = float(np.abs(np.concatenate(corners)).max()) + TABLE_MARGIN
    size = round(2.0 * reach, 4)
    return {
        "type": "box",
        "size": [size, size, TABLE_THICKNESS],
        "top_z": 0.0,
        "friction": float(friction),
        "restitution": float(restitution),
    }


def export_scene(
    out_dir: str | Path,
    objects: Sequence[ExportObject],
    task: dict,
    table: dict,
    *,
    name: str,
    noise: dict | None = None,
    provenance: dict | None = None,
    extra: Callable[[Path], None] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write the scene directory.

    Args:
        out_dir: The scene folder to create.
        objects: The reconstructed objects (names unique).
        task: The task block (see :func:`real2sim.roles.default_task`).
        table: The table block (see :func:`table_block`).
        name: The scene's name.
        noise: Placement noise (default 1 cm and 0.02 rad, as the built-in scenes).
        provenance: Where the scene came from (input, backends).
        extra: Writes more files (report, stage outputs) into the temporary folder.
        overwrite: Replace an existing folder.

    Returns:
        The scene folder.
    """
    entries, meshes, parts = [], {}, {}
    for obj in objects:
        centre = obj.mesh.bounds.mean(axis=0)
        local = obj.mesh.copy()
        local.apply_translation(-centre)
        entry = {
            "name": obj.name,
            "role": obj.role,
            "description": obj.description,
            "visual_mesh": f"{obj.name}.obj",
            "collision_mesh": f"{obj.name}.collision.obj",
            "friction": float(obj.friction),
            "restitution": float(obj.restitution),
            "initial_pose": {"p": [round(float(v), 6) for v in centre], "q": [1.0, 0.0, 0.0, 0.0]},
        }
        if obj.role != "static":
            entry["mass"] = round(float(obj.mass), 6)
        meshes[entry["visual_mesh"]] = local
        moved = []
        for part in obj.parts:
            part = part.copy()
            part.apply_translation(-centre)
            moved.append(part)
        parts[entry["collision_mesh"]] = moved
        entries.append(entry)
    scene = {
        "format": FORMAT,
        "name": name,
        "gravity": [0.0, 0.0, -9.81],
        "table": table,
        "objects": entries,
        "task": task,
        "placement_noise": noise or {"position_std": 0.01, "rotation_std": 0.02},
        "provenance": {"generator": "simify real2sim", **(provenance or {})},
    }
    return write_scene_dir(out_dir, scene, meshes, parts, overwrite=overwrite, extra=extra)
