"""What the observation says about a candidate shape: point residuals and seen-through space.

A depth camera sees *through* the space in front of every valid depth it measures. A candidate
surface that lies there (closer to the camera than the measured depth, along the same ray)
contradicts the view: :class:`FreeSpace` tests points against every frame. The test is
conservative: the depth is min-filtered over a small window (so silhouette edges and lateral
noise do not carve the object) and a point must lie a margin (noise-dependent) in front of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from real2sim.frames import RGBDFrame

_MIN_WINDOW = 5  # pixels of the depth min-filter


@dataclass
class _View:
    camera_from_world: np.ndarray
    k: np.ndarray
    near_depth: np.ndarray  # min-filtered depth, +inf where nothing was measured
    width: int
    height: int


class FreeSpace:
    """The space the frames saw through.

    Args:
        frames: Frames with world ``camera_pose`` (frames without one are skipped).
        margin: Fixed part of the distance (m) a point must lie in front of the measured depth.
        sigma_factor: Plus this many depth-noise sigmas (``1.2 mm + 1.9 mm/m^2 (z - 0.4)^2``).
        window: Size (pixels) of the depth min-filter.
    """

    def __init__(
        self,
        frames: list[RGBDFrame],
        margin: float = 0.003,
        sigma_factor: float = 2.0,
        window: int = _MIN_WINDOW,
    ):
        self.margin = margin
        self.sigma_factor = sigma_factor
        self.views: list[_View] = []
        for frame in frames:
            if frame.camera_pose is None:
                continue
            depth = np.where(frame.valid, frame.depth, np.inf).astype(np.float64)
            near = ndimage.minimum_filter(depth, size=window, mode="nearest")
            pose = np.asarray(frame.camera_pose, dtype=np.float64)
            self.views.append(
                _View(
                    camera_from_world=np.linalg.inv(pose),
                    k=frame.intrinsics.matrix,
                    near_depth=near,
                    width=frame.intrinsics.width,
                    height=frame.intrinsics.height,
                )
            )

    @property
    def empty(self) -> bool:
        """True when no frame has a camera pose (nothing can be tested)."""
        return not self.views

    def test(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which points lie in seen-through space, and which any frame measured behind or at.

        Args:
            points: ``(N, 3)`` world points.

        Returns:
            ``(free, observed)`` bool arrays of shape ``(N,)``: ``free`` where some frame saw
            through the point; ``observed`` where some frame has a depth on the point's ray.
        """
        points = np.asarray(points, dtype=np.float64)
        free = np.zeros(len(points), dtype=bool)
        observed = np.zeros(len(points), dtype=bool)
        for view in self.views:
            cam = points @ view.camera_from_world[:3, :3].T + view.camera_from_world[:3, 3]
            z = cam[:, 2]
            ok = z > 1e-6
            u = np.full(len(points), -1, dtype=np.int64)
            v = np.full(len(points), -1, dtype=np.int64)
            zs = np.where(ok, z, 1.0)
            u[ok] = np.floor(view.k[0, 0] * cam[ok, 0] / zs[ok] + view.k[0, 2] + 0.5).astype(int)
            v[ok] = np.floor(view.k[1, 1] * cam[ok, 1] / zs[ok] + view.k[1, 2] + 0.5).astype(int)
            ok &= (u >= 0) & (u < view.width) & (v >= 0) & (v < view.height)
            measured = np.full(len(points), np.inf)
            measured[ok] = view.near_depth[v[ok], u[ok]]
            seen = ok & np.isfinite(measured)
            sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
            slack = self.margin + self.sigma_factor * sigma
            free |= seen & (z < measured - slack)
            observed |= seen
        return free, observed


def clean_points(
    points: np.ndarray,
    neighbours: int = 20,
    std_ratio: float = 2.0,
    cluster_eps: float = 0.006,
    min_cluster_share: float = 0.1,
) -> np.ndarray:
    """Finite points above the table (z > -5 mm), outliers and small stray clusters removed.

    Lateral depth noise at silhouettes puts a few object-mask pixels on the background far
    behind the object, or on an occluder in front of it; a statistical filter drops isolated
    points, and of the DBSCAN clusters (``cluster_eps`` m) only those with at least
    ``min_cluster_share`` of the largest one's points stay (an occluder may split the object).
    """
    points = np.asarray(points, dtype=np.float64)
    points = points[np.isfinite(points).all(axis=1) & (points[:, 2] > -0.005)]
    if len(points) <= neighbours:
        return points
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, keep = cloud.remove_statistical_outlier(neighbours, std_ratio)
    points = points[np.asarray(keep, dtype=np.int64)]
    if len(points) <= neighbours:
        return points
    # Pixels at an occluder's edge that read the occluder's depth form small separate clusters.
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    labels = np.asarray(cloud.cluster_dbscan(eps=cluster_eps, min_points=5))
    sizes = np.bincount(labels[labels >= 0])
    if len(sizes) == 0:
        return points
    big = np.flatnonzero(sizes >= min_cluster_share * sizes.max())
    return points[np.isin(labels, big)]


def smooth_points(points: np.ndarray, neighbours: int = 24) -> np.ndarray:
    """Project each point onto the plane of its ``neighbours`` nearest points (PCA).

    Depth noise spreads a flat face over a few millimetres; extremal shapes (a hull, a box)
    would follow the outermost noise. The projection keeps edges roughly where they are.
    """
    if len(points) <= neighbours:
        return points
    _, idx = cKDTree(points).query(points, k=neighbours)
    nb = points[idx]  # (N, k, 3)
    centre = nb.mean(1)
    diff = nb - centre[:, None, :]
    cov = np.einsum("nki,nkj->nij", diff, diff)
    _, vecs = np.linalg.eigh(cov)
    normal = vecs[:, :, 0]
    offset = ((points - centre) * normal).sum(1)
    return points - offset[:, None] * normal


def oriented_normals(
    points: np.ndarray, cameras: np.ndarray, radius: float = 0.01, max_nn: int = 30
) -> np.ndarray:
    """PCA normals of ``points``, each flipped to face the nearest camera centre ``(C, 3)``."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    normals = np.asarray(cloud.normals)
    if len(cameras) == 0:
        return normals
    d = np.linalg.norm(points[:, None, :] - cameras[None, :, :], axis=2)
    to_camera = cameras[np.argmin(d, axis=1)] - points
    flip = (normals * to_camera).sum(1) < 0
    normals[flip] *= -1.0
    return normals


def camera_centres(frames: list[RGBDFrame]) -> np.ndarray:
    """``(C, 3)`` world positions of the frames' cameras (frames without a pose skipped)."""
    out = [np.asarray(f.camera_pose)[:3, 3] for f in frames if f.camera_pose is not None]
    return np.asarray(out, dtype=np.float64).reshape(-1, 3)


def point_distances(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Unsigned distance (m) from each point to ``mesh``'s surface."""
    scene = o3d.t.geometry.RaycastingScene()
    tmesh = o3d.t.geometry.TriangleMesh()
    tmesh.vertex.positions = o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32))
    tmesh.triangle.indices = o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.int32))
    scene.add_triangles(tmesh)
    query = o3d.core.Tensor(np.asarray(points, dtype=np.float32))
    return scene.compute_distance(query).numpy().astype(np.float64)


def hull_with_table(points: np.ndarray) -> trimesh.Trimesh:
    """Convex hull of ``points`` together with their projection onto the table (z = 0)."""
    floor = points.copy()
    floor[:, 2] = 0.0
    hull = trimesh.convex.convex_hull(np.vstack([points, floor]))
    hull.fix_normals()
    return hull
