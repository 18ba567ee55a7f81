"""Camera calibration from a ChArUco / ArUco board: the board is drawn by OpenCV, laid on a
plane at a known pose and rendered through a pinhole camera at a known pose (the exact plane
homography, 3x supersampled, blurred and noisy), then found again, table and hand-eye.
"""

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from real2sim import calibration as cal
from real2sim.frames import Intrinsics, Real2SimError, look_at, transform
from real2sim.inputs import read_camera_pose
from simify.cli import main
from simify_scene.geometry import invert_rigid

INTR = Intrinsics(615.0, 612.0, 321.3, 238.7, 640, 480)
CAMERA = cal.Camera(INTR)
BOARD = cal.BoardSpec.parse("charuco:5x7:0.035:0.026:DICT_4X4_50")
#: The issue's target: the camera within 5 mm and 1 degree.
MM, DEG = 5.0, 1.0
#: The board on the table: 2 mm thick, turned 15 degrees.
WORLD_FROM_MARKER = cal.planar_pose(0.05, 0.02, 0.002, np.radians(15.0))


def orbit(target, distance, elevation_deg, azimuth_deg):
    """world_from_camera of a camera ``distance`` from ``target``, looking at it."""
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    offset = distance * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    return look_at(np.asarray(target) + offset, target)


def render(board, drawn, camera_from_marker, seed=0, intrinsics=INTR, supersample=3):
    """The printed board seen by the camera: grey uint8, the table around it mid-grey."""
    rot = camera_from_marker[:3, :3]
    assert rot[:, 2] @ camera_from_marker[:3, 3] < 0, "the camera must see the printed face"
    ppm, (u0, v0) = drawn.pixels_per_metre, drawn.origin
    width, height = board.extent
    # print pixel -> marker frame (x right, y up from the pattern's centre) -> camera pixel
    to_marker = np.array(
        [[1 / ppm, 0, -u0 / ppm - width / 2], [0, -1 / ppm, v0 / ppm + height / 2], [0, 0, 1]]
    )
    s = supersample
    k = intrinsics.matrix.copy()
    k[:2, :2] *= s
    k[0, 2], k[1, 2] = s * (intrinsics.cx + 0.5) - 0.5, s * (intrinsics.cy + 0.5) - 0.5
    homography = k @ camera_from_marker[:3, [0, 1, 3]] @ to_marker
    size = (intrinsics.width * s, intrinsics.height * s)
    big = cv2.warpPerspective(
        drawn.pixels, homography, size, flags=cv2.INTER_LINEAR, borderValue=110
    )
    image = cv2.resize(big, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA)
    image = cv2.GaussianBlur(image.astype(np.float64), (0, 0), 0.7)
    image += np.random.default_rng(seed).normal(0.0, 2.0, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def drawn():
    return cal.board_image(BOARD, dpi=200)


def table_view(drawn, camera_pose, seed=0, world_from_marker=WORLD_FROM_MARKER, board=BOARD):
    return render(board, drawn, invert_rigid(camera_pose) @ world_from_marker, seed)


def errors(found, truth):
    return cal.pose_error(found, truth)


# --- boards -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text",
    [
        "charuco:5x7:0.04:0.03:DICT_5X5_100",
        "grid:3x4:0.05:0.01:DICT_4X4_50",
        "aruco:0.1:DICT_4X4_50:7",
    ],
)
def test_a_board_spec_reads_back_as_written(text):
    assert cal.BoardSpec.parse(text).text == text


@pytest.mark.parametrize(
    "text, message",
    [
        ("charuco:5x7:0.04:DICT_5X5_100", "expected charuco:COLSxROWS"),
        ("charuco:5x7:0.03:0.04:DICT_5X5_100", "smaller than the square"),
        ("charuco:5x7:40:30:DICT_5X5_100", "metres"),
        ("charuco:5x7:0.04:0.03:DICT_9X9_1", "unknown dictionary"),
        ("charuco:12x12:0.04:0.03:DICT_4X4_50", "DICT_4X4_50 has 50"),
    ],
)
def test_a_bad_board_spec_says_what_is_wrong(text, message):
    with pytest.raises(ValueError, match=message):
        cal.BoardSpec.parse(text)


def test_the_corners_found_in_the_drawn_board_are_where_it_was_drawn():
    # The drawing fixes where each corner is, to a small fraction of a pixel; OpenCV 4.11's own
    # ChArUco corners are half a pixel off (opencv/opencv#25539), ours must not be.
    drawn = cal.board_image(BOARD, dpi=60)
    gray = cv2.GaussianBlur(drawn.pixels, (0, 0), 1.0)
    found = cal.detect(BOARD, gray, "print")
    assert found.corners == BOARD.corner_count
    board_xy = transform(invert_rigid(BOARD.marker_from_board), found.object_points)[:, :2]
    expected = np.asarray(drawn.origin) + board_xy * drawn.pixels_per_metre
    assert np.abs(found.image_points - expected).max() < 0.05


# --- table: the board at a measured place -----------------------------------------------------


@pytest.mark.parametrize("view", [(0.75, 45.0, -90.0), (0.75, 45.0, -35.0), (0.9, 35.0, -140.0)])
def test_table_calibration_finds_the_camera(drawn, view):
    truth = orbit(WORLD_FROM_MARKER[:3, 3], *view)
    found = cal.detect(BOARD, table_view(drawn, truth), "view.png")
    result = cal.calibrate_table([found], WORLD_FROM_MARKER, CAMERA)
    mm, deg = errors(result.world_from_camera, truth)
    print(
        f"table {view}: {mm:.2f} mm, {deg:.3f} deg, {result.rms_px:.3f} px, {found.corners} corners"
    )
    assert mm < MM and deg < DEG
    assert result.rms_px < 0.3


def test_table_calibration_joins_images_and_drops_one_taken_after_a_bump(drawn):
    truth = orbit(WORLD_FROM_MARKER[:3, 3], 0.75, 45.0, -70.0)
    bumped = orbit(WORLD_FROM_MARKER[:3, 3] + [0.02, 0.0, 0.0], 0.75, 45.0, -70.0)
    views = [truth, truth, bumped, truth]
    found = [
        cal.detect(BOARD, table_view(drawn, p, seed=i), f"img{i}.png") for i, p in enumerate(views)
    ]
    result = cal.calibrate_table(found, WORLD_FROM_MARKER, CAMERA)
    assert [r.used for r in result.images] == [True, True, False, True]
    assert "did the camera or the board move" in result.images[2].note
    mm, deg = errors(result.world_from_camera, truth)
    print(f"table, 3 images + 1 bumped: {mm:.2f} mm, {deg:.3f} deg, {result.rms_px:.3f} px")
    assert mm < MM and deg < DEG
    assert result.consistency["max_mm"] < MM


def test_table_calibration_with_the_board_moved_between_images(drawn):
    truth = orbit([0.0, 0.0, 0.0], 0.8, 45.0, -90.0)
    places = [cal.planar_pose(-0.12, 0.05, 0.002, 0.3), cal.planar_pose(0.13, -0.04, 0.002, -0.4)]
    found = [
        cal.detect(BOARD, table_view(drawn, truth, i, place), f"place{i}.png")
        for i, place in enumerate(places)
    ]
    result = cal.calibrate_table(found, places, CAMERA)
    mm, deg = errors(result.world_from_camera, truth)
    print(f"table, board at 2 places: {mm:.2f} mm, {deg:.3f} deg, {result.rms_px:.3f} px")
    assert mm < MM and deg < DEG and result.rms_px < 0.3
    # one place given for both images: the corners cannot agree, the residual shows it
    wrong = cal.calibrate_table(found, places[0], CAMERA)
    with pytest.raises(cal.CalibrationError, match="over the bound 1 px"):
        cal.check_residual(wrong)


@pytest.mark.parametrize("text", ["grid:3x4:0.05:0.01:DICT_4X4_50", "aruco:0.1:DICT_4X4_50:7"])
def test_plain_aruco_markers_also_find_the_camera(text):
    board = cal.BoardSpec.parse(text)
    drawn = cal.board_image(board, dpi=200)
    truth = orbit(WORLD_FROM_MARKER[:3, 3], 0.75, 45.0, -60.0)
    found = cal.detect(board, table_view(drawn, truth, board=board), "marker.png")
    assert found.corners == board.corner_count
    result = cal.calibrate_table([found], WORLD_FROM_MARKER, CAMERA)
    mm, deg = errors(result.world_from_camera, truth)
    print(f"{text}: {mm:.2f} mm, {deg:.3f} deg, {result.rms_px:.3f} px")
    assert mm < MM and deg < DEG


def test_a_blank_image_is_named():
    with pytest.raises(Real2SimError, match=r"blank\.png: corners: found 0 of the board's 24"):
        cal.detect(BOARD, np.full((480, 640), 200, np.uint8), "blank.png")


# --- hand-eye: the board in the hand ----------------------------------------------------------

BASE_FROM_CAMERA = orbit([0.55, 0.0, 0.25], 0.9, 35.0, 10.0)  # facing the arm across the table
HAND_FROM_MARKER = np.eye(4)
HAND_FROM_MARKER[:3, :3] = Rotation.from_euler("xyz", [180, 0, 90], degrees=True).as_matrix()
HAND_FROM_MARKER[:3, 3] = [0.0, 0.02, 0.06]
#: Tilts (degrees about the camera's x, y, z) of the board towards the camera, per arm pose.
TILTS = [(25, 0, 0), (0, 25, 30), (-20, -20, -30), (10, -25, 45), (-25, 10, -45), (20, 20, 0)]


@pytest.fixture(scope="module")
def arm_views(drawn):
    """Arm poses (with 0.2 mm, 0.02 degree noise, as a robot reports them) and their images."""
    rng = np.random.default_rng(7)
    hands, images = [], []
    for i, tilt in enumerate(TILTS):
        camera_from_marker = np.eye(4)
        rot = Rotation.from_euler("xyz", [180 + tilt[0], tilt[1], tilt[2]], degrees=True)
        camera_from_marker[:3, :3] = rot.as_matrix()
        camera_from_marker[:3, 3] = [
            0.06 * np.cos(2 * i),
            0.05 * np.sin(3 * i),
            0.7 + 0.06 * np.sin(i),
        ]
        hand = BASE_FROM_CAMERA @ camera_from_marker @ invert_rigid(HAND_FROM_MARKER)
        hand[:3, 3] += rng.normal(0.0, 0.0002, 3)
        turn = Rotation.from_rotvec(rng.normal(0.0, np.radians(0.02), 3)).as_matrix()
        hand[:3, :3] = turn @ hand[:3, :3]
        hands.append(hand)
        images.append(render(BOARD, drawn, camera_from_marker, seed=100 + i))
    return hands, images


@pytest.mark.parametrize("count", [3, 6])
def test_hand_eye_finds_the_camera_and_the_mount(arm_views, count):
    hands, images = arm_views
    found = [cal.detect(BOARD, g, f"pose{i}.png") for i, g in enumerate(images[:count])]
    result = cal.calibrate_hand_eye(found, hands[:count], CAMERA)
    mm, deg = errors(result.details["base_from_camera"], BASE_FROM_CAMERA)
    mount = errors(result.details["hand_from_marker"], HAND_FROM_MARKER)
    spread = result.details["leave_one_out"]
    print(
        f"hand-eye, {count} poses: {mm:.2f} mm, {deg:.3f} deg (mount {mount[0]:.2f} mm,"
        f" {mount[1]:.3f} deg), {result.rms_px:.3f} px, per-pose {result.consistency}, {spread}"
    )
    assert mm < MM and deg < DEG
    assert mount[0] < MM and mount[1] < DEG
    assert result.rms_px < 0.5
    assert np.allclose(result.world_from_camera, result.details["base_from_camera"])
    if count == 3:
        assert spread is None  # two poses left cannot be solved: no leave-one-out check
    else:
        assert spread["sigma_mm"] >= mm / 3  # an honest, not an optimistic, error estimate


def test_hand_eye_needs_three_poses_turning_about_two_axes(arm_views):
    hands, images = arm_views
    found = [cal.detect(BOARD, g, f"pose{i}.png") for i, g in enumerate(images)]
    with pytest.raises(cal.CalibrationError, match="at least 3 arm poses"):
        cal.calibrate_hand_eye(found[:2], hands[:2], CAMERA)
    with pytest.raises(cal.CalibrationError, match="3 arm poses for 4 images"):
        cal.calibrate_hand_eye(found[:4], hands[:3], CAMERA)
    about_z = [hands[0] @ cal.planar_pose(0.0, 0.01 * i, 0.0, np.radians(20 * i)) for i in range(4)]
    with pytest.raises(cal.CalibrationError, match="one axis"):
        cal.calibrate_hand_eye(found[:4], about_z, CAMERA)


def test_read_poses_names_a_transposed_or_millimetre_pose(tmp_path):
    good = np.eye(4)
    good[:3, 3] = [0.4, 0.1, 0.3]
    path = tmp_path / "poses.json"
    path.write_text(json.dumps({"base_from_hand": [good.tolist(), good.T.tolist()]}))
    with pytest.raises(Real2SimError, match=r"base_from_hand\[1\]: .*transposed"):
        cal.read_poses(path, "base_from_hand")
    millimetres = good.copy()
    millimetres[:3, 3] *= 1000
    path.write_text(json.dumps([good.tolist(), millimetres.tolist()]))
    with pytest.raises(Real2SimError, match=r"\[1\]: translation .* give metres"):
        cal.read_poses(path, "base_from_hand")
    path.write_text(json.dumps([[1, 2, 3]]))
    with pytest.raises(Real2SimError, match="expected 4 x 4 poses"):
        cal.read_poses(path, "base_from_hand")


# --- the command ------------------------------------------------------------------------------


def write_inputs(tmp_path, images, intrinsics=INTR):
    paths = []
    for i, image in enumerate(images):
        paths.append(tmp_path / f"img_{i:02d}.png")
        Image.fromarray(image).save(paths[-1])
    intr = tmp_path / "intrinsics.json"
    fields = ("fx", "fy", "cx", "cy", "width", "height")
    intr.write_text(json.dumps({f: getattr(intrinsics, f) for f in fields}))
    return [str(p) for p in paths], str(intr)


def table_argv(images, intr, out, *extra):
    x, y, z = WORLD_FROM_MARKER[:3, 3]
    pose = [str(v) for v in (x, y, z, 15.0)]
    return ["calibrate", "table", "--images", *images, "--intrinsics", intr, "--board", BOARD.text,
            "--marker-pose", *pose, "--out", str(out), *extra]  # fmt: skip


def test_calibrate_table_writes_a_pose_real2sim_reads(tmp_path, drawn, capsys):
    truth = orbit(WORLD_FROM_MARKER[:3, 3], 0.75, 45.0, -100.0)
    images, intr = write_inputs(tmp_path, [table_view(drawn, truth, seed=s) for s in (1, 2)])
    out = tmp_path / "capture" / "camera_pose.json"
    assert main(table_argv(images, intr, out)) == 0
    printed = capsys.readouterr().out
    assert "reprojection RMS" in printed and "camera_pose.json" in printed
    mm, deg = errors(read_camera_pose(out), truth)
    assert mm < MM and deg < DEG
    report = json.loads((out.parent / cal.REPORT_NAME).read_text())
    assert report["method"] == "table" and report["board"] == BOARD.text
    assert report["max_residual_px"] == 1.0 and report["rms_px"] < 0.3
    assert [r["image"] for r in report["images"]] == images
    assert all(r["corners"] >= 20 and r["used"] for r in report["images"])


def test_calibrate_refuses_over_the_bound_and_writes_nothing(tmp_path, drawn, capsys):
    truth = orbit(WORLD_FROM_MARKER[:3, 3], 0.75, 45.0, -90.0)
    images, intr = write_inputs(tmp_path, [table_view(drawn, truth)])
    out = tmp_path / "out" / "camera_pose.json"
    assert main(table_argv(images, intr, out, "--max-residual-px", "0.01")) == 2
    err = capsys.readouterr().err
    assert "RMS reprojection error" in err and "over the bound 0.01 px" in err
    assert not (tmp_path / "out").exists()


def test_calibrate_names_an_image_without_the_board(tmp_path, drawn, capsys):
    truth = orbit(WORLD_FROM_MARKER[:3, 3], 0.75, 45.0, -90.0)
    blank = np.full((INTR.height, INTR.width), 180, np.uint8)
    images, intr = write_inputs(tmp_path, [table_view(drawn, truth), blank])
    out = tmp_path / "camera_pose.json"
    assert main(table_argv(images, intr, out)) == 2
    assert f"{images[1]}: corners: found 0" in capsys.readouterr().err
    assert not out.exists()


def test_calibrate_keeps_an_existing_pose_without_force(tmp_path, drawn, capsys):
    truth = orbit(WORLD_FROM_MARKER[:3, 3], 0.75, 45.0, -90.0)
    images, intr = write_inputs(tmp_path, [table_view(drawn, truth)])
    out = tmp_path / "camera_pose.json"
    out.write_text("keep me")
    assert main(table_argv(images, intr, out)) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert out.read_text() == "keep me"
    assert not (tmp_path / cal.REPORT_NAME).exists()
    assert main(table_argv(images, intr, out, "--force")) == 0
    assert errors(read_camera_pose(out), truth)[0] < MM


def test_calibrate_hand_eye_puts_the_camera_in_the_world(tmp_path, arm_views, capsys):
    hands, images = arm_views
    paths, intr = write_inputs(tmp_path, images)
    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps({"base_from_hand": [h.tolist() for h in hands]}))
    out = tmp_path / "camera_pose.json"

    def argv(images, *extra):
        return ["calibrate", "hand-eye", "--images", *images, "--intrinsics", intr, "--board",
                BOARD.text, "--arm-poses", str(poses), "--out", str(out), *extra]  # fmt: skip

    assert main(argv(paths, "--base-pose", "-0.6", "0.1", "0.5")) == 0
    assert "board centre in the hand frame" in capsys.readouterr().out
    truth = cal.planar_pose(-0.6, 0.1, 0.0, 0.5) @ BASE_FROM_CAMERA
    mm, deg = errors(read_camera_pose(out), truth)
    assert mm < MM and deg < DEG
    report = json.loads((tmp_path / cal.REPORT_NAME).read_text())
    assert report["method"] == "hand-eye" and len(report["base_from_hand"]) == len(hands)
    assert report["leave_one_out"]["sigma_mm"] > 0
    # the arm poses in the wrong order: refused on the residual, the pose left as it was
    poses.write_text(json.dumps([h.tolist() for h in hands[::-1]]))
    before = out.read_text()
    assert main(argv(paths, "--force")) == 2
    assert "over the bound 1 px" in capsys.readouterr().err
    assert out.read_text() == before
    poses.write_text(json.dumps([h.tolist() for h in hands[:2]]))
    assert main(argv(paths[:2], "--force")) == 2
    assert "at least 3 arm poses" in capsys.readouterr().err
    assert main(argv(paths[:3], "--force")) == 2
    assert "2 arm poses for 3 images" in capsys.readouterr().err


def test_calibrate_board_writes_a_printable_board(tmp_path, capsys):
    out = tmp_path / "board.png"
    assert (
        main(["calibrate", "board", "--board", BOARD.text, "--out", str(out), "--dpi", "100"]) == 0
    )
    assert "a square" in capsys.readouterr().out
    with Image.open(out) as image:
        assert image.info["dpi"][0] == pytest.approx(100, abs=1)
        pixels = np.asarray(image.convert("L"))
    assert cal.detect(BOARD, pixels, str(out)).corners == BOARD.corner_count
    assert main(["calibrate", "board", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err


def test_a_wrong_focal_length_moves_the_camera_without_showing_in_the_residual(drawn):
    # Documented limitation: the residual cannot check the intrinsics. A planar board's corners
    # fit a 10 % longer focal length almost as well, with the camera ~10 % farther away.
    truth = orbit(WORLD_FROM_MARKER[:3, 3], 0.75, 45.0, -90.0)
    found = cal.detect(BOARD, table_view(drawn, truth), "view.png")
    longer = cal.Camera(replace(INTR, fx=INTR.fx * 1.1, fy=INTR.fy * 1.1))
    result = cal.calibrate_table([found], WORLD_FROM_MARKER, longer)
    cal.check_residual(result)  # accepted
    assert errors(result.world_from_camera, truth)[0] > 40.0
