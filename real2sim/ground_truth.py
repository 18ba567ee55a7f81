"""The world a capture came from, as a scene, and a reconstruction measured against it.

A benchmark renders its capture from a :class:`~real2sim.ycb_scenes.TabletopScene` of true YCB
scans. :func:`write_true_scene` writes that world as a ``simify-scene/1`` directory the way
``simify real2sim`` writes a reconstruction — the same physics (density, CoACD parts), the same
task block from the same meshes (:func:`real2sim.roles.default_task`), the same frames (each
object's frame at its mesh's bounding-box centre, axis-aligned) — so it is both the oracle
completion (a search on it is the upper bound of what a reconstruction can give) and the world
a reconstruction's plan is scored and executed in.

:func:`reconstruction_f1` pairs a reconstructed scene's objects with the true ones
(:func:`simify_scene.correspondence.match_scenes`) and scores every pair's mesh, where it stands
in the world, against the true mesh (F1 at 1 cm, no alignment: an offset is an error a plan
inherits).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from real2sim.export import ExportObject, export_scene, table_block
from real2sim.metrics import compare, sample_surface
from real2sim.physics import PhysicsConfig, physical_properties
from real2sim.pipeline import safe_name
from real2sim.roles import Roles, TaskObject, default_task
from real2sim.ycb_scenes import TabletopScene
from simify_scene.correspondence import match_scenes
from simify_scene.geometry import pose_to_matrix
from simify_scene.scene_format import SceneSpec, load_scene


def write_true_scene(
    world: TabletopScene,
    out_dir: str | Path,
    task: str = "stacking",
    roles: Roles | None = None,
    physics: PhysicsConfig | None = None,
    *,
    overwrite: bool = False,
) -> Path:
    """Write a tabletop world of true meshes as a scene directory.

    Args:
        world: The table and the objects at their true poses.
        out_dir: The scene folder to write.
        task: ``stacking``, ``cantilever`` or ``dominoes``.
        roles: Roles by object number (1-based, the world's order), as roles.json gives them.
        physics: Density, friction and CoACD settings (default: real2sim's).
        overwrite: Replace an existing folder.

    Returns:
        The scene folder.
    """
    roles = roles or Roles()
    physics = physics or PhysicsConfig()
    taken: set[str] = set()
    objects = []
    for number, placed in enumerate(world.objects, start=1):
        name = safe_name(roles.names.get(number) or placed.name, taken)
        props = physical_properties(placed.mesh, name, number, physics)
        objects.append(
            ExportObject(
                number=number,
                name=name,
                role=roles.role(number),
                mesh=placed.mesh,
                parts=list(props.collision.parts),
                mass=props.mass,
                friction=props.friction,
                restitution=props.restitution,
                description=f"{placed.name}, the true YCB scan",
                provenance={"fit": "ground truth"},
            )
        )
    block = default_task(task, [TaskObject(o.name, o.role, o.mesh) for o in objects], roles)
    extent = world.table.bounds[:, :2]
    return export_scene(
        out_dir,
        objects,
        block,
        table_block(objects, extent),
        name=Path(out_dir).name,
        provenance={"input": "ground truth", "backends": {"collision": physics.decomposition}},
        overwrite=overwrite,
    )


def reconstruction_f1(
    found: SceneSpec | str | Path,
    truth: SceneSpec | str | Path,
    threshold: float = 0.01,
    samples: int = 20000,
) -> dict[str, Any]:
    """F1 of every found object's mesh, where it stands, against its true object's mesh.

    Args:
        found: The reconstructed scene (or its folder).
        truth: The true scene (or its folder, from :func:`write_true_scene`).
        threshold: The F1's distance threshold (m).
        samples: Surface samples per mesh.

    Returns:
        ``objects`` (true objects), ``found`` (found objects), ``matched`` (pairs),
        ``f1`` per found name (0 for an object with no true one), ``mean_f1`` over the true
        objects (a true object nothing was found for counts 0), and the pairing itself.
    """
    found = found if isinstance(found, SceneSpec) else load_scene(found)
    truth = truth if isinstance(truth, SceneSpec) else load_scene(truth)
    pairing = match_scenes(found, truth)
    f1 = {name: 0.0 for name in pairing.unmatched_found}
    for name, true_name in pairing.pairs.items():
        f1[name] = _placed_f1(found, truth, name, true_name, threshold, samples)
    total = sum(f1[n] for n in pairing.pairs)
    return {
        "objects": len(truth.objects),
        "found": len(found.objects),
        "matched": len(pairing.pairs),
        "f1": {k: round(v, 4) for k, v in f1.items()},
        "mean_f1": round(total / max(len(truth.objects), 1), 4),
        "pairing": pairing.to_dict(),
    }


def _placed_f1(
    found: SceneSpec, truth: SceneSpec, name: str, true_name: str, threshold: float, n: int
) -> float:
    def samples(scene: SceneSpec, obj_name: str, seed: int):
        obj = scene.object(obj_name)
        mesh = obj.visual.copy().apply_transform(pose_to_matrix(obj.initial_pose.as_array()))
        return sample_surface(mesh, n, seed, what=obj_name)

    metrics = compare(samples(found, name, 1), samples(truth, true_name, 0), threshold)
    return float(np.nan_to_num(metrics.f1))
