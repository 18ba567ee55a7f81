"""Simple closed shapes resting on the table: an oriented box, an extruded footprint, a hull
of the points mirrored about a vertical plane, and the convex hull fallback.

All take cleaned world points (z up, table top at z = 0) and return watertight meshes.
"""

from __future__ import annotations

import cv2
import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import HalfspaceIntersection, cKDTree

from real2sim.completion.evidence import FreeSpace, hull_with_table


def top_height(points: np.ndarray) -> float:
    """Height (m) of the object's top: a high percentile of the points' z (robust to noise)."""
    return float(np.percentile(points[:, 2], 99.7))


def fit_box(points: np.ndarray) -> trimesh.Trimesh:
    """The box on the table whose footprint is the min-area rectangle of the points' (x, y)."""
    _, _, angle = cv2.minAreaRect(points[:, :2].astype(np.float32))
    a = np.deg2rad(angle)
    axes = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
    local = points[:, :2] @ axes.T
    lo, hi = np.percentile(local, 0.5, axis=0), np.percentile(local, 99.5, axis=0)
    (w, d), centre = hi - lo, axes.T @ ((lo + hi) / 2)
    height = top_height(points)
    box = trimesh.creation.box([max(w, 1e-3), max(d, 1e-3), max(height, 1e-3)])
    pose = trimesh.transformations.rotation_matrix(a, [0, 0, 1])
    pose[:3, 3] = [centre[0], centre[1], height / 2]
    box.apply_transform(pose)
    return box


#: Share of its hull's volume above which a fit counts as convex for :func:`round_edges`.
NEARLY_CONVEX = 0.9


def round_edges(mesh: trimesh.Trimesh, radius: float) -> trimesh.Trimesh | None:
    """The convex hull of a nearly convex ``mesh``, its edges and corners rounded to ``radius`` (m).

    Every face moves in by ``radius`` and the smaller solid grows back by a ball of it (the hull
    of balls at its corners), so the faces stay where they were and only the edges turn round.
    A box standing on its end keeps its height; the flat part of each face shrinks by the radius
    on every side. A box's extruded outline is nearly convex, its dents the view's noise (a sugar
    box's: 91 % of its hull): the hull is rounded.

    Returns:
        The rounded mesh; None where ``mesh`` is not nearly convex (its volume under
        :data:`NEARLY_CONVEX` of its hull's) or is too small for the radius (its smallest extent
        under four radii).
    """
    hull = mesh.convex_hull
    if mesh.volume < NEARLY_CONVEX * hull.volume or hull.extents.min() < 4 * radius:
        return None
    normals = hull.face_normals
    offsets = -np.einsum("ij,ij->i", normals, hull.triangles_center) + radius
    inner = HalfspaceIntersection(np.column_stack([normals, offsets]), hull.centroid)
    # the ball's points, and its points along every face's normal: each face's plane is touched
    directions = np.unique(
        np.round(np.vstack([normals, trimesh.creation.icosphere(0).vertices]), 6), axis=0
    )
    corners = np.unique(np.round(inner.intersections, 7), axis=0)
    ball = radius * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    return trimesh.convex.convex_hull((corners[:, None, :] + ball[None]).reshape(-1, 3))


def _triangulate(polygon: np.ndarray) -> np.ndarray:
    """Ear-clipping triangulation of a simple counter-clockwise polygon ``(K, 2)``: ``(K-2, 3)``."""
    idx = list(range(len(polygon)))
    tris: list[tuple[int, int, int]] = []

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    guard = 0
    while len(idx) > 3 and guard < 10 * len(polygon) ** 2:
        guard += 1
        n = len(idx)
        for i in range(n):
            a, b, c = idx[(i - 1) % n], idx[i], idx[(i + 1) % n]
            pa, pb, pc = polygon[a], polygon[b], polygon[c]
            if cross(pa, pb, pc) <= 1e-14:
                continue
            others = [j for j in idx if j not in (a, b, c)]
            if others:
                q = polygon[others]
                d1 = (pb[0] - pa[0]) * (q[:, 1] - pa[1]) - (pb[1] - pa[1]) * (q[:, 0] - pa[0])
                d2 = (pc[0] - pb[0]) * (q[:, 1] - pb[1]) - (pc[1] - pb[1]) * (q[:, 0] - pb[0])
                d3 = (pa[0] - pc[0]) * (q[:, 1] - pc[1]) - (pa[1] - pc[1]) * (q[:, 0] - pc[0])
                if np.any((d1 >= 0) & (d2 >= 0) & (d3 >= 0)):
                    continue
            tris.append((a, b, c))
            del idx[i]
            break
        else:  # no ear (numerically degenerate polygon): clip the sharpest vertex anyway
            a, b, c = idx[-1], idx[0], idx[1]
            tris.append((a, b, c))
            del idx[0]
    if len(idx) == 3:
        tris.append((idx[0], idx[1], idx[2]))
    return np.asarray(tris, dtype=np.int64)


def extrude(polygon: np.ndarray, height: float) -> trimesh.Trimesh:
    """Extrude a simple counter-clockwise ``(K, 2)`` polygon from z = 0 to ``height``."""
    k = len(polygon)
    caps = _triangulate(polygon)
    vertices = np.vstack(
        [np.column_stack([polygon, np.zeros(k)]), np.column_stack([polygon, np.full(k, height)])]
    )
    i = np.arange(k)
    j = (i + 1) % k
    sides = np.vstack([np.stack([i, j, j + k], 1), np.stack([i, j + k, i + k], 1)])
    faces = np.vstack([caps[:, ::-1], caps + k, sides])
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    mesh.fix_normals()
    return mesh


def footprint_polygon(points: np.ndarray, cell: float = 0.002, close: float = 0.01) -> np.ndarray:
    """The (possibly concave) outline of the points' (x, y), closed over gaps of ``close`` m."""
    lo = points[:, :2].min(0) - 2 * close
    ij = np.floor((points[:, :2] - lo) / cell).astype(int)
    shape = ij.max(0) + int(np.ceil(2 * close / cell)) + 1
    grid = np.zeros(shape, dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    radius = max(int(round(close / cell)), 1)
    disk = np.hypot(*np.mgrid[-radius : radius + 1, -radius : radius + 1]) <= radius
    grid = ndimage.binary_closing(grid, structure=disk)
    grid = ndimage.binary_fill_holes(grid)
    contours, _ = cv2.findContours(
        grid.T.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    contour = max(contours, key=cv2.contourArea)
    contour = cv2.approxPolyDP(contour, 1.0, True)[:, 0, :].astype(np.float64)
    polygon = (contour + 0.5) * cell + lo
    area = 0.5 * np.sum(
        polygon[:, 0] * np.roll(polygon[:, 1], -1) - np.roll(polygon[:, 0], -1) * polygon[:, 1]
    )
    return polygon if area > 0 else polygon[::-1]


def fit_extrusion(points: np.ndarray) -> trimesh.Trimesh | None:
    """The points' concave footprint extruded from the table to their top; None if degenerate."""
    polygon = footprint_polygon(points)
    if len(polygon) < 3:
        return None
    mesh = extrude(polygon, top_height(points))
    return mesh if mesh.is_watertight else None


def mirror_points(points: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Reflect points about the vertical plane ``normal . (x, y) = offset``."""
    n3 = np.array([normal[0], normal[1], 0.0])
    d = points @ n3 - offset
    return points - 2.0 * d[:, None] * n3


def fit_mirror(
    points: np.ndarray,
    free_space: FreeSpace,
    directions: int = 18,
    offsets: int = 25,
    support: float = 0.005,
    max_points: int = 2000,
) -> tuple[trimesh.Trimesh, np.ndarray, float] | None:
    """The hull of the points and their mirror image about the best vertical symmetry plane.

    A plane scores the share of mirrored points that land near an observed point, minus twice
    the share that land in seen-through space. Returns ``(mesh, normal, offset)`` or None.
    """
    rng = np.random.default_rng(0)
    sub = points[rng.choice(len(points), min(max_points, len(points)), replace=False)]
    tree = cKDTree(sub)
    centre = sub[:, :2].mean(0)
    extent = float(np.ptp(sub[:, :2], axis=0).max())
    best = None
    for angle in np.arange(directions) * (np.pi / directions):
        normal = np.array([np.cos(angle), np.sin(angle)])
        base = float(centre @ normal)
        for shift in np.linspace(-0.5 * extent, 0.5 * extent, offsets):
            mirrored = mirror_points(sub, normal, base + shift)
            near = tree.query(mirrored, distance_upper_bound=support)[0] < support
            free, _ = free_space.test(mirrored)
            score = near.mean() - 2.0 * free.mean()
            if best is None or score > best[0]:
                best = (score, normal, base + shift)
    if best is None:
        return None
    _, normal, offset = best
    mesh = hull_with_table(np.vstack([points, mirror_points(points, normal, offset)]))
    return mesh, normal, offset
