"""A box model of the Franka Panda hand for grasp collision checks.

All geometry is in the frame of ManiSkill's ``panda_hand_tcp`` link (``panda_v2.urdf``):

* origin at the centre of the fingertip pads, 0.1034 m in front of ``panda_hand``;
* ``+z`` points out of the palm, between the fingers (the approach direction);
* the fingers close along ``y``: ``panda_leftfinger`` sits at ``+y``, ``panda_rightfinger`` at
  ``-y``, their inner faces at ``y = +/- opening / 2``;
* ``x`` completes a right-handed frame (the fingers' width).

The model, read off the URDF's collision geometry:

* palm: the bounds of ``hand.stl`` (x +/-0.0316, y -0.104..0.1004, z -0.0259..0.066 in the hand
  frame), i.e. ``z`` from -0.1293 to -0.0374 in the TCP frame;
* each finger: one box around ``finger.stl`` and the rubber tip (x +/-0.0105, 0.0264 thick
  outwards from the inner face, from the finger joint at z = -0.0450 to the tip at z = +0.0095).
  That over-covers the tapered finger by up to about a centimetre outwards, so checks err on the
  safe side;
* the pad: the rubber tip box, x +/-0.00875, z -0.0090..+0.0095 in the TCP frame.

Collision tests: points inside boxes (exact) and boxes against convex polytopes by the separating
axis theorem (box axes, hull face normals and their edge cross products: exact for convex parts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from robot.trajectory import GRIPPER_OPEN

#: ``panda_hand`` to ``panda_hand_tcp``: a translation along the hand's z (m).
TCP_OFFSET = 0.1034
#: Palm box in the TCP frame: lower and upper corners (m).
PALM_LOWER = np.array([-0.0316, -0.1040, -0.0259 - TCP_OFFSET])
PALM_UPPER = np.array([0.0316, 0.1004, 0.0660 - TCP_OFFSET])
#: Finger box: half width in x, thickness outwards from the inner face, z range (TCP frame).
FINGER_HALF_X = 0.0105
FINGER_THICKNESS = 0.0264
FINGER_Z = (0.0584 - TCP_OFFSET, 0.0584 + 0.0545 - TCP_OFFSET)
#: The rubber pad that touches the object: half width in x and z range (TCP frame).
PAD_HALF_X = 0.00875
PAD_Z = (0.0584 + 0.0360 - TCP_OFFSET, 0.0584 + 0.0545 - TCP_OFFSET)

# Above this many float64 values per chunk the SAT loop splits its batch (memory, not speed).
_CHUNK_VALUES = 4_000_000


@dataclass(frozen=True, eq=False)
class HandBox:
    """One axis-aligned box of the hand model, in the TCP frame.

    Attributes:
        name: ``"palm"``, ``"left_finger"`` or ``"right_finger"``.
        lower: ``(3,)`` lower corner (m).
        upper: ``(3,)`` upper corner (m).
    """

    name: str
    lower: np.ndarray
    upper: np.ndarray

    @property
    def center(self) -> np.ndarray:
        """Box centre in the TCP frame, ``(3,)``."""
        return (self.lower + self.upper) / 2.0

    @property
    def half(self) -> np.ndarray:
        """Half extents, ``(3,)``."""
        return (self.upper - self.lower) / 2.0


def hand_boxes(
    opening: float = GRIPPER_OPEN, *, approach: float = 0.0, margin: float = 0.0
) -> tuple[HandBox, ...]:
    """The palm and the two fingers at a given opening.

    Args:
        opening: Distance between the fingers' inner faces (m), 0 to 0.08.
        approach: Extend every box backwards (along ``-z``) by this much: the volume the hand
            sweeps while it moves in along its approach axis over that distance (m).
        margin: Inflate every box by this much on all sides (m).

    Returns:
        ``(palm, left_finger, right_finger)``.
    """
    half_open = float(opening) / 2.0
    z0, z1 = FINGER_Z
    boxes = [
        ("palm", PALM_LOWER, PALM_UPPER),
        (
            "left_finger",
            np.array([-FINGER_HALF_X, half_open, z0]),
            np.array([FINGER_HALF_X, half_open + FINGER_THICKNESS, z1]),
        ),
        (
            "right_finger",
            np.array([-FINGER_HALF_X, -half_open - FINGER_THICKNESS, z0]),
            np.array([FINGER_HALF_X, -half_open, z1]),
        ),
    ]
    back = np.array([0.0, 0.0, approach])
    return tuple(
        HandBox(name, np.asarray(lo, float) - back - margin, np.asarray(hi, float) + margin)
        for name, lo, hi in boxes
    )


def points_in_boxes(points: np.ndarray, boxes: tuple[HandBox, ...]) -> np.ndarray:
    """Which TCP-frame points lie inside any of the boxes.

    Args:
        points: ``(..., 3)`` points in the TCP frame.
        boxes: From :func:`hand_boxes`.

    Returns:
        ``(...)`` booleans.
    """
    points = np.asarray(points)
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    inside = np.zeros(points.shape[:-1], dtype=bool)
    for box in boxes:
        (x0, y0, z0), (x1, y1, z1) = box.lower, box.upper
        inside |= (z >= z0) & (z <= z1) & (y >= y0) & (y <= y1) & (x >= x0) & (x <= x1)
    return inside


def world_boxes(
    tcp_poses: np.ndarray, boxes: tuple[HandBox, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Place the boxes at many TCP poses.

    Args:
        tcp_poses: ``(G, 4, 4)`` TCP poses in the world.
        boxes: From :func:`hand_boxes`.

    Returns:
        ``(centers (G, B, 3), rotations (G, 3, 3), halves (B, 3))``: the columns of each rotation
        are the boxes' axes in the world.
    """
    rot = tcp_poses[:, :3, :3]
    local = np.stack([b.center for b in boxes])
    centers = local @ np.swapaxes(rot, -1, -2) + tcp_poses[:, None, :3, 3]
    return centers, rot, np.stack([b.half for b in boxes])


def lowest_z(tcp_poses: np.ndarray, boxes: tuple[HandBox, ...]) -> np.ndarray:
    """The lowest world z any box reaches at each pose, ``(G,)``."""
    centers, rot, halves = world_boxes(tcp_poses, boxes)
    # The z extent of a rotated box is sum_i half_i * |R[2, i]|.
    reach = np.abs(rot[:, 2, :])[:, None, :] * halves[None]
    return np.min(centers[..., 2] - reach.sum(-1), axis=1)


class ConvexObstacle:
    """A convex polytope prepared for box tests: the convex hull of a mesh, in the world."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        """Take the convex hull of ``mesh`` (already in the world frame).

        Args:
            mesh: Any mesh; a concave one is treated as its hull (pass convex parts instead).
        """
        hull = mesh.convex_hull
        self.vertices = np.asarray(hull.vertices, dtype=np.float64)
        self.lower = self.vertices.min(axis=0)
        self.upper = self.vertices.max(axis=0)
        self.normals = _unique_directions(np.asarray(hull.face_normals))
        edges = self.vertices[hull.edges_unique[:, 1]] - self.vertices[hull.edges_unique[:, 0]]
        self.edges = _unique_directions(edges)
        proj = self.vertices @ self.normals.T
        self._normal_lo, self._normal_hi = proj.min(axis=0), proj.max(axis=0)

    def hits_boxes(self, centers: np.ndarray, rot: np.ndarray, halves: np.ndarray) -> np.ndarray:
        """Separating-axis test of oriented boxes against this polytope.

        Args:
            centers: ``(K, 3)`` box centres.
            rot: ``(K, 3, 3)`` box rotations (columns are the box axes).
            halves: ``(K, 3)`` half extents.

        Returns:
            ``(K,)`` True where a box overlaps the polytope (touching counts as overlap).
        """
        reach = np.einsum("kij,kj->ki", np.abs(rot), halves)
        hit = np.all((centers + reach >= self.lower) & (centers - reach <= self.upper), axis=1)
        idx = np.flatnonzero(hit)
        if idx.size == 0:
            return hit
        per_box = (3 + len(self.edges) * 3) * (len(self.vertices) + 3)
        step = max(1, _CHUNK_VALUES // per_box)
        for start in range(0, idx.size, step):
            sel = idx[start : start + step]
            hit[sel] = ~self._separated(centers[sel], rot[sel], halves[sel])
        return hit

    def _separated(self, c: np.ndarray, rot: np.ndarray, h: np.ndarray) -> np.ndarray:
        # Hull face normals: hull intervals are fixed, the box projects as c.n +/- sum h_i |a_i.n|.
        cn = c @ self.normals.T
        rn = np.einsum("kfj,kj->kf", np.abs(np.einsum("kij,fi->kfj", rot, self.normals)), h)
        sep = np.any((cn - rn > self._normal_hi) | (cn + rn < self._normal_lo), axis=1)
        # Box axes and the cross products of box axes with hull edges.
        axes = np.swapaxes(rot, 1, 2)  # (K, 3, 3): rows are box axes
        if len(self.edges):
            cross = np.cross(axes[:, :, None, :], self.edges[None, None, :, :]).reshape(
                len(c), -1, 3
            )
            norm = np.linalg.norm(cross, axis=-1, keepdims=True)
            cross = np.where(norm > 1e-9, cross / np.maximum(norm, 1e-12), 0.0)
            axes = np.concatenate([axes, cross], axis=1)
        hull_proj = np.einsum("kai,vi->kav", axes, self.vertices)
        box_c = np.einsum("kai,ki->ka", axes, c)
        box_r = np.einsum("kaj,kj->ka", np.abs(np.einsum("kai,kij->kaj", axes, rot)), h)
        valid = np.linalg.norm(axes, axis=-1) > 0.5
        gap = (box_c - box_r > hull_proj.max(-1)) | (box_c + box_r < hull_proj.min(-1))
        return sep | np.any(gap & valid, axis=1)


def _unique_directions(vectors: np.ndarray, decimals: int = 6) -> np.ndarray:
    """Unit directions with sign and near-duplicates removed, ``(M, 3)``."""
    v = np.asarray(vectors, dtype=np.float64).reshape(-1, 3)
    norm = np.linalg.norm(v, axis=1)
    v = v[norm > 1e-12] / norm[norm > 1e-12, None]
    if len(v) == 0:
        return v
    # Canonical sign: first non-zero component positive.
    first = np.argmax(np.abs(v) > 1e-9, axis=1)
    v = v * np.sign(v[np.arange(len(v)), first])[:, None]
    _, keep = np.unique(np.round(v, decimals), axis=0, return_index=True)
    return v[np.sort(keep)]
