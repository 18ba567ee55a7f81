"""Reconstruction metrics against a ground-truth mesh, in the layout of the paper's table II.

Both surfaces are compared as area-weighted point samples with normals (a mesh is sampled; a
point cloud, such as one partial view, is used as it is). With ``d(x, Y)`` the distance from ``x``
to the nearest sample of ``Y`` (a k-d tree, so sample-to-sample, not sample-to-surface):

* **completeness** — mean ``d(g, pred)`` over ground-truth samples ``g`` (metres, lower is better):
  large where the prediction misses part of the object;
* **accuracy** — mean ``d(p, gt)`` over predicted samples ``p`` (metres, lower is better): large
  where the prediction has surface the object does not;
* **precision / recall** — the share of predicted / ground-truth samples within ``threshold`` of
  the other surface; **F1** is their harmonic mean (F1 at 1 cm is the paper's headline number);
* **normal consistency** — the mean of ``|n_g . n_p|`` over nearest-neighbour pairs, averaged over
  both directions. The absolute value makes it blind to the orientation of the normals (a TSDF's
  inside-out faces, a point cloud's unoriented normals) and sensitive to their direction only.

The two sample sets are drawn with different seeds, so identical meshes score a small positive
distance (about half the sample spacing, under a millimetre at the default 20,000 samples on a
household object) rather than an exact zero.

**Alignment** (the paper aligns "using ICP" and says no more; this is how we do it): the predicted
samples are moved onto the ground truth by open3d's point-to-plane ICP (the ground truth's face
normals), coarse to fine (correspondences within 10 % and 3 % of the ground truth's bounding-box
diagonal, then within ``threshold``), from two starts: the identity (a prediction already in the
ground truth's frame, as in a benchmark, where a partial prediction must not be moved to the
centroid of the whole) and centroid alignment (a prediction in an arbitrary frame). Of the
unaligned prediction and the two ICP results, the one with the best accuracy (ICP's own
objective, prediction to ground truth) is scored. Choosing by the chamfer distance instead would
slide a partial prediction towards the middle of the object, trading accuracy for completeness
(measured: the upper half of a box went from F1 0.71 in place to 0.64). ICP is rigid: a
prediction of the wrong size keeps its error.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass

import numpy as np
import open3d as o3d
import trimesh
from scipy.spatial import cKDTree

#: The paper's F1 threshold (metres).
DEFAULT_THRESHOLD = 0.01

_ICP_STAGES = (0.10, 0.03)  # coarse correspondence distances, fractions of the GT bbox diagonal
_ICP_ITERATIONS = 30


@dataclass(frozen=True)
class ReconstructionMetrics:
    """The paper's reconstruction metrics of one prediction against its ground truth.

    Attributes:
        completeness: Mean distance from ground-truth samples to the prediction (m).
        accuracy: Mean distance from predicted samples to the ground truth (m).
        precision: Share of predicted samples within ``threshold`` of the ground truth.
        recall: Share of ground-truth samples within ``threshold`` of the prediction.
        f1: Harmonic mean of precision and recall (0 when both are 0).
        normal_consistency: Mean ``|n_gt . n_pred|`` over nearest neighbours, both directions.
        threshold: The distance threshold of precision, recall and F1 (m).
    """

    completeness: float
    accuracy: float
    precision: float
    recall: float
    f1: float
    normal_consistency: float
    threshold: float = DEFAULT_THRESHOLD

    @property
    def chamfer(self) -> float:
        """Symmetric chamfer distance: the mean of completeness and accuracy (m)."""
        return 0.5 * (self.completeness + self.accuracy)

    def to_dict(self) -> dict[str, float]:
        """The metrics as a plain dict of floats (JSON-ready)."""
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass(frozen=True, eq=False)
class SurfaceSamples:
    """Points on a surface with unit normals (orientation may be arbitrary).

    Attributes:
        points: ``(N, 3)`` float64 points.
        normals: ``(N, 3)`` float64 unit normals.
    """

    points: np.ndarray
    normals: np.ndarray

    def transformed(self, matrix: np.ndarray) -> SurfaceSamples:
        """The samples moved by a 4 x 4 rigid transform (normals rotated with them)."""
        return SurfaceSamples(
            points=self.points @ matrix[:3, :3].T + matrix[:3, 3],
            normals=self.normals @ matrix[:3, :3].T,
        )


def sample_surface(
    mesh: trimesh.Trimesh, n_points: int, seed: int = 0, what: str = "mesh"
) -> SurfaceSamples:
    """Area-weighted random samples of a mesh's surface, each with its face's normal.

    Args:
        mesh: The mesh.
        n_points: How many samples.
        seed: Seed of the sampler (the same seed gives the same samples).
        what: What the mesh is, for error messages.

    Returns:
        The samples.

    Raises:
        ValueError: The mesh has no faces or no area, or non-finite vertices.
    """
    if len(mesh.faces) == 0 or not mesh.area > 0:
        raise ValueError(f"{what}: the mesh has no faces with area")
    if not np.all(np.isfinite(mesh.vertices)):
        raise ValueError(f"{what}: the mesh has non-finite vertices")
    points, face_index = trimesh.sample.sample_surface(mesh, int(n_points), seed=seed)
    normals = np.asarray(mesh.face_normals, dtype=np.float64)[face_index]
    return SurfaceSamples(np.asarray(points, dtype=np.float64), normals)


def point_samples(
    points: np.ndarray,
    normals: np.ndarray | None = None,
    n_points: int | None = None,
    seed: int = 0,
    what: str = "point cloud",
) -> SurfaceSamples:
    """A point cloud as surface samples; normals are estimated (PCA of 20 neighbours) if missing.

    Args:
        points: ``(P, 3)`` points.
        normals: ``(P, 3)`` normals, or None to estimate them.
        n_points: Keep a random subset of at most this many points (None: keep all).
        seed: Seed of the subset.
        what: What the points are, for error messages.

    Returns:
        The samples.

    Raises:
        ValueError: Fewer than 3 finite points, or normals of the wrong shape.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{what}: points must have shape (P, 3), got {points.shape}")
    keep = np.all(np.isfinite(points), axis=1)
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != points.shape:
            raise ValueError(f"{what}: normals {normals.shape} do not match points {points.shape}")
        keep &= np.all(np.isfinite(normals), axis=1)
    if keep.sum() < 3:
        raise ValueError(f"{what}: needs at least 3 finite points, got {int(keep.sum())}")
    points = points[keep]
    normals = None if normals is None else normals[keep]
    if n_points is not None and len(points) > n_points:
        pick = np.random.default_rng(seed).choice(len(points), size=n_points, replace=False)
        points = points[pick]
        normals = None if normals is None else normals[pick]
    if normals is None:
        cloud = to_open3d(points)
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=20))
        normals = np.asarray(cloud.normals, dtype=np.float64)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return SurfaceSamples(points, normals / np.where(length > 0, length, 1.0))


def to_open3d(points: np.ndarray, normals: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    """An open3d point cloud of ``(N, 3)`` points (and normals)."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if normals is not None:
        cloud.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    return cloud


def compare(
    pred: SurfaceSamples, gt: SurfaceSamples, threshold: float = DEFAULT_THRESHOLD
) -> ReconstructionMetrics:
    """The metrics of predicted samples against ground-truth samples, as they lie (no alignment).

    Args:
        pred: Samples of the prediction.
        gt: Samples of the ground truth.
        threshold: Distance threshold of precision, recall and F1 (m).

    Returns:
        The metrics.
    """
    if not threshold > 0:
        raise ValueError(f"threshold must be positive, got {threshold}")
    to_pred, i_pred = cKDTree(pred.points).query(gt.points)
    to_gt, i_gt = cKDTree(gt.points).query(pred.points)
    precision = float(np.mean(to_gt < threshold))
    recall = float(np.mean(to_pred < threshold))
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    nc_gt = np.abs(np.sum(gt.normals * pred.normals[i_pred], axis=1)).mean()
    nc_pred = np.abs(np.sum(pred.normals * gt.normals[i_gt], axis=1)).mean()
    return ReconstructionMetrics(
        completeness=float(to_pred.mean()),
        accuracy=float(to_gt.mean()),
        precision=precision,
        recall=recall,
        f1=float(f1),
        normal_consistency=float(0.5 * (nc_gt + nc_pred)),
        threshold=float(threshold),
    )


def align_icp(
    pred: SurfaceSamples, gt: SurfaceSamples, threshold: float = DEFAULT_THRESHOLD
) -> np.ndarray:
    """The rigid transform that best aligns the prediction to the ground truth (see module doc).

    Args:
        pred: Samples of the prediction.
        gt: Samples of the ground truth (their normals drive point-to-plane ICP).
        threshold: The finest correspondence distance (m).

    Returns:
        A ``(4, 4)`` transform to apply to the prediction; the identity if nothing beats it.
    """
    source, target = to_open3d(pred.points), to_open3d(gt.points, gt.normals)
    diagonal = float(np.linalg.norm(np.ptp(gt.points, axis=0)))
    distances = [f * diagonal for f in _ICP_STAGES] + [threshold]
    start = np.eye(4)
    start[:3, 3] = gt.points.mean(axis=0) - pred.points.mean(axis=0)
    candidates = [np.eye(4)]
    for init in (np.eye(4), start):
        matrix = init
        for distance in distances:
            matrix = o3d.pipelines.registration.registration_icp(
                source,
                target,
                distance,
                matrix,
                o3d.pipelines.registration.TransformationEstimationPointToPlane(),
                o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=_ICP_ITERATIONS),
            ).transformation
        candidates.append(np.asarray(matrix))
    tree = cKDTree(gt.points)
    scores = [tree.query(pred.transformed(m).points)[0].mean() for m in candidates]
    return candidates[int(np.argmin(scores))]


def evaluate_reconstruction(
    pred: trimesh.Trimesh | trimesh.PointCloud | np.ndarray,
    gt: trimesh.Trimesh,
    *,
    align: bool = True,
    threshold: float = DEFAULT_THRESHOLD,
    n_points: int = 20000,
    seed: int = 0,
    pred_normals: np.ndarray | None = None,
) -> ReconstructionMetrics:
    """Score a reconstruction against its ground-truth mesh, the paper's way.

    Args:
        pred: The predicted mesh, or a point cloud (``(P, 3)`` or ``trimesh.PointCloud``, such
            as the visible surface alone; at most ``n_points`` of its points are used).
        gt: The ground-truth mesh, in the same units (metres).
        align: Align the prediction to the ground truth by ICP first (see the module doc).
        threshold: Distance threshold of precision, recall and F1 (m).
        n_points: Samples drawn from each mesh.
        seed: Seed of the sampling (the prediction uses ``seed + 1``).
        pred_normals: Normals of a point-cloud prediction; estimated when None.

    Returns:
        The metrics.

    Raises:
        ValueError: An empty or degenerate mesh or cloud, or a non-positive threshold.
    """
    gt_samples = sample_surface(gt, n_points, seed, what="ground truth")
    if isinstance(pred, trimesh.Trimesh):
        pred_samples = sample_surface(pred, n_points, seed + 1, what="prediction")
    else:
        points = pred.vertices if isinstance(pred, trimesh.PointCloud) else pred
        pred_samples = point_samples(points, pred_normals, n_points, seed + 1, what="prediction")
    if align:
        pred_samples = pred_samples.transformed(align_icp(pred_samples, gt_samples, threshold))
    return compare(pred_samples, gt_samples, threshold)


def mean_metrics(metrics: Iterable[ReconstructionMetrics]) -> ReconstructionMetrics:
    """The field-wise mean of several objects' metrics (F1 averaged, as in the paper's table)."""
    items = list(metrics)
    if not items:
        raise ValueError("mean_metrics: no metrics to average")
    thresholds = {m.threshold for m in items}
    if len(thresholds) > 1:
        raise ValueError(f"mean_metrics: metrics with different thresholds {sorted(thresholds)}")
    fields = [k for k in items[0].to_dict() if k != "threshold"]
    means = {k: float(np.mean([getattr(m, k) for m in items])) for k in fields}
    return ReconstructionMetrics(**means, threshold=items[0].threshold)


def format_table(
    results: Mapping[str, Mapping[str, ReconstructionMetrics]], digits: int = 3
) -> str:
    """A markdown table in the layout of the paper's table II.

    One row per method and object, then the method's mean over its objects; columns are
    completeness, accuracy, F1 and normal consistency.

    Args:
        results: ``{method: {object: metrics}}``, in the order the rows should appear.
        digits: Decimal places.

    Returns:
        The table, one line per row.
    """
    thresholds = {m.threshold for per in results.values() for m in per.values()}
    f1 = "F1" if len(thresholds) != 1 else f"F1@{_cm(thresholds.pop())}"
    lines = [
        "| Method | Object | Completeness (m) ↓ | Accuracy (m) ↓ "
        f"| {f1} ↑ | Normal consistency ↑ |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]

    def row(method: str, name: str, m: ReconstructionMetrics) -> str:
        values = (m.completeness, m.accuracy, m.f1, m.normal_consistency)
        return f"| {method} | {name} | " + " | ".join(f"{v:.{digits}f}" for v in values) + " |"

    for method, per_object in results.items():
        for name, m in per_object.items():
            lines.append(row(method, name, m))
        if len(per_object) > 1:
            lines.append(row(method, "*Mean*", mean_metrics(per_object.values())))
    return "\n".join(lines)


def _cm(threshold: float) -> str:
    return f"{threshold * 100:g}cm"
