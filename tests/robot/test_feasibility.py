"""The feasibility check plans what the executor plans, and agrees with it, moving nothing."""

import numpy as np

from robot.drivers import make_driver
from robot.executor import Executor
from robot.feasibility import check_plan
from tests.robot.test_executor import GOAL, box_scene, plan_for


def test_a_plan_the_executor_can_carry_out_is_feasible(tmp_path):
    scene = box_scene(tmp_path)
    plan = plan_for(scene, GOAL)
    found = check_plan(scene, plan)
    assert found.ok and found.failure == ""
    (box,) = found.objects
    assert box["name"] == "box" and box["ok"] and box["grasps"][2] >= 1
    assert found.to_dict()["ok"] is True
    report = Executor(scene, make_driver("sim"), log=None).run(plan)
    assert report.objects[0].ok  # the executor agrees: it places it


def test_a_goal_in_the_table_is_not_feasible_and_names_the_object(tmp_path):
    scene = box_scene(tmp_path)
    sunk = plan_for(scene, [GOAL[0], GOAL[1], -0.05])  # 7.5 cm into the table
    found = check_plan(scene, sunk)
    assert not found.ok
    assert found.failure == "box: no collision-free, reachable grasp"
    sampled, free, tried = found.objects[0]["grasps"]
    assert sampled > 0 and free == 0 and tried == 0
    # the executor fails the same way, at planning
    report = Executor(scene, make_driver("dry-run", path=tmp_path / "t.json"), log=None).run(sunk)
    assert report.objects[0].stage == "planning"
    assert report.objects[0].reason == "no collision-free, reachable grasp"


def test_an_arm_too_far_away_is_not_feasible(tmp_path):
    from robot.executor import base_pose

    scene = box_scene(tmp_path)
    far = base_pose(1.6, 0.0, np.pi)  # 1.6 m from the box: beyond the Panda's 0.85 m reach
    found = check_plan(scene, plan_for(scene, GOAL), base_pose=far)
    assert not found.ok and found.failure.startswith("box: ")
