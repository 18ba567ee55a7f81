"""Drop heights: place an object a small gap above whatever lies beneath its footprint.

The paper's encoding gives each object an absolute height, so an optimizer can put an object
inside another (it then pops out, often violently) and must find the one height band that
rests on the stack. With ``height_mode="drop"`` the z degree of freedom is instead a gap above
the highest surface under the object's footprint at its placement orientation — the table, a
static object, or an object placed earlier in the same copy — the way a robot lowers an object
until it touches. Surfaces are represented by points on the meshes (hull vertices plus evenly
spread surface samples), moved with the bodies' current poses.
"""

from __future__ import annotations

import numpy as np
import trimesh

from simify_scene.geometry import transform_points
from simify_scene.scene_format import ObjectSpec, SceneSpec

SURFACE_SAMPLES = 400  # points per object: about 1.5 cm apart on a 15 cm box
MIN_GAP = 0.0005  # never place closer than this to the surface below (m)


def surface_points(obj: ObjectSpec, count: int = SURFACE_SAMPLES, seed: int = 0) -> np.ndarray:
    """Points on the object's visual surface (object frame): hull vertices and even samples."""
    samples, _ = trimesh.sample.sample_surface_even(obj.visual, count, seed=seed)
    return np.concatenate([obj.hull_vertices, np.asarray(samples, dtype=np.float64)])


class DropHeights:
    """Resolves the absolute z of placements given as gaps above the surface below.

    Args:
        scene: The scene (its dynamic bodies in ``scene.dynamic`` order, its static objects).
    """

    def __init__(self, scene: SceneSpec):
        self.table_top = scene.table.top_z
        clouds = [surface_points(o) for o in scene.dynamic]
        width = max(len(c) for c in clouds)
        self.points = np.stack(
            [np.concatenate([c, np.repeat(c[:1], width - len(c), 0)]) for c in clouds]
        )
        statics = [
            transform_points(o.initial_pose.as_array(), surface_points(o))
            for o in scene.by_role("static")
        ]
        self.static_points = np.concatenate(statics) if statics else np.zeros((0, 3))

    def resolve(
        self, body: np.ndarray, goals: np.ndarray, poses: np.ndarray, present: np.ndarray
    ) -> np.ndarray:
        """Absolute z of each placement.

        Args:
            body: ``(K,)`` index of the body being placed in each of K copies.
            goals: ``(K, 7)`` its goal poses; ``z`` holds the gap above the surface below.
            poses: ``(K, B, 7)`` current poses of the copies' dynamic bodies.
            present: ``(K, B)`` which bodies stand in the copy (placed or targets, not fallen).

        Returns:
            ``(K,)`` z of the body's origin so that its lowest point is ``gap`` above the
            highest surface point under its footprint (at least :data:`MIN_GAP`).
        """
        k = len(body)
        own = self.points[body]  # (K, P, 3) object frame
        rotated = transform_points(
            np.concatenate([np.zeros((k, 3)), goals[:, 3:7]], axis=-1), own
        )  # (K, P, 3), origin at 0
        low_xy = rotated[..., :2].min(axis=1) + goals[:, :2]
        high_xy = rotated[..., :2].max(axis=1) + goals[:, :2]
        bottom = rotated[..., 2].min(axis=1)  # lowest point below the origin (negative)

        world = transform_points(poses, self.points[None])  # (K, B, P, 3)
        others = present.copy()
        others[np.arange(k), body] = False
        inside = np.all(
            (world[..., :2] >= low_xy[:, None, None]) & (world[..., :2] <= high_xy[:, None, None]),
            -1,
        )
        z = np.where(inside & others[..., None], world[..., 2], -np.inf).reshape(k, -1).max(axis=1)
        if len(self.static_points):
            sp = self.static_points[None]  # (1, S, 3)
            inside_s = np.all(
                (sp[..., :2] >= low_xy[:, None]) & (sp[..., :2] <= high_xy[:, None]), -1
            )
            z = np.maximum(z, np.where(inside_s, sp[..., 2], -np.inf).max(axis=1))
        support = np.maximum(z, self.table_top)
        return support - bottom + np.maximum(goals[:, 2], MIN_GAP)
