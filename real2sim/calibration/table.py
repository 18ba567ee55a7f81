"""Table calibration: the board lies at a measured place, ``world_from_marker``.

Each image's corners give ``camera_from_marker`` by PnP, so ``world_from_camera =
world_from_marker @ inv(camera_from_marker)``. Several images (of the board left in place, or
moved to another measured place between them) are solved jointly: every corner is put in the
world and one PnP fits them all. With three or more images, an image that disagrees with the
others (the camera or the board was bumped) is dropped and named.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from real2sim.calibration.detection import CalibrationError, Camera, Detection
from real2sim.calibration.poses import (
    pose_error,
    reprojection_errors,
    root_mean_square,
    solve_pnp,
)
from real2sim.calibration.results import MAX_RESIDUAL_PX, Calibration, ImageResult
from real2sim.frames import transform
from simify_scene.geometry import invert_rigid


def calibrate_table(
    detections: Sequence[Detection],
    world_from_marker: np.ndarray | Sequence[np.ndarray],
    camera: Camera,
    reject_over_px: float = MAX_RESIDUAL_PX,
) -> Calibration:
    """The camera from images of a board at a known place (one pose, or one per image).

    Args:
        detections: The board's corners in each image (the camera did not move between them).
        world_from_marker: ``(4, 4)`` the board in the world, or one per image.
        camera: The camera.
        reject_over_px: With three or more images, one whose corners reproject worse than this
            and than 3 times the median image under the other images' consensus pose is dropped.

    Returns:
        The :class:`Calibration` (``rms_px`` over the images kept; see :func:`check_residual`).
    """
    poses = _per_image(world_from_marker, len(detections), "world_from_marker")
    own = [
        w @ invert_rigid(solve_pnp(d.object_points, d.image_points, camera))
        for d, w in zip(detections, poses)
    ]
    world_points = [transform(w, d.object_points) for d, w in zip(detections, poses)]
    notes = _table_outliers(detections, world_points, own, camera, reject_over_px)
    used = [i for i in range(len(detections)) if i not in notes]
    start = min(used, key=lambda i: _median_distance(own, i, used))
    camera_from_world = solve_pnp(
        np.concatenate([world_points[i] for i in used]),
        np.concatenate([detections[i].image_points for i in used]),
        camera,
        initial=invert_rigid(own[start]),
    )
    solution = invert_rigid(camera_from_world)
    images, errors = [], []
    for i, d in enumerate(detections):
        err = reprojection_errors(world_points[i], d.image_points, camera, camera_from_world)
        errors += [err] if i in used else []
        mm, deg = pose_error(own[i], solution)
        images.append(
            ImageResult(
                d.image, d.corners, root_mean_square(err), mm, deg, i in used, notes.get(i, "")
            )
        )
    rms = root_mean_square(np.concatenate(errors))
    details = {"world_from_marker": poses}
    return Calibration("table", solution, rms, images, details)


def _per_image(poses, count: int, what: str) -> list[np.ndarray]:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape == (4, 4):
        return [poses] * count
    if poses.shape != (count, 4, 4):
        raise CalibrationError(f"{what}: expected one 4 x 4 pose or {count}, got {poses.shape}")
    return list(poses)


def _median_distance(own: Sequence[np.ndarray], i: int, among: Sequence[int]) -> float:
    return float(np.median([np.linalg.norm(own[i][:3, 3] - own[j][:3, 3]) for j in among]))


def _table_outliers(detections, world_points, own, camera, reject_over_px) -> dict[int, str]:
    """Images that disagree with the consensus: index -> why (none with fewer than 3 images)."""
    n = len(detections)
    if n < 3:
        return {}
    every = list(range(n))
    medoid = min(every, key=lambda i: _median_distance(own, i, every))
    reference = invert_rigid(own[medoid])
    rms = np.array(
        [
            root_mean_square(
                reprojection_errors(world_points[i], detections[i].image_points, camera, reference)
            )
            for i in every
        ]
    )
    limit = max(3.0 * float(np.median(rms)), reject_over_px)
    return {
        i: f"dropped: its corners reproject {rms[i]:.3g} px from the other images' camera pose"
        f" (limit {limit:.3g} px): did the camera or the board move?"
        for i in every
        if rms[i] > limit
    }
