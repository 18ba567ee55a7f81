"""Surfaces of revolution about a vertical axis, carved by what the camera saw through.

The axis comes from the normals: every normal of a surface of revolution meets its axis, so the
horizontal normal lines of the visible points are intersected in a robust least-squares sense.
The profile is then the largest region of the ``(r, z)`` half-plane whose revolved solid the
frames never saw through ("a visual hull of revolution"): a cell of the ``(r, z)`` grid is
revolved to many azimuths and dropped if the camera saw through it at some of them. Silhouettes
bound the outer wall, depth seen inside a bowl carves its cavity, and parts that break the
symmetry (a handle, a spout) are carved away, since at other azimuths the camera saw through
their ``(r, z)``. In the rows of the first centimetre, where the table hides the free space
around the object, nothing reaches beyond the outer radius of the row above (the shape is
closed down to the table). The region's contour is revolved into a
watertight lathe mesh.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import trimesh
from scipy import ndimage

from real2sim.completion.evidence import FreeSpace

_UPSAMPLE = 4


@dataclass
class RevolutionFit:
    """A fitted surface of revolution.

    Attributes:
        mesh: The watertight lathe mesh, world frame.
        axis: ``(2,)`` world (x, y) of the vertical axis.
        profile: ``(K, 2)`` closed ``(r, z)`` polygon that was revolved.
        notes: What was done.
    """

    mesh: trimesh.Trimesh
    axis: np.ndarray
    profile: np.ndarray
    notes: list[str] = field(default_factory=list)


def fit_axis(points: np.ndarray, normals: np.ndarray, scale: float = 0.005) -> np.ndarray | None:
    """The (x, y) of the vertical axis that the horizontal normal lines meet, or None.

    Args:
        points: ``(N, 3)`` surface points.
        normals: ``(N, 3)`` their unit normals.
        scale: Residual scale (m) of the Cauchy re-weighting.

    Returns:
        ``(2,)`` axis position, or None when the lines do not pin a point down (parallel
        normals, as on a single plane).
    """
    nxy = normals[:, :2]
    length = np.linalg.norm(nxy, axis=1)
    keep = length > 0.3
    if keep.sum() < 20:
        return None
    d = nxy[keep] / length[keep, None]
    p = points[keep, :2]
    w = length[keep] ** 2
    proj = np.eye(2)[None] - d[:, :, None] * d[:, None, :]  # (M, 2, 2)
    centre = None
    for _ in range(8):
        a = (w[:, None, None] * proj).sum(0)
        if np.linalg.cond(a) > 1e4:
            return None
        b = (w[:, None, None] * proj @ p[:, :, None]).sum(0)[:, 0]
        centre = np.linalg.solve(a, b)
        res = np.linalg.norm((proj @ (centre - p)[:, :, None])[:, :, 0], axis=1)
        w = length[keep] ** 2 / (1.0 + (res / scale) ** 2)
    return centre


def carve_profile(
    axis: np.ndarray,
    r_max: float,
    z_max: float,
    free_space: FreeSpace,
    cell: float = 0.0015,
    azimuths: int = 96,
    floor: float = 0.01,
    min_free: float = 0.03,
) -> np.ndarray:
    """The ``(nz, nr)`` bool grid of ``(r, z)`` cells whose revolved ring was never seen through.

    Args:
        axis: ``(2,)`` axis position.
        r_max: Largest radius considered (m).
        z_max: Largest height considered (m).
        free_space: The frames' seen-through space.
        cell: Grid cell size (m); cell ``(i, j)`` is centred at ``((j + .5) cell, (i + .5) cell)``.
        azimuths: Azimuths each cell is revolved to.
        floor: Rows below this height (m), where the table hides the free space around the
            object, keep no cell beyond the outermost kept cell of the row at this height.
        min_free: Share of the observed azimuths that must be seen through to drop a cell.
    """
    nr = max(int(np.ceil(r_max / cell)), 2)
    nz = max(int(np.ceil(z_max / cell)), 2)
    r = (np.arange(nr) + 0.5) * cell
    z = (np.arange(nz) + 0.5) * cell
    theta = np.arange(azimuths) * (2 * np.pi / azimuths)
    rr, zz, tt = np.meshgrid(r, z, theta, indexing="ij")  # (nr, nz, A)
    pts = np.stack([axis[0] + rr * np.cos(tt), axis[1] + rr * np.sin(tt), zz], axis=-1).reshape(
        -1, 3
    )
    free, observed = free_space.test(pts)
    free = free.reshape(nr, nz, azimuths).sum(2)
    observed = observed.reshape(nr, nz, azimuths).sum(2)
    carved = (free >= 2) & (free >= min_free * np.maximum(observed, 1))
    kept = ~carved.T  # (nz, nr)
    first = min(int(np.ceil(floor / cell)), nz - 1)
    outer = np.flatnonzero(kept[first])
    limit = (np.arange(nr) <= outer.max()) if len(outer) else np.zeros(nr, dtype=bool)
    kept[:first] &= limit[None, :]
    return kept


def profile_polygon(kept: np.ndarray, cell: float, seeds: np.ndarray) -> np.ndarray | None:
    """The closed ``(r, z)`` contour of the kept region that holds most of ``seeds``.

    Args:
        kept: ``(nz, nr)`` bool grid from :func:`carve_profile`.
        cell: Its cell size (m).
        seeds: ``(N, 2)`` observed ``(r, z)`` points; the component holding most wins.

    Returns:
        ``(K, 2)`` polygon (counter-clockwise in (r, z)), or None when nothing is kept.
    """
    filled = ndimage.binary_closing(kept, structure=np.ones((3, 3)), iterations=1) | kept
    labels, count = ndimage.label(filled)
    if count == 0:
        return None
    j = np.clip((seeds[:, 0] / cell).astype(int), 0, kept.shape[1] - 1)
    i = np.clip((seeds[:, 1] / cell).astype(int), 0, kept.shape[0] - 1)
    hits = np.bincount(labels[i, j], minlength=count + 1)
    hits[0] = 0
    if hits.max() == 0:
        return None
    region = (labels == np.argmax(hits)).astype(np.float32)
    region = ndimage.binary_fill_holes(region > 0).astype(np.float32)
    smooth = cv2.GaussianBlur(region, (0, 0), 0.8)
    fine = cv2.resize(
        smooth,
        (region.shape[1] * _UPSAMPLE, region.shape[0] * _UPSAMPLE),
        interpolation=cv2.INTER_LINEAR,
    )
    binary = (fine >= 0.5).astype(np.uint8)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    contour = max(contours, key=cv2.contourArea)
    contour = cv2.approxPolyDP(contour, 0.3 * _UPSAMPLE, True)[:, 0, :].astype(np.float64)
    if len(contour) < 3:
        return None
    fine_cell = cell / _UPSAMPLE
    rz = (contour + 0.5) * fine_cell
    rz[rz[:, 0] <= 1.01 * fine_cell, 0] = 0.0  # the axis
    rz[rz[:, 1] <= 1.01 * fine_cell, 1] = 0.0  # the table
    keep = np.ones(len(rz), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(rz, axis=0)) > 1e-9, axis=1)
    rz = rz[keep]
    if len(rz) > 1 and np.allclose(rz[0], rz[-1]):
        rz = rz[:-1]
    if len(rz) < 3:
        return None
    area = 0.5 * np.sum(rz[:, 0] * np.roll(rz[:, 1], -1) - np.roll(rz[:, 0], -1) * rz[:, 1])
    return rz if area > 0 else rz[::-1]


def lathe(profile: np.ndarray, axis: np.ndarray, segments: int = 96) -> trimesh.Trimesh:
    """Revolve a closed ``(r, z)`` polygon about the vertical axis at ``axis``: a closed mesh.

    Vertices with r = 0 become single pole vertices; edges along the axis add no faces.
    """
    profile = np.asarray(profile, dtype=np.float64)
    theta = np.arange(segments) * (2 * np.pi / segments)
    cos, sin = np.cos(theta), np.sin(theta)
    vertices: list[np.ndarray] = []
    index: list[np.ndarray] = []  # per profile vertex: (segments,) vertex ids
    count = 0
    for r, z in profile:
        if r <= 0:
            vertices.append(np.array([[axis[0], axis[1], z]]))
            index.append(np.full(segments, count))
            count += 1
        else:
            ring = np.stack([axis[0] + r * cos, axis[1] + r * sin, np.full(segments, z)], 1)
            vertices.append(ring)
            index.append(count + np.arange(segments))
            count += segments
    faces = []
    n = len(profile)
    k = np.arange(segments)
    k1 = (k + 1) % segments
    for a in range(n):
        b = (a + 1) % n
        pa, pb = profile[a, 0] <= 0, profile[b, 0] <= 0
        ia, ib = index[a], index[b]
        if pa and pb:
            continue
        if not pa and not pb:
            faces.append(np.stack([ia[k], ib[k], ib[k1]], 1))
            faces.append(np.stack([ia[k], ib[k1], ia[k1]], 1))
        elif pb:
            faces.append(np.stack([ia[k], ib[k], ia[k1]], 1))
        else:
            faces.append(np.stack([ia[k], ib[k], ib[k1]], 1))
    mesh = trimesh.Trimesh(np.vstack(vertices), np.vstack(faces), process=True)
    mesh.remove_unreferenced_vertices()
    mesh.fix_normals()
    return mesh


def fit_revolution(
    points: np.ndarray,
    normals: np.ndarray,
    free_space: FreeSpace,
    cell: float = 0.0015,
) -> RevolutionFit | None:
    """Fit a carved surface of revolution to an object's points; None if no axis is found.

    Args:
        points: ``(N, 3)`` cleaned world points of the object.
        normals: ``(N, 3)`` their normals, facing the camera.
        free_space: The frames' seen-through space.
        cell: Profile grid cell (m).
    """
    axis = fit_axis(points, normals)
    if axis is None:
        return None
    radius = np.linalg.norm(points[:, :2] - axis, axis=1)
    r_max = float(np.percentile(radius, 99.5)) * 1.15 + 0.01
    z_max = float(np.percentile(points[:, 2], 99.8)) + 0.01
    if r_max > 0.6 or z_max > 1.0:
        return None
    kept = carve_profile(axis, r_max, z_max, free_space, cell=cell)
    profile = profile_polygon(kept, cell, np.stack([radius, points[:, 2]], 1))
    if profile is None or np.ptp(profile[:, 0]) < 2 * cell:
        return None
    mesh = lathe(profile, axis)
    notes = [
        f"revolution: axis at ({axis[0]:.3f}, {axis[1]:.3f}), profile of {len(profile)} "
        f"vertices, radius up to {profile[:, 0].max():.3f} m"
    ]
    return RevolutionFit(mesh=mesh, axis=axis, profile=profile, notes=notes)
