"""Hand-eye calibration (eye-to-hand): the arm's hand holds the board, the camera stays fixed.

The hand holds the board at N poses ``base_from_hand`` read from the robot; the mount
``hand_from_marker`` is unknown and solved for too. For every pose ``base_from_hand @
hand_from_marker = base_from_camera @ camera_from_marker``. OpenCV's robot-world/hand-eye
solver (``cv2.calibrateRobotWorldHandEye``) is written for a camera on the gripper looking at a
fixed target, ``cam_T_world = cam_T_gripper @ gripper_T_base @ base_T_world``; here the board
plays its camera, our camera its world and the hand its gripper. It is therefore given the
inverted PnP poses ``marker_from_camera`` as its ``world2cam`` and the inverted arm poses
``hand_from_base`` as its ``base2gripper``, and returns ``camera_from_base`` as its
``base2world`` and ``marker_from_hand`` as its ``gripper2cam``. That start is then refined by
least squares on the reprojection error of every corner of every image at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from real2sim.calibration.detection import CalibrationError, Camera, Detection
from real2sim.calibration.poses import (
    pose_error,
    project,
    reprojection_errors,
    root_mean_square,
    solve_pnp,
)
from real2sim.calibration.results import Calibration, ImageResult
from simify_scene.geometry import invert_rigid

#: Fewest arm poses hand-eye calibration accepts.
MIN_ARM_POSES = 3
#: Fewest turn (degrees) between two arm poses that counts as a rotation of the hand.
MIN_TURN_DEG = 5.0
#: Rotation axes of the hand closer than this (degrees) count as one axis.
MIN_AXIS_SPREAD_DEG = 10.0


def calibrate_hand_eye(
    detections: Sequence[Detection],
    base_from_hand: Sequence[np.ndarray],
    camera: Camera,
    world_from_base: np.ndarray | None = None,
) -> Calibration:
    """The fixed camera from images of a board the arm's hand holds (eye-to-hand).

    Args:
        detections: The board's corners in each image.
        base_from_hand: ``(4, 4)`` the hand (flange or TCP: the same one every time) in the
            robot base frame when each image was taken, metres.
        camera: The camera.
        world_from_base: The robot base in the world (default: the base frame is the world).

    Returns:
        The :class:`Calibration`; ``details`` holds ``base_from_camera`` and the solved
        ``hand_from_marker`` (compare it with the mount).

    Raises:
        CalibrationError: Fewer than :data:`MIN_ARM_POSES` poses, a count that does not match
            the images, or poses that do not turn the hand about two different axes.
    """
    hands = [np.asarray(b, dtype=np.float64) for b in base_from_hand]
    _check_poses(hands, len(detections))
    seen = [solve_pnp(d.object_points, d.image_points, camera) for d in detections]
    camera_from_base, hand_from_marker = _hand_eye_start(seen, hands)
    base_from_camera, hand_from_marker = _refine_hand_eye(
        detections, hands, camera, invert_rigid(camera_from_base), hand_from_marker
    )
    camera_from_base = invert_rigid(base_from_camera)
    images, errors = [], []
    for d, hand, own in zip(detections, hands, seen):
        err = reprojection_errors(
            d.object_points, d.image_points, camera, camera_from_base @ hand @ hand_from_marker
        )
        errors.append(err)
        mm, deg = pose_error(hand @ hand_from_marker @ invert_rigid(own), base_from_camera)
        images.append(ImageResult(d.image, d.corners, root_mean_square(err), mm, deg))
    world = np.eye(4) if world_from_base is None else np.asarray(world_from_base, dtype=float)
    details = {
        "base_from_camera": base_from_camera,
        "hand_from_marker": hand_from_marker,
        "world_from_base": world,
        "base_from_hand": hands,
        "leave_one_out": _leave_one_out(
            detections, hands, camera, base_from_camera, hand_from_marker
        ),
    }
    rms = root_mean_square(np.concatenate(errors))
    return Calibration("hand-eye", world @ base_from_camera, rms, images, details)


def _check_poses(hands: Sequence[np.ndarray], images: int) -> None:
    """Refuse arm poses that are not one per image, too few, or turn about one axis."""
    if len(hands) != images:
        raise CalibrationError(f"{len(hands)} arm poses for {images} images: give one each")
    if len(hands) < MIN_ARM_POSES:
        raise CalibrationError(
            f"hand-eye calibration needs at least {MIN_ARM_POSES} arm poses, each with its"
            f" image; got {len(hands)}"
        )
    _check_turns(hands)


def _check_turns(hands: Sequence[np.ndarray]) -> None:
    """Refuse poses whose hand turns about fewer than two distinct axes (a degenerate problem)."""
    axes = []
    for i in range(len(hands)):
        for j in range(i + 1, len(hands)):
            turn = Rotation.from_matrix(hands[i][:3, :3].T @ hands[j][:3, :3]).as_rotvec()
            if np.degrees(np.linalg.norm(turn)) >= MIN_TURN_DEG:
                axes.append(turn / np.linalg.norm(turn))
    if axes:
        cosines = np.abs(np.array(axes) @ np.array(axes).T)
        spread = math.degrees(math.acos(float(np.clip(cosines.min(), 0.0, 1.0))))
    if not axes or spread < MIN_AXIS_SPREAD_DEG:
        raise CalibrationError(
            f"the {len(hands)} arm poses turn the hand about (nearly) one axis, or not at all:"
            f" tilt the board about at least two different axes, by {MIN_TURN_DEG:g} degrees or"
            " more (20-30 degrees is better), between the poses"
        )


def _hand_eye_start(
    camera_from_marker: Sequence[np.ndarray], base_from_hand: Sequence[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """``camera_from_base`` and ``hand_from_marker`` by OpenCV's closed form (module doc)."""
    marker_from_camera = [invert_rigid(c) for c in camera_from_marker]
    hand_from_base = [invert_rigid(b) for b in base_from_hand]
    r_b2w, t_b2w, r_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
        [m[:3, :3] for m in marker_from_camera],
        [m[:3, 3] for m in marker_from_camera],
        [h[:3, :3] for h in hand_from_base],
        [h[:3, 3] for h in hand_from_base],
    )
    camera_from_base, marker_from_hand = np.eye(4), np.eye(4)
    camera_from_base[:3, :3], camera_from_base[:3, 3] = r_b2w, t_b2w.reshape(3)
    marker_from_hand[:3, :3], marker_from_hand[:3, 3] = r_g2c, t_g2c.reshape(3)
    return camera_from_base, invert_rigid(marker_from_hand)


def _refine_hand_eye(detections, hands, camera, base_from_camera, hand_from_marker):
    """Both unknowns by least squares on every corner's reprojection error at once.

    Returns:
        ``base_from_camera`` and ``hand_from_marker``.
    """
    r_cam, r_mount = base_from_camera[:3, :3], hand_from_marker[:3, :3]

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # rotations as small turns of the start's: no wrap-around near 180 degrees
        cam, mount = np.eye(4), np.eye(4)
        cam[:3, :3] = r_cam @ Rotation.from_rotvec(x[:3]).as_matrix()
        mount[:3, :3] = r_mount @ Rotation.from_rotvec(x[6:9]).as_matrix()
        cam[:3, 3], mount[:3, 3] = x[3:6], x[9:12]
        return cam, mount

    def residuals(x: np.ndarray) -> np.ndarray:
        cam, mount = unpack(x)
        camera_from_base = invert_rigid(cam)
        out = []
        for d, hand in zip(detections, hands):
            proj = project(d.object_points, camera, camera_from_base @ hand @ mount)
            out.append((proj - d.image_points).ravel())
        return np.concatenate(out)

    x0 = np.concatenate(
        [np.zeros(3), base_from_camera[:3, 3], np.zeros(3), hand_from_marker[:3, 3]]
    )
    fit = least_squares(residuals, x0, method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12)
    return unpack(fit.x)


def _leave_one_out(detections, hands, camera, base_from_camera, hand_from_marker):
    """How much the camera pose moves when each arm pose in turn is left out.

    Errors of the arm poses (not modelled) and poorly spread poses show here, where the
    per-corner residual hardly sees them: with 0.2 mm / 0.02 degree arm noise the pixel noise
    alone predicts about a tenth of the camera pose error the tests measure. ``sigma_*`` is the
    jackknife estimate of the pose's standard error, rough and mostly pessimistic (in those
    renders from 12 times above to 2.4 times below the error measured).

    Returns:
        ``{"sigma_mm", "sigma_deg", "max_mm", "max_deg"}``, or None with fewer than 4 poses.
    """
    n = len(hands)
    if n <= MIN_ARM_POSES:
        return None
    moves = []
    for k in range(n):
        keep = [i for i in range(n) if i != k]
        cam, _ = _refine_hand_eye(
            [detections[i] for i in keep],
            [hands[i] for i in keep],
            camera,
            base_from_camera,
            hand_from_marker,
        )
        moves.append(pose_error(cam, base_from_camera))
    moves = np.array(moves)
    sigma = np.sqrt((n - 1) / n * (moves**2).sum(axis=0))
    return {
        "sigma_mm": float(sigma[0]),
        "sigma_deg": float(sigma[1]),
        "max_mm": float(moves[:, 0].max()),
        "max_deg": float(moves[:, 1].max()),
    }
