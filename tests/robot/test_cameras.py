"""The executor's cameras behind one interface: saved captures, a RealSense, the rendered one."""

import json
import sys
import types

import numpy as np
import pytest

from real2sim.frames import Intrinsics
from real2sim.inputs import write_input
from robot.camera_sources import (
    Camera,
    CameraError,
    CameraUnavailable,
    FolderCamera,
    RealSenseCamera,
    RenderedCamera,
    make_camera,
)
from robot.cameras import default_camera_pose
from robot.executor import choose_base_pose
from robot.perception import RegisteredPoses, pose_surface_error
from tests.robot.test_executor import GOAL, box_scene

SMALL = Intrinsics(fx=300.0, fy=300.0, cx=160.0, cy=120.0, width=320, height=240)


def _box_at(scene, dx: float) -> np.ndarray:
    pose = scene.object("box").initial_pose.as_array()
    pose[0] += dx
    return pose


def _rendered(scene, poses: list[np.ndarray]) -> list:
    """Frames of the box scene by the project's renderer, the box at each of ``poses``."""
    goals = {"box": np.array([*GOAL, 1.0, 0.0, 0.0, 0.0])}
    where = default_camera_pose(scene, goals, choose_base_pose(scene, goals))
    frames = []
    for pose in poses:
        camera = RenderedCamera(scene, lambda name, p=pose: p, where, SMALL, depth_noise=None)
        frames.append(camera.capture())
    return frames


@pytest.fixture()
def captures(tmp_path):
    """Two looks saved as capture folders (written out of order), the box 3 cm apart."""
    scene = box_scene(tmp_path)
    poses = [_box_at(scene, 0.0), _box_at(scene, 0.03)]
    frames = _rendered(scene, poses)
    folder = tmp_path / "captures"
    write_input(folder / "look_001", [frames[1]])
    write_input(folder / "look_000", [frames[0]])
    (folder / "notes").mkdir()  # not a capture: passed over
    return scene, folder, frames, poses


def test_a_folder_camera_hands_out_its_captures_in_order_then_runs_out(captures):
    scene, folder, frames, _ = captures
    camera = make_camera(str(folder))
    assert isinstance(camera, FolderCamera) and isinstance(camera, Camera)
    for rendered in frames:
        frame = camera.capture()
        assert np.allclose(frame.camera_pose, rendered.camera_pose)
        assert np.array_equal(frame.rgb, rendered.rgb)
        both = frame.valid & rendered.valid
        assert both.sum() > 0.9 * rendered.valid.sum()
        assert np.abs(frame.depth[both] - rendered.depth[both]).max() <= 0.0005  # mm PNG
        assert frame.points_world().shape[1] == 3  # world frame: the capture's camera_pose
    with pytest.raises(CameraError, match=f"{folder}: out of captures: all 2 were used"):
        camera.capture()
    camera.close()
    # a capture folder alone is one look
    single = FolderCamera(folder / "look_000")
    single.capture()
    with pytest.raises(CameraError, match="out of captures: all 1"):
        single.capture()


def test_a_folder_camera_refuses_what_is_no_look(captures, tmp_path):
    _, folder, frames, _ = captures
    (folder / "look_000" / "camera_pose.json").unlink()
    with pytest.raises(CameraError, match="camera_pose.json: missing"):
        FolderCamera(folder).capture()
    with pytest.raises(CameraError, match="no capture folders"):
        FolderCamera(folder / "notes")
    with pytest.raises(CameraError, match="unknown camera 'lidar'"):
        make_camera("lidar")
    with pytest.raises(ValueError, match="captures carry their own camera_pose.json"):
        make_camera(str(folder), camera_pose=np.eye(4))
    with pytest.raises(ValueError, match="the sim camera needs its pose"):
        make_camera("sim")


def test_registered_poses_follow_the_box_through_saved_captures(captures):
    scene, folder, _, poses = captures
    perceive = RegisteredPoses(scene, FolderCamera(folder), "segmenter")
    for truth in poses:  # the second look starts from the first's estimate, 3 cm off
        perceive.look("pick")
        estimate = perceive("box")
        assert pose_surface_error(scene.object("box").visual, estimate, truth) < 0.002
        assert np.linalg.norm(estimate[:3] - truth[:3]) < 0.004
    looks = perceive.looks
    assert [k["look"] for k in looks] == [1, 2] and {k["purpose"] for k in looks} == {"pick"}
    assert all(k["fitness"] > 0.95 and 0 < k["rmse"] < 0.002 for k in looks)
    with pytest.raises(ValueError, match="rendered frames only"):
        RegisteredPoses(scene, FolderCamera(folder), "renderer")


def test_the_realsense_camera_names_its_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # as if not installed
    with pytest.raises(CameraUnavailable, match=r"pip install 'simify\[realsense\]'"):
        RealSenseCamera(tmp_path / "camera_pose.json")
    with pytest.raises(ValueError, match="the realsense camera needs its pose"):
        make_camera("realsense")


def _fake_pyrealsense2(raw_depth: np.ndarray, rgb: np.ndarray) -> types.ModuleType:
    """The few pyrealsense2 calls the camera makes, answering one colour-aligned frame pair."""
    h, w = raw_depth.shape
    k = types.SimpleNamespace(fx=610.0, fy=611.0, ppx=321.5, ppy=239.0, width=w, height=h)
    colour = types.SimpleNamespace(
        get_data=lambda: rgb,
        profile=types.SimpleNamespace(as_video_stream_profile=lambda: types.SimpleNamespace(
            intrinsics=k)),
    )  # fmt: skip
    depth = types.SimpleNamespace(get_data=lambda: raw_depth)
    aligned = types.SimpleNamespace(get_depth_frame=lambda: depth, get_color_frame=lambda: colour)
    rs = types.ModuleType("pyrealsense2")
    rs.stream = types.SimpleNamespace(depth="depth", color="color")
    rs.format = types.SimpleNamespace(z16="z16", rgb8="rgb8")
    rs.log = []

    class Pipeline:
        def start(self, config):
            rs.log.append(("start", tuple(config.streams)))
            sensor = types.SimpleNamespace(get_depth_scale=lambda: 0.001)
            device = types.SimpleNamespace(first_depth_sensor=lambda: sensor)
            return types.SimpleNamespace(get_device=lambda: device)

        def wait_for_frames(self):
            rs.log.append("wait")
            return "frames"

        def stop(self):
            rs.log.append("stop")

    class Config:
        def __init__(self):
            self.streams = []

        def enable_stream(self, *stream):
            self.streams.append(stream)

    class Align:
        def __init__(self, to):
            assert to == "color"  # depth aligned to the colour image

        def process(self, frames):
            return aligned

    rs.pipeline, rs.config, rs.align = Pipeline, Config, Align
    return rs


def test_the_realsense_camera_gives_colour_aligned_metres_in_the_world(monkeypatch, tmp_path):
    raw = np.full((48, 64), 800, dtype=np.uint16)
    raw[:4] = 0  # no measurement
    rgb = np.zeros((48, 64, 3), dtype=np.uint8)
    rs = _fake_pyrealsense2(raw, rgb)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    pose = np.eye(4)
    pose[:3, 3] = [0.5, 0.0, 0.6]
    path = tmp_path / "camera_pose.json"
    path.write_text(json.dumps({"world_from_camera": pose.tolist()}))
    camera = make_camera("realsense", camera_pose=path)
    assert isinstance(camera, RealSenseCamera)
    assert rs.log[0] == ("start", (("depth", 640, 480, "z16", 30), ("color", 640, 480, "rgb8", 30)))
    assert rs.log.count("wait") == 15  # the auto-exposure settles
    frame = camera.capture()
    assert rs.log.count("wait") == 15 + 5  # buffered frames dropped: a look is of now
    assert np.isnan(frame.depth[:4]).all() and np.allclose(frame.depth[4:], 0.8)
    k = frame.intrinsics
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (610.0, 611.0, 321.5, 239.0, 64, 48)
    assert np.allclose(frame.camera_pose, pose)
    assert np.allclose(frame.points_world()[:, 2], 0.6 + 0.8)  # looking along world z
    camera.close()
    camera.close()
    assert rs.log.count("stop") == 1
    with pytest.raises(CameraError, match="closed"):
        camera.capture()
