"""The arm in the rendered camera and out of the frames the executor segments: the rendered
camera draws the simulated Panda where its links are, and the self filter, from the planner's
kinematics at the arm's joints, removes exactly the pixels that see it."""

import numpy as np
import pytest

from robot.camera_sources import RenderedCamera
from robot.cameras import default_camera_pose
from robot.drivers.sim import SimDriver
from robot.executor import choose_base_pose
from robot.pick_planning import READY
from robot.planning import Planner
from robot.self_filter import without_arm
from tests.robot.test_executor import GOAL, box_scene


@pytest.fixture(scope="module")
def arm_view(tmp_path_factory):
    """The box scene with the simulated arm bent over the box, and a camera seeing both."""
    scene = box_scene(tmp_path_factory.mktemp("arm"))
    goals = {"box": np.array([*GOAL, 1.0, 0.0, 0.0, 0.0])}
    base = choose_base_pose(scene, goals)
    driver = SimDriver(base_pose=base)
    q = READY + np.array([0.3, 0.5, 0.0, 0.4, 0.0, -0.2, 0.0])  # reaching out, over the table
    driver.start(scene, q)
    camera = RenderedCamera.of_world(driver, scene, default_camera_pose(scene, goals, base))
    frame = camera.capture()
    yield scene, driver, Planner(base), q, frame, camera.instance
    driver.close()


def test_the_planners_kinematics_put_every_link_where_the_simulation_has_it(arm_view):
    _, driver, planner, q, _, _ = arm_view
    simulated = driver.link_poses()
    modelled = planner.link_poses(driver.qpos(), driver.gripper_width())
    for name in ("panda_link3", "panda_link5", "panda_hand", "panda_leftfinger"):
        assert np.linalg.norm(modelled[name][:3] - simulated[name][:3]) < 2e-3, name


def test_the_camera_draws_the_arm_and_the_filter_removes_only_it(arm_view):
    scene, driver, planner, q, frame, instance = arm_view
    arm_pixels = frame.valid & (instance == -1)  # the arm: no object, no table, but depth
    assert arm_pixels.sum() > 2000
    links = planner.link_poses(driver.qpos(), driver.gripper_width())
    filtered = without_arm(frame, links)
    assert not (filtered.valid & arm_pixels).any()  # every pixel of the arm dropped
    # the table and the box where the arm does not hide them: nearly all kept
    others = frame.valid & (instance >= 0)
    kept = (filtered.valid & others).sum() / others.sum()
    assert kept > 0.97
    box = frame.valid & (instance == 1)
    assert (filtered.valid & box).sum() >= 0.95 * box.sum()
    # a frame whose camera is unknown cannot be filtered: left as it is
    import dataclasses

    unposed = dataclasses.replace(frame, camera_pose=None)
    assert without_arm(unposed, links) is unposed
