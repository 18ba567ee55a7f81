"""``simify calibrate board|table|hand-eye``: print a board, find the camera, ``camera_pose.json``.

``table``: the board lies at a measured place in the world; ``hand-eye``: the arm's hand holds
it at a few poses (the camera fixed, eye-to-hand). Both write ``--out`` (``{"world_from_camera":
4 x 4}``, as ``simify real2sim`` reads it) and ``calibration_report.json`` beside it, and refuse
(exit 2, nothing written) a result whose reprojection error is over ``--max-residual-px``.
"""

from __future__ import annotations

import math
import sys

BOARD_HELP = (
    "the printed board: charuco:COLSxROWS:SQUARE:MARKER:DICT (preferred; squares and markers in"
    " metres), grid:COLSxROWS:MARKER:GAP:DICT or aruco:MARKER:DICT[:ID]"
)
#: Fits A4 and US letter paper with its caption (195 x 273 mm) at 100 %.
DEFAULT_BOARD = "charuco:5x7:0.035:0.026:DICT_4X4_50"


def add_parser(sub) -> None:
    """Register ``calibrate`` (and its ``board``, ``table``, ``hand-eye``) on the sub-parsers."""
    cmd = sub.add_parser(
        "calibrate",
        help="find the camera in the world from an ArUco/ChArUco board: camera_pose.json",
        description="board: draw a board to print; table: the board lies at a measured place;"
        " hand-eye: the arm's hand holds it at a few poses. table and hand-eye write --out"
        ' ({"world_from_camera": 4 x 4}) and calibration_report.json beside it, and refuse a'
        " result over --max-residual-px.",
    )
    kinds = cmd.add_subparsers(dest="calibration", required=True)
    board = kinds.add_parser("board", help="draw a board to print (PNG at its print resolution)")
    board.add_argument("--board", default=DEFAULT_BOARD, help=BOARD_HELP)
    board.add_argument("--out", required=True, help="PNG to write")
    board.add_argument("--dpi", type=float, default=300.0, help="print resolution")
    board.add_argument("--force", action="store_true", help="replace an existing --out")
    board.set_defaults(func=cmd_board)
    _add_table(kinds)
    _add_hand_eye(kinds)


def _add_table(kinds) -> None:
    table = kinds.add_parser(
        "table",
        help="the board lies at a measured place in the world, the camera looks at it",
        description="Marker frame: origin at the pattern's centre, x towards the right edge of"
        " the printed picture, y towards its top, z out of the face"
        " (see real2sim/calibration/boards.py).",
    )
    _add_common(table)
    where = table.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "--marker-pose",
        type=float,
        nargs=4,
        action="append",
        metavar=("X", "Y", "Z", "YAW_DEG"),
        help="the board face up in the world (m, m, m, degrees about z; Z: the printed face's"
        " height, the board's thickness on the table top); once for every image, or once per"
        " image when the board was moved between them",
    )
    where.add_argument(
        "--marker-poses",
        default=None,
        metavar="JSON",
        help='{"world_from_marker": 4 x 4 or a list of them, one per image}',
    )
    table.set_defaults(func=cmd_table)


def _add_hand_eye(kinds) -> None:
    hand = kinds.add_parser(
        "hand-eye",
        help="the arm's hand holds the board at a few poses; the camera stays fixed",
    )
    _add_common(hand)
    hand.add_argument(
        "--arm-poses",
        required=True,
        metavar="JSON",
        help="base_from_hand of each image, in the order of --images: a list of 4 x 4 (metres)"
        ' or {"base_from_hand": [...]}; at least 3, turning the hand about two axes',
    )
    hand.add_argument(
        "--base-pose",
        type=float,
        nargs=3,
        metavar=("X", "Y", "YAW"),
        default=(0.0, 0.0, 0.0),
        help="the robot base in the world (m, m, rad), as simify execute takes it; default"
        " 0 0 0: the world is the base frame",
    )
    hand.set_defaults(func=cmd_hand_eye)


def _add_common(parser) -> None:
    parser.add_argument("--images", nargs="+", required=True, help="colour images of the board")
    parser.add_argument(
        "--intrinsics",
        required=True,
        help="intrinsics.json of the colour camera (fx, fy, cx, cy, width, height; optional"
        ' "distortion": OpenCV coefficients)',
    )
    parser.add_argument("--board", default=DEFAULT_BOARD, help=BOARD_HELP)
    parser.add_argument("--out", required=True, help="camera_pose.json to write")
    parser.add_argument(
        "--force", action="store_true", help="replace an existing --out (and report)"
    )
    parser.add_argument(
        "--max-residual-px",
        type=float,
        default=1.0,
        help="refuse a calibration whose RMS reprojection error is larger (default 1.0 px)",
    )
    parser.add_argument(
        "--min-corners",
        type=int,
        default=None,
        help="fewest corners an image must show (default: 6 ChArUco corners, 2 markers of a grid)",
    )


def cmd_board(args) -> int:
    """Write the board image; bad input exits with status 2."""
    from real2sim.calibration import BoardSpec, write_board_image

    try:
        board = BoardSpec.parse(args.board)
        drawn = write_board_image(board, args.out, args.dpi, force=args.force)
    except (ValueError, FileExistsError) as exc:
        print(f"simify calibrate: error: {exc}", file=sys.stderr)
        return 2
    unit = board.square if board.kind == "charuco" else board.marker
    print(f"wrote {args.out}: {board.text} at {drawn.pixels_per_metre * 0.0254:.1f} dpi")
    print(f"print it at 100 % and measure a {'square' if board.kind == 'charuco' else 'marker'}:")
    print(f"  it must be {1000 * unit:.1f} mm, else give the measured size in --board")
    return 0


def cmd_table(args) -> int:
    """Calibrate from a board at a measured place."""
    from real2sim import calibration as cal

    def solve(board, camera):
        if args.marker_poses is not None:
            poses = cal.read_poses(args.marker_poses, "world_from_marker")
        else:
            poses = [
                cal.planar_pose(x, y, z, math.radians(yaw)) for x, y, z, yaw in args.marker_pose
            ]
        if len(poses) not in (1, len(args.images)):
            raise cal.CalibrationError(
                f"{len(poses)} marker poses for {len(args.images)} images: give one, or one each"
            )
        detections = cal.detect_images(args.images, camera, board, args.min_corners)
        return cal.calibrate_table(
            detections, poses if len(poses) > 1 else poses[0], camera, args.max_residual_px
        )

    return _run(args, solve)


def cmd_hand_eye(args) -> int:
    """Calibrate from a board in the hand at several arm poses."""
    from real2sim import calibration as cal

    def solve(board, camera):
        hands = cal.read_poses(args.arm_poses, "base_from_hand")
        if len(hands) != len(args.images):
            raise cal.CalibrationError(
                f"{args.arm_poses}: {len(hands)} arm poses for {len(args.images)} images:"
                " give one pose per image, in the same order"
            )
        if len(hands) < cal.MIN_ARM_POSES:
            raise cal.CalibrationError(
                f"hand-eye calibration needs at least {cal.MIN_ARM_POSES} arm poses, each with"
                f" its image; got {len(hands)}"
            )
        detections = cal.detect_images(args.images, camera, board, args.min_corners)
        x, y, yaw = args.base_pose
        return cal.calibrate_hand_eye(detections, hands, camera, cal.planar_pose(x, y, 0.0, yaw))

    return _run(args, solve)


def _run(args, solve) -> int:
    """Check the output is free, solve, check the residual, write, print; errors exit 2."""
    from pathlib import Path

    from real2sim import calibration as cal

    out = Path(args.out)
    try:
        if not args.force:
            for path in (out, out.parent / cal.REPORT_NAME):
                if path.exists():
                    raise FileExistsError(f"{path} exists; pass --force to replace it")
        board = cal.BoardSpec.parse(args.board)
        camera = cal.read_camera(args.intrinsics)
        result = solve(board, camera)
        cal.check_residual(result, args.max_residual_px)
        pose_path, report_path = cal.write_calibration(result, out, board, force=args.force)
    except (ValueError, FileExistsError) as exc:  # CalibrationError, Real2SimError are ValueErrors
        print(f"simify calibrate: error: {exc} (nothing written)", file=sys.stderr)
        return 2
    _print_result(result)
    print(f"wrote {pose_path} and {report_path}")
    if result.method == "hand-eye" and tuple(args.base_pose) == (0.0, 0.0, 0.0):
        print("the world is the robot base frame: execute with --base-pose 0 0 0")
    return 0


def _print_result(result) -> None:
    import numpy as np

    pose = result.world_from_camera
    x, y, z = pose[:3, 3]
    down = float(np.degrees(np.arcsin(np.clip(-pose[2, 2], -1.0, 1.0))))
    used = result.used
    corners = sum(r.corners for r in used)
    print(f"world_from_camera ({result.method}):")
    for row in pose:
        print("  [" + ", ".join(f"{v: .6f}" for v in row) + "]")
    print(f"camera at ({x:.4f}, {y:.4f}, {z:.4f}) m, looking {down:.1f} degrees below level")
    print(
        f"reprojection RMS {result.rms_px:.3f} px over {corners} corners in {len(used)} of"
        f" {len(result.images)} images (bound {result.max_residual_px:g} px)"
    )
    c = result.consistency
    print(
        f"per-image camera poses agree to {c['rms_mm']:.2f} mm, {c['rms_deg']:.3f} degrees RMS"
        f" (worst {c['max_mm']:.2f} mm, {c['max_deg']:.3f} degrees)"
    )
    for r in result.images:
        state = "" if r.used else f"  {r.note}"
        print(f"  {r.image}: {r.corners} corners, {r.rms_px:.3f} px{state}")
    if result.method == "hand-eye":
        _print_hand_eye(result.details)


#: Leave-one-out spread above which ``hand-eye`` warns (the issue's accuracy target).
SPREAD_WARNING = (5.0, 1.0)


def _print_hand_eye(details) -> None:
    mount = details["hand_from_marker"][:3, 3]
    print(f"board centre in the hand frame: ({mount[0]:.4f}, {mount[1]:.4f}, {mount[2]:.4f}) m")
    spread = details["leave_one_out"]
    if spread is None:
        print(
            "warning: with 3 arm poses nothing checks the result against the arm's own errors;"
            " 6 or more poses give a leave-one-out estimate"
        )
        return
    print(
        f"leaving one arm pose out moves the camera by up to {spread['max_mm']:.2f} mm,"
        f" {spread['max_deg']:.3f} degrees (standard error ~{spread['sigma_mm']:.2f} mm,"
        f" {spread['sigma_deg']:.3f} degrees)"
    )
    if spread["sigma_mm"] > SPREAD_WARNING[0] or spread["sigma_deg"] > SPREAD_WARNING[1]:
        print(
            f"warning: that is over {SPREAD_WARNING[0]:g} mm or {SPREAD_WARNING[1]:g} degrees:"
            " add poses that turn the hand further (20-30 degrees) about other axes"
        )
