"""Reject placements that start inside another body.

With the paper's absolute heights an optimizer may put an object *inside* another one (or inside
the table): PhysX then pushes the two apart, often violently, and the search learns to launch
targets this way. No robot can place an object there, so such a plan is worthless outside the
simulator. A placement whose (noisy) pose puts part of the object deeper than a tolerance into
a body already in the copy — a placed object, the target, a static object, the table — ends the
episode as failed (the task minimum), like a blow-up.

Depth is measured with points on each object's surface tested against the other object's convex
collision parts (both ways round), so a thin object pushed through another is caught as well as a
bottle placed inside a bottle. Each part is bounded by a discrete-orientation polytope (its support
planes along the 26 directions of a cube's faces, edges and corners): a slightly larger stand-in,
a few millimetres around a bottle, that costs 26 planes instead of the hundreds of facets of a
smooth hull. Arrays are float32: depths are compared with a centimetre-scale tolerance.
"""

from __future__ import annotations

import numpy as np
import trimesh

from simify_scene.convex import rejoined
from simify_scene.geometry import quat_to_matrix, transform_points
from simify_scene.scene_format import ObjectSpec, SceneSpec

SAMPLES = 96  # surface points per object: about 3 cm apart on a 28 cm bottle
_CHUNK = 128  # object pairs per array operation (bounds the memory of one call)


def _directions() -> np.ndarray:
    """The 26 normals of a 26-DOP (faces, edges and corners of a cube): a polytope at most 8 %
    of a radius larger than a cylinder, at a third of the cost of a 42-plane one (measured:
    the check took 30 % of a Stacking batch with 42 planes and 128 points).
    """
    grid = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)])
    grid = grid[np.abs(grid).sum(axis=1) > 0].astype(np.float64)
    return grid / np.linalg.norm(grid, axis=1, keepdims=True)


DIRECTIONS = _directions()


def _planes(obj: ObjectSpec, pose: np.ndarray | None = None) -> np.ndarray:
    """Bounding planes ``[n, b]`` (``n . x + b <= 0`` inside) of each convex part, ``(K, F, 4)``;
    the pieces a cut made for PhysX are joined again (:func:`simify_scene.convex.rejoined`).
    """
    out = []
    for vertices in rejoined(list(obj.convex_parts)):
        if pose is not None:
            vertices = transform_points(pose, vertices)
        offsets = (vertices @ DIRECTIONS.T).max(axis=0)
        out.append(np.concatenate([DIRECTIONS, -offsets[:, None]], axis=1))
    return np.stack(out)


def _pad_planes(bodies: list[np.ndarray]) -> np.ndarray:
    """Stack ``(K_i, F, 4)`` plane sets into ``(B, K, F, 4)``; missing parts repeat the first
    (adding nothing to a maximum over parts).
    """
    k = max(len(parts) for parts in bodies)
    return np.stack([np.concatenate([p, np.repeat(p[:1], k - len(p), 0)]) for p in bodies])


def _samples(obj: ObjectSpec, count: int) -> np.ndarray:
    points, _ = trimesh.sample.sample_surface(obj.visual, count, seed=0)
    return np.asarray(points, dtype=np.float64)


def _pad_points(clouds: list[np.ndarray]) -> np.ndarray:
    width = max(len(c) for c in clouds)
    return np.stack([np.concatenate([c, np.repeat(c[:1], width - len(c), 0)]) for c in clouds])


def depth_inside(points: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Deepest penetration of point sets into convex bodies.

    Args:
        points: ``(N, S, 3)`` points, in the frame of the body they are tested against.
        planes: ``(N, K, F, 4)`` the body's convex parts as facet planes.

    Returns:
        ``(N,)`` the largest distance of a point inside any part (0 if none is inside).
    """
    # signed distance to every facet: (N, S, K, F); inside a part where all are <= 0
    n, k, f, _ = planes.shape
    normals = planes[..., :3].reshape(n, k * f, 3).transpose(0, 2, 1)
    dist = (points @ normals).reshape(n, -1, k, f) + planes[:, None, :, :, 3]
    depth = -dist.max(axis=-1)  # (N, S, K): distance to the part's surface, > 0 inside
    return np.maximum(depth.max(axis=(1, 2)), 0.0)


def _to_local(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points ``(N, S, 3)`` into the frames of ``poses`` ``(N, 7)``."""
    rot = quat_to_matrix(poses[:, 3:7])  # (N, 3, 3)
    return (points - poses[:, None, :3]) @ rot


class PenetrationCheck:
    """How deep a placement starts inside the bodies already in its copy.

    Args:
        scene: The scene (dynamic bodies in ``scene.dynamic`` order, static objects, table).
        tolerance: Deepest overlap (m) a placement may start with; placement noise alone puts
            an object resting on another a few millimetres into it.
        samples: Surface samples per object.
    """

    def __init__(self, scene: SceneSpec, tolerance: float = 0.02, samples: int = SAMPLES):
        if not tolerance >= 0:
            raise ValueError(f"penetration tolerance must be >= 0 m, got {tolerance!r}")
        self.tolerance = float(tolerance)
        self.table_top = scene.table.top_z
        # Dynamic bodies first (scene.dynamic order), then the static objects at fixed poses.
        bodies = [*scene.dynamic, *scene.by_role("static")]
        self.num_dynamic = len(scene.dynamic)
        self.points = _pad_points([_samples(o, samples) for o in bodies]).astype(np.float32)
        planes = [_planes(o) for o in bodies]
        self.planes = _pad_planes(planes).astype(np.float32)
        self.part_counts = [len(p) for p in planes]
        self.radius = np.linalg.norm(self.points, axis=-1).max(axis=-1)
        self.static_poses = np.array(
            [o.initial_pose.as_array() for o in bodies[self.num_dynamic :]]
        ).reshape(-1, 7)

    def depth(
        self, body: np.ndarray, goals: np.ndarray, poses: np.ndarray, present: np.ndarray
    ) -> np.ndarray:
        """Deepest overlap of each placement with the table and the bodies present.

        Args:
            body: ``(K,)`` index of the body being placed in each of K copies.
            goals: ``(K, 7)`` its (noisy) goal poses.
            poses: ``(K, B, 7)`` current poses of the copies' dynamic bodies.
            present: ``(K, B)`` which bodies stand in the copy (placed or targets, not fallen).

        Returns:
            ``(K,)`` penetration depth in metres (0 where the placement is free).
        """
        k = len(body)
        goals = np.asarray(goals, dtype=np.float32)
        poses = np.asarray(poses, dtype=np.float32)
        placed = transform_points(goals, self.points[body]).astype(np.float32)  # (K, P, 3)
        depth = np.maximum(self.table_top - placed[..., 2].min(axis=-1), 0.0)
        statics = len(self.static_poses)
        poses = np.concatenate([poses, np.broadcast_to(self.static_poses, (k, statics, 7))], 1)
        others = np.concatenate([present, np.ones((k, statics), dtype=bool)], axis=1)
        others[np.arange(k), body] = False
        # Only pairs whose bounding spheres overlap can touch.
        gap = np.linalg.norm(poses[..., :3] - goals[:, None, :3], axis=-1)
        near = others & (gap < self.radius[body][:, None] + self.radius[None])
        copy, other = np.nonzero(near)
        if copy.size == 0:
            return depth
        mine = _to_local(poses[copy, other], placed[copy])
        theirs = _to_local(goals[copy], transform_points(poses[copy, other], self.points[other]))
        pair = np.zeros(copy.size, dtype=np.float32)
        # Group the pairs by the body whose parts are tested, so that each uses its own number
        # of parts (a box has 1, a tape roll 8; padding every body to 8 cost 8 times the work).
        for points, owner in ((mine, other), (theirs, body[copy])):
            for b in np.unique(owner):
                rows = np.flatnonzero(owner == b)
                planes = self.planes[b, : self.part_counts[b]]
                for start in range(0, rows.size, _CHUNK):
                    chunk = rows[start : start + _CHUNK]
                    found = depth_inside(
                        points[chunk], np.broadcast_to(planes, (chunk.size, *planes.shape))
                    )
                    pair[chunk] = np.maximum(pair[chunk], found)
        np.maximum.at(depth, copy, pair)
        return depth

    def rejects(
        self, body: np.ndarray, goals: np.ndarray, poses: np.ndarray, present: np.ndarray
    ) -> np.ndarray:
        """``(K,)`` True where a placement starts deeper than ``tolerance`` inside something."""
        return self.depth(body, goals, poses, present) > self.tolerance
