"""Antipodal grasps for the Panda's parallel gripper: sample, filter by collision, rank.

A grasp is a ``panda_hand_tcp`` pose in the object's frame (see :mod:`robot.gripper` for the
axes: ``z`` the approach out of the palm, fingers closing along ``y``) with its two contacts.

1. :func:`sample_grasps` samples contact points uniformly over the surface (area-weighted), casts
   a ray from each along its inward normal (open3d ``RaycastingScene``) to the far side, keeps the
   pairs that fit the opening with both normals inside the friction cone of the contact axis, and
   turns each pair into hand poses at a few angles about that axis. Poses where the open hand
   would pass through the object itself are dropped; the rest are scored.
2. :func:`filter_grasps` drops grasps whose hand (fingers wide open, plus the approach stroke)
   meets the table or an obstacle with the object at a given pose; :func:`filter_pick_place`
   applies it at the pick and at the place.
3. :func:`rank_grasps` orders by quality and keeps the ones a reachability callback accepts
   (:func:`iter_ranked` does it lazily).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
import trimesh

from robot import gripper
from robot.trajectory import GRIPPER_OPEN
from simify_scene.geometry import matrix_to_pose, pose_to_matrix

#: Weights of the quality terms; they sum to 1, so quality lies in [0, 1].
WEIGHTS = {"antipodal": 0.35, "centring": 0.25, "depth": 0.2, "approach": 0.2}
# Object surface points per square metre for the hand-against-object check (4 mm spacing).
_POINT_DENSITY = 1.0 / 0.004**2
_PAD_BINS = 4
_PAD_TOLERANCE = 0.003  # m: surface this close to a pad's inner face counts as under the pad


@dataclass(frozen=True, eq=False)
class Grasp:
    """One parallel-jaw grasp in the object's frame.

    Attributes:
        pose: ``(4, 4)`` the ``panda_hand_tcp`` pose in the object frame.
        width: Distance between the two contacts (m): the gripper closes to about this.
        quality: Score in [0, 1], higher is better (weighted sum of ``scores``).
        contacts: ``(2, 3)`` contact points in the object frame: ``+y`` (left) finger first.
        normals: ``(2, 3)`` outward surface normals at the contacts.
        scores: The terms of ``quality``: ``antipodal``, ``centring``, ``depth``, ``approach``.
    """

    pose: np.ndarray
    width: float
    quality: float
    contacts: np.ndarray
    normals: np.ndarray
    scores: dict[str, float] = field(default_factory=dict)

    @property
    def pose7(self) -> np.ndarray:
        """The pose as ``[x, y, z, qw, qx, qy, qz]`` in the object frame."""
        return matrix_to_pose(self.pose)

    def world_matrix(self, object_pose: np.ndarray) -> np.ndarray:
        """The TCP pose in the world, ``(4, 4)``, with the object at ``object_pose`` (7,)."""
        return pose_to_matrix(object_pose) @ self.pose

    def world_pose(self, object_pose: np.ndarray) -> np.ndarray:
        """The TCP pose in the world as ``(7,)``, with the object at ``object_pose`` (7,)."""
        return matrix_to_pose(self.world_matrix(object_pose))

    def flipped(self) -> Grasp:
        """The same grasp with the hand turned half a turn about its approach axis.

        The fingers swap contacts; the Panda's hand is symmetric, so this holds the object the
        same way but asks the wrist for a different angle (useful when one is out of reach).
        """
        turn = np.diag([-1.0, -1.0, 1.0, 1.0])
        return Grasp(
            self.pose @ turn, self.width, self.quality, self.contacts[::-1].copy(),
            self.normals[::-1].copy(), dict(self.scores),
        )  # fmt: skip


def world_parts(parts: Sequence[trimesh.Trimesh], pose: np.ndarray) -> list[trimesh.Trimesh]:
    """Copies of an object's convex parts moved to ``pose`` (7,): obstacles for the filters."""
    matrix = pose_to_matrix(pose)
    return [part.copy().apply_transform(matrix) for part in parts]


def sample_grasps(
    mesh: trimesh.Trimesh,
    *,
    num_samples: int = 500,
    max_opening: float = GRIPPER_OPEN,
    friction: float = 0.5,
    seed: int = 0,
    up: Sequence[float] = (0.0, 0.0, 1.0),
    center_of_mass: Sequence[float] | None = None,
    num_approaches: int = 8,
    clearance: float = 0.004,
    min_width: float = 0.002,
    max_grasps: int | None = None,
) -> list[Grasp]:
    """Sample antipodal grasps on a mesh.

    Args:
        mesh: The object's (closed) surface in its own frame, metres.
        num_samples: Contact points sampled on the surface (area-weighted).
        max_opening: The gripper's full opening (m).
        friction: Coulomb friction coefficient of the finger-object contact: both contact
            normals must lie within ``atan(friction)`` of the contact axis.
        seed: Seeds the surface sampling; equal seeds give equal grasps.
        up: The world's up direction in the object frame (the object's z by default): scores
            top-down approaches best, side approaches next, approaches from below last.
        center_of_mass: In the object frame; the mesh's centre of mass (or its centroid when it
            is not watertight) by default.
        num_approaches: Hand orientations tried about each contact axis (evenly spaced, starting
            from the one closest to top-down).
        clearance: Keep pairs at least this much narrower than ``max_opening`` (m).
        min_width: Drop pairs narrower than this (m): degenerate hits at edges.
        max_grasps: Return at most this many (the best).

    Quality is the weighted sum (:data:`WEIGHTS`) of four terms in [0, 1]: ``antipodal`` (1 when
    the far normal is exactly opposite, 0 at the friction cone's edge; the near one is exact by
    construction), ``centring`` (1 when the contact axis passes through the centre of mass,
    falling linearly to 0 at half the object's bounding diagonal), ``depth`` (the share of both
    pads' length with object surface under it) and ``approach`` (1 top-down, 0.6 from the side,
    0 from straight below, linear in between).

    Returns:
        Grasps sorted by quality, best first; empty when the object has no antipodal pair that
        fits the opening (e.g. it is wider than the gripper in every direction).

    Raises:
        ValueError: ``mesh`` has no faces, or an argument is out of range.
    """
    if len(mesh.faces) == 0:
        raise ValueError("mesh has no faces")
    if num_samples < 1 or num_approaches < 1 or friction <= 0 or max_opening <= 0:
        raise ValueError("num_samples, num_approaches, friction and max_opening must be > 0")
    rng = np.random.default_rng(seed)
    cone = np.arctan(friction)
    pairs = _antipodal_pairs(mesh, rng, num_samples, cone, (min_width, max_opening - clearance))
    if pairs is None:
        return []
    up_vec = _unit(np.asarray(up, dtype=np.float64))
    poses, pair = _hand_poses(pairs, up_vec, num_approaches)
    # drawn after the contacts: the same seed gives the same contacts and the same cloud
    cloud = _surface_cloud(mesh, rng)
    clear, depth = _check_against_object(poses, pairs.widths[pair], cloud, max_opening)
    terms = _quality_terms(mesh, center_of_mass, pairs, cone, poses, pair, depth, up_vec)
    return _best_grasps(pairs, poses, pair, terms, clear, max_grasps)


@dataclass(frozen=True)
class _Pairs:
    """Antipodal contact pairs, one row each: ``p`` sampled, ``q`` across the object from it.

    Attributes:
        p: ``(P, 3)`` the sampled contacts.
        q: ``(P, 3)`` the far contacts (the ray's hits).
        n_p: ``(P, 3)`` outward normals at ``p``.
        n_q: ``(P, 3)`` outward normals at ``q``.
        axis: ``(P, 3)`` unit contact axes, from ``p`` through the object to ``q``.
        widths: ``(P,)`` distances ``p`` to ``q`` (m).
        angle_far: ``(P,)`` angle between ``n_q`` and the axis (rad).
    """

    p: np.ndarray
    q: np.ndarray
    n_p: np.ndarray
    n_q: np.ndarray
    axis: np.ndarray
    widths: np.ndarray
    angle_far: np.ndarray


def _antipodal_pairs(
    mesh: trimesh.Trimesh,
    rng: np.random.Generator,
    num_samples: int,
    cone: float,
    width_range: tuple[float, float],
) -> _Pairs | None:
    """Contacts sampled on the surface, each paired with the far side along its inward normal
    (where the far finger touches: :func:`_cast_inwards`).

    Kept are the pairs whose width lies in ``width_range`` and whose far normal lies within
    ``cone`` (rad) of the contact axis; None when no pair is kept.
    """
    points, face_idx = trimesh.sample.sample_surface(mesh, num_samples, seed=rng)
    face_normals = np.asarray(mesh.face_normals)
    if mesh.is_watertight and mesh.volume < 0:  # inside-out winding: normals point inwards
        face_normals = -face_normals
    normals = face_normals[face_idx]
    min_width, max_width = width_range
    hits, hit_normals, widths = _cast_inwards(mesh, face_normals, points, normals, max_width)
    axis = -normals  # from the first contact through the object to the second
    angle_far = np.arccos(np.clip(np.sum(hit_normals * axis, axis=1), -1.0, 1.0))
    keep = np.isfinite(widths) & (widths >= min_width) & (widths <= max_width) & (angle_far <= cone)
    if not np.any(keep):
        return None
    return _Pairs(
        points[keep], hits[keep], normals[keep], hit_normals[keep], axis[keep], widths[keep],
        angle_far[keep],
    )  # fmt: skip


def _hand_poses(
    pairs: _Pairs, up: np.ndarray, num_approaches: int
) -> tuple[np.ndarray, np.ndarray]:
    """TCP poses ``(P*A, 4, 4)`` between each pair's contacts, and the pair of each pose."""
    frames = _hand_frames(pairs.axis, up, num_approaches)  # (P, A, 3, 3)
    n_pairs, n_app = frames.shape[:2]
    poses = np.tile(np.eye(4), (n_pairs, n_app, 1, 1))
    poses[..., :3, :3] = frames
    poses[..., :3, 3] = _centers(pairs)[:, None, :]
    return poses.reshape(-1, 4, 4), np.repeat(np.arange(n_pairs), n_app)


def _centers(pairs: _Pairs) -> np.ndarray:
    """The midpoints of the pairs' contacts, ``(P, 3)``."""
    return (pairs.p + pairs.q) / 2.0


def _quality_terms(
    mesh: trimesh.Trimesh,
    center_of_mass: Sequence[float] | None,
    pairs: _Pairs,
    cone: float,
    poses: np.ndarray,
    pair: np.ndarray,
    depth: np.ndarray,
    up: np.ndarray,
) -> dict[str, np.ndarray]:
    """The quality terms of every pose (see :func:`sample_grasps`), each ``(P*A,)``."""
    com = _center_of_mass(mesh, center_of_mass)
    size = max(float(np.linalg.norm(mesh.extents)) / 2.0, 1e-6)
    axis = pairs.axis
    offset = com - _centers(pairs)
    off_axis = offset - np.sum(offset * axis, axis=1, keepdims=True) * axis
    centring = np.clip(1.0 - np.linalg.norm(off_axis, axis=1) / size, 0.0, 1.0)
    antipodal = 1.0 - pairs.angle_far / cone  # the near side is aligned by construction
    cz = poses[:, :3, 2] @ up
    approach = 0.6 + 0.4 * np.maximum(0.0, -cz) - 0.6 * np.maximum(0.0, cz)
    return {
        "antipodal": antipodal[pair],
        "centring": centring[pair],
        "depth": depth,
        "approach": approach,
    }


def _best_grasps(
    pairs: _Pairs,
    poses: np.ndarray,
    pair: np.ndarray,
    terms: dict[str, np.ndarray],
    clear: np.ndarray,
    max_grasps: int | None,
) -> list[Grasp]:
    """The clear poses as grasps, best first (ties in pose order), at most ``max_grasps``."""
    quality = sum(WEIGHTS[k] * v for k, v in terms.items())
    order = [i for i in np.lexsort((np.arange(len(quality)), -quality)) if clear[i]]
    if max_grasps is not None:
        order = order[:max_grasps]
    out = []
    for i in order:
        j = pair[i]
        # y points from the first contact p towards q: the +y (left) finger lands on q.
        out.append(
            Grasp(
                pose=poses[i],
                width=float(pairs.widths[j]),
                quality=float(quality[i]),
                contacts=np.stack([pairs.q[j], pairs.p[j]]),
                normals=np.stack([pairs.n_q[j], pairs.n_p[j]]),
                scores={k: float(v[i]) for k, v in terms.items()},
            )
        )
    return out


def filter_grasps(
    grasps: Sequence[Grasp],
    object_pose: np.ndarray,
    obstacles: Sequence[trimesh.Trimesh | gripper.ConvexObstacle],
    table_z: float | None = 0.0,
    *,
    opening: float = GRIPPER_OPEN,
    approach: float = 0.05,
    margin: float = 0.002,
) -> list[Grasp]:
    """Keep the grasps whose hand is clear of the table and the obstacles.

    The hand is checked wide open (``opening``) and swept back along its approach axis by
    ``approach``, so the last stretch of the approach and of the retreat is checked too. Each
    obstacle counts as its convex hull: pass an object's convex parts (see :func:`world_parts`),
    not a concave mesh. The grasped object itself is not an obstacle (``sample_grasps`` already
    checked the hand against it).

    Args:
        grasps: In the object frame.
        object_pose: ``(7,)`` the object's pose in the world.
        obstacles: Meshes (or prepared :class:`~robot.gripper.ConvexObstacle`) in the world.
        table_z: Height of the table top; no part of the hand may go below it. None: no table.
        opening: Finger opening to check at (m).
        approach: Length of the approach stroke to sweep (m).
        margin: Inflate the hand by this much (m).

    Returns:
        The grasps that pass, in their input order.
    """
    if not grasps:
        return []
    boxes = gripper.hand_boxes(opening, approach=approach, margin=margin)
    world = pose_to_matrix(object_pose)
    tcp = world[None] @ np.stack([g.pose for g in grasps])
    ok = np.ones(len(grasps), dtype=bool)
    if table_z is not None:
        ok &= gripper.lowest_z(tcp, boxes) >= table_z
    centers, rot, halves = gripper.world_boxes(tcp, boxes)
    n_boxes = len(boxes)
    flat_c = centers.reshape(-1, 3)
    flat_r = np.repeat(rot, n_boxes, axis=0)
    flat_h = np.tile(halves, (len(grasps), 1))
    for obstacle in obstacles:
        if not isinstance(obstacle, gripper.ConvexObstacle):
            obstacle = gripper.ConvexObstacle(obstacle)
        live = np.repeat(ok, n_boxes)
        hit = np.zeros(len(flat_c), dtype=bool)
        hit[live] = obstacle.hits_boxes(flat_c[live], flat_r[live], flat_h[live])
        ok &= ~hit.reshape(len(grasps), n_boxes).any(axis=1)
    return [g for g, keep in zip(grasps, ok) if keep]


def filter_pick_place(
    grasps: Sequence[Grasp],
    pick_pose: np.ndarray,
    pick_obstacles: Sequence[trimesh.Trimesh | gripper.ConvexObstacle],
    place_pose: np.ndarray,
    place_obstacles: Sequence[trimesh.Trimesh | gripper.ConvexObstacle],
    table_z: float | None = 0.0,
    **kwargs: float,
) -> list[Grasp]:
    """Keep the grasps that are clear both at the pick and at the place.

    Args:
        grasps: In the object frame.
        pick_pose: ``(7,)`` the object's current pose.
        pick_obstacles: The other objects where they are now.
        place_pose: ``(7,)`` the object's goal pose.
        place_obstacles: The other objects where they will be at the place.
        table_z: See :func:`filter_grasps`.
        **kwargs: ``opening``, ``approach``, ``margin`` of :func:`filter_grasps`.

    Returns:
        The grasps that pass both, in their input order.
    """
    kept = filter_grasps(grasps, pick_pose, pick_obstacles, table_z, **kwargs)
    return filter_grasps(kept, place_pose, place_obstacles, table_z, **kwargs)


def rank_grasps(
    grasps: Sequence[Grasp],
    reachable: Callable[[np.ndarray], bool] | None = None,
    *,
    object_poses: Sequence[np.ndarray] | None = None,
    try_flipped: bool = True,
    limit: int | None = None,
) -> list[Grasp]:
    """Order grasps by quality, keeping only those the robot can reach.

    Args:
        grasps: Any grasps.
        reachable: ``pose (7,) -> bool``, e.g. an IK check. It gets the world TCP pose at each
            of ``object_poses`` (all must pass), or the object-frame pose when those are None.
            None: keep every grasp.
        object_poses: World poses of the object (e.g. pick and place) to test reachability at.
        try_flipped: When a grasp fails, try it turned half a turn about its approach axis (same
            contacts); the turned grasp is returned in its place.
        limit: Stop after this many reachable grasps (saves IK calls).

    Returns:
        Best first; ties keep their input order.
    """
    ranked = iter_ranked(grasps, reachable, object_poses=object_poses, try_flipped=try_flipped)
    return list(itertools.islice(ranked, limit))


def iter_ranked(
    grasps: Sequence[Grasp],
    reachable: Callable[[np.ndarray], bool] | None = None,
    *,
    object_poses: Sequence[np.ndarray] | None = None,
    try_flipped: bool = True,
) -> Iterator[Grasp]:
    """:func:`rank_grasps` lazily: each reachable grasp is tested only when it is asked for.

    A planner that takes the first grasp it can plan for pays for no reachability test of the
    grasps after it.
    """
    order = sorted(range(len(grasps)), key=lambda i: -grasps[i].quality)
    for i in order:
        grasp = grasps[i]
        if reachable is None:
            yield grasp
            continue
        for candidate in (grasp, grasp.flipped()) if try_flipped else (grasp,):
            if _reaches(candidate, reachable, object_poses):
                yield candidate
                break


def _reaches(
    grasp: Grasp, reachable: Callable[[np.ndarray], bool], poses: Sequence[np.ndarray] | None
) -> bool:
    if poses is None:
        return bool(reachable(grasp.pose7))
    return all(bool(reachable(grasp.world_pose(pose))) for pose in poses)


def _cast_inwards(
    mesh: trimesh.Trimesh,
    face_normals: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    reach: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The far contact along ``-normal`` from each point: (hits, their normals, distances).

    The far finger closes from the open hand, ``reach`` m from the near one, towards it: it
    touches the last surface the ray leaves within ``reach``, not the first. The two differ
    where the ray crosses a cavity: across an open cup its first exit is the inner face of
    the near wall (a 5 mm pinch), its last the outside of the far wall (the whole cup). No
    contact (distance inf) where no surface is left within ``reach``, or where the ray enters
    the object again within it (the far finger would start inside it).
    """
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
    )
    eps = 1e-5
    origins = points - eps * normals
    rays = np.hstack([origins, -normals]).astype(np.float32)
    found = scene.list_intersections(o3d.core.Tensor(rays))
    t_hit = found["t_hit"].numpy().astype(np.float64)
    prim = found["primitive_ids"].numpy().astype(np.int64)
    ray = found["ray_ids"].numpy().astype(np.int64)
    near = t_hit + eps <= reach
    t_hit, prim, ray = t_hit[near], prim[near], ray[near]
    order = np.lexsort((t_hit, ray))  # by ray, then along it
    t_hit, prim, ray = t_hit[order], prim[order], ray[order]
    last = np.flatnonzero(np.r_[ray[1:] != ray[:-1], True]) if len(ray) else ray
    ray, t_last, prim = ray[last], t_hit[last], prim[last]
    leaves = np.sum(face_normals[prim] * -normals[ray], axis=1) > 0.0
    ray, t_last, prim = ray[leaves], t_last[leaves], prim[leaves]
    widths = np.full(len(points), np.inf)
    widths[ray] = t_last + eps
    hit_normals = np.zeros_like(normals)
    hit_normals[ray] = face_normals[prim]
    hits = origins - np.where(np.isfinite(widths), widths - eps, 0.0)[:, None] * normals
    return hits, hit_normals, widths


def _hand_frames(axis: np.ndarray, up: np.ndarray, count: int) -> np.ndarray:
    """Hand rotations ``[x, y, z]`` with ``y`` along each axis, ``count`` angles about it."""
    down = np.broadcast_to(-up, axis.shape)
    ref = down - np.sum(down * axis, axis=1, keepdims=True) * axis
    # Contact axis along up: every approach is a side one; start from any perpendicular.
    weak = np.linalg.norm(ref, axis=1) < 1e-6
    if np.any(weak):
        helper = np.where(np.abs(axis[weak, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        ref[weak] = helper - np.sum(helper * axis[weak], axis=1, keepdims=True) * axis[weak]
    ref = ref / np.linalg.norm(ref, axis=1, keepdims=True)
    side = np.cross(axis, ref)  # axis x ref, so (side, axis, ref) is right-handed
    angles = 2.0 * np.pi * np.arange(count) / count
    z = np.cos(angles)[None, :, None] * ref[:, None] + np.sin(angles)[None, :, None] * side[:, None]
    y = np.broadcast_to(axis[:, None], z.shape)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def _surface_cloud(mesh: trimesh.Trimesh, rng: np.random.Generator) -> np.ndarray:
    """Dense surface points for the hand-against-object check, ``(N, 3)``."""
    count = int(np.clip(mesh.area * _POINT_DENSITY, 1500, 8000))
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=rng)
    return np.asarray(points)


def _check_against_object(
    poses: np.ndarray, widths: np.ndarray, cloud: np.ndarray, opening: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per pose: is the open hand clear of the object, and how much of the pads it covers."""
    boxes = gripper.hand_boxes(opening, approach=0.05)
    clear = np.zeros(len(poses), dtype=bool)
    depth = np.zeros(len(poses))
    cloud32 = cloud.astype(np.float32)
    step = max(1, 2_000_000 // len(cloud))
    for start in range(0, len(poses), step):
        sel = np.arange(start, min(start + step, len(poses)))
        chunk = poses[sel].astype(np.float32)
        local = (cloud32[None] - chunk[:, None, :3, 3]) @ chunk[:, :3, :3]  # (C, N, 3) TCP frame
        ok = ~gripper.points_in_boxes(local, boxes).any(axis=1)
        clear[sel] = ok
        if np.any(ok):
            depth[sel[ok]] = _pad_coverage(local[ok], widths[sel[ok]])
    return clear, depth


def _pad_coverage(local: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Fraction of the two pads' length (in bins along z) with object surface under them."""
    lo, hi = gripper.PAD_Z
    z_bin = np.floor((local[..., 2] - lo) / (hi - lo) * _PAD_BINS).astype(np.int64)
    dy = np.abs(local[..., 1]) - widths[:, None] / 2.0
    near = (
        (np.abs(local[..., 0]) <= gripper.PAD_HALF_X)
        & (np.abs(dy) <= _PAD_TOLERANCE)
        & (z_bin >= 0)
        & (z_bin < _PAD_BINS)
    )
    grasp_i, point_i = np.nonzero(near)
    side = (local[grasp_i, point_i, 1] < 0).astype(np.int64)
    covered = np.zeros((len(local), 2 * _PAD_BINS), dtype=bool)
    covered[grasp_i, side * _PAD_BINS + z_bin[grasp_i, point_i]] = True
    return covered.mean(axis=1)


def _center_of_mass(mesh: trimesh.Trimesh, given: Sequence[float] | None) -> np.ndarray:
    if given is not None:
        return np.asarray(given, dtype=np.float64)
    if mesh.is_watertight and mesh.volume > 0:
        return np.asarray(mesh.center_mass, dtype=np.float64)
    return np.asarray(mesh.centroid, dtype=np.float64)


def _unit(v: np.ndarray) -> np.ndarray:
    norm = float(np.linalg.norm(v))
    if norm < 1e-12:
        raise ValueError("up must be a non-zero vector")
    return v / norm
