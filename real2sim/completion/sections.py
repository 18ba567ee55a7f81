"""The back of an object seen from the front, by symmetry about its top; closed as a stack of
convex cross-sections.

One view sees an object's front and, from above, its top. A bottle's top (a cap, a neck) is
small and seen whole, and on most household objects it stands in the middle of the depth: the
vertical plane through the top's middle, across the line of sight, is a symmetry plane, and
mirroring the front about it gives the back. (The back of a tall bottle is hidden by its front;
the hull of the seen points makes it as thin as the part that was seen.)

The mirrored cloud is not closed with one convex hull: a hull bridges a bottle's shoulders to
its cap through space the camera saw through. Each height gets its own convex cross-section,
and neighbouring sections are joined (a loft), so a neck stays narrow.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from real2sim.completion.evidence import FreeSpace
from real2sim.completion.primitives import mirror_points, top_height

#: The top: the points this high (m) under the object's highest.
TOP_SLAB = 0.015
#: The mirror must put the back at least this far (m) beyond the farthest seen point, else the
#: back was seen (a box's or a can's top shows it whole) and the other shapes fit it better.
HIDDEN_BACK = 0.005


def depth_axis(points: np.ndarray, camera: np.ndarray) -> np.ndarray:
    """The unit horizontal direction from the camera to the points' centroid."""
    away = points[:, :2].mean(0) - np.asarray(camera, dtype=np.float64)[:2]
    return away / max(float(np.linalg.norm(away)), 1e-9)


def top_mirror_plane(points: np.ndarray, camera: np.ndarray) -> tuple[np.ndarray, float]:
    """``(normal, offset)``: the vertical plane ``normal . xy = offset`` across the line of
    sight through the middle (in depth) of the top's points.
    """
    normal = depth_axis(points, camera)
    top = points[:, 2] > top_height(points) - TOP_SLAB
    depth = points[top, :2] @ normal
    return normal, float(np.percentile(depth, 1) + np.percentile(depth, 99)) / 2


def _section(xy: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(centre, radii)`` of the convex hull of ``xy`` along rays from its centroid."""
    try:
        hull = ConvexHull(xy)
    except (QhullError, ValueError):
        return None
    normals, offsets = hull.equations[:, :2], -hull.equations[:, 2]
    centre = xy[hull.vertices].mean(0)
    rays = np.column_stack([np.cos(angles), np.sin(angles)])  # (M, 2)
    facing = rays @ normals.T  # (M, F)
    room = offsets - normals @ centre  # (F,), > 0 inside a convex hull
    with np.errstate(divide="ignore"):
        reach = np.where(facing > 1e-9, room / facing, np.inf)
    return centre, reach.min(axis=1)


def loft(levels: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> trimesh.Trimesh:
    """A closed mesh through rings ``centres[k] + radii[k, m] (cos, sin)(2 pi m / M)`` at
    heights ``levels[k]``, capped at both ends.
    """
    k, m = radii.shape
    angles = 2 * np.pi * np.arange(m) / m
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    xy = centres[:, None, :] + radii[:, :, None] * ring[None]
    z = np.broadcast_to(levels[:, None, None], (k, m, 1))
    vertices = np.concatenate([xy, z], axis=2).reshape(-1, 3)
    vertices = np.vstack([vertices, [[*centres[0], levels[0]], [*centres[-1], levels[-1]]]])
    i = np.arange(m)
    j = (i + 1) % m
    faces = []
    for level in range(k - 1):
        a, b = level * m + i, level * m + j
        faces += [np.stack([a, b, b + m], 1), np.stack([a, b + m, a + m], 1)]
    bottom, top = k * m, k * m + 1
    faces += [np.stack([np.full(m, bottom), j, i], 1)]
    faces += [np.stack([np.full(m, top), (k - 1) * m + i, (k - 1) * m + j], 1)]
    mesh = trimesh.Trimesh(vertices, np.vstack(faces), process=True)
    mesh.fix_normals()
    return mesh


def stacked_sections(
    points: np.ndarray, step: float = 0.01, rays: int = 48
) -> trimesh.Trimesh | None:
    """Convex cross-sections of ``points`` every ``step`` m from the table to their top, lofted
    (a height with too few points takes its neighbours' section); None if under two have one.
    """
    top = top_height(points)
    levels = np.linspace(0.0, top, max(int(np.ceil(top / step)), 1) + 1)
    angles = 2 * np.pi * np.arange(rays) / rays
    found = {}
    for k, z in enumerate(levels):
        near = np.abs(points[:, 2] - z) <= step
        if near.sum() >= 12:
            section = _section(points[near, :2], angles)
            if section is not None:
                found[k] = section
    if len(found) < 2:
        return None
    known = np.array(sorted(found))
    centres = np.array([found[k][0] for k in known])
    radii = np.array([found[k][1] for k in known])
    every = np.arange(len(levels))
    centres = np.column_stack([np.interp(every, known, centres[:, d]) for d in range(2)])
    radii = np.column_stack([np.interp(every, known, radii[:, r]) for r in range(rays)])
    return loft(levels, centres, radii)


def fit_top_mirror(
    points: np.ndarray, camera: np.ndarray, widen_with: FreeSpace | None = None
) -> tuple[trimesh.Trimesh | None, trimesh.Trimesh | None]:
    """The points and their mirror image about :func:`top_mirror_plane`, as
    :func:`stacked_sections`, and with ``widen_with`` that fit widened; each None if the mirror
    adds no hidden back (:data:`HIDDEN_BACK`), the sections are degenerate, or (the widened
    one) ``widen_with`` is None.

    Widened, both are mirrored across the width too, about the middle of the top, and the
    images kept where that space was not seen through. That fills a side an occluder hides (a
    box in front of a bottle's right half); it widens an object whose top is off its middle (a
    mustard bottle's nozzle), so the caller scores both.
    """
    normal, offset = top_mirror_plane(points, camera)
    depth = points[:, :2] @ normal  # grows away from the camera
    front, seen_back = np.percentile(depth, [0.5, 99.5])
    if 2.0 * offset - front < seen_back + HIDDEN_BACK:
        return None, None
    cloud = np.vstack([points, mirror_points(points, normal, offset)])
    if widen_with is None:
        return stacked_sections(cloud), None
    across = np.array([normal[1], -normal[0]])
    top = points[:, 2] > top_height(points) - TOP_SLAB
    middle = float(np.percentile(points[top, :2] @ across, [1, 99]).mean())
    widened = mirror_points(cloud, across, middle)
    seen_through, _ = widen_with.test(widened)
    return stacked_sections(cloud), stacked_sections(np.vstack([cloud, widened[~seen_through]]))
