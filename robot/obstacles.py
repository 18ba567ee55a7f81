"""What the arm must not touch: boxes and point clouds in the world frame.

:class:`Obstacles` is what :meth:`robot.planning.Planner.set_obstacles` takes: boxes (the
table, bounding boxes) and points (object surfaces from :func:`mesh_points`), all in the scene's
world frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from transforms3d.quaternions import quat2mat

#: The table's collision box sits this far below the table top: the base link stands on it.
TABLE_CLEARANCE = 0.002


@dataclass(frozen=True)
class BoxObstacle:
    """A box in the world.

    Attributes:
        name: Unique name (collision reports use it).
        size: ``(3,)`` full extents (m).
        pose: ``(7,)`` pose of the box centre, world frame.
        margin: Clearance the arm keeps from the box (m): the collision box grows by it.
    """

    name: str
    size: tuple[float, float, float]
    pose: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    margin: float = 0.005


@dataclass
class Obstacles:
    """What the arm must not touch.

    Attributes:
        boxes: Boxes (the table, bounding boxes of objects).
        points: ``(N, 3)`` world points (e.g. object meshes from :func:`mesh_points`), or None.
        point_radius: Clearance kept from every point (m).
    """

    boxes: list[BoxObstacle] = field(default_factory=list)
    points: np.ndarray | None = None
    point_radius: float = 0.01


def table_box(top_z: float = 0.0, size: tuple[float, float] = (3.0, 3.0)) -> BoxObstacle:
    """The table as a 10 cm thick box whose top lies :data:`TABLE_CLEARANCE` below ``top_z``.

    Args:
        top_z: Height of the table top (m).
        size: Extents in x and y, centred on the world origin (m).
    """
    z = top_z - TABLE_CLEARANCE - 0.05
    return BoxObstacle("table", (size[0], size[1], 0.1), (0.0, 0.0, z, 1.0, 0.0, 0.0, 0.0), 0.0)


def box_surface_points(size, pose, spacing: float) -> np.ndarray:
    """Points on a box's surface on a grid of about ``spacing``, in the frame of ``pose``.

    Args:
        size: ``(3,)`` full extents.
        pose: ``(7,)`` pose of the box centre.
        spacing: Grid spacing (m).
    """
    half = np.asarray(size, dtype=float) / 2
    pts = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        gu = np.linspace(-half[u], half[u], max(2, int(np.ceil(2 * half[u] / spacing)) + 1))
        gv = np.linspace(-half[v], half[v], max(2, int(np.ceil(2 * half[v] / spacing)) + 1))
        uu, vv = np.meshgrid(gu, gv, indexing="ij")
        for sign in (-1.0, 1.0):
            face = np.zeros((uu.size, 3))
            face[:, u], face[:, v], face[:, axis] = uu.ravel(), vv.ravel(), sign * half[axis]
            pts.append(face)
    pose = np.asarray(pose, dtype=float)
    return np.concatenate(pts) @ quat2mat(pose[3:]).T + pose[:3]


def mesh_points(mesh, pose=None, spacing: float = 0.01) -> np.ndarray:
    """Points covering a mesh's surface (area-uniform, about one per ``spacing`` squared), world.

    Args:
        mesh: A ``trimesh.Trimesh`` in its object frame.
        pose: ``(7,)`` object pose in the world; None for the identity.
        spacing: Mean distance between points (m).

    Returns:
        ``(N, 3)`` points plus the mesh's vertices.
    """
    import trimesh

    n = int(np.clip(mesh.area / spacing**2, 32, 20000))
    pts, _ = trimesh.sample.sample_surface_even(mesh, n, seed=0)
    pts = np.vstack([pts, mesh.vertices])
    if pose is None:
        return np.asarray(pts, dtype=float)
    pose = np.asarray(pose, dtype=float)
    return pts @ quat2mat(pose[3:]).T + pose[:3]
