"""A held object as its convex parts, checked against the arm, the boxes and the point cloud.

mplib 0.1.1 takes one attached geometry and checks it against the point cloud only. A held
object's bounding box fills what a real arm passes through (a roll lowered over a bottle's neck,
a mug's handle), so :class:`HeldShape` keeps the object's own convex parts: mplib gets their
triangles (a BVH: what its RRT checks internally), and every check the planner makes itself tests
the solid parts against the arm's links, the box obstacles and an OcTree of the same point cloud.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh

from simify_scene.geometry import matrix_to_pose, pose_to_matrix

#: The name collision reports give the held object.
HELD_NAME = "held_object"


@dataclass(frozen=True)
class HeldObject:
    """An object the hand picks and carries.

    Attributes:
        name: Its name.
        parts: Convex parts in the object's frame (a scene object's ``convex_parts``).
        pose: ``(7,)`` its pose at the pick, world frame.
    """

    name: str
    parts: tuple[trimesh.Trimesh, ...]
    pose: tuple[float, ...]

    @classmethod
    def box(cls, name: str, size, pose) -> HeldObject:
        """A box of full extents ``size`` centred at ``pose``."""
        return cls(name, (trimesh.creation.box(np.asarray(size, dtype=float)),), tuple(pose))

    def surface_points(self, spacing: float = 0.01) -> np.ndarray:
        """``(N, 3)`` points on its parts' surfaces at the pick, world frame."""
        from robot.obstacles import mesh_points

        return np.concatenate([mesh_points(p, np.asarray(self.pose), spacing) for p in self.parts])


def _convex(mesh: trimesh.Trimesh):
    from mplib.pymp.collision_detection import fcl

    hull = mesh if mesh.is_convex else mesh.convex_hull
    return fcl.Convex(np.asarray(hull.vertices, float), np.asarray(hull.faces, np.int32))


def _bvh(meshes: Sequence[trimesh.Trimesh]):
    from mplib.pymp.collision_detection import fcl

    mesh = trimesh.util.concatenate(list(meshes))
    bvh = fcl.BVHModel()
    bvh.beginModel(len(mesh.faces), len(mesh.vertices))
    bvh.addSubModel(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32))
    bvh.endModel()
    return bvh


class HeldShape:
    """The held object's collision geometry, attached to the end-effector link.

    Args:
        parts: Convex parts, object frame.
        in_ee: ``(4, 4)`` the object frame in the end-effector frame.
    """

    def __init__(self, parts: Sequence[trimesh.Trimesh], in_ee: np.ndarray) -> None:
        from mplib.pymp.collision_detection import fcl

        if not parts:
            raise ValueError("a held object needs at least one convex part")
        self.in_ee = np.asarray(in_ee, dtype=float)
        #: mplib's attached tool: the parts' triangles, posed in the end-effector frame
        self.triangles = _bvh(parts)
        identity = (np.zeros(3), [1.0, 0.0, 0.0, 0.0])
        # the union's hull is the broad phase: a thing it misses no part can touch
        hull = trimesh.convex.convex_hull(np.concatenate([p.vertices for p in parts]))
        self._hull = fcl.CollisionObject(_convex(hull), *identity)
        self._parts = [fcl.CollisionObject(_convex(p), *identity) for p in parts]

    @property
    def pose_in_ee(self) -> np.ndarray:
        """``(7,)`` the object frame in the end-effector frame (what mplib attaches)."""
        return matrix_to_pose(self.in_ee)

    def place(self, ee_pose) -> None:
        """Put the parts where the end-effector at ``ee_pose`` ``(7,)`` holds them."""
        matrix = pose_to_matrix(np.asarray(ee_pose, dtype=float)) @ self.in_ee
        pose = matrix_to_pose(matrix)
        for obj in (self._hull, *self._parts):
            obj.set_transformation(pose)

    def touches(self, other) -> bool:
        """Whether a placed part overlaps the fcl ``CollisionObject`` ``other``."""
        from mplib.pymp.collision_detection import fcl

        request = fcl.CollisionRequest()
        if not fcl.collide(self._hull, other, request).is_collision():
            return False
        return any(fcl.collide(p, other, request).is_collision() for p in self._parts)
