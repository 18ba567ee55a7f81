"""A scene folder (``simify real2sim`` or a built-in scene) read for the viewer.

The scene itself comes through :func:`simify_scene.load_scene` (every check of the format), after
each mesh path of ``scene.json`` is checked to stay inside the folder. A real2sim folder adds,
from ``stages/``, each object's captured points (world frame), its completion's fit and residual
and its ICP fitness, and the camera poses of the capture.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from simify.view.errors import ViewError
from simify.view.folders import field as json_field
from simify.view.folders import inside, member, read_json

#: The per-object numbers of real2sim's stage summary that the viewer shows.
NUMBERS = ("points", "fit", "residual_m", "icp_fitness", "icp_rmse_m", "mass_kg", "size_m")


@dataclass(frozen=True)
class ObjectView:
    """One object: its visual mesh in its own frame, its pose and what real2sim measured.

    Attributes:
        name: The object's name.
        role: ``movable``, ``static`` or ``target``.
        vertices: ``(V, 3)`` the visual mesh's vertices, object frame (m).
        faces: ``(F, 3)`` its triangles.
        pose: ``(7,)`` the initial pose ``[x, y, z, qw, qx, qy, qz]``.
        points: ``(N, 3)`` the captured points of the object, world frame; None if unknown.
        numbers: real2sim's numbers of the object (:data:`NUMBERS`); empty if unknown.
    """

    name: str
    role: str
    vertices: np.ndarray = field(repr=False)
    faces: np.ndarray = field(repr=False)
    pose: np.ndarray
    points: np.ndarray | None = field(default=None, repr=False)
    numbers: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SceneView:
    """A scene as the viewer shows it.

    Attributes:
        root: The scene folder.
        name: The scene's name.
        task: The task's name (``stacking``, ...).
        table_top: Height of the table top (m).
        table_size: Full extents of a box table (m), None for a plane.
        objects: The objects in file order.
        camera_poses: ``(V, 4, 4)`` world_from_camera of the capture's views, None if unknown.
        masks: The numbered masks picture of the report, None if absent.
        sha256: The scene's content hash (as plans name it).
    """

    root: Path
    name: str
    task: str
    table_top: float
    table_size: tuple[float, float, float] | None
    objects: tuple[ObjectView, ...]
    camera_poses: np.ndarray | None = None
    masks: Path | None = None
    sha256: str = ""

    def object(self, name: str) -> ObjectView | None:
        """The object called ``name``, None if the scene has none."""
        return next((o for o in self.objects if o.name == name), None)


def read_scene(folder: str | Path) -> SceneView:
    """Read a scene folder.

    Args:
        folder: A folder with ``scene.json`` (and, from real2sim, ``stages/``, ``report/``).

    Raises:
        ViewError: A missing, corrupt or invalid file, or a mesh outside the folder.
    """
    from simify_scene.errors import SceneError
    from simify_scene.scene_format import load_scene

    root = Path(folder).resolve()
    scene_file = member(root, "scene.json")
    data = read_json(scene_file)
    _check_mesh_paths(data, root, scene_file)
    try:
        spec = load_scene(root)
    except SceneError as exc:
        raise ViewError(exc.file, f"{exc.field}: {exc.reason}") from None
    stages = _stage_objects(root)
    objects = tuple(
        ObjectView(
            name=o.name,
            role=o.role,
            vertices=np.asarray(o.visual.vertices, dtype=np.float32),
            faces=np.asarray(o.visual.faces, dtype=np.uint32),
            pose=o.initial_pose.as_array(),
            points=_points(root, stages.get(o.name)),
            numbers={k: v for k, v in stages.get(o.name, {}).items() if k in NUMBERS},
        )
        for o in spec.objects
    )
    masks = member(root, "report", "masks.png")
    return SceneView(
        root=root,
        name=spec.name,
        task=spec.task.name,
        table_top=spec.table.top_z,
        table_size=None if spec.table.size is None else tuple(spec.table.size),
        objects=objects,
        camera_poses=_camera_poses(root),
        masks=masks if masks.is_file() else None,
        sha256=spec.sha256,
    )


def _check_mesh_paths(data: Any, root: Path, scene_file: Path) -> None:
    """Refuse a scene.json whose mesh paths leave its folder (before anything is loaded)."""
    objects = data.get("objects") if isinstance(data, dict) else None
    if not isinstance(objects, list):
        raise ViewError(scene_file, "objects: missing or not a list")
    for obj in objects:
        for key in ("visual_mesh", "collision_mesh"):
            if isinstance(obj, dict) and isinstance(obj.get(key), str):
                inside([root], obj[key], scene_file)


def _stage_objects(root: Path) -> dict[str, dict[str, Any]]:
    """real2sim's per-object summary rows (``stages/stages.json``) by name; {} if absent."""
    path = member(root, "stages", "stages.json")
    data = read_json(path, required=False)
    if data is None:
        return {}
    rows = json_field(data, "objects", path)
    if not isinstance(rows, list) or not all(isinstance(r, dict) and "name" in r for r in rows):
        raise ViewError(path, "objects: not a list of objects with names")
    return {r["name"]: r for r in rows}


def _points(root: Path, row: dict[str, Any] | None) -> np.ndarray | None:
    """The captured points of the object of a stage row, world frame; None without a file."""
    if row is None or "number" not in row:
        return None
    path = inside([root], Path("stages") / f"object_{row['number']}_points.ply", root)
    if not path.is_file():
        return None
    import trimesh

    try:
        cloud = trimesh.load(path, file_type="ply")
        points = np.asarray(cloud.vertices, dtype=np.float32).reshape(-1, 3)
    except Exception as exc:  # trimesh raises many kinds on a corrupt file
        raise ViewError(path, f"not a readable point cloud: {exc}") from None
    if not np.all(np.isfinite(points)):
        raise ViewError(path, "the points are not all finite")
    return points


def _camera_poses(root: Path) -> np.ndarray | None:
    """The capture's camera poses (``stages/segmentation.npz``), None if absent."""
    path = member(root, "stages", "segmentation.npz")
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            poses = np.asarray(data["camera_poses"], dtype=np.float64)
    except (OSError, KeyError, ValueError) as exc:
        raise ViewError(path, f"no camera poses readable: {exc}") from None
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ViewError(path, f"camera_poses: expected (V, 4, 4), got {poses.shape}")
    return poses


def builtin_scene_folder(name: str) -> Path | None:
    """The shipped folder of a built-in scene (package data of ``simify_gym``), None if unknown.

    Found without importing ``simify_gym`` (which loads the simulator).
    """
    spec = importlib.util.find_spec("simify_gym")
    if spec is None or not spec.submodule_search_locations:
        return None
    folder = Path(next(iter(spec.submodule_search_locations))) / "scenes" / name
    return folder if (folder / "scene.json").is_file() and name.isidentifier() else None
