"""A calibration's result and residuals, the check that refuses one, and its two files.

Every result carries its residuals: the RMS reprojection error of the corners (pixels) and the
spread of the camera pose each image implies on its own (mm, degrees). :func:`check_residual`
refuses a calibration over a bound, and :func:`write_calibration` writes ``camera_pose.json``
(as :func:`real2sim.inputs.read_camera_pose` reads it) and ``calibration_report.json`` beside
it, atomically, never over an existing file unless told to.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from real2sim.calibration.boards import BoardSpec
from real2sim.calibration.detection import CalibrationError
from real2sim.calibration.poses import root_mean_square
from simify_scene.files import atomic_write_text, to_jsonable

#: Default bound on the RMS reprojection error of an accepted calibration, pixels.
MAX_RESIDUAL_PX = 1.0
#: The report written beside ``camera_pose.json``.
REPORT_NAME = "calibration_report.json"


@dataclass
class ImageResult:
    """One image's share of a calibration.

    Attributes:
        image: The image.
        corners: Corners found.
        rms_px: RMS reprojection error of its corners under the solution.
        pose_error_mm, pose_error_deg: How far the camera pose this image implies on its own
            (its PnP pose, and for hand-eye its arm pose and the solved mount) lies from the
            solution.
        used: False for an image dropped as an outlier.
        note: Why it was dropped.
    """

    image: str
    corners: int
    rms_px: float
    pose_error_mm: float
    pose_error_deg: float
    used: bool = True
    note: str = ""


@dataclass
class Calibration:
    """A solved camera pose and its residuals.

    Attributes:
        method: ``"table"`` or ``"hand-eye"``.
        world_from_camera: ``(4, 4)`` the camera in the world (OpenCV axes).
        rms_px: RMS reprojection error over every corner of the images used, pixels.
        images: Per image, in the order given.
        details: Method-specific poses (``world_from_marker``; ``base_from_camera``,
            ``hand_from_marker``, ``world_from_base``).
        max_residual_px: The bound :func:`check_residual` accepted it under (None before).
    """

    method: str
    world_from_camera: np.ndarray
    rms_px: float
    images: list[ImageResult]
    details: dict[str, Any] = field(default_factory=dict)
    max_residual_px: float | None = None

    @property
    def used(self) -> list[ImageResult]:
        """The images the solution rests on."""
        return [r for r in self.images if r.used]

    @property
    def consistency(self) -> dict[str, float]:
        """RMS and largest pose error (mm, degrees) over the images used."""
        mm = np.array([r.pose_error_mm for r in self.used])
        deg = np.array([r.pose_error_deg for r in self.used])
        return {
            "rms_mm": root_mean_square(mm),
            "max_mm": float(mm.max()),
            "rms_deg": root_mean_square(deg),
            "max_deg": float(deg.max()),
        }

    def report(self, board: BoardSpec | None = None) -> dict[str, Any]:
        """The contents of ``calibration_report.json``."""
        out = {
            "format": "simify-calibration/1",
            "method": self.method,
            "board": board.text if board is not None else None,
            "world_from_camera": self.world_from_camera,
            "rms_px": self.rms_px,
            "max_residual_px": self.max_residual_px,
            "corners": int(sum(r.corners for r in self.used)),
            "consistency": self.consistency,
            "images": [vars(r) for r in self.images],
            **self.details,
            "opencv": cv2.__version__,
        }
        return to_jsonable(out)


def check_residual(calibration: Calibration, max_residual_px: float = MAX_RESIDUAL_PX) -> None:
    """Refuse a calibration whose RMS reprojection error is over ``max_residual_px``.

    Raises:
        CalibrationError: Naming the residual, the bound and the worst image.
    """
    if not max_residual_px > 0:
        raise CalibrationError(f"--max-residual-px must be positive, got {max_residual_px}")
    rms = calibration.rms_px
    if not math.isfinite(rms) or rms > max_residual_px:
        worst = max(calibration.used, key=lambda r: r.rms_px)
        raise CalibrationError(
            f"refused: the RMS reprojection error {rms:.3g} px is over the bound"
            f" {max_residual_px:g} px (--max-residual-px); worst image {worst.image} at"
            f" {worst.rms_px:.3g} px. Check the intrinsics, the board's sizes and (hand-eye) the"
            " arm poses' order and units"
        )
    calibration.max_residual_px = float(max_residual_px)


def write_calibration(
    calibration: Calibration,
    out: str | os.PathLike,
    board: BoardSpec | None = None,
    force: bool = False,
) -> tuple[Path, Path]:
    """Write ``camera_pose.json`` to ``out`` and :data:`REPORT_NAME` beside it, atomically.

    Raises:
        FileExistsError: Either file exists and ``force`` is False (nothing is written).
    """
    out = Path(out)
    report = out.parent / REPORT_NAME
    if not force:
        for path in (out, report):
            if path.exists():
                raise FileExistsError(f"{path} exists; pass --force to replace it")
    atomic_write_text(report, json.dumps(calibration.report(board), indent=2) + "\n")
    rows = ",\n    ".join(json.dumps(row) for row in to_jsonable(calibration.world_from_camera))
    atomic_write_text(out, f'{{\n  "world_from_camera": [\n    {rows}\n  ]\n}}\n')
    return out, report
