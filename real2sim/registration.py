"""Each completed mesh's pose in the world, by ICP against the object's partial point cloud.

The mesh is complete, the points are one partial view of it, so the two are matched in the
direction that tolerates partiality: ICP moves the *observed points onto the model* (every
observed point has a true partner on the complete model; the reverse would pair the model's
unseen back with the nearest visible points and drag the model towards the camera). The result,
model_from_world, is then inverted into the pose world_from_model.

ICP is local, so it starts from several yaw rotations about the vertical (z) axis, each with the
centroids aligned, and the start that ends with the highest fitness (then the lowest inlier RMSE)
wins. The mesh is assumed upright in its own frame (z up, as the completion stage writes it).

**Scale.** With ``with_scale=True`` (a backend whose mesh has no metric scale) the rigid pose is
then refined with a uniform scale, each step a closed-form similarity fit by open3d's
``TransformationEstimationPointToPoint(with_scaling=True)`` over two sets of pairs:

* every observed point with its exact closest point on the mesh: pulls a too-small model up
  (observed points stick out past it), but cannot shrink a too-large one (a box's top and front
  faces, shrunk, still lie on a larger box's faces with no residual: ICP with scaling in this
  direction alone ended 4-5 % too large from a start 25 % too large);
* every model sample with its nearest observed point, kept only where the observed normal
  (oriented by the model) agrees with the model's within 45 degrees and the distance is below the
  current correspondence distance: the visible part of the model is pulled onto the view, which
  shrinks a too-large model, while the unseen faces (whose normals differ from the observed
  surface nearby, or point the other way) are left out.

On rendered views of a box and an L-shaped block, starts from 0.8 to 1.25 times the true scale
ended within 1.5 % of it (the default start, from the diameters, within 0.5 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import trimesh
from scipy.spatial import ConvexHull, cKDTree
from scipy.spatial.distance import pdist

from real2sim.metrics import SurfaceSamples, point_samples, sample_surface, to_open3d
from simify_scene.geometry import invert_rigid

_STAGES = (0.2, 0.08)  # coarse correspondence distances, fractions of the model's diagonal
_ITERATIONS = 30
_SCALE_ITERATIONS = 60  # per stage of the scale refinement, stopping early once converged
_SCALE_TOLERANCE = 1e-6  # convergence: relative scale change plus translation change (m)
_RIGID_POINTS = 1500  # observed points used to try the yaw starts (all polish the best)
_NORMAL_COS = np.cos(np.radians(45.0))
_OUTLIER_NEIGHBOURS = 4  # a point whose 4th neighbour is farther than
_OUTLIER_FACTOR = 8.0  # this many times the median such distance is an outlier
_MIN_POINTS = 10

_reg = o3d.pipelines.registration


@dataclass(frozen=True, eq=False)
class Registration:
    """A mesh's pose (and scale) in the world.

    Attributes:
        transform: ``(4, 4)`` rigid world_from_mesh transform (rotation and translation only).
        scale: Uniform scale applied to the mesh before ``transform`` (1 when not estimated).
        fitness: Share of observed points within ``max_correspondence`` of the placed mesh.
        inlier_rmse: RMS distance of those inliers to the placed mesh's surface (m).
        max_correspondence: The inlier distance used for ``fitness`` and ``inlier_rmse`` (m).
    """

    transform: np.ndarray
    scale: float
    fitness: float
    inlier_rmse: float
    max_correspondence: float

    @property
    def matrix(self) -> np.ndarray:
        """The ``(4, 4)`` world_from_mesh similarity: ``transform`` after the scale."""
        out = self.transform.copy()
        out[:3, :3] *= self.scale
        return out

    def apply(self, mesh: trimesh.Trimesh) -> trimesh.Trimesh:
        """A copy of ``mesh`` scaled and moved into the world."""
        out = mesh.copy()
        out.apply_transform(self.matrix)
        return out


def register(
    mesh: trimesh.Trimesh,
    points: np.ndarray,
    *,
    with_scale: bool = False,
    max_correspondence: float = 0.01,
    yaw_starts: int = 12,
    initial_scale: float | None = None,
    n_model: int = 4000,
    n_points: int = 10000,
    seed: int = 0,
    initial: np.ndarray | None = None,
) -> Registration:
    """Find the pose (and optionally the uniform scale) that puts ``mesh`` onto ``points``.

    Args:
        mesh: The complete mesh in its own frame, z up.
        points: ``(P, 3)`` world-frame points of the object's visible surface.
        with_scale: Also estimate a uniform scale (for meshes of unknown size).
        max_correspondence: Finest correspondence distance, and the inlier distance of the
            reported fitness and RMSE (m).
        yaw_starts: Number of initial yaw rotations, evenly spaced over a full turn.
        initial_scale: Starting scale when ``with_scale``; default: the ratio of the diameters
            of the points and the mesh (a view from above sees nearly all of a convex object's
            extent).
        n_model: Samples drawn from the mesh's surface.
        n_points: At most this many observed points are used (a seeded random subset; the yaw
            starts are tried on fewer).
        seed: Seed of the sampling.
        initial: ``(4, 4)`` a guess of the world_from_mesh pose (tracking: the pose the
            object was last seen at). The yaw starts are then turned about the vertical
            through the guess's position, starting from the guess itself, instead of from the
            upright mesh at the points' centroid; so an object lying on its side is found from
            a guess that lies on its side. ``yaw_starts=1`` starts from the guess alone.

    Returns:
        The registration.

    Raises:
        ValueError: Too few finite points, an empty mesh, or non-positive parameters.
    """
    if not max_correspondence > 0:
        raise ValueError(f"register: max_correspondence must be positive, got {max_correspondence}")
    if yaw_starts < 1:
        raise ValueError(f"register: yaw_starts must be at least 1, got {yaw_starts}")
    observed = point_samples(
        _without_outliers(points), None, n_points, seed, what="register: observed points"
    )
    if len(observed.points) < _MIN_POINTS:
        raise ValueError(
            f"register: needs at least {_MIN_POINTS} observed points, got {len(observed.points)}"
        )
    model = sample_surface(mesh, n_model, seed, what="register: mesh")
    scale = 1.0
    if with_scale:
        scale = initial_scale if initial_scale is not None else _diameter_ratio(observed, model)
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"register: initial_scale must be positive, got {scale}")
    surface = _Surface(mesh)
    if initial is not None:
        initial = np.asarray(initial, dtype=np.float64)
        if initial.shape != (4, 4) or not np.all(np.isfinite(initial)):
            raise ValueError(f"register: initial must be a finite (4, 4) pose, got {initial.shape}")
    transform = _best_rigid(
        observed, model, surface, scale, yaw_starts, max_correspondence, seed, initial
    )
    if with_scale:
        diagonal = scale * float(np.linalg.norm(mesh.extents))
        distances = [_STAGES[1] * diagonal, max_correspondence]
        transform, scale = _refine_scale(observed, model, surface, transform, scale, distances)
    fitness, rmse = surface.fit(observed.points, transform, scale, max_correspondence)
    return Registration(
        transform=transform,
        scale=float(scale),
        fitness=fitness,
        inlier_rmse=rmse,
        max_correspondence=float(max_correspondence),
    )


def _best_rigid(
    observed: SurfaceSamples,
    model: SurfaceSamples,
    surface: _Surface,
    scale: float,
    yaw_starts: int,
    max_correspondence: float,
    seed: int,
    initial: np.ndarray | None = None,
) -> np.ndarray:
    """Point-to-plane ICP of the observed points onto the (scaled) model from each yaw start.

    The starts are tried on a subset of the points; the best is polished with all of them.
    Without ``initial`` each start is the upright model turned about z, its centroid on the
    points'; with it, the guess turned about the vertical through its own position.

    Returns:
        The rigid world_from_model transform of the best start.
    """
    subset = observed.points
    if len(subset) > _RIGID_POINTS:
        pick = np.random.default_rng(seed).choice(len(subset), _RIGID_POINTS, replace=False)
        subset = subset[pick]
    scaled = model.points * scale
    diagonal = float(np.linalg.norm(np.ptp(scaled, axis=0)))
    distances = [f * diagonal for f in _STAGES] + [max_correspondence]
    source, target = to_open3d(subset), to_open3d(scaled, model.normals)
    criteria = _reg.ICPConvergenceCriteria(
        relative_fitness=1e-5, relative_rmse=1e-5, max_iteration=_ITERATIONS
    )
    best: tuple[tuple[float, float], np.ndarray] | None = None
    for yaw in np.arange(yaw_starts) * (2 * np.pi / yaw_starts):
        if initial is None:
            start = _yaw(yaw)
            start[:3, 3] = subset.mean(axis=0) - start[:3, :3] @ scaled.mean(axis=0)
        else:
            start = initial.copy()
            start[:3, :3] = _yaw(yaw)[:3, :3] @ initial[:3, :3]
        matrix = invert_rigid(start)  # model_from_world: ICP moves the observation
        for distance in distances:
            matrix = _reg.registration_icp(
                source,
                target,
                distance,
                matrix,
                _reg.TransformationEstimationPointToPlane(),
                criteria,
            ).transformation
        world_from_model = invert_rigid(np.asarray(matrix))
        fitness, rmse = surface.fit(subset, world_from_model, scale, max_correspondence)
        key = (round(fitness, 2), -rmse)  # near-equal fitness: the tighter fit wins
        if best is None or key > best[0]:
            best = (key, world_from_model)
    assert best is not None
    polished = _reg.registration_icp(
        to_open3d(observed.points),
        target,
        max_correspondence,
        invert_rigid(best[1]),
        _reg.TransformationEstimationPointToPlane(),
        criteria,
    ).transformation
    return invert_rigid(np.asarray(polished))


def _refine_scale(
    observed: SurfaceSamples,
    model: SurfaceSamples,
    surface: _Surface,
    world_from_model: np.ndarray,
    scale: float,
    distances: list[float],
) -> tuple[np.ndarray, float]:
    """Two-sided ICP with a uniform scale (see the module doc).

    Returns:
        The refined rigid world_from_model transform and scale.
    """
    rotation, translation = world_from_model[:3, :3].copy(), world_from_model[:3, 3].copy()
    observed_tree = cKDTree(observed.points)
    estimation = _reg.TransformationEstimationPointToPoint(with_scaling=True)
    for distance in distances:
        for _ in range(_SCALE_ITERATIONS):
            # Observed -> exact closest points of the mesh (all pairs within the distance).
            local = (observed.points - translation) @ rotation / scale
            closest, closest_normals = surface.closest(local)
            d_obs = scale * np.linalg.norm(local - closest, axis=1)
            keep_obs = d_obs < distance
            cosine = np.sum(observed.normals * (closest_normals @ rotation.T), axis=1)
            oriented = observed.normals * np.where(cosine < 0, -1.0, 1.0)[:, None]
            # Model samples -> nearest observed point, where the normals agree.
            placed = scale * model.points @ rotation.T + translation
            d_mod, i_mod = observed_tree.query(placed)
            agree = np.sum(oriented[i_mod] * (model.normals @ rotation.T), axis=1) > _NORMAL_COS
            keep_mod = (d_mod < distance) & agree
            if keep_obs.sum() + keep_mod.sum() < _MIN_POINTS:
                break
            source = np.concatenate([closest[keep_obs], model.points[keep_mod]])
            target = np.concatenate([observed.points[keep_obs], observed.points[i_mod[keep_mod]]])
            pairs = np.repeat(np.arange(len(source), dtype=np.int32)[:, None], 2, axis=1)
            sim = np.asarray(  # world ~ s R model + t
                estimation.compute_transformation(
                    to_open3d(source), to_open3d(target), o3d.utility.Vector2iVector(pairs)
                )
            )
            new_scale = float(np.cbrt(np.linalg.det(sim[:3, :3])))
            step = abs(new_scale / scale - 1) + float(np.linalg.norm(sim[:3, 3] - translation))
            rotation, translation, scale = sim[:3, :3] / new_scale, sim[:3, 3], new_scale
            if step < _SCALE_TOLERANCE:
                break
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rotation, translation
    return out, scale


class _Surface:
    """Exact closest points on a mesh (open3d ray-casting scene), in the mesh's own frame."""

    def __init__(self, mesh: trimesh.Trimesh):
        tensor = o3d.t.geometry.TriangleMesh()
        tensor.vertex.positions = o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32))
        tensor.triangle.indices = o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.int32))
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(tensor)
        self._normals = np.asarray(mesh.face_normals, dtype=np.float64)

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The closest surface points to ``(N, 3)`` mesh-frame points, and their face normals."""
        hit = self._scene.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))
        faces = hit["primitive_ids"].numpy().astype(np.int64)
        return hit["points"].numpy().astype(np.float64), self._normals[faces]

    def fit(
        self, observed: np.ndarray, world_from_model: np.ndarray, scale: float, distance: float
    ) -> tuple[float, float]:
        """Fitness and inlier RMSE of world points against the scaled, placed mesh."""
        local = (observed - world_from_model[:3, 3]) @ world_from_model[:3, :3] / scale
        closest, _ = self.closest(local)
        d = scale * np.linalg.norm(local - closest, axis=1)
        inliers = d < distance
        if not inliers.any():
            return 0.0, float("inf")
        return float(inliers.mean()), float(np.sqrt(np.mean(d[inliers] ** 2)))


def _without_outliers(points: np.ndarray) -> np.ndarray:
    """Drop isolated points (a depth camera's flying pixels between an object and the table).

    A handful of them is enough to spoil the diameter behind the initial scale (8 among 6,000
    points of a noisy view made it 1.8 times too large). A point is isolated when its k-th
    nearest neighbour is much farther than is typical of the cloud; the margin is wide, since
    dropping real points at the silhouette would shrink the estimated scale.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"register: points must have shape (P, 3), got {points.shape}")
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) <= 4 * _OUTLIER_NEIGHBOURS:
        return points
    spacing = cKDTree(points).query(points, k=_OUTLIER_NEIGHBOURS + 1)[0][:, -1]
    return points[spacing <= _OUTLIER_FACTOR * np.median(spacing)]


def _diameter(points: np.ndarray) -> float:
    try:
        hull = points[ConvexHull(points, qhull_options="QJ").vertices]
    except Exception:  # flat or degenerate: the bounding box is good enough for a start
        return float(np.linalg.norm(np.ptp(points, axis=0)))
    return float(pdist(hull).max())


def _diameter_ratio(observed: SurfaceSamples, model: SurfaceSamples) -> float:
    return _diameter(observed.points) / _diameter(model.points)


def _yaw(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    return out
