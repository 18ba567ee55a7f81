"""Convex collision parts that PhysX simulates as they are written, on the CPU and the GPU alike.

PhysX cooks every convex part into its own hull. With ``PxCookingParams::buildGPUData``, which
SAPIEN sets whenever the GPU is enabled, the cooking limits a hull to :data:`MAX_VERTICES`
vertices and :data:`MAX_POLYGONS` polygons (PhysX 5's ``createHullLib``); the CPU's limit is
255 of each. A part over the GPU's limits is therefore reshaped on the GPU only, and the CPU,
the GPU and the project's own reading of the part (the penetration and drop-height checks, the
rewards' extreme points, the planner) would each see another shape. Both cookings also drop
vertices that stand out little (a cylinder of two 32-gons 7 cm across lost 24 of its 64,
and 1.4 % of its volume, on the CPU).

:func:`gpu_compatible_parts` makes parts that both cookings keep as they are. A part within
the limits as given is left as it is (the cookings kept the shipped boxes, tape-roll sectors
and tin can). Any other is reduced one vertex at a time, cheapest first: the volume a vertex
adds is about the cone it raises over its neighbours' plane (height times the area of its
faces, over three), and no two neighbours go in the same round, so each estimate holds when
its vertex goes. Then every vertex less than :data:`MIN_PROMINENCE` beyond the hull of the
others goes, so that the cookings keep the reduced hull as it is (they did drop some of such
vertices). The reduced hull lies inside the original, and the vertices that make its flat
faces and its extremes, the costliest to lose, stay. A long round part cannot keep its shape
in 64 polygons (a bottle's body lost up to 8 mm of its side), so a part that stands more than
:data:`TOLERANCE` out of its reduced hull is cut in two across its longest side, each half
convex and together the whole, and each half is reduced.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

#: PhysX's limits on a GPU-cooked convex hull (``gpuMaxVertsLimit``, ``gpuMaxFacesLimit``), and
#: the most vertices of one polygon the GPU's contact generation takes.
MAX_VERTICES = 64
MAX_POLYGONS = 64
MAX_POLYGON_VERTICES = 32
#: Least distance (m) of a reduced hull's vertex beyond the hull of the others: with it, the
#: cooking kept every reduced hull measured (PhysX's ``planeTolerance`` is 0.7 mm).
MIN_PROMINENCE = 0.001
#: Share of a round's vertices removed at most (fewer rounds, each estimate still local); a
#: hull of more than :data:`MANY` vertices (a scan's part has thousands) goes faster.
ROUND_SHARE = 0.125
MANY = 256
MANY_SHARE = 0.5
#: How far (m) the original part may stand out of its reduced hull before it is cut in two.
TOLERANCE = 0.002
#: Most halvings of one part (at most 2**MAX_CUTS pieces).
MAX_CUTS = 3
#: Face planes closer than this (unit normals and offsets in m) are one polygon.
COPLANAR = 1e-7


@dataclass
class Hull:
    """A convex hull: its vertices, triangles and face planes (qhull's, through scipy)."""

    vertices: np.ndarray
    faces: np.ndarray
    planes: np.ndarray  # (F, 4): unit outward normal and offset, n . x + d = 0 on the face

    @classmethod
    def of(cls, points: np.ndarray) -> Hull:
        """The convex hull of ``(N, 3)`` points."""
        qhull = ConvexHull(np.asarray(points, dtype=np.float64))
        index = np.full(len(qhull.points), -1)
        index[qhull.vertices] = np.arange(len(qhull.vertices))
        return cls(qhull.points[qhull.vertices], index[qhull.simplices], qhull.equations)

    def without(self, vertices: list[int]) -> Hull:
        """The hull of the other vertices."""
        return Hull.of(np.delete(self.vertices, vertices, axis=0))

    def neighbours(self) -> list[set[int]]:
        """Each vertex's neighbours along the triangles' edges."""
        ring: list[set[int]] = [set() for _ in self.vertices]
        for a, b, c in self.faces:
            ring[a].update((b, c))
            ring[b].update((a, c))
            ring[c].update((a, b))
        return ring

    def polygons(self) -> tuple[int, int]:
        """How many polygons (coplanar triangles merged) and the most vertices of one."""
        keys = np.round(self.planes / COPLANAR).astype(np.int64)
        _, group = np.unique(keys, axis=0, return_inverse=True)
        group = group.reshape(-1)
        most = max(len(np.unique(self.faces[group == g])) for g in range(group.max() + 1))
        return int(group.max()) + 1, most

    def depth_of(self, points: np.ndarray) -> float:
        """How far (m) ``points`` stand beyond the face planes at most (0 inside)."""
        beyond = np.asarray(points).reshape(-1, 3) @ self.planes[:, :3].T + self.planes[:, 3]
        return max(0.0, float(beyond.max()))

    def mesh(self) -> trimesh.Trimesh:
        """The hull as a trimesh with outward triangles."""
        return trimesh.Trimesh(self.vertices).convex_hull


def gpu_problems(hull: Hull | trimesh.Trimesh) -> list[str]:
    """How a convex hull exceeds the GPU's limits (empty when it does not)."""
    if not isinstance(hull, Hull):
        hull = Hull.of(hull.vertices)
    polygons, most = hull.polygons()
    problems = []
    if len(hull.vertices) > MAX_VERTICES:
        problems.append(f"{len(hull.vertices)} vertices (most {MAX_VERTICES})")
    if polygons > MAX_POLYGONS:
        problems.append(f"{polygons} polygons (most {MAX_POLYGONS})")
    if most > MAX_POLYGON_VERTICES:
        problems.append(f"a polygon of {most} vertices (most {MAX_POLYGON_VERTICES})")
    return problems


def gpu_compatible_hull(points: np.ndarray) -> Hull:
    """The convex hull of ``points``, reduced as the module's note says (one piece)."""
    hull = Hull.of(points)
    while gpu_problems(hull):
        hull = hull.without(_cheapest_vertices(hull))
    while len(hull.vertices) > 4:
        flat = _flat_vertices(hull)
        if not flat:
            break
        hull = hull.without(flat)
    return hull


def gpu_compatible_parts(part: trimesh.Trimesh, cuts: int = MAX_CUTS) -> list[trimesh.Trimesh]:
    """A convex part as hulls that PhysX cooks unchanged, each within :data:`TOLERANCE` of it.

    Args:
        part: A convex part (its hull is taken).
        cuts: Most halvings left; with none left the reduced hull is kept however far off.

    Returns:
        One reduced hull, or the reduced hulls of the part's halves (recursively).
    """
    return [piece.mesh() for piece in _pieces(np.asarray(part.vertices, np.float64), cuts)]


def _pieces(points: np.ndarray, cuts: int, whole: bool = True) -> list[Hull]:
    hull = Hull.of(points)
    if whole and not gpu_problems(hull):
        return [hull]  # a part within the limits as given: both cookings kept such parts
    reduced = gpu_compatible_hull(hull.vertices)
    if cuts <= 0 or reduced.depth_of(hull.vertices) <= TOLERANCE:
        return [reduced]
    low, high = hull.vertices.min(axis=0), hull.vertices.max(axis=0)
    axis = np.eye(3)[int(np.argmax(high - low))]
    middle = (low + high) / 2.0
    halves = [_half(hull, middle, side * axis) for side in (1.0, -1.0)]
    # a half is reduced whatever its size: the cut adds points on its faces' edges
    return [piece for half in halves for piece in _pieces(half, cuts - 1, whole=False)]


def _half(hull: Hull, origin: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The points whose hull is the part of ``hull`` on the ``normal`` side of a plane: its
    vertices there and the points where its edges cross the plane.
    """
    side = (hull.vertices - origin) @ normal
    edges = np.unique(np.sort(hull.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    a, b = edges.T
    crossing = (side[a] > 0) != (side[b] > 0)
    a, b = a[crossing], b[crossing]
    t = side[a] / (side[a] - side[b])
    cut = hull.vertices[a] + t[:, None] * (hull.vertices[b] - hull.vertices[a])
    return np.concatenate([hull.vertices[side > 0], cut])


def _independent(order: np.ndarray, neighbours: list[set[int]], count: int) -> list[int]:
    """The first ``count`` of ``order`` with no two neighbours among them."""
    taken: set[int] = set()
    chosen: list[int] = []
    for v in order:
        if len(chosen) == count:
            break
        if int(v) not in taken:
            chosen.append(int(v))
            taken.update([int(v), *neighbours[v]])
    return chosen


def _cheapest_vertices(hull: Hull) -> list[int]:
    """The vertices to remove in a round while over the limits: the cheapest."""
    excess = max(len(hull.vertices) - MAX_VERTICES, 1)
    share = MANY_SHARE if len(hull.vertices) > MANY else ROUND_SHARE
    count = max(1, min(excess, int(share * len(hull.vertices))))
    neighbours = hull.neighbours()
    heights = _heights(hull, neighbours)
    order = np.argsort(heights * _face_areas(hull) / 3.0, kind="stable")
    return _independent(order, neighbours, count)


def _flat_vertices(hull: Hull) -> list[int]:
    """Vertices less than :data:`MIN_PROMINENCE` beyond the hull of the others, least first."""
    # within the limits, 64 vertices at most: each is measured against the hull of the others
    prominence = np.array([_prominence(hull, v) for v in range(len(hull.vertices))])
    flat = np.flatnonzero(prominence < MIN_PROMINENCE)
    order = flat[np.argsort(prominence[flat], kind="stable")]
    return _independent(order, hull.neighbours(), len(order))


def _prominence(hull: Hull, vertex: int) -> float:
    """How far (m) ``vertex`` stands beyond the hull of the others; infinite where they are flat
    (a half cut off near one vertex is the cut's points and that vertex: without it, no hull).
    """
    try:
        return hull.without([vertex]).depth_of(hull.vertices[vertex])
    except QhullError:
        return float("inf")


def _heights(hull: Hull, neighbours: list[set[int]]) -> np.ndarray:
    """``(V,)`` each vertex's height over its neighbours: its distance from the plane through
    their centroid across the vertex's normal (its faces' area-weighted normals).
    """
    count = np.array([len(ring) for ring in neighbours], dtype=float)
    rows = np.repeat(np.arange(len(neighbours)), count.astype(int))
    cols = np.fromiter((n for ring in neighbours for n in ring), dtype=int, count=len(rows))
    centroid = np.zeros_like(hull.vertices)
    np.add.at(centroid, rows, hull.vertices[cols])
    centroid /= count[:, None]
    a, b, c = (hull.vertices[hull.faces[:, k]] for k in range(3))
    normal = np.zeros_like(hull.vertices)
    np.add.at(normal, hull.faces.ravel(), np.repeat(np.cross(b - a, c - a), 3, axis=0))
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    return np.abs(np.einsum("ij,ij->i", hull.vertices - centroid, normal))


def _face_areas(hull: Hull) -> np.ndarray:
    """``(V,)`` the area of each vertex's triangles."""
    a, b, c = (hull.vertices[hull.faces[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    per_vertex = np.zeros(len(hull.vertices))
    np.add.at(per_vertex, hull.faces.ravel(), np.repeat(area, 3))
    return per_vertex


def rejoined(parts: list[trimesh.Trimesh], slack: float = 0.05) -> list[np.ndarray]:
    """The vertices of convex parts, joined again where their union is convex.

    A cut part's pieces each hold only a slab of it: a depth measured inside one piece is at
    most half its thickness, however deep the point lies in the whole (the penetration checks
    need the whole). Pieces are joined greedily while the hull of two groups exceeds their
    volumes by at most ``slack`` (a ring's two sectors: by 50 %, they stay apart).

    Args:
        parts: Convex parts.
        slack: Largest share by which the joined hull may exceed the groups' volumes.

    Returns:
        ``(V_i, 3)`` vertices of each group.
    """
    groups = [(np.asarray(p.vertices, dtype=np.float64), float(p.volume)) for p in parts]
    joined = True
    while joined and len(groups) > 1:
        joined = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                points = np.concatenate([groups[i][0], groups[j][0]])
                volume = groups[i][1] + groups[j][1]
                if ConvexHull(points).volume <= (1.0 + slack) * volume:
                    groups[i] = (Hull.of(points).vertices, volume)
                    del groups[j]
                    joined = True
                    break
            if joined:
                break
    return [vertices for vertices, _ in groups]
