"""Mesh loading and checks shared by the scene loader, the env and the rewards."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from simify_scene.errors import SceneError

# Below this an extent is treated as degenerate (a flat or line-like mesh cannot be cooked).
MIN_EXTENT_M = 1e-3


def load_visual_mesh(path: Path, scene_file: Path, field: str) -> trimesh.Trimesh:
    """Load a visual mesh and reject missing, empty or degenerate files.

    Args:
        path: The mesh file.
        scene_file: The scene.json that refers to it (for the error message).
        field: The JSON path of the reference (for the error message).

    Returns:
        The mesh as one ``trimesh.Trimesh``.

    Raises:
        SceneError: The file is missing, unreadable, empty or degenerate.

    """
    mesh = _load(path, scene_file, field)
    _check_extent(mesh, path, scene_file, field)
    # A flat mesh that is not axis-aligned passes the extent check: its hull has no volume.
    _check_hull(mesh, f"mesh {path.name!r}", scene_file, field)
    return mesh


def load_convex_parts(path: Path, scene_file: Path, field: str) -> list[trimesh.Trimesh]:
    """Load a collision mesh whose objects (OBJ ``o`` groups) are convex parts.

    Each part must have a hull with a volume; SAPIEN would otherwise drop it silently.

    Returns:
        One mesh per part, in file order.

    Raises:
        SceneError: The file is missing, unreadable, empty, or holds a degenerate part.

    """
    if not path.is_file():
        raise SceneError(scene_file, field, f"mesh file {path.name!r} does not exist")
    if path.suffix.lower() != ".obj":
        raise SceneError(scene_file, field, f"collision mesh {path.name!r} must be an OBJ file")
    try:
        parts = read_obj_objects(path)
    except (OSError, ValueError, IndexError) as exc:
        raise SceneError(scene_file, field, f"cannot read mesh {path.name!r}: {exc}") from exc
    if not parts or all(len(p.faces) == 0 for p in parts):
        raise SceneError(scene_file, field, f"mesh {path.name!r} has no faces")
    for i, part in enumerate(parts):
        _check_extent(part, path, scene_file, f"{field} (part {i})")
        _check_hull(part, f"part {i} of {path.name!r}", scene_file, field)
    return parts


def _check_hull(mesh: trimesh.Trimesh, what: str, scene_file: Path, field: str) -> None:
    try:
        with np.errstate(invalid="ignore", divide="ignore"):  # a flat hull has no centre of mass
            hull_volume = mesh.convex_hull.volume
    except Exception as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SceneError(scene_file, field, f"{what} has no convex hull: {reason}") from exc
    if not hull_volume > MIN_EXTENT_M**3:
        raise SceneError(scene_file, field, f"{what} has no volume (flat or degenerate)")


def hull_vertices(mesh: trimesh.Trimesh) -> np.ndarray:
    """Vertices of the mesh's convex hull, float64 (V, 3).

    The extreme value of any linear function of a rigidly moved mesh (its highest point, its
    reach along an axis) is attained on these vertices, so rewards need only them.
    """
    return np.asarray(mesh.convex_hull.vertices, dtype=np.float64)


def read_obj_objects(path: Path) -> list[trimesh.Trimesh]:
    """Read an OBJ file as one mesh per object (``o``/``g`` group), as SAPIEN's loader splits it.

    trimesh merges the groups of an OBJ into one mesh, which would hide how many convex parts
    the physics engine will see, so the groups are split here.
    """
    vertices: list[list[float]] = []
    groups: list[list[list[int]]] = [[]]
    for line in path.read_text().splitlines():
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0] == "v":
            vertices.append([float(t) for t in tokens[1:4]])
        elif tokens[0] in ("o", "g") and groups[-1]:
            groups.append([])
        elif tokens[0] == "f":
            ids = [int(t.split("/")[0]) for t in tokens[1:]]
            ids = [i - 1 if i > 0 else len(vertices) + i for i in ids]
            groups[-1].extend([ids[0], ids[k], ids[k + 1]] for k in range(1, len(ids) - 1))
    verts = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(verts)):
        # trimesh would quietly drop them; PhysX would cook the file's raw values.
        raise ValueError("non-finite vertex coordinates")
    return [trimesh.Trimesh(verts, np.asarray(f), process=True) for f in groups if f]


def _load(path: Path, scene_file: Path, field: str) -> trimesh.Trimesh:
    if not path.is_file():
        raise SceneError(scene_file, field, f"mesh file {path.name!r} does not exist")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:
        raise SceneError(scene_file, field, f"cannot read mesh {path.name!r}: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SceneError(scene_file, field, f"mesh {path.name!r} has no faces")
    if not np.all(np.isfinite(mesh.vertices)):
        raise SceneError(scene_file, field, f"mesh {path.name!r} has non-finite vertices")
    return mesh


def _check_extent(mesh: trimesh.Trimesh, path: Path, scene_file: Path, field: str) -> None:
    if len(mesh.faces) == 0:
        raise SceneError(scene_file, field, f"mesh {path.name!r} has no faces")
    extents = mesh.extents
    if extents is None or np.min(extents) < MIN_EXTENT_M:
        raise SceneError(
            scene_file,
            field,
            f"mesh {path.name!r} is degenerate: extents {np.round(extents, 5).tolist()} m,"
            f" each must be at least {MIN_EXTENT_M} m",
        )
