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


def two_box_scene(tmp_path):
    """``box`` of :func:`box_scene` and a second one, ``box_b``, 10 cm beside it."""
    import copy
    import json

    import trimesh

    from simify_scene.scene_format import load_scene
    from simify_scene.scene_writer import write_scene_dir

    spec = json.loads((box_scene(tmp_path).root / "scene.json").read_text())
    second = copy.deepcopy(spec["objects"][0])
    second["name"], second["initial_pose"]["p"] = "box_b", [0.1, -0.15, 0.025]
    spec["objects"].append(second)
    spec["name"] = "two_boxes"
    mesh = {"box.obj": trimesh.creation.box((0.05, 0.05, 0.05))}
    return load_scene(write_scene_dir(tmp_path / "two_boxes", spec, mesh))


def overlapping_plan(scene):
    """``box`` to GOAL, then ``box_b`` 3.5 cm beside it: 1.5 cm inside it."""
    plan = plan_for(scene, GOAL)
    inside = [GOAL[0] + 0.035, GOAL[1], GOAL[2]]
    plan["order"] = ["box", "box_b"]
    plan["objects"].append({"name": "box_b", "goal_pose": {"p": inside, "q": [1.0, 0, 0, 0]}})
    return plan


def test_a_goal_inside_an_earlier_object_fails_at_its_first_grasp_from_every_base(tmp_path):
    scene = two_box_scene(tmp_path)
    found = check_plan(scene, overlapping_plan(scene), base_tries=3)
    assert not found.ok and found.goal_blocked
    first, second = found.objects
    assert first["ok"] and not second["ok"]
    assert second["reason"].startswith("planning (pre_place): line collides")
    assert "the goal puts box_b into what is there" in second["reason"]
    sampled, free, tried = second["grasps"]
    assert free > 8 and tried == 1  # no other grasp is tried: none moves the box another way


def test_a_dry_run_plans_around_the_objects_where_it_let_them_go(tmp_path):
    """The dry-run driver reports every object where it started; the executor plans the second
    box around the first at its goal (else the second goal looks free, and "placed").
    """
    scene = two_box_scene(tmp_path)
    driver = make_driver("dry-run", path=tmp_path / "traj.json")
    report = Executor(scene, driver, log=None).run(overlapping_plan(scene))
    first, second = report.objects
    assert first.ok and driver.object_pose("box")[1] == -0.15  # the driver moved nothing
    assert not second.ok and second.stage == "planning"
    assert "the goal puts box_b into what is there" in second.reason


def test_a_plan_for_the_franka_driver_is_checked_inside_its_workspace_box(tmp_path):
    # The Franka driver's planner keeps the TCP inside its workspace box (less its margins),
    # so a check for that driver plans inside the same box: a goal whose hover 10 cm above it
    # leaves the box plans without the box and not with it.
    from robot.drivers.franka import DEFAULT_WORKSPACE, planner_tcp_box
    from robot.execute_config import ExecuteConfig

    scene = box_scene(tmp_path)
    config = ExecuteConfig(rank_pool=40)  # IK for the best 40 grasps only: a refusal in ~3 s
    high = plan_for(scene, [GOAL[0], GOAL[1], 0.45])  # the box let go 45 cm up
    assert check_plan(scene, high, config=config).ok
    low, top = (np.array(c, dtype=float) for c in DEFAULT_WORKSPACE)
    top[2] = 0.52  # the box's hover TCP is above it, the ready pose's (0.49 m) under it
    box = planner_tcp_box((low, top))
    found = check_plan(scene, high, config=config, tcp_box=box)
    assert not found.ok and found.failure == "box: no collision-free, reachable grasp"
    assert check_plan(scene, plan_for(scene, GOAL), config=config, tcp_box=box).ok
    _, default_high = planner_tcp_box()
    assert np.allclose(default_high, np.array(DEFAULT_WORKSPACE[1]) - 0.015)  # 5 mm + 1 cm in
