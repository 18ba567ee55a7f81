"""The ``simify-scene/1`` directory format: dataclasses and a validating loader.

A scene directory holds ``scene.json`` beside its mesh files. :func:`load_scene` checks the
format (JSON Schema, mesh files, dofs, bounds, roles) before anything is built, and every error
names the file, the field and the reason. A task's own parameters are checked by the task
(``simify_gym.tasks.make_task``), which every env does when it is built.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import trimesh

from simify_scene import meshes
from simify_scene.errors import SceneError
from simify_scene.files import find_non_finite, json_path

FORMAT = "simify-scene/1"
DOFS = ("x", "y", "z", "roll", "pitch", "yaw")
ROLES = ("movable", "static", "target")


@dataclass(frozen=True)
class Pose:
    """A rigid pose: position ``p`` (m) and quaternion ``q`` (wxyz, unit)."""

    p: tuple[float, float, float]
    q: tuple[float, float, float, float]

    def as_array(self) -> np.ndarray:
        """The pose as ``[x, y, z, qw, qx, qy, qz]``."""
        return np.array([*self.p, *self.q], dtype=np.float64)


@dataclass(frozen=True)
class TableSpec:
    """The support: a static box (``size`` full extents) or an infinite plane, top at ``top_z``."""

    type: str
    top_z: float
    friction: float
    restitution: float
    size: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class ObjectSpec:
    """One object of the scene, with its meshes already loaded and checked."""

    name: str
    role: str
    visual_mesh: Path
    collision_mesh: Path | None
    mass: float | None
    density: float | None
    center_of_mass: tuple[float, float, float] | None
    friction: float
    restitution: float
    initial_pose: Pose
    visual: trimesh.Trimesh = field(repr=False, compare=False)
    convex_parts: tuple[trimesh.Trimesh, ...] = field(repr=False, compare=False)

    @property
    def hull_vertices(self) -> np.ndarray:
        """Convex-hull vertices of the visual mesh, in the object frame (V, 3)."""
        return meshes.hull_vertices(self.visual)

    @property
    def collision_volume(self) -> float:
        """Summed volume of the convex collision parts (m^3)."""
        return float(sum(p.convex_hull.volume for p in self.convex_parts))

    @property
    def resolved_mass(self) -> float:
        """Mass in kg, from ``mass`` or from ``density`` times the collision volume."""
        if self.mass is not None:
            return self.mass
        return float(self.density) * self.collision_volume


@dataclass(frozen=True)
class TaskSpec:
    """The task: reward name, free dofs with their bounds, fixed dofs, parameters, score range."""

    name: str
    free_dofs: tuple[str, ...]
    bounds: dict[str, tuple[float, float]]
    fixed: dict[str, float]
    params: dict[str, Any]
    score_range: tuple[float, float]


@dataclass(frozen=True)
class NoiseSpec:
    """Gaussian placement noise: position std (m) and rotation std (rad, per axis)."""

    position_std: float
    rotation_std: float


@dataclass(frozen=True)
class SceneSpec:
    """A loaded, validated scene directory."""

    root: Path
    name: str
    gravity: tuple[float, float, float]
    table: TableSpec
    objects: tuple[ObjectSpec, ...]
    task: TaskSpec
    placement_noise: NoiseSpec
    provenance: dict[str, Any]
    sha256: str

    @property
    def scene_file(self) -> Path:
        """The scene.json this spec was read from."""
        return self.root / "scene.json"

    def by_role(self, role: str) -> tuple[ObjectSpec, ...]:
        """The objects with the given role, in file order."""
        return tuple(o for o in self.objects if o.role == role)

    @property
    def movable(self) -> tuple[ObjectSpec, ...]:
        """The objects the robot places, in file order (this order defines the action layout)."""
        return self.by_role("movable")

    @property
    def dynamic(self) -> tuple[ObjectSpec, ...]:
        """Movable objects first, then targets: every simulated dynamic body of one copy."""
        return self.by_role("movable") + self.by_role("target")

    def object(self, name: str) -> ObjectSpec:
        """The object called ``name``."""
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise KeyError(name)


def schema() -> dict[str, Any]:
    """The JSON Schema of scene.json (shipped inside the package)."""
    text = resources.files("simify_scene").joinpath("schema/scene.schema.json").read_text()
    return json.loads(text)


def load_scene(directory: str | Path) -> SceneSpec:
    """Load and validate a scene directory.

    Args:
        directory: A folder holding ``scene.json`` and its meshes.

    Returns:
        The validated scene.

    Raises:
        SceneError: Anything wrong with the directory, named by file, field and reason.

    """
    root = Path(directory)
    scene_file = root / "scene.json"
    if not root.is_dir():
        raise SceneError(root, "-", "scene directory does not exist")
    if not scene_file.is_file():
        raise SceneError(scene_file, "-", "scene.json is missing from the scene directory")
    raw_bytes = scene_file.read_bytes()
    try:
        data = json.loads(raw_bytes)
    except json.JSONDecodeError as exc:
        raise SceneError(
            scene_file, "-", f"not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}"
        ) from exc
    bad = find_non_finite(data)
    if bad is not None:
        raise SceneError(scene_file, bad[0], f"number must be finite, got {bad[1]}")
    _validate_schema(data, scene_file)

    objects = tuple(_load_object(obj, i, root, scene_file) for i, obj in enumerate(data["objects"]))
    _check_objects(objects, scene_file)
    task = _load_task(data["task"], scene_file)
    table = data["table"]
    spec = SceneSpec(
        root=root,
        name=data["name"],
        gravity=tuple(data["gravity"]),
        table=TableSpec(
            type=table["type"],
            top_z=float(table["top_z"]),
            friction=float(table["friction"]),
            restitution=float(table["restitution"]),
            size=tuple(table["size"]) if "size" in table else None,
        ),
        objects=objects,
        task=task,
        placement_noise=NoiseSpec(**data["placement_noise"]),
        provenance=dict(data["provenance"]),
        sha256=_content_hash(raw_bytes, objects),
    )
    return spec


def _content_hash(scene_json: bytes, objects: tuple[ObjectSpec, ...]) -> str:
    """sha256 over scene.json and every mesh file it names: a plan made for a scene is refused
    when any of them changed, not only scene.json.
    """
    digest = hashlib.sha256(scene_json)
    for obj in objects:
        for path in (obj.visual_mesh, obj.collision_mesh):
            if path is not None:
                digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def _validate_schema(data: Any, scene_file: Path) -> None:
    validator = jsonschema.Draft202012Validator(schema())
    errors = list(validator.iter_errors(data))
    if errors:
        best = jsonschema.exceptions.best_match(errors)
        message = best.message
        alternatives = (
            [s.get("required") for s in best.validator_value] if best.validator == "oneOf" else []
        )
        if alternatives and all(isinstance(a, list) and len(a) == 1 for a in alternatives):
            # "{...whole object...} is not valid under any of the given schemas" hides the cause.
            names = [a[0] for a in alternatives]
            found = [n for n in names if n in best.instance]
            message = f"needs exactly one of {names}, found {found or 'none'}"
        raise SceneError(scene_file, json_path(best.absolute_path), message)


def _load_object(obj: dict, index: int, root: Path, scene_file: Path) -> ObjectSpec:
    where = f"objects[{index}]"
    q = np.asarray(obj["initial_pose"]["q"], dtype=np.float64)
    p = np.asarray(obj["initial_pose"]["p"], dtype=np.float64)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(p))):
        raise SceneError(scene_file, f"{where}.initial_pose", "pose must be finite")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:
        raise SceneError(
            scene_file, f"{where}.initial_pose.q", f"quaternion must be unit length, got {norm:.4f}"
        )
    visual_path = root / obj["visual_mesh"]
    visual = meshes.load_visual_mesh(visual_path, scene_file, f"{where}.visual_mesh")
    collision_path = root / obj["collision_mesh"] if "collision_mesh" in obj else None
    if collision_path is None:
        parts = (visual.convex_hull,)
    else:
        parts = tuple(
            meshes.load_convex_parts(collision_path, scene_file, f"{where}.collision_mesh")
        )
    return ObjectSpec(
        name=obj["name"],
        role=obj["role"],
        visual_mesh=visual_path,
        collision_mesh=collision_path,
        mass=obj.get("mass"),
        density=obj.get("density"),
        center_of_mass=tuple(obj["center_of_mass"]) if "center_of_mass" in obj else None,
        friction=float(obj["friction"]),
        restitution=float(obj["restitution"]),
        initial_pose=Pose(tuple(p.tolist()), tuple((q / norm).tolist())),
        visual=visual,
        convex_parts=parts,
    )


def _check_objects(objects: tuple[ObjectSpec, ...], scene_file: Path) -> None:
    seen: dict[str, int] = {}
    for i, obj in enumerate(objects):
        if obj.name in seen:
            raise SceneError(
                scene_file,
                f"objects[{i}].name",
                f"duplicate name {obj.name!r} (also objects[{seen[obj.name]}])",
            )
        seen[obj.name] = i
    if not any(o.role == "movable" for o in objects):
        raise SceneError(scene_file, "objects", "at least one object must have role 'movable'")


def _load_task(task: dict, scene_file: Path) -> TaskSpec:
    free = tuple(task["free_dofs"])
    bounds: dict[str, tuple[float, float]] = {}
    for dof in free:
        if dof not in task["bounds"]:
            raise SceneError(scene_file, f"task.bounds.{dof}", f"free dof {dof!r} has no bounds")
    for dof, (lo, hi) in task["bounds"].items():
        if not (np.isfinite(lo) and np.isfinite(hi)) or not lo < hi:
            raise SceneError(
                scene_file,
                f"task.bounds.{dof}",
                f"bounds must be finite with low < high, got [{lo}, {hi}]",
            )
        bounds[dof] = (float(lo), float(hi))
    fixed = {k: float(v) for k, v in task.get("fixed", {}).items()}
    for dof in fixed:
        if dof in free:
            raise SceneError(scene_file, f"task.fixed.{dof}", f"dof {dof!r} is both free and fixed")
    lo, hi = task["score_range"]
    if not lo < hi:
        raise SceneError(scene_file, "task.score_range", f"need min < max, got [{lo}, {hi}]")
    return TaskSpec(
        name=task["name"],
        free_dofs=free,
        bounds=bounds,
        fixed=fixed,
        params=dict(task.get("params", {})),
        score_range=(float(lo), float(hi)),
    )
