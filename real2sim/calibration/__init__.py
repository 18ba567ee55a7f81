"""Find a fixed camera in the world from images of an ArUco or ChArUco board: ``camera_pose.json``.

Two set-ups: **table** (the board lies at a measured place, :mod:`.table`) and **hand-eye**
(the arm's hand holds it at a few poses, eye-to-hand, :mod:`.hand_eye`). Boards are in
:mod:`.boards`, reading the camera and finding the corners in :mod:`.detection`, PnP and pose
files in :mod:`.poses`, the result, its check and its files in :mod:`.results`. Typical use::

    board = BoardSpec.parse("charuco:5x7:0.035:0.026:DICT_4X4_50")
    camera = read_camera("intrinsics.json")
    detections = detect_images(["board_0.png", "board_1.png"], camera, board)
    result = calibrate_table(detections, planar_pose(0.1, 0.0, 0.002), camera)
    check_residual(result)  # refuses an RMS reprojection error over 1 px
    write_calibration(result, "camera_pose.json", board)
"""

from real2sim.calibration.boards import (
    BOARD_FORMATS,
    BoardImage,
    BoardSpec,
    board_image,
    write_board_image,
)
from real2sim.calibration.detection import (
    CalibrationError,
    Camera,
    Detection,
    detect,
    detect_images,
    read_camera,
    read_gray,
)
from real2sim.calibration.hand_eye import MIN_ARM_POSES, calibrate_hand_eye
from real2sim.calibration.poses import (
    planar_pose,
    pose_error,
    read_poses,
    reprojection_errors,
    solve_pnp,
)
from real2sim.calibration.results import (
    MAX_RESIDUAL_PX,
    REPORT_NAME,
    Calibration,
    ImageResult,
    check_residual,
    write_calibration,
)
from real2sim.calibration.table import calibrate_table

__all__ = [
    "BOARD_FORMATS",
    "MAX_RESIDUAL_PX",
    "MIN_ARM_POSES",
    "REPORT_NAME",
    "BoardImage",
    "BoardSpec",
    "Calibration",
    "CalibrationError",
    "Camera",
    "Detection",
    "ImageResult",
    "board_image",
    "calibrate_hand_eye",
    "calibrate_table",
    "check_residual",
    "detect",
    "detect_images",
    "planar_pose",
    "pose_error",
    "read_camera",
    "read_gray",
    "read_poses",
    "reprojection_errors",
    "solve_pnp",
    "write_board_image",
    "write_calibration",
]
