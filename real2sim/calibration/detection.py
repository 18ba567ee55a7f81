"""The camera, its images, and the board's corners found in them.

:func:`read_camera` reads the intrinsics (and OpenCV distortion), :func:`detect` finds a
:class:`~real2sim.calibration.boards.BoardSpec` in one grey image and :func:`detect_images`
reads and searches several. ChArUco corners are refined again on the chessboard saddles;
marker corners use AprilTag's edge fit.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from real2sim.calibration.boards import BoardSpec
from real2sim.frames import Intrinsics, Real2SimError, transform
from real2sim.inputs import read_intrinsics, read_rgb

#: Largest disagreement (pixels) between OpenCV's ChArUco corner and ours that keeps it.
SADDLE_AGREEMENT_PX = 0.3
_SUBPIX = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-4)


class CalibrationError(ValueError):
    """A calibration that cannot be solved, or that is refused (a residual over its bound)."""


@dataclass(frozen=True)
class Camera:
    """The colour camera: pinhole intrinsics and OpenCV distortion coefficients.

    Attributes:
        intrinsics: Focal lengths, principal point and image size.
        distortion: ``(k1, k2, p1, p2[, k3, ...])`` in OpenCV's order; zeros when none is given.
    """

    intrinsics: Intrinsics
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))

    @property
    def matrix(self) -> np.ndarray:
        """The 3 x 3 camera matrix."""
        return self.intrinsics.matrix


def read_camera(path: str | os.PathLike) -> Camera:
    """Read ``intrinsics.json`` (as :func:`real2sim.inputs.read_intrinsics`), with an optional
    ``"distortion"`` list of 4, 5, 8, 12 or 14 OpenCV coefficients (``depth_scale`` unused).

    Raises:
        Real2SimError: A bad file or field.
    """
    path = Path(path)
    intrinsics = read_intrinsics(path, need_depth_scale=False)
    data = json.loads(path.read_text(encoding="utf-8"))
    coeffs = data.get("distortion", [0.0] * 5)
    if (
        not isinstance(coeffs, list)
        or len(coeffs) not in (4, 5, 8, 12, 14)
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in coeffs)
    ):
        raise Real2SimError(
            path, "distortion", "expected a list of 4, 5, 8, 12 or 14 numbers (OpenCV's order)"
        )
    return Camera(intrinsics, np.asarray(coeffs, dtype=np.float64))


def read_gray(path: str | os.PathLike, camera: Camera) -> np.ndarray:
    """Read an image as ``(H, W)`` uint8 grey, checked to be the camera's size.

    Raises:
        Real2SimError: Unreadable, or not the size ``intrinsics.json`` gives.
    """
    rgb = read_rgb(path)
    intr = camera.intrinsics
    if rgb.shape[:2] != (intr.height, intr.width):
        raise Real2SimError(
            path,
            "size",
            f"{rgb.shape[1]} x {rgb.shape[0]} but the intrinsics are for"
            f" {intr.width} x {intr.height}",
        )
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


@dataclass(frozen=True)
class Detection:
    """The board's corners found in one image.

    Attributes:
        image: The image's name (its path), for reports and errors.
        object_points: ``(N, 3)`` the corners in the marker frame, metres.
        image_points: ``(N, 2)`` where they are in the image, pixels.
    """

    image: str
    object_points: np.ndarray
    image_points: np.ndarray

    @property
    def corners(self) -> int:
        """Corners found."""
        return len(self.object_points)


def detect(
    board: BoardSpec, gray: np.ndarray, image: str, min_corners: int | None = None
) -> Detection:
    """Find ``board`` in a grey image.

    Args:
        board: The board.
        gray: ``(H, W)`` uint8 image.
        image: Its name, for errors.
        min_corners: Fewest corners accepted; default :attr:`BoardSpec.default_min_corners`.

    Returns:
        The :class:`Detection`.

    Raises:
        Real2SimError: Fewer corners than ``min_corners``, or all of them on one line.
    """
    need = board.default_min_corners if min_corners is None else max(4, min_corners)
    found = (
        _charuco_corners(board, gray) if board.kind == "charuco" else _marker_corners(board, gray)
    )
    obj, img = found
    what = "ChArUco corners" if board.kind == "charuco" else "marker corners"
    if len(obj) < need:
        raise Real2SimError(
            image,
            "corners",
            f"found {len(obj)} of the board's {board.corner_count} {what}, need at least"
            f" {need}: is the board ({board.text}) in view, sharp, evenly lit and the right one?",
        )
    spread = np.linalg.svd(obj[:, :2] - obj[:, :2].mean(axis=0), compute_uv=False)
    if spread[-1] < 1e-6:
        raise Real2SimError(
            image, "corners", f"the {len(obj)} {what} found lie on one line: show more of the board"
        )
    return Detection(image, transform(board.marker_from_board, obj), img)


def _charuco_corners(board: BoardSpec, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cv_board = board.board()
    corners, ids, marker_corners, _ = cv2.aruco.CharucoDetector(cv_board).detectBoard(gray)
    if ids is None or len(ids) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    corners = _refine_saddles(gray, corners.reshape(-1, 2), marker_corners)
    keep = np.isfinite(corners).all(axis=1)
    obj = np.asarray(cv_board.getChessboardCorners(), dtype=np.float64)[ids.reshape(-1)[keep]]
    return obj, corners[keep]


def _refine_saddles(gray: np.ndarray, corners: np.ndarray, marker_corners) -> np.ndarray:
    """ChArUco corners refined again on the chessboard saddles; NaN where that is in doubt.

    OpenCV 4.11 (the project's pin) returns them half a pixel off in x and y
    (opencv/opencv#25539, fixed upstream by #28380), worth ~0.5 mm and 0.05 degrees of camera
    pose at table distances. cornerSubPix converges on the saddle from either start, so this is
    right with the fix too. Each window is kept about clear of the markers' edges. OpenCV
    refined the same saddles with its own windows, so both agree up to the one offset the
    version adds; a corner where they disagree (a window reached another edge, in a steep view)
    is dropped rather than trusted.
    """
    marks = (
        np.concatenate([np.reshape(m, (-1, 2)) for m in marker_corners]) if marker_corners else None
    )
    out = np.empty(corners.shape, dtype=np.float64)
    for i, corner in enumerate(corners):
        nearest = np.linalg.norm(marks - corner, axis=1).min() if marks is not None else 8.0
        half = int(np.clip(round(nearest / math.sqrt(2.0) - 0.5), 2, 8))
        start = corner.reshape(1, 1, 2).astype(np.float32)
        out[i] = cv2.cornerSubPix(gray, start, (half, half), (-1, -1), _SUBPIX).reshape(2)
    shift = out - corners
    offset = np.median(shift, axis=0)
    out[np.linalg.norm(shift - offset, axis=1) > SADDLE_AGREEMENT_PX] = np.nan
    return out


def _marker_corners(board: BoardSpec, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    params = cv2.aruco.DetectorParameters()
    # A marker's corners are L-shaped, where cornerSubPix drifts with the blur (4-7 mm of camera
    # pose for a 10 cm marker at 0.75 m in the tests' renders); AprilTag's edge fit does not (<2 mm)
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
    cv_board = board.board()
    detector = cv2.aruco.ArucoDetector(board.aruco_dictionary(), params)
    corners, ids, rejected = detector.detectMarkers(gray)
    if ids is not None and board.kind == "grid":
        corners, ids, rejected, _ = detector.refineDetectedMarkers(
            gray, cv_board, corners, ids, rejected
        )
    if ids is None or len(ids) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    obj, img = cv_board.matchImagePoints(corners, ids)
    if obj is None:
        return np.zeros((0, 3)), np.zeros((0, 2))
    return obj.reshape(-1, 3).astype(np.float64), img.reshape(-1, 2).astype(np.float64)


def detect_images(
    paths: Sequence[str | os.PathLike],
    camera: Camera,
    board: BoardSpec,
    min_corners: int | None = None,
) -> list[Detection]:
    """Read and :func:`detect` each image; the first that fails names itself in the error."""
    if not paths:
        raise CalibrationError("no images given")
    return [detect(board, read_gray(p, camera), str(p), min_corners) for p in paths]
