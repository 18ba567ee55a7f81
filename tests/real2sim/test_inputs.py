"""The depth-noise model and real2sim input folders (load, write, every bad input)."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from real2sim.depth_noise import DepthNoise, discontinuities, incidence_angles
from real2sim.frames import Intrinsics, Real2SimError, RGBDFrame, look_at
from real2sim.inputs import load_input, read_camera_pose, write_input

W, H = 40, 30


def wall(depth, width=200, height=150, depth_scale=1e-6) -> RGBDFrame:
    intr = Intrinsics(200.0, 200.0, width / 2, height / 2, width, height, depth_scale)
    d = np.broadcast_to(np.asarray(depth, dtype=np.float32), (height, width)).copy()
    return RGBDFrame(np.zeros((height, width, 3), np.uint8), d, intr)


QUIET = DepthNoise(lateral_px=0.0, dropout=0.0, edge_band=0)


# --- depth noise ------------------------------------------------------------------------------


def test_axial_std_follows_the_model_and_grows_with_depth():
    stds = {}
    for z in (0.5, 1.0):
        out = QUIET.apply(wall(z), rng=0)
        err = out.depth[np.isfinite(out.depth)] - z
        stds[z] = err.std()
        assert abs(err.mean()) < 1e-4
        assert stds[z] == pytest.approx(QUIET.sigma(z), rel=0.05)
    # Nguyen et al.: 1.2 mm at 0.5 m, 1.9 mm at 1.0 m.
    assert stds[0.5] == pytest.approx(0.00122, rel=0.05)
    assert stds[1.0] == pytest.approx(0.00188, rel=0.05)
    assert stds[1.0] > 1.4 * stds[0.5]


def test_realsense_like_quadratic_noise():
    model = DepthNoise(axial_a=0.0, axial_b=0.003, axial_z0=0.0, lateral_px=0, dropout=0)
    s = [np.nanstd(model.apply(wall(z), rng=1).depth - z) for z in (0.5, 1.0)]
    assert s[1] / s[0] == pytest.approx(4.0, rel=0.1)
    assert s[1] == pytest.approx(0.003, rel=0.05)


def test_incidence_term_adds_noise_at_oblique_angles():
    head_on = np.zeros((150, 200, 3))
    head_on[..., 2] = -1.0
    oblique = np.zeros((150, 200, 3))
    oblique[..., 0], oblique[..., 2] = np.sin(np.deg2rad(70)), -np.cos(np.deg2rad(70))
    s0 = np.nanstd(QUIET.apply(wall(0.8), rng=2, normals=head_on).depth - 0.8)
    s1 = np.nanstd(QUIET.apply(wall(0.8), rng=2, normals=oblique).depth - 0.8)
    assert s1 > 1.3 * s0


def test_pixels_at_depth_jumps_are_dropped():
    d = np.full((H, W), 0.6, np.float32)
    d[:, W // 2 :] = 0.9
    for band in (1, 2):
        noise = DepthNoise(lateral_px=0, dropout=0, edge_band=band)
        out = noise.apply(wall(d, W, H), rng=0)
        missing = ~np.isfinite(out.depth)
        cols = np.where(missing.all(axis=0))[0]
        assert cols.tolist() == list(range(W // 2 - band, W // 2 + band))
        assert not missing[:, : W // 2 - band].any() and not missing[:, W // 2 + band :].any()


def test_a_smooth_slope_is_not_an_edge_but_a_hole_border_is():
    ramp = np.tile(np.linspace(0.5, 0.7, W, dtype=np.float32), (H, 1))  # 5 mm per pixel
    assert not discontinuities(ramp, jump=0.02).any()
    ramp[10:15, 10:15] = np.nan
    border = discontinuities(ramp, jump=0.02)
    assert border[9, 12] and border[12, 9] and border[15, 12] and not border[5, 5]
    assert not discontinuities(ramp, jump=0.02, at_invalid=False).any()


def test_grazing_angles_are_dropped_in_world_or_camera_frame():
    normals = np.zeros((H, W, 3))
    normals[..., 2] = -1.0  # facing the camera (camera frame)
    graze = np.deg2rad(85)
    normals[:, W // 2 :] = [np.sin(graze), 0.0, -np.cos(graze)]
    out = QUIET.apply(wall(0.7, W, H), rng=0, normals=normals)
    assert np.isfinite(out.depth[:, :3]).all()
    assert np.isnan(out.depth[:, W // 2 + 3 :]).all()
    # The same with a camera pose: normals are then world-frame.
    pose = look_at([0.3, -0.5, 0.6], [0.0, 0.0, 0.0])
    frame = wall(0.7, W, H)
    frame.camera_pose = pose
    world = normals @ pose[:3, :3].T
    out_w = QUIET.apply(frame, rng=0, normals=world)
    assert np.array_equal(np.isnan(out_w.depth), np.isnan(out.depth))
    angles = np.rad2deg(incidence_angles(frame, world))
    assert angles[H // 2, W // 2 - 1] < 5.0 and angles[0, -1] > 80.0


def test_noise_is_deterministic_per_seed_and_leaves_the_input_alone():
    d = np.full((H, W), 0.8, np.float32)
    d[5:20, 8:25] = 0.55
    frame = wall(d, W, H, depth_scale=0.001)
    before = frame.depth.copy()
    model = DepthNoise(dropout=0.05)
    a = model.apply(frame, rng=7)
    b = model.apply(frame, rng=np.random.default_rng(7))
    c = model.apply(frame, rng=8)
    assert np.array_equal(a.depth, b.depth, equal_nan=True)
    assert not np.array_equal(a.depth, c.depth, equal_nan=True)
    assert np.array_equal(frame.depth, before) and a.depth is not frame.depth
    assert a.depth.dtype == np.float32 and a.intrinsics == frame.intrinsics


def test_dropout_range_and_quantisation():
    out = DepthNoise(dropout=0.1, lateral_px=0).apply(wall(0.9, depth_scale=0.001), rng=3)
    missing = np.isnan(out.depth).mean()
    assert missing == pytest.approx(0.1, abs=0.01)
    units = out.depth[np.isfinite(out.depth)].astype(np.float64) / 0.001
    assert np.abs(units - np.rint(units)).max() < 1e-3
    far = DepthNoise(max_depth=2.0, dropout=0).apply(wall(3.0), rng=0)
    assert np.isnan(far.depth).all()


# --- input folders -------------------------------------------------------------------------


def sample_frame(pose=True, seed=0) -> RGBDFrame:
    rng = np.random.default_rng(seed)
    intr = Intrinsics(50.0, 52.0, 19.5, 14.5, W, H, 0.001)
    depth = (0.6 + 0.3 * rng.random((H, W))).astype(np.float32)
    depth[:3, :4] = np.nan
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    p = look_at([0.1 * seed, -0.6, 0.5], [0.0, 0.0, 0.05]) if pose else None
    return RGBDFrame(rgb, depth, intr, p, name="sample")


def test_round_trip_single_view(tmp_path):
    frame = sample_frame()
    write_input(tmp_path / "in", [frame])
    assert sorted(p.name for p in (tmp_path / "in").iterdir()) == [
        "camera_pose.json",
        "depth.png",
        "intrinsics.json",
        "rgb.png",
    ]
    (loaded,) = load_input(tmp_path / "in")
    assert loaded.intrinsics == frame.intrinsics
    assert np.array_equal(loaded.rgb, frame.rgb)
    assert np.array_equal(np.isnan(loaded.depth), np.isnan(frame.depth))
    assert np.nanmax(np.abs(loaded.depth - frame.depth)) <= 0.0005 + 1e-6
    assert np.allclose(loaded.camera_pose, frame.camera_pose, atol=1e-12)
    assert list(tmp_path.iterdir()) == [tmp_path / "in"]  # no temporary folder left behind


def test_round_trip_views_and_overwrite(tmp_path):
    frames = [sample_frame(seed=i) for i in range(3)]
    write_input(tmp_path / "in", [sample_frame(pose=False)])
    with pytest.raises(FileExistsError):
        write_input(tmp_path / "in", frames)
    write_input(tmp_path / "in", frames, overwrite=True)
    loaded = load_input(tmp_path / "in")
    assert [Path(f.name).name for f in loaded] == ["view_000", "view_001", "view_002"]
    for a, b in zip(loaded, frames):
        assert np.allclose(a.camera_pose, b.camera_pose)
        assert np.nanmax(np.abs(a.depth - b.depth)) <= 0.0005 + 1e-6
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in"]
    with pytest.raises(Real2SimError, match="camera_pose"):
        write_input(tmp_path / "other", [sample_frame(), sample_frame(pose=False)])
    assert not (tmp_path / "other").exists()


def test_depth_npy_without_depth_scale_loads(tmp_path):
    frame = sample_frame(pose=False)
    write_input(tmp_path / "in", [frame])
    folder = tmp_path / "in"
    (folder / "depth.png").unlink()
    depth = np.nan_to_num(frame.depth, nan=0.0)
    np.save(folder / "depth.npy", depth)
    info = json.loads((folder / "intrinsics.json").read_text())
    del info["depth_scale"]
    (folder / "intrinsics.json").write_text(json.dumps(info))
    (loaded,) = load_input(folder)
    assert loaded.camera_pose is None
    assert np.array_equal(np.isnan(loaded.depth), np.isnan(frame.depth))
    assert np.nanmax(np.abs(loaded.depth - frame.depth)) < 1e-7


def edit_json(name, change):
    def edit(folder: Path):
        data = json.loads((folder / name).read_text())
        change(data)
        (folder / name).write_text(json.dumps(data))

    return edit


def write_png16(values):
    return lambda folder: cv2.imwrite(str(folder / "depth.png"), values)


def to_npy(scale):
    def edit(folder: Path):
        raw = cv2.imread(str(folder / "depth.png"), cv2.IMREAD_UNCHANGED)
        (folder / "depth.png").unlink()
        np.save(folder / "depth.npy", raw.astype(np.float64) * scale)

    return edit


def set_pose(matrix):
    def edit(folder: Path):
        (folder / "camera_pose.json").write_text(
            json.dumps({"world_from_camera": np.asarray(matrix).tolist()})
        )

    return edit


def pose_scaled():
    m = look_at([0.0, -0.6, 0.5], [0, 0, 0])
    m[:3, :3] *= 1.01
    return m


def pose_mirrored():
    m = look_at([0.0, -0.6, 0.5], [0, 0, 0])
    m[:3, 0] *= -1
    return m


def pose_bad_row():
    m = np.eye(4)
    m[3, 0] = 0.5
    return m


BAD = {
    "rgb missing": (lambda f: (f / "rgb.png").unlink(), "rgb.png", "-", "missing"),
    "depth missing": (lambda f: (f / "depth.png").unlink(), "depth.png", "-", "missing"),
    "intrinsics missing": (
        lambda f: (f / "intrinsics.json").unlink(),
        "intrinsics.json",
        "-",
        "missing",
    ),
    "rgb unreadable": (lambda f: (f / "rgb.png").write_bytes(b"junk"), "rgb.png", "-", "unread"),
    "depth unreadable": (
        lambda f: (f / "depth.png").write_bytes(b"junk"),
        "depth.png",
        "-",
        "unread",
    ),
    "intrinsics unreadable": (
        lambda f: (f / "intrinsics.json").write_text("{fx: 1"),
        "intrinsics.json",
        "-",
        "JSON",
    ),
    "two rgb files": (
        lambda f: (f / "rgb.jpg").write_bytes((f / "rgb.png").read_bytes()),
        "rgb.jpg",
        "-",
        "more than one",
    ),
    "sizes differ": (
        lambda f: cv2.imwrite(str(f / "rgb.png"), np.zeros((H, W + 2, 3), np.uint8)),
        "depth.png",
        "shape",
        "width x height",
    ),
    "size not the intrinsics'": (
        edit_json("intrinsics.json", lambda d: d.update(width=W + 1)),
        "intrinsics.json",
        "width",
        "images' width",
    ),
    "depth all invalid": (
        write_png16(np.zeros((H, W), np.uint16)),
        "depth.png",
        "-",
        "all invalid",
    ),
    "depth 8-bit": (
        lambda f: cv2.imwrite(str(f / "depth.png"), np.full((H, W), 200, np.uint8)),
        "depth.png",
        "-",
        "16-bit",
    ),
    "png scale implausible": (
        edit_json("intrinsics.json", lambda d: d.update(depth_scale=1.0)),
        "depth.png",
        "-",
        "depth_scale",
    ),
    "npy in millimetres": (to_npy(1.0), "depth.npy", "-", "looks like millimetres; divide by 1000"),
    "npy all nan": (
        lambda f: ((f / "depth.png").unlink(), np.save(f / "depth.npy", np.full((H, W), np.nan))),
        "depth.npy",
        "-",
        "all invalid",
    ),
    "npy not 2-D": (
        lambda f: ((f / "depth.png").unlink(), np.save(f / "depth.npy", np.ones((H, W, 2)))),
        "depth.npy",
        "-",
        "2-D",
    ),
    "npy unreadable": (
        lambda f: ((f / "depth.png").unlink(), (f / "depth.npy").write_bytes(b"junk")),
        "depth.npy",
        "-",
        "unreadable",
    ),
    "fx missing": (
        edit_json("intrinsics.json", lambda d: d.pop("fx")),
        "intrinsics.json",
        "fx",
        "missing",
    ),
    "depth_scale missing with png": (
        edit_json("intrinsics.json", lambda d: d.pop("depth_scale")),
        "intrinsics.json",
        "depth_scale",
        "missing",
    ),
    "fy negative": (
        edit_json("intrinsics.json", lambda d: d.update(fy=-5.0)),
        "intrinsics.json",
        "fy",
        "positive",
    ),
    "cx not finite": (
        edit_json("intrinsics.json", lambda d: d.update(cx=float("nan"))),
        "intrinsics.json",
        "cx",
        "finite",
    ),
    "fx a string": (
        edit_json("intrinsics.json", lambda d: d.update(fx="600")),
        "intrinsics.json",
        "fx",
        "number",
    ),
    "height fractional": (
        edit_json("intrinsics.json", lambda d: d.update(height=H + 0.5)),
        "intrinsics.json",
        "height",
        "whole",
    ),
    "pose scaled": (set_pose(pose_scaled()), "camera_pose.json", "world_from_camera", "rigid"),
    "pose mirrored": (
        set_pose(pose_mirrored()),
        "camera_pose.json",
        "world_from_camera",
        "reflection",
    ),
    "pose last row": (
        set_pose(pose_bad_row()),
        "camera_pose.json",
        "world_from_camera",
        "last row",
    ),
    "pose 3x4": (set_pose(np.eye(4)[:3]), "camera_pose.json", "world_from_camera", "shape"),
    "pose key missing": (
        lambda f: (f / "camera_pose.json").write_text('{"pose": []}'),
        "camera_pose.json",
        "world_from_camera",
        "missing",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_names_file_and_field(tmp_path, case):
    edit, file, field, reason = BAD[case]
    folder = write_input(tmp_path / "in", [sample_frame()])
    edit(folder)
    with pytest.raises(Real2SimError) as info:
        load_input(folder)
    err = info.value
    assert Path(err.file).name == file
    assert err.field == field
    assert reason in err.reason
    assert file in str(err) and f": {field}: " in str(err)


def test_views_without_poses_and_mixed_layouts(tmp_path):
    folder = write_input(tmp_path / "in", [sample_frame(seed=0), sample_frame(seed=1)])
    (folder / "view_001" / "camera_pose.json").unlink()
    with pytest.raises(Real2SimError) as info:
        load_input(folder)
    assert info.value.file.endswith(str(Path("view_001") / "camera_pose.json"))
    assert info.value.field == "world_from_camera" and "2 views" in info.value.reason
    # A single view_* folder needs no pose.
    only = write_input(tmp_path / "one", [sample_frame()])
    (tmp_path / "solo").mkdir()
    only.rename(tmp_path / "solo" / "view_0")
    (tmp_path / "solo" / "view_0" / "camera_pose.json").unlink()
    assert load_input(tmp_path / "solo")[0].camera_pose is None
    # Files beside view_* folders: ambiguous.
    write_input(tmp_path / "flat", [sample_frame()])
    (tmp_path / "flat" / "depth.png").rename(folder / "depth.png")
    with pytest.raises(Real2SimError, match="one layout"):
        load_input(folder)
    with pytest.raises(Real2SimError, match="not found"):
        load_input(tmp_path / "nowhere")


def test_read_camera_pose_accepts_a_rigid_transform(tmp_path):
    pose = look_at([0.2, -0.7, 0.4], [0.0, 0.1, 0.05])
    (tmp_path / "camera_pose.json").write_text(json.dumps({"world_from_camera": pose.tolist()}))
    assert np.allclose(read_camera_pose(tmp_path / "camera_pose.json"), pose)
