"""Pose estimates for the executor: ICP from a guess, and registered depth frames of a scene."""

import numpy as np
import pytest
import trimesh

from real2sim.frames import Intrinsics, look_at
from real2sim.registration import register
from real2sim.rgbd_renderer import render
from robot.executor import ExecuteConfig, choose_base_pose
from robot.perception import RegisteredPoses, pose_surface_error, scene_camera
from simify_gym.builtin import builtin_scene_dir
from simify_scene.geometry import euler_to_quat, matrix_to_pose, pose_to_matrix, quat_angle
from simify_scene.scene_format import load_scene

SMALL = Intrinsics(fx=300.0, fy=300.0, cx=160.0, cy=120.0, width=320, height=240)


def _pose(p, rpy) -> np.ndarray:
    return np.array([*p, *euler_to_quat(np.asarray(rpy, dtype=float))])


def test_register_from_a_guess_finds_a_box_lying_on_its_side():
    box = trimesh.creation.box((0.12, 0.05, 0.03))
    truth = _pose([0.02, -0.01, 0.06], [np.pi / 2, 0.0, 0.4])  # stood on its long side
    placed = box.copy().apply_transform(pose_to_matrix(truth))
    eye = look_at([0.35, -0.35, 0.45], [0.0, 0.0, 0.05])
    frame = render([placed], SMALL, eye).frame
    points = frame.points_world()
    guess = _pose([0.035, 0.005, 0.05], [np.pi / 2 + 0.08, 0.05, 0.5])  # 2 cm, ~0.1 rad off
    fit = register(box, points, initial=pose_to_matrix(guess), yaw_starts=1)
    found = matrix_to_pose(fit.transform)
    assert fit.fitness > 0.95
    assert np.linalg.norm(found[:3] - truth[:3]) < 0.002
    assert pose_surface_error(box, found, truth) < 0.001
    # the default starts assume an upright mesh: they do not find it on its side
    upright = register(box, points)
    assert pose_surface_error(box, matrix_to_pose(upright.transform), truth) > 0.003
    with pytest.raises(ValueError, match="initial"):
        register(box, points, initial=np.eye(3))


def test_pose_surface_error_is_zero_for_a_symmetric_twin():
    box = trimesh.creation.box((0.1, 0.06, 0.04))
    pose = _pose([0.1, 0.2, 0.02], [0.0, 0.0, 0.3])
    turned = _pose([0.1, 0.2, 0.02], [0.0, 0.0, 0.3 + np.pi])  # looks the same
    assert quat_angle(pose[3:], turned[3:]) == pytest.approx(np.pi)
    assert pose_surface_error(box, turned, pose) < 1e-4
    shifted = pose.copy()
    shifted[0] += 0.01
    assert pose_surface_error(box, shifted, pose) > 0.002


@pytest.fixture(scope="module")
def stacking():
    return load_scene(builtin_scene_dir("stacking"))


def _registered(scene, truth, **kwargs):
    goals = {o.name: o.initial_pose.as_array() for o in scene.movable}
    base = choose_base_pose(scene, goals)
    targets = np.array([p[:3] for p in goals.values()])
    camera = scene_camera(targets, base, scene.table.top_z)
    return RegisteredPoses(scene, lambda name: truth[name], camera, **kwargs)


def test_registered_poses_track_moved_and_fallen_objects(stacking):
    scene = stacking
    rng = np.random.default_rng(0)
    truth = {}
    for obj in scene.objects:  # every object moved 1-2 cm and turned a little from the scene's
        pose = obj.initial_pose.as_array().copy()
        pose[:2] += rng.uniform(-0.02, 0.02, 2)
        pose[3:] = trimesh.transformations.quaternion_about_axis(0.1, [0, 0, 1])
        truth[obj.name] = pose
    bottle = scene.object("glass_bottle")
    low, high = bottle.visual.bounds
    radius = (high[0] - low[0]) / 2  # fallen over: lying on its side on the table
    fallen = _pose([*truth["glass_bottle"][:2], scene.table.top_z + radius], [np.pi / 2, 0, 0])
    fallen[:3] -= pose_to_matrix(fallen)[:3, :3] @ ((low + high) / 2 * [1, 1, 0])
    truth["glass_bottle"] = fallen
    perceive = _registered(scene, truth, seed=1)
    perceive.look()
    for obj in scene.movable:
        estimate = perceive(obj.name)
        error = pose_surface_error(obj.visual, estimate, truth[obj.name])
        assert error < 0.002, (obj.name, error)
        assert np.linalg.norm(estimate[:3] - truth[obj.name][:3]) < 0.005, obj.name
    # the looks record what was seen and how well it fitted
    assert {look["name"] for look in perceive.looks} >= {o.name for o in scene.movable}
    assert all(look["points"] >= 50 and look["fitness"] > 0.9 for look in perceive.looks)
    # the same frame answers twice the same; a new look draws new sensor noise
    first = perceive("camera_box")
    assert np.array_equal(first, perceive("camera_box"))


def test_an_object_out_of_view_keeps_its_last_estimate(stacking):
    scene = stacking
    truth = {o.name: o.initial_pose.as_array() for o in scene.objects}
    perceive = _registered(scene, truth, depth_noise=None)
    perceive.look()
    before = perceive("tape_roll")
    truth["tape_roll"] = truth["tape_roll"] + [5.0, 0, 0, 0, 0, 0, 0]  # off the table, unseen
    perceive.look()
    assert np.array_equal(perceive("tape_roll"), before)
    assert perceive.looks[-1]["points"] == 0
    # a hint of where it was put becomes the estimate of an unseen object
    perceive.expect("tape_roll", truth["tape_roll"])
    perceive.look()
    assert np.allclose(perceive("tape_roll"), truth["tape_roll"])


def test_execute_config_refuses_unknown_perception():
    with pytest.raises(ValueError, match="valid: exact, registered"):
        ExecuteConfig(perception="lidar")
    with pytest.raises(ValueError, match="exact poses only"):
        ExecuteConfig(perception="registered", perception_noise=(0.01, 0.02))
