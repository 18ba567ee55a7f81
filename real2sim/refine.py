"""The registration stage for meshes already in the world: a small ICP correction.

The geometric and TSDF completions are built from the world points themselves, so they need no
global search (:func:`real2sim.registration.register` does that for meshes of unknown pose
and scale, e.g. image-to-3D). What is left is a small drift of the fitted shape against the
observation: ICP of the observed points onto the mesh, kept only as a planar motion (yaw about
the vertical and a shift on the table, so the object still stands on it), only if it is small
and only if it brings the points closer.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import trimesh

MAX_SHIFT = 0.02  # m: a larger correction is a failed ICP, not a refinement
MAX_YAW = np.radians(10.0)
SAMPLES = 6000


def _fit(points: np.ndarray, surface: o3d.geometry.PointCloud, distance: float):
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    result = o3d.pipelines.registration.evaluate_registration(cloud, surface, distance, np.eye(4))
    return float(result.fitness), float(result.inlier_rmse)


def refine_pose(
    mesh: trimesh.Trimesh,
    points: np.ndarray,
    max_correspondence: float = 0.01,
    iterations: int = 30,
    seed: int = 0,
) -> tuple[trimesh.Trimesh, float, float]:
    """Nudge ``mesh`` onto the observed ``points``.

    Args:
        mesh: World-frame mesh standing on the table (z = 0).
        points: ``(P, 3)`` observed world points of the same object.
        max_correspondence: ICP inlier distance (m).
        iterations: ICP iterations.
        seed: Seed of the surface sampling.

    Returns:
        The (possibly) moved mesh, the share of points within ``max_correspondence`` of it
        (ICP fitness) and their RMS distance (m).
    """
    samples, faces = trimesh.sample.sample_surface(mesh, SAMPLES, seed=seed)
    surface = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(samples)))
    surface.normals = o3d.utility.Vector3dVector(np.asarray(mesh.face_normals[faces]))
    points = np.asarray(points, dtype=np.float64)
    before = _fit(points, surface, max_correspondence)
    if len(points) < 10:
        return mesh, *before
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    icp = o3d.pipelines.registration.registration_icp(
        cloud,
        surface,
        max_correspondence,
        np.eye(4),
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=iterations),
    )
    # points -> mesh; the mesh moves by the inverse, kept planar about the object's centre.
    inverse = np.linalg.inv(icp.transformation)
    yaw = float(np.arctan2(inverse[1, 0], inverse[0, 0]))
    centre = mesh.bounds.mean(axis=0)
    shift = (inverse[:3, :3] @ centre + inverse[:3, 3] - centre)[:2]
    if abs(yaw) > MAX_YAW or np.linalg.norm(shift) > MAX_SHIFT:
        return mesh, *before
    motion = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1], point=centre)
    motion[:2, 3] += shift
    moved = mesh.copy()
    moved.apply_transform(motion)
    samples_moved = trimesh.transform_points(np.asarray(samples), motion)
    surface.points = o3d.utility.Vector3dVector(samples_moved)
    surface.normals = o3d.utility.Vector3dVector(
        np.asarray(mesh.face_normals[faces]) @ motion[:3, :3].T
    )
    after = _fit(points, surface, max_correspondence)
    if after[1] < before[1] and after[0] >= before[0] - 0.01:
        return moved, *after
    return mesh, *before
