"""Built-in scenes, shipped as package data; regenerate with ``python -m simify_gym.builtin``."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import trimesh

from simify_gym.builtin.layouts import BUILTIN_SCENES, TABLE, BuiltinObject, BuiltinScene
from simify_scene.convex import gpu_compatible_parts
from simify_scene.scene_format import FORMAT
from simify_scene.scene_writer import write_scene_dir


def builtin_scene_dir(name: str) -> Path:
    """The shipped folder of a built-in scene (``stacking``, ``cantilever``, ``dominoes``)."""
    if name not in BUILTIN_SCENES:
        raise KeyError(f"unknown built-in scene {name!r}; known: {sorted(BUILTIN_SCENES)}")
    return Path(str(resources.files("simify_gym").joinpath("scenes", name)))


def write_scene(scene: BuiltinScene, out_dir: Path) -> Path:
    """Write a built-in scene as a ``simify-scene/1`` directory, atomically (see
    :func:`simify_scene.scene_writer.write_scene_dir`).
    """
    import coacd

    coacd.set_log_level("error")
    objects, meshes, parts = [], {}, {}
    for obj in scene.objects:
        entry = {
            "name": obj.name,
            "role": obj.role,
            "description": obj.description,
            "visual_mesh": f"{obj.name}.obj",
            "friction": obj.friction,
            "restitution": obj.restitution,
            "initial_pose": {
                "p": [round(v, 6) for v in obj.position],
                "q": [round(v, 9) for v in obj.quat],
            },
        }
        meshes[entry["visual_mesh"]] = obj.mesh
        collision = collision_parts(obj)
        if collision is not None:
            entry["collision_mesh"] = f"{obj.name}.collision.obj"
            parts[entry["collision_mesh"]] = collision
        if obj.mass is not None:
            entry["mass"] = obj.mass
        if obj.center_of_mass is not None:
            entry["center_of_mass"] = obj.center_of_mass
        objects.append(entry)
    data = {
        "format": FORMAT,
        "name": scene.name,
        "gravity": [0.0, 0.0, -9.81],
        "table": TABLE,
        "objects": objects,
        "task": scene.task,
        "placement_noise": scene.noise,
        "provenance": {
            "generator": "simify_gym.builtin",
            "input": None,
            "backends": {
                "meshes": "procedural (trimesh)",
                "collision": "coacd (seed 0); exact sectors for annuli; each part reduced"
                " to what PhysX cooks unchanged on the CPU and the GPU (simify_scene.convex)",
            },
        },
    }
    return write_scene_dir(out_dir, data, meshes, parts)


def collision_parts(obj: BuiltinObject) -> list[trimesh.Trimesh] | None:
    """The object's convex parts as PhysX cooks them unchanged (:mod:`simify_scene.convex`);
    None where the visual mesh's own hull is such a part (no collision mesh is written).
    """
    if obj.parts is None:
        hull = obj.mesh.convex_hull
        pieces = gpu_compatible_parts(hull)
        unchanged = len(pieces) == 1 and len(pieces[0].vertices) == len(hull.vertices)
        return None if unchanged else pieces
    return [piece for part in obj.parts(obj.mesh) for piece in gpu_compatible_parts(part)]


def generate_all(root: Path) -> list[Path]:
    """Write every built-in scene under ``root``; returns the scene folders."""
    return [write_scene(factory(), Path(root) / name) for name, factory in BUILTIN_SCENES.items()]


__all__ = ["BUILTIN_SCENES", "builtin_scene_dir", "generate_all", "write_scene"]
