"""The segmentation interface, its registry, and what every backend shares: the table and the world.

A backend turns RGB-D frames into a :class:`~real2sim.observations.Segmentation`. All of them
need the same first step, done here: find the table plane by RANSAC and put the frames in the
table's world (z up, table top at z = 0). Without camera poses the plane defines that world: z is
the plane normal pointing towards the camera, x is the camera's right vector projected onto the
plane, and the origin is the objects' centroid projected onto the table. With camera poses the
given world is kept, turned by the (small) rotation that levels the table and moved so that the
table top is z = 0; several posed views are fused in it.
"""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np
import open3d as o3d
from scipy.spatial import ConvexHull, Delaunay

from real2sim.frames import Real2SimError, RGBDFrame, transform
from real2sim.observations import ObjectObservation, Segmentation
from simify_scene.registry import Registry


class Segmenter(ABC):
    """A segmentation backend: frames in, the table and numbered objects out."""

    #: The registry name, set by ``SEGMENTERS.register``.
    name: ClassVar[str] = ""

    @abstractmethod
    def segment(self, frames: Sequence[RGBDFrame]) -> Segmentation:
        """Find the table and the objects on it.

        Args:
            frames: One view, or several views that all have a ``camera_pose``.

        Returns:
            The segmentation, with the frames' camera poses in the table's world frame.

        Raises:
            Real2SimError: Unusable frames, no table plane, or no object.
        """


#: Backend name -> class; a backend registers itself with ``@SEGMENTERS.register("name")``.
SEGMENTERS: Registry[type[Segmenter]] = Registry("segmentation backend")


def make_segmenter(name: str, **config) -> Segmenter:
    """Build the backend registered as ``name`` with its options.

    Raises:
        ValueError: Unknown name (the message lists the valid ones), unknown option, or a
            required option missing.
    """
    cls = SEGMENTERS.get(name)
    params = inspect.signature(cls.__init__).parameters
    known = [p for p in params if p != "self"]
    unknown = sorted(set(config) - set(known))
    if unknown and not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        raise ValueError(
            f"segmentation backend {name!r}: unknown option(s) {', '.join(unknown)}; "
            f"options: {', '.join(known)}"
        )
    missing = [
        n
        for n, p in params.items()
        if n != "self"
        and p.default is p.empty
        and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        and n not in config
    ]
    if missing:
        raise ValueError(f"segmentation backend {name!r} needs option(s) {', '.join(missing)}")
    return cls(**config)


@dataclass(frozen=True)
class TableSettings:
    """How the table plane is found.

    Attributes:
        distance: RANSAC inlier distance to the plane, metres.
        min_fraction: Least share of the valid points the plane must hold to be the table.
        min_points: Least number of inlier points.
        max_tilt_deg: With camera poses: most the plane may tilt from the world's xy plane.
        iterations: RANSAC iterations.
        max_points: Points sampled (evenly) for the least-squares refit and the inlier count.
        ransac_points: Points of that sample that RANSAC itself uses.
    """

    distance: float = 0.01
    min_fraction: float = 0.15
    min_points: int = 300
    max_tilt_deg: float = 10.0
    iterations: int = 1000
    max_points: int = 60000
    ransac_points: int = 8000


@dataclass
class TableFit:
    """The frames placed in the table's world frame.

    Attributes:
        frames: Copies of the input frames whose ``camera_pose`` is in the table's world.
        points: Per frame, ``(H, W, 3)`` world points (NaN where the depth is invalid).
        table: Per frame, ``(H, W)`` True on pixels within the inlier distance of the table.
        noise: Robust standard deviation of the table pixels' heights, metres.
        tilt_deg: With camera poses, the plane's tilt from the given world's xy plane; else None.
    """

    frames: list[RGBDFrame]
    points: list[np.ndarray]
    table: list[np.ndarray]
    noise: float
    tilt_deg: float | None
    _hull: Delaunay | None = field(default=None, repr=False)

    @property
    def posed(self) -> bool:
        """True when the input frames had camera poses (their world is kept)."""
        return self.tilt_deg is not None

    def heights(self, i: int) -> np.ndarray:
        """``(H, W)`` height above the table of frame ``i``'s pixels, NaN where invalid."""
        return self.points[i][..., 2]

    def table_extent(self) -> np.ndarray:
        """``(2, 2)`` min and max (x, y) of the table pixels (1st and 99th percentiles)."""
        xy = np.concatenate([p[t][:, :2] for p, t in zip(self.points, self.table)])
        return np.percentile(xy, [1.0, 99.0], axis=0)

    def over_table(self, xy: np.ndarray) -> np.ndarray:
        """True for the ``(P, 2)`` points that lie over the table's convex hull."""
        if self._hull is None:
            table = np.concatenate([p[t][:, :2] for p, t in zip(self.points, self.table)])
            table = table[:: max(1, len(table) // 20000)]
            self._hull = Delaunay(table[ConvexHull(table).vertices])
        return self._hull.find_simplex(xy) >= 0

    def shift_xy(self, offset: np.ndarray) -> None:
        """Move the world origin to ``(x, y, 0) = offset`` (in place)."""
        move = np.eye(4)
        move[:2, 3] = -np.asarray(offset, dtype=np.float64)[:2]
        self._hull = None
        for i, frame in enumerate(self.frames):
            self.frames[i] = replace(frame, camera_pose=move @ frame.camera_pose)
            self.points[i] = self.points[i] + move[:3, 3]


def check_frames(frames: Sequence[RGBDFrame]) -> list[RGBDFrame]:
    """Check frames before segmentation.

    Raises:
        Real2SimError: No frame, mismatched image sizes, poses on some frames only, several
            frames without poses, or a frame with no valid depth.
    """
    frames = list(frames)
    if not frames:
        raise Real2SimError("frames", "-", "no frame to segment")
    posed = [f.camera_pose is not None for f in frames]
    for frame in frames:
        k = frame.intrinsics
        if frame.depth.shape != (k.height, k.width):
            raise Real2SimError(
                frame.name,
                "depth",
                f"depth is {frame.depth.shape[1]}x{frame.depth.shape[0]} "
                f"but the intrinsics say {k.width}x{k.height}",
            )
        if frame.rgb.shape != (k.height, k.width, 3):
            raise Real2SimError(
                frame.name,
                "rgb",
                f"colour image has shape {frame.rgb.shape}, depth has {frame.depth.shape}",
            )
        if not frame.valid.any():
            raise Real2SimError(frame.name, "depth", "no valid depth pixel")
        if frame.camera_pose is not None and np.asarray(frame.camera_pose).shape != (4, 4):
            raise Real2SimError(frame.name, "camera_pose", "camera_pose must be a 4 x 4 matrix")
    if any(posed) and not all(posed):
        missing = next(f.name for f, p in zip(frames, posed) if not p)
        raise Real2SimError(missing, "camera_pose", "no camera pose, but other frames have one")
    if len(frames) > 1 and not all(posed):
        raise Real2SimError(frames[0].name, "camera_pose", "several views need camera poses")
    return frames


def _fit_plane(points: np.ndarray, settings: TableSettings) -> tuple[np.ndarray, np.ndarray]:
    """RANSAC (open3d) then a least-squares refit on the inliers: ``(n, d)``, n.x + d = 0."""
    step = max(1, len(points) // settings.ransac_points)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[::step]))
    o3d.utility.random.seed(0)
    model, _ = cloud.segment_plane(settings.distance, 3, settings.iterations)
    normal, offset = np.asarray(model[:3], dtype=np.float64), float(model[3])
    scale = np.linalg.norm(normal)
    normal, offset = normal / scale, offset / scale
    for threshold in (settings.distance, settings.distance / 2):
        near = np.abs(points @ normal + offset) < threshold
        if near.sum() < 3:
            break
        centre = points[near].mean(axis=0)
        _, _, vt = np.linalg.svd(points[near] - centre, full_matrices=False)
        refit = vt[2] if vt[2] @ normal > 0 else -vt[2]
        normal, offset = refit, -float(refit @ centre)
    inliers = np.abs(points @ normal + offset) < settings.distance
    return np.append(normal, offset), inliers


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        return np.eye(3)  # a == b (an upside-down table is oriented away before this)
    k = axis / s
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * cross + (1 - c) * cross @ cross


def fit_table(
    frames: Sequence[RGBDFrame],
    settings: TableSettings | None = None,
    exclude: Sequence[np.ndarray] | None = None,
) -> TableFit:
    """Find the table plane and put the frames in the table's world frame.

    Args:
        frames: The views (checked with :func:`check_frames`).
        settings: RANSAC settings.
        exclude: Per frame, ``(H, W)`` pixels to leave out of the plane fit (known objects).

    Returns:
        The frames in the table world. Without poses the origin lies under the camera's
        closest table point until a backend calls :meth:`TableFit.shift_xy`.

    Raises:
        Real2SimError: Bad frames, no dominant plane, or (with poses) a tilted table.
    """
    settings = settings or TableSettings()
    frames = check_frames(frames)
    posed = frames[0].camera_pose is not None
    poses = [np.asarray(f.camera_pose, dtype=np.float64) if posed else np.eye(4) for f in frames]
    base = []
    for frame, pose in zip(frames, poses):
        pts = np.full(frame.depth.shape + (3,), np.nan)
        pts[frame.valid] = transform(pose, frame.points_camera())
        base.append(pts)
    keep = [f.valid for f in frames]
    if exclude is not None:
        keep = [k & ~np.asarray(m, dtype=bool) for k, m in zip(keep, exclude)]
    sample = np.concatenate([p[k] for p, k in zip(base, keep)])
    if len(sample) > settings.max_points:
        sample = sample[np.linspace(0, len(sample) - 1, settings.max_points).astype(int)]
    if len(sample) < max(settings.min_points, 3):
        raise Real2SimError(frames[0].name, "depth", f"only {len(sample)} valid points")
    plane, inliers = _fit_plane(sample, settings)
    share = inliers.mean()
    if inliers.sum() < settings.min_points or share < settings.min_fraction:
        raise Real2SimError(
            frames[0].name,
            "depth",
            f"no table plane found: the largest plane holds {100 * share:.0f}% of the valid "
            f"points ({inliers.sum()}), fewer than min_fraction={settings.min_fraction:.0%}",
        )
    normal, offset = plane[:3], plane[3]
    centres = np.array([p[:3, 3] for p in poses])
    if (centres @ normal + offset).mean() < 0:  # z up = towards the cameras
        normal, offset = -normal, -offset
    foot = -offset * normal  # the plane's point closest to the base origin
    world = np.eye(4)
    tilt = None
    if posed:
        tilt = float(np.degrees(np.arccos(np.clip(normal[2], -1.0, 1.0))))
        if tilt > settings.max_tilt_deg:
            raise Real2SimError(
                frames[0].name,
                "camera_pose",
                f"the table plane is tilted {tilt:.1f} degrees from the xy plane of the camera "
                f"poses' world (max_tilt_deg={settings.max_tilt_deg:g}): give poses in a z-up "
                "world, or none",
            )
        rot = _rotation_between(normal, np.array([0.0, 0.0, 1.0]))
        world[:3, :3] = rot
        world[:3, 3] = np.array([foot[0], foot[1], 0.0]) - rot @ foot
    else:
        right = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
        if np.linalg.norm(right) < 1e-6:  # looking along the table: use the view direction
            right = np.array([0.0, 0.0, 1.0]) - normal[2] * normal
        x = right / np.linalg.norm(right)
        rot = np.stack([x, np.cross(normal, x), normal])
        world[:3, :3] = rot
        world[:3, 3] = -rot @ foot
    points = [p @ world[:3, :3].T + world[:3, 3] for p in base]
    table = [np.abs(np.nan_to_num(p[..., 2], nan=np.inf)) < settings.distance for p in points]
    heights = np.concatenate([p[..., 2][t] for p, t in zip(points, table)])
    noise = 1.4826 * float(np.median(np.abs(heights - np.median(heights))))
    out = [replace(f, camera_pose=world @ pose) for f, pose in zip(frames, poses)]
    return TableFit(frames=out, points=points, table=table, noise=noise, tilt_deg=tilt)


def observations(
    fit: TableFit,
    labels: Sequence[np.ndarray],
    names: dict[int, str] | None = None,
    min_height: float = 0.002,
    min_points: int = 30,
) -> tuple[list[ObjectObservation], list[str]]:
    """Objects from per-frame label images, numbered 1..K by their centroid's (x, y).

    Args:
        fit: The frames in the table world.
        labels: Per frame, ``(H, W)`` int labels, 0 = no object; a label is one object in all.
        names: Optional name per label.
        min_height: Pixels lower than this above the table give no point (the table itself).
        min_points: Objects with fewer points are skipped.

    Returns:
        The objects and a line for each label skipped.
    """
    names = names or {}
    found = sorted(set().union(*(np.unique(lab[lab > 0]).tolist() for lab in labels)))
    objects, skipped = [], []
    for label in found:
        masks = [lab == label for lab in labels]
        keep = [
            m & f.valid & (np.nan_to_num(fit.heights(i), nan=-1.0) > min_height)
            for i, (m, f) in enumerate(zip(masks, fit.frames))
        ]
        pts = np.concatenate([p[k] for p, k in zip(fit.points, keep)])
        if len(pts) < min_points:
            skipped.append(
                f"{names.get(label, f'label {label}')}: too small: {len(pts)} points above the "
                f"table (< min_points={min_points})"
            )
            continue
        colors = np.concatenate(
            [f.rgb[k].astype(np.float64) / 255.0 for f, k in zip(fit.frames, keep)]
        )
        objects.append(ObjectObservation(0, pts, colors, masks, names.get(label)))
    return number_objects(objects), skipped


def number_objects(objects: list[ObjectObservation]) -> list[ObjectObservation]:
    """Sort objects by their centroid's x, then y, and number them 1..K (in place)."""
    objects.sort(key=lambda o: tuple(np.round(o.points[:, :2].mean(axis=0), 6)))
    for number, obj in enumerate(objects, start=1):
        obj.number = number
    return objects


def centre_on_objects(fit: TableFit, objects: Sequence[ObjectObservation]) -> np.ndarray:
    """Without camera poses, move the origin under the objects' centroid (in place).

    The centroid is the mean of the objects' own centroids; the frames' poses, the fit's
    points and the objects' points all move.

    Returns:
        The ``(2,)`` old (x, y) of the new origin (zeros when nothing moved).
    """
    if fit.posed or not objects:
        return np.zeros(2)
    offset = np.mean([o.points[:, :2].mean(axis=0) for o in objects], axis=0)
    fit.shift_xy(offset)
    for obj in objects:
        obj.points = obj.points - np.append(offset, 0.0)
    return offset


def segmentation(
    fit: TableFit, objects: list[ObjectObservation], skipped: list[str], backend: str
) -> Segmentation:
    """Assemble the hand-over, or raise when no object is left."""
    if not objects:
        why = "; ".join(skipped[:5]) + ("; ..." if len(skipped) > 5 else "")
        why = why or "nothing stands above the table plane"
        raise Real2SimError(fit.frames[0].name, "depth", f"no object found above the table: {why}")
    return Segmentation(
        frames=fit.frames,
        table_extent=fit.table_extent(),
        objects=objects,
        skipped=list(skipped),
        backend=backend,
    )
