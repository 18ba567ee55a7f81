"""Which of a segmenter's segments belong to which object, by where the objects are believed to be.

A look at a scene (:class:`robot.perception.RegisteredPoses` with the segmenter's masks) gives
segments that need not be objects: a tower of two may be one segment, a fallen object lies where
nothing was expected. Each segment's points are measured against every object's mesh placed at
its last estimate, exactly (open3d's distance to the triangles), and handed out as
:func:`assign_segments` says.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence

import numpy as np
import open3d as o3d
import trimesh

MIN_POINTS = 50  # an object seen by fewer pixels keeps its last estimate
SEGMENT_GATE = 0.03  # m: a point farther than this from every object's surface is nobody's
# m: an object seen nowhere takes an unclaimed segment this close to where its surface was
# believed to be (its nearest point: a knocked object may have rolled farther than its size)
REFIND_RADIUS = 0.10
# m: an object believed this far above whatever is under it cannot be there at rest (an object
# dropped from the hand is expected at its release pose, in the air, until a look finds it)
FLOAT_GAP = 0.02
# An object nearest to at least this share of a segment's gated points holds part of it: one
# holder takes the segment whole, several (a tower seen as one segment) split it point by point.
HOLDER_SHARE = 0.2


def assign_segments(
    clouds: Sequence[np.ndarray],
    surfaces: dict[str, trimesh.Trimesh],
    aloft: Collection[str] = (),
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Give a segmenter's segments to the objects whose surfaces they lie on.

    Each point's distance to each object's surface (``surfaces``: its mesh where the object is
    believed to be) decides: a segment whose gated points (within
    :data:`SEGMENT_GATE` of some surface) one object alone holds (:data:`HOLDER_SHARE`) goes
    to it whole; one that several hold (a tower seen as one segment) is split point by point
    among them, each point to the nearest; one within the gate of nothing stays unclaimed.
    Then an object with fewer than :data:`MIN_POINTS` points takes the unclaimed segment
    nearest its surface, within :data:`REFIND_RADIUS` (it fell, or was knocked); one of
    ``aloft`` at any distance, once the others have taken theirs (believed in the air, it fell
    from where the hand let it go: a drop bounces off its target).

    Args:
        clouds: One ``(P, 3)`` world-point cloud per segment.
        surfaces: Per object, its mesh in the world where it is believed to be.
        aloft: Objects believed in the air (:func:`floating` of ``surfaces``).

    Returns:
        Per object its points (``(0, 3)`` for none), and how it got them: ``"segment"``,
        ``"split"``, ``"refound"`` or ``""``.
    """
    names = list(surfaces)
    distances = [distance_to(surfaces[n]) for n in names]
    parts: dict[str, list[np.ndarray]] = {n: [] for n in names}
    sources = dict.fromkeys(names, "")
    unclaimed = []
    for cloud in clouds:
        if not len(cloud):
            continue
        distance = np.stack([to(cloud) for to in distances], axis=1)  # (P, objects)
        owners = _owners(distance)
        if owners is None:
            unclaimed.append((cloud, distance.min(axis=0)))
            continue
        split = len(set(owners[owners >= 0].tolist())) > 1
        for j in np.unique(owners[owners >= 0]):
            parts[names[j]].append(cloud[owners == j])
            sources[names[j]] = "split" if split or sources[names[j]] == "split" else "segment"
    points = {n: np.concatenate(p) if p else np.empty((0, 3)) for n, p in parts.items()}
    _refind(points, sources, unclaimed, names, set(aloft))
    return points, sources


def floating(surfaces: dict[str, trimesh.Trimesh], table_z: float) -> dict[str, float]:
    """The objects believed more than :data:`FLOAT_GAP` above whatever is under them (the
    table top, or the top of another object whose bounds overlap theirs in x and y), each with
    how far it is above that (m).
    """
    bounds = {n: m.bounds for n, m in surfaces.items()}
    out = {}
    for name, ((x0, y0, bottom), (x1, y1, _)) in bounds.items():
        support = table_z
        for other, ((a0, b0, _), (a1, b1, top)) in bounds.items():
            overlaps = a0 < x1 and x0 < a1 and b0 < y1 and y0 < b1
            if other != name and overlaps and top <= bottom + FLOAT_GAP:
                support = max(support, top)
        if bottom - support > FLOAT_GAP:
            out[name] = float(bottom - support)
    return out


def distance_to(mesh: trimesh.Trimesh) -> Callable[[np.ndarray], np.ndarray]:
    """Exact distances of points to the mesh's surface (not to samples of it: points a few
    millimetres apart left their spacing to decide where a roll on a box met the box).
    """
    surface = o3d.t.geometry.RaycastingScene()
    surface.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
    )

    def distance(points: np.ndarray) -> np.ndarray:
        query = o3d.core.Tensor(np.asarray(points, dtype=np.float32))
        return surface.compute_distance(query).numpy().astype(np.float64)

    return distance


def _owners(distance: np.ndarray) -> np.ndarray | None:
    """Per point the index of the object it goes to (-1: none); None: the segment is nobody's."""
    nearest = distance.argmin(axis=1)
    gated = distance.min(axis=1) <= SEGMENT_GATE
    if not gated.any():
        return None
    counts = np.bincount(nearest[gated], minlength=distance.shape[1])
    holders = np.flatnonzero(counts >= HOLDER_SHARE * gated.sum())
    if len(holders) == 1:
        return np.full(len(distance), holders[0])
    if not len(holders):  # spread thinly over many objects: each point to its nearest
        holders = np.flatnonzero(counts)
    among = distance[:, holders]
    owners = holders[among.argmin(axis=1)]
    owners[among.min(axis=1) > SEGMENT_GATE] = -1  # points of no holder's surface are dropped
    return owners


def _refind(
    points: dict, sources: dict, unclaimed: list, names: list[str], aloft: set[str]
) -> None:
    """Objects seen nowhere take the nearest unclaimed segments within the radius, greedily;
    those in ``aloft`` at any distance, after the rest.
    """
    wanting = [j for j, n in enumerate(names) if len(points[n]) < MIN_POINTS]
    options = sorted(
        (names[j] in aloft, float(gaps[j]), k, j)
        for k, (_, gaps) in enumerate(unclaimed)
        for j in wanting
        if gaps[j] <= REFIND_RADIUS or names[j] in aloft
    )
    taken: set[int] = set()
    for _, _, k, j in options:
        if k in taken or sources[names[j]] == "refound":
            continue
        points[names[j]], sources[names[j]] = unclaimed[k][0], "refound"
        taken.add(k)
