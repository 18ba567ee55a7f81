"""RGB-D -> scene directory: segmentation, completion, registration, physics, export.

Each stage is a registered backend (see ``real2sim.segmentation``, ``real2sim.completion``),
and each writes what it made under ``stages/`` in the output folder: the masks, every object's
partial cloud, every completed mesh, the physics. The scene, the report and the stage outputs
are assembled in a temporary folder and appear together, or not at all.

This module holds the run's configuration (:class:`Real2SimConfig`), :func:`run_real2sim` and
one private function per stage (load, segment, check roles, reconstruct each object, export);
the result types live in :mod:`real2sim.results` and are re-exported here.
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh

from real2sim import report
from real2sim.completion import Completer, make_completer
from real2sim.export import ExportObject, export_scene, table_block
from real2sim.frames import Real2SimError, RGBDFrame
from real2sim.inputs import load_input
from real2sim.observations import ObjectObservation, Segmentation
from real2sim.physics import PhysicsConfig, physical_properties
from real2sim.refine import refine_pose
from real2sim.results import ObjectResult, Real2SimResult, object_summary
from real2sim.roles import Roles, TaskObject, check_task_roles, default_task
from real2sim.segmentation import make_segmenter


@dataclass
class Real2SimConfig:
    """What to run.

    Attributes:
        task: ``stacking``, ``cantilever`` or ``dominoes``.
        segmenter: Segmentation backend and its settings.
        completer: Completion backend and its settings.
        refine: Refine each mesh's pose by ICP against its partial cloud.
        physics: Mass, friction and collision-part settings.
        roles: Object roles and task overrides (roles.json).
        name: Scene name (default: the output folder's name).
    """

    task: str = "stacking"
    segmenter: str = "geometric"
    segmenter_config: dict[str, Any] = field(default_factory=dict)
    completer: str = "geometric"
    completer_config: dict[str, Any] = field(default_factory=dict)
    refine: bool = True
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    roles: Roles = field(default_factory=Roles)
    name: str | None = None


def safe_name(text: str, taken: set[str]) -> str:
    """A scene-file name (``[A-Za-z0-9_-]+``) made unique against ``taken``."""
    base = re.sub(r"[^A-Za-z0-9_\-]+", "_", text).strip("_") or "object"
    name, i = base, 2
    while name in taken:
        name, i = f"{base}_{i}", i + 1
    taken.add(name)
    return name


def run_real2sim(
    frames: list[RGBDFrame] | str | Path,
    out_dir: str | Path,
    config: Real2SimConfig | None = None,
    *,
    overwrite: bool = False,
    log: Callable[[str], None] | None = print,
) -> Real2SimResult:
    """Turn RGB-D frames (or an input folder) into a scene directory.

    Args:
        frames: The frames, or an input folder (see :func:`real2sim.inputs.load_input`).
        out_dir: The scene folder to write (scene.json, meshes, ``report/``, ``stages/``).
        config: What to run.
        overwrite: Replace an existing folder.
        log: Progress lines go here (None: quiet).

    Returns:
        The result; the scene loads with ``gym.make("Simify-Scene", scene=out_dir)``.

    Raises:
        Real2SimError: Bad input, no table, no object, an object that cannot be meshed or
            roles that do not fit the task; nothing is written.
        FileExistsError: ``out_dir`` exists and ``overwrite`` is false.
    """
    config = config or Real2SimConfig()
    say = log or (lambda _: None)
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir}: exists; pass overwrite=True (--overwrite) to replace")
    # completion, registration and physics are summed over objects (they run in parallel);
    # objects_wall is their wall time, total the whole run's. The result holds this very dict,
    # so the report (written during the export) has every stage's time but the export's.
    seconds: dict[str, float] = {}
    begin = time.perf_counter()
    frames, source = _load_frames(frames)
    segmentation = _segment(frames, config, seconds, say)
    _check_roles(segmentation, config, out_dir)
    objects = _reconstruct_objects(segmentation, config, seconds, say)
    task = default_task(
        config.task, [TaskObject(o.name, o.role, o.mesh) for o in objects], config.roles
    )
    result = Real2SimResult(out_dir, segmentation, objects, task, seconds)
    _export(result, config, source, overwrite)
    seconds["total"] = time.perf_counter() - begin
    say(f"wrote {out_dir} ({seconds['total']:.1f} s)")
    return result


def _load_frames(frames: list[RGBDFrame] | str | Path) -> tuple[list[RGBDFrame], str | None]:
    """The frames, and the input folder they were read from (None when given as frames)."""
    if isinstance(frames, list):
        return frames, None
    return load_input(frames), str(frames)


def _segment(
    frames: list[RGBDFrame],
    config: Real2SimConfig,
    seconds: dict[str, float],
    say: Callable[[str], None],
) -> Segmentation:
    """Run the configured segmenter; its time goes to ``seconds["segmentation"]``."""
    start = time.perf_counter()
    segmentation = make_segmenter(config.segmenter, **config.segmenter_config).segment(frames)
    seconds["segmentation"] = time.perf_counter() - start
    count = len(segmentation.objects)
    say(f"segmentation ({config.segmenter}): {count} objects in {seconds['segmentation']:.1f} s")
    for line in segmentation.skipped:
        say(f"  skipped: {line}")
    return segmentation


def _check_roles(segmentation: Segmentation, config: Real2SimConfig, out_dir: Path) -> None:
    """Check the roles against the objects found and the task.

    Raises:
        Real2SimError: The roles do not fit; the numbered masks are written beside ``out_dir``
            (as ``<name>-masks.png``) and the message says where.
    """
    count = len(segmentation.objects)
    try:
        config.roles.check(count)
        check_task_roles(config.task, config.roles, count)
    except Real2SimError as exc:
        # The user needs the objects' numbers to write roles.json: leave the numbered masks
        # beside the (unwritten) scene folder.
        preview = out_dir.with_name(out_dir.name + "-masks.png")
        report.write_masks_preview(preview, segmentation)
        raise Real2SimError(
            exc.file, exc.field, f"{exc.reason}; the objects' numbers are drawn in {preview}"
        ) from None


def _reconstruct_objects(
    segmentation: Segmentation,
    config: Real2SimConfig,
    seconds: dict[str, float],
    say: Callable[[str], None],
) -> list[ObjectResult]:
    """Complete, refine and give physics to every object, one line logged per object.

    The per-object stage times are summed into ``seconds`` (``completion``, ``registration``,
    ``physics``); ``objects_wall`` is the wall time of them all.
    """
    seg_objects = segmentation.objects
    completer = make_completer(config.completer, **config.completer_config)
    taken: set[str] = set()
    names = [safe_name(config.roles.names.get(o.number) or o.label, taken) for o in seg_objects]

    def reconstruct(k: int) -> tuple[ObjectResult, tuple[float, float, float]]:
        return _reconstruct(seg_objects[k], names[k], completer, segmentation.frames, config)

    # Objects are independent, and CoACD and open3d release the GIL: one thread per core.
    objects: list[ObjectResult] = []
    seconds.update(completion=0.0, registration=0.0, physics=0.0)
    start = time.perf_counter()
    workers = max(1, min(len(seg_objects), os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for obj, (tc, tr, tp) in pool.map(reconstruct, range(len(seg_objects))):
            objects.append(obj)
            seconds["completion"] += tc
            seconds["registration"] += tr
            seconds["physics"] += tp
            size = " x ".join(f"{v * 100:.1f}" for v in obj.mesh.extents)
            say(
                f"  {obj.number}: {obj.name} ({obj.role}) {obj.completion.fit}, {size} cm,"
                f" {obj.physics.mass:.3f} kg, {len(obj.physics.collision.parts)} parts,"
                f" residual {obj.completion.residual * 1000:.1f} mm ({tc + tr + tp:.1f} s)"
            )
    seconds["objects_wall"] = time.perf_counter() - start
    return objects


def _reconstruct(
    obs: ObjectObservation,
    name: str,
    completer: Completer,
    frames: list[RGBDFrame],
    config: Real2SimConfig,
) -> tuple[ObjectResult, tuple[float, float, float]]:
    """One object: complete, refine (if configured), physics.

    Returns:
        The object's result and the seconds its completion, registration and physics took.
    """
    t0 = time.perf_counter()
    completion = completer.complete(obs, frames)
    t1 = time.perf_counter()
    mesh, fitness, rmse = completion.mesh, float("nan"), float("nan")
    if config.refine:
        mesh, fitness, rmse = refine_pose(completion.mesh, obs.points)
    t2 = time.perf_counter()
    physics = physical_properties(mesh, name, obs.number, config.physics)
    t3 = time.perf_counter()
    role = config.roles.role(obs.number)
    result = ObjectResult(
        obs.number, name, role, obs.points, completion, mesh, fitness, rmse, physics
    )
    return result, (t1 - t0, t2 - t1, t3 - t2)


def _export_objects(objects: list[ObjectResult]) -> list[ExportObject]:
    """The scene file's view of each object: mesh, collision parts, physics, provenance."""
    return [
        ExportObject(
            number=o.number,
            name=o.name,
            role=o.role,
            mesh=o.mesh,
            parts=list(o.physics.collision.parts),
            mass=o.physics.mass,
            friction=o.physics.friction,
            restitution=o.physics.restitution,
            description=f"object {o.number}, reconstructed ({o.completion.fit})",
            provenance={"fit": o.completion.fit, "residual_m": o.completion.residual},
        )
        for o in objects
    ]


def _provenance(
    source: str | None, config: Real2SimConfig, objects: list[ObjectResult]
) -> dict[str, Any]:
    """The scene's provenance block: the input, the backends of every stage, each object's fit."""
    return {
        "input": source,
        "backends": {
            "segmentation": config.segmenter,
            "completion": config.completer,
            "registration": "icp refinement" if config.refine else "none",
            "collision": config.physics.decomposition,
        },
        "objects": {o.name: {"number": o.number, "fit": o.completion.fit} for o in objects},
    }


def _export(
    result: Real2SimResult, config: Real2SimConfig, source: str | None, overwrite: bool
) -> None:
    """Write the scene, the stage outputs and the report; its time goes to ``seconds["export"]``.

    :func:`~real2sim.export.export_scene` assembles everything in a temporary folder that
    replaces ``result.scene_dir`` at the end, so a failure leaves no half-written scene.
    """
    exports = _export_objects(result.objects)
    provenance = _provenance(source, config, result.objects)

    def extra(folder: Path) -> None:
        _write_stages(folder / "stages", result)
        report.write_report(folder / "report", result)

    start = time.perf_counter()
    export_scene(
        result.scene_dir,
        exports,
        result.task,
        table_block(exports, result.segmentation.table_extent),
        name=config.name or result.scene_dir.name,
        provenance=provenance,
        extra=extra,
        overwrite=overwrite,
    )
    result.seconds["export"] = time.perf_counter() - start


def _write_stages(folder: Path, result: Real2SimResult) -> None:
    """Every stage's output, so a stage can be inspected, rerun or swapped on its own."""
    folder.mkdir(parents=True)
    seg = result.segmentation
    np.savez_compressed(
        folder / "segmentation.npz",
        **{
            f"masks_view{v}": np.stack([o.masks[v] for o in seg.objects])
            for v in range(len(seg.frames))
        },
        numbers=np.array([o.number for o in seg.objects]),
        table_extent=seg.table_extent,
        camera_poses=np.stack([f.camera_pose for f in seg.frames]),
    )
    # The masks again in the "masks" backend's layout: rerunning with ``--segmenter masks
    # --masks DIR/stages/masks`` repeats every later stage on this very segmentation.
    names = {str(o.number): o.name for o in result.objects}
    for v in range(len(seg.frames)):
        view = folder / "masks" / (f"view_{v}" if len(seg.frames) > 1 else "")
        view.mkdir(parents=True, exist_ok=True)
        labels = np.zeros(seg.objects[0].masks[v].shape, dtype=np.uint16)
        for o in seg.objects:
            labels[o.masks[v]] = o.number
        cv2.imwrite(str(view / "labels.png"), labels)
        (view / "names.json").write_text(json.dumps(names, indent=2) + "\n")
    for obj in result.objects:
        trimesh.PointCloud(obj.points).export(folder / f"object_{obj.number}_points.ply")
        obj.mesh.export(folder / f"object_{obj.number}_mesh.obj")
    summary = {
        "segmentation": {"backend": seg.backend, "skipped": seg.skipped},
        "objects": [object_summary(o) for o in result.objects],
        "seconds": result.seconds,
    }
    (folder / "stages.json").write_text(json.dumps(summary, indent=2) + "\n")


__all__ = [
    "ObjectResult",
    "Real2SimConfig",
    "Real2SimError",
    "Real2SimResult",
    "object_summary",
    "run_real2sim",
    "safe_name",
]
