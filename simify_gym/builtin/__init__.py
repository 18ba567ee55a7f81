"""Built-in scenes, shipped as package data; regenerate with ``python -m simify_gym.builtin``."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from importlib import resources
from pathlib import Path

import trimesh

from simify_gym.builtin.layouts import BUILTIN_SCENES, TABLE, BuiltinScene
from simify_gym.scene_format import FORMAT


def builtin_scene_dir(name: str) -> Path:
    """The shipped folder of a built-in scene (``stacking``, ``cantilever``, ``dominoes``)."""
    if name not in BUILTIN_SCENES:
        raise KeyError(f"unknown built-in scene {name!r}; known: {sorted(BUILTIN_SCENES)}")
    return Path(str(resources.files("simify_gym").joinpath("scenes", name)))


def write_scene(scene: BuiltinScene, out_dir: Path) -> Path:
    """Write a built-in scene as a ``simify-scene/1`` directory, atomically.

    The folder is written next to ``out_dir`` under a temporary name and renamed at the end,
    so a failure never leaves a half-written scene.
    """
    import coacd

    coacd.set_log_level("error")
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}-", dir=out_dir.parent))
    try:
        objects = []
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
            obj.mesh.export(tmp / entry["visual_mesh"])
            if obj.parts is not None:
                parts = trimesh.Scene()
                for i, part in enumerate(obj.parts(obj.mesh)):
                    parts.add_geometry(part, geom_name=f"part_{i}")
                entry["collision_mesh"] = f"{obj.name}.collision.obj"
                parts.export(tmp / entry["collision_mesh"])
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
                    "collision": "coacd (seed 0); exact sectors for annuli",
                },
            },
        }
        (tmp / "scene.json").write_text(json.dumps(data, indent=2) + "\n")
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def generate_all(root: Path) -> list[Path]:
    """Write every built-in scene under ``root``; returns the scene folders."""
    return [write_scene(factory(), Path(root) / name) for name, factory in BUILTIN_SCENES.items()]


__all__ = ["BUILTIN_SCENES", "builtin_scene_dir", "generate_all", "write_scene"]
