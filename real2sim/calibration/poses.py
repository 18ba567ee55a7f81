"""Poses: 4 x 4 helpers, PnP, reprojection errors, and files of board or arm poses."""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from real2sim.calibration.detection import CalibrationError, Camera
from real2sim.frames import Real2SimError
from real2sim.inputs import read_json
from simify_scene.files import find_non_finite

#: Arm translations beyond this many metres are taken for millimetres.
MAX_ARM_REACH_M = 5.0
_LM = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def planar_pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """``(4, 4)`` pose at ``(x, y, z)`` turned by ``yaw`` radians about z (upright)."""
    out = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    out[:2, :2] = [[c, -s], [s, c]]
    out[:3, 3] = [x, y, z]
    return out


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Distance (mm) between two poses' origins and the angle (degrees) between their rotations."""
    mm = 1000.0 * float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return mm, math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0))))


def _matrix(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))[0]
    out[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return out


def _vectors(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return cv2.Rodrigues(pose[:3, :3])[0].reshape(3, 1), pose[:3, 3].reshape(3, 1).copy()


def solve_pnp(
    object_points: np.ndarray,
    image_points: np.ndarray,
    camera: Camera,
    initial: np.ndarray | None = None,
) -> np.ndarray:
    """``camera_from_object`` from corners: IPPE (planar points) unless ``initial`` is given,
    then Levenberg-Marquardt on the reprojection error (``cv2.solvePnPRefineLM``).
    """
    obj = np.ascontiguousarray(object_points, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(image_points, dtype=np.float64).reshape(-1, 1, 2)
    if initial is None:
        ok, rvec, tvec = cv2.solvePnP(
            obj, img, camera.matrix, camera.distortion, flags=cv2.SOLVEPNP_IPPE
        )
        if not ok:
            raise CalibrationError("PnP found no pose for the board's corners")
    else:
        rvec, tvec = _vectors(initial)
    rvec, tvec = cv2.solvePnPRefineLM(
        obj, img, camera.matrix, camera.distortion, rvec, tvec, criteria=_LM
    )
    return _matrix(rvec, tvec)


def project(object_points: np.ndarray, camera: Camera, camera_from_object) -> np.ndarray:
    """``(N, 2)`` pixels where the camera sees ``(N, 3)`` object points at the pose."""
    rvec, tvec = _vectors(np.asarray(camera_from_object, dtype=np.float64))
    obj = np.ascontiguousarray(object_points, dtype=np.float64).reshape(-1, 1, 3)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, camera.matrix, camera.distortion)
    return proj.reshape(-1, 2)


def reprojection_errors(
    object_points: np.ndarray, image_points: np.ndarray, camera: Camera, camera_from_object
) -> np.ndarray:
    """``(N,)`` pixel distance between each corner found and its projection by the pose."""
    return np.linalg.norm(project(object_points, camera, camera_from_object) - image_points, axis=1)


def root_mean_square(errors: np.ndarray) -> float:
    """RMS of ``errors`` (NaN when there are none)."""
    return float(np.sqrt(np.mean(np.square(errors)))) if len(errors) else float("nan")


def read_poses(path: str | os.PathLike, key: str) -> list[np.ndarray]:
    """Read 4 x 4 poses: ``{key: 4 x 4}``, ``{key: [4 x 4, ...]}`` or a bare list of 4 x 4.

    Each is checked to be rigid, in metres. ``key`` is ``"base_from_hand"`` for arm poses or
    ``"world_from_marker"`` for board poses.

    Raises:
        Real2SimError: Naming the file, the pose and what is wrong.
    """
    path = Path(path)
    data = read_json(path)
    if isinstance(data, dict):
        if key not in data:
            raise Real2SimError(path, key, "missing")
        data, where = data[key], key
    else:
        where = ""
    bad = find_non_finite(data)
    if bad is not None:
        raise Real2SimError(path, f"{where}{bad[0]}", f"{bad[1]} is not a finite number")
    try:
        poses = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise Real2SimError(path, where or "-", f"not 4 x 4 arrays of numbers: {exc}") from exc
    if poses.shape == (4, 4):
        poses = poses[None]
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise Real2SimError(path, where or "-", f"expected 4 x 4 poses, got shape {poses.shape}")
    for i, pose in enumerate(poses):
        _check_rigid(pose, path, f"{where}[{i}]")
    return list(poses)


def _check_rigid(pose: np.ndarray, path: Path, where: str, tolerance: float = 1e-4) -> None:
    if np.abs(pose[3] - [0.0, 0.0, 0.0, 1.0]).max() > tolerance:
        hint = (
            " (it looks transposed: libfranka's O_T_EE is column-major, use"
            " np.reshape(O_T_EE, (4, 4)).T)"
            if np.abs(pose[:, 3] - [0.0, 0.0, 0.0, 1.0]).max() <= tolerance
            else ""
        )
        raise Real2SimError(path, where, f"last row must be [0, 0, 0, 1]{hint}")
    rot = pose[:3, :3]
    if np.abs(rot.T @ rot - np.eye(3)).max() > tolerance or np.linalg.det(rot) < 0:
        raise Real2SimError(path, where, "not a rigid transform (the rotation is not one)")
    if np.abs(pose[:3, 3]).max() > MAX_ARM_REACH_M:
        raise Real2SimError(
            path,
            where,
            f"translation {pose[:3, 3].tolist()} is beyond {MAX_ARM_REACH_M:g} m: give metres",
        )
