"""Pose estimates for the executor: ICP from a guess, and registered depth frames of a scene
(each object's pixels from the renderer's ids, or from the project's segmenter)."""

import numpy as np
import pytest
import trimesh

from real2sim.frames import Intrinsics, look_at
from real2sim.registration import register
from real2sim.rgbd_renderer import render
from robot.cameras import SimCamera, scene_camera
from robot.executor import ExecuteConfig, choose_base_pose
from robot.perception import MASKS, RegisteredPoses, pose_surface_error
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


def _camera(scene, truth, seed=0, **kwargs):
    """The executor's camera over ``scene``, its objects at ``truth``'s poses."""
    goals = {o.name: o.initial_pose.as_array() for o in scene.movable}
    base = choose_base_pose(scene, goals)
    targets = np.array([p[:3] for p in goals.values()])
    pose = scene_camera(targets, base, scene.table.top_z)
    return SimCamera(scene, lambda name: truth[name], pose, seed=seed, **kwargs)


def _registered(scene, truth, masks="renderer", seed=0, **kwargs):
    return RegisteredPoses(scene, _camera(scene, truth, seed, **kwargs), masks, seed=seed)


def _assert_found(perceive, scene, truth, surface: float, position: float) -> None:
    """Every movable object's estimate within ``surface`` (ADD-S) and ``position`` (m)."""
    for obj in scene.movable:
        estimate = perceive(obj.name)
        error = pose_surface_error(obj.visual, estimate, truth[obj.name])
        assert error < surface, (obj.name, error)
        assert np.linalg.norm(estimate[:3] - truth[obj.name][:3]) < position, obj.name


@pytest.mark.parametrize("masks", MASKS)
def test_registered_poses_track_moved_and_fallen_objects(stacking, masks):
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
    perceive = _registered(scene, truth, masks, seed=1)
    perceive.look()
    _assert_found(perceive, scene, truth, surface=0.002, position=0.005)
    # the looks record what was seen and how well it fitted
    assert {look["name"] for look in perceive.looks} >= {o.name for o in scene.movable}
    assert all(look["points"] >= 50 and look["fitness"] > 0.9 for look in perceive.looks)
    if masks == "segmenter":  # one segment each, found by the segmenter, not the renderer
        assert all(look["segments"] == 3 for look in perceive.looks)
        assert {look["source"] for look in perceive.looks} <= {"segment", "refound"}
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


def test_an_object_believed_in_the_air_is_refound_where_it_fell(stacking):
    """A drop: the executor expects the object at its release pose, 40 cm up and 25 cm from
    where it came to rest (it bounced off its target); the look before the next pick finds it
    on the table instead of keeping it in the air, where the planner would avoid a phantom.
    """
    scene = stacking
    truth = {o.name: o.initial_pose.as_array() for o in scene.objects}
    perceive = _registered(scene, truth, "segmenter", depth_noise=None)
    perceive.look()
    aloft = truth["camera_box"] + [0.25, 0.0, 0.4, 0, 0, 0, 0]
    perceive.expect("camera_box", aloft)
    perceive.look("lift")  # with an object in the hand, one in the air may be held: kept
    assert np.array_equal(perceive("camera_box"), aloft)
    perceive.expect("camera_box", aloft)
    perceive.look("pick")
    found = perceive("camera_box")
    assert perceive.looks[-1]["source"] == "refound"
    assert np.linalg.norm(found[:3] - truth["camera_box"][:3]) < 0.005
    box = scene.object("camera_box").visual
    assert pose_surface_error(box, found, truth["camera_box"]) < 0.003
    # fallen out of every look: believed where it would rest under the release, not aloft
    truth["camera_box"] = truth["camera_box"] + [5.0, 0, 0, 0, 0, 0, 0]
    perceive.expect("camera_box", aloft)
    perceive.look("pick")
    lowered = perceive("camera_box")
    assert not perceive.seen("camera_box")
    np.testing.assert_allclose(lowered, aloft - [0, 0, 0.4, 0, 0, 0, 0], atol=1e-6)


def test_execute_config_refuses_unknown_perception():
    with pytest.raises(ValueError, match="valid: exact, registered, segmented"):
        ExecuteConfig(perception="lidar")
    with pytest.raises(ValueError, match="exact poses only"):
        ExecuteConfig(perception="registered", perception_noise=(0.01, 0.02))


def _stacked(scene, offset):
    """The tape roll standing on the camera box, turned, ``offset`` (x, y) off the box's centre."""
    truth = {o.name: o.initial_pose.as_array() for o in scene.objects}
    box, roll = scene.object("camera_box"), scene.object("tape_roll")
    on_top = truth["camera_box"].copy()
    on_top[2] += box.visual.bounds[1][2] - roll.visual.bounds[0][2]
    truth["tape_roll"] = on_top.copy()
    truth["tape_roll"][:2] += offset
    truth["tape_roll"][3:] = trimesh.transformations.quaternion_about_axis(0.3, [0, 0, 1])
    return truth, on_top


@pytest.mark.parametrize("merged", [False, True], ids=["own colours", "one colour"])
def test_segmented_poses_of_a_roll_stacked_on_a_box(stacking, merged):
    """A roll put on a box, 1 cm from where the executor meant it: both poses within a mm.

    In their own colours the segmenter splits the two by colour; in one colour it sees the
    tower as one segment, which is split between them point by point."""
    scene = stacking
    truth, meant = _stacked(scene, [0.008, -0.005])
    camera = _camera(scene, truth, seed=1)
    if merged:
        camera.colors[3] = camera.colors[1]  # the roll (object 3) in the box's colour
    perceive = RegisteredPoses(scene, camera, "segmenter", seed=1)
    perceive.expect("tape_roll", meant)  # where the executor placed it
    perceive.look()
    _assert_found(perceive, scene, truth, surface=0.001, position=0.003)
    looks = {look["name"]: look for look in perceive.looks}
    assert looks["glass_bottle"]["source"] == "segment"
    if merged:
        assert looks["camera_box"]["segments"] == 2
        assert looks["camera_box"]["source"] == looks["tape_roll"]["source"] == "split"
    else:
        assert looks["camera_box"]["segments"] == 3
        assert looks["camera_box"]["source"] == looks["tape_roll"]["source"] == "segment"


def test_segmented_poses_keep_their_estimates_when_nothing_is_seen(stacking):
    scene = stacking
    truth = {o.name: o.initial_pose.as_array() for o in scene.objects}
    perceive = _registered(scene, truth, "segmenter", depth_noise=None)
    perceive.look()
    before = {o.name: perceive(o.name) for o in scene.objects}
    for name in truth:  # every object off the table: the segmenter finds nothing to give
        truth[name] = truth[name] + [5.0, 0, 0, 0, 0, 0, 0]
    perceive.look()
    for name, pose in before.items():
        assert np.array_equal(perceive(name), pose)
    last = perceive.looks[-1]
    assert last["segments"] == 0 and last["points"] == 0 and "no object" in last["reason"]


def test_renderer_masks_are_of_the_executors_own_scene(stacking):
    truth = {o.name: o.initial_pose.as_array() for o in stacking.objects}
    camera = _camera(stacking, truth)
    other = load_scene(builtin_scene_dir("dominoes"))
    with pytest.raises(ValueError, match="renderer's masks number the camera's objects"):
        RegisteredPoses(other, camera, "renderer")
    with pytest.raises(ValueError, match="valid: renderer, segmenter"):
        RegisteredPoses(stacking, camera, "instances")
    # the same scene loaded twice is the same scene
    RegisteredPoses(load_scene(builtin_scene_dir("stacking")), camera, "renderer")


def test_a_knocked_object_takes_the_segment_nobody_holds(stacking):
    scene = stacking
    truth = {o.name: o.initial_pose.as_array() for o in scene.objects}
    # knocked 15 cm: its surface now stands 5 cm clear of where it was believed to be (outside
    # the 3 cm gate, inside the 10 cm a lost object looks)
    truth["tape_roll"] = truth["tape_roll"] + [0.15, 0.02, 0, 0, 0, 0, 0]
    perceive = _registered(scene, truth, "segmenter", depth_noise=None)
    perceive.look()
    roll = scene.object("tape_roll")
    estimate = perceive("tape_roll")
    assert pose_surface_error(roll.visual, estimate, truth["tape_roll"]) < 0.002
    assert perceive.looks[-1]["source"] == "refound"
