"""The grasp surface and the half-turn twins of a goal (robot.object_shape), and their use.

The twins are checked where they matter: a flat roll put upside down has no grasp the arm can
hold at both ends (a side grasp 2.5 cm over the table), and planning it to its upright twin
works; the executor then puts it there in SAPIEN and reports what it did.
"""

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from robot.drivers.sim import SimDriver
from robot.execute_config import ExecuteConfig
from robot.executor import Executor
from robot.feasibility import check_plan
from robot.grasps import sample_grasps
from robot.object_shape import equivalent_goals, grasp_surface, half_turn_symmetries
from simify_gym.builtin import builtin_scene_dir
from simify_scene.scene_format import ObjectSpec, Pose, load_scene


def _spec(visual, parts=None, com=None, name="thing") -> ObjectSpec:
    return ObjectSpec(
        name=name, role="graspable", visual_mesh=Path("thing.obj"), collision_mesh=None,
        mass=0.1, density=None, center_of_mass=com, friction=0.8, restitution=0.0,
        initial_pose=Pose((0.0, 0.0, 0.05), (1.0, 0.0, 0.0, 0.0)), visual=visual,
        convex_parts=tuple(parts if parts is not None else [visual.convex_hull]),
    )  # fmt: skip


def _turned(mesh: trimesh.Trimesh, yaw_deg: float) -> trimesh.Trimesh:
    out = mesh.copy()
    out.apply_transform(trimesh.transformations.rotation_matrix(np.radians(yaw_deg), [0, 0, 1]))
    return out


def test_an_open_shell_is_grasped_on_the_union_of_its_convex_parts():
    """What a view-only (TSDF) reconstruction gives: the faces the camera saw, closed parts."""
    can = trimesh.creation.cylinder(radius=0.03, height=0.09, sections=48)
    normals = can.face_normals  # a camera at -y, above: the front half and the top are seen
    seen = (normals[:, 1] < -0.05) & (normals[:, 2] > -0.5) | (normals[:, 2] > 0.5)
    shell = can.submesh([np.flatnonzero(seen)], append=True)
    halves = [
        trimesh.convex.convex_hull(can.vertices[can.vertices[:, 0] <= 1e-9]),
        trimesh.convex.convex_hull(can.vertices[can.vertices[:, 0] >= -1e-9]),
    ]
    spec = _spec(shell, halves)
    surface = grasp_surface(spec)
    assert surface is not shell and surface.is_watertight
    assert np.allclose(surface.bounds, can.bounds, atol=1e-6)  # the two halves, fused
    on_shell = sample_grasps(shell, num_samples=300, seed=0)
    on_surface = sample_grasps(surface, num_samples=300, seed=0)
    assert len(on_surface) > 5 * max(1, len(on_shell)), (len(on_shell), len(on_surface))
    # a closed visual mesh is grasped as it is
    closed = _spec(can)
    assert grasp_surface(closed) is can


@pytest.mark.parametrize("yaw", [0.0, 30.0])
def test_half_turns_of_a_box_a_can_and_a_cup(yaw):
    box = _turned(trimesh.creation.box((0.08, 0.05, 0.12)), yaw)  # a frame turned against it
    turns = {s.axis for s in half_turn_symmetries(_spec(box))}
    assert "z" in turns and len(turns) == 3, turns  # z, and the box's own two other axes
    can = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=64)
    assert {"x", "y", "z"} <= {s.axis for s in half_turn_symmetries(_spec(can))}
    cup = trimesh.creation.cone(radius=0.04, height=0.1, sections=64)  # wider at the bottom
    assert {s.axis for s in half_turn_symmetries(_spec(cup))} == {"z"}
    # a can weighted at one end does not balance the same upside down
    heavy = _spec(can, com=(0.0, 0.0, -0.02))
    assert {s.axis for s in half_turn_symmetries(heavy)} == {"z"}


def test_a_mug_has_no_half_turn():
    body = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=64)
    handle = trimesh.creation.box((0.03, 0.015, 0.04))
    handle.apply_translation((0.055, 0.0, 0.025))  # above the middle
    mug = trimesh.util.concatenate([body, handle])
    assert half_turn_symmetries(_spec(mug)) == []


def _pose(quat_wxyz, z=0.05) -> np.ndarray:
    return np.array([0.0, 0.0, z, *quat_wxyz])


def test_a_goal_upside_down_prefers_its_upright_twin_and_a_turned_goal_stays():
    can = _spec(trimesh.creation.cylinder(radius=0.03, height=0.1, sections=64))
    turns = half_turn_symmetries(can)
    pick = _pose((1.0, 0.0, 0.0, 0.0))
    flipped = Rotation.from_euler("xz", [np.pi, 0.4])  # upside down and turned
    goal = _pose(np.roll(flipped.as_quat(), 1), z=0.2)
    options = equivalent_goals(goal, pick, turns)
    first, axis = options[0]
    assert axis in ("x", "y")
    up = Rotation.from_quat(np.roll(first[3:], -1)).apply([0.0, 0.0, 1.0])
    assert up[2] > 0.999  # upright
    assert np.allclose(first[:3], goal[:3], atol=1e-9)  # the same place (the can's centre)
    # a goal only turned about the vertical keeps the plan's own goal first
    yawed = _pose(np.roll(Rotation.from_euler("z", np.pi).as_quat(), 1))
    assert equivalent_goals(yawed, pick, turns)[0][1] == ""


@pytest.fixture(scope="module")
def stacking():
    return load_scene(builtin_scene_dir("stacking"))


def _flip_plan(scene, name="tape_roll", goal_xy=(0.0, -0.1)):
    start = scene.object(name).initial_pose.as_array()
    goal = {"p": [*goal_xy, float(start[2]) + 0.003], "q": [0.0, 1.0, 0.0, 0.0]}  # upside down
    return {
        "order": [name],
        "objects": [{"name": name, "goal_pose": goal}],
        "expected": {"task_score_mean": 10.0},
    }


def test_a_roll_put_upside_down_plans_only_through_its_twin(stacking):
    plan = _flip_plan(stacking)
    plain = check_plan(stacking, plan, config=ExecuteConfig(symmetric_goals=0))
    assert not plain.ok and "no collision-free, reachable grasp" in plain.failure
    twin = check_plan(stacking, plan, config=ExecuteConfig(symmetric_goals=2))
    assert twin.ok, twin.failure
    assert twin.objects[0]["symmetry"] in ("x", "y")
    # with no free grasp the planner sampled DENSER times the contacts before it gave up
    sampled_plain, sampled_twin = plain.objects[0]["grasps"][0], twin.objects[0]["grasps"][0]
    assert sampled_plain > 2 * sampled_twin, (sampled_plain, sampled_twin)


def test_the_executor_puts_the_roll_down_upright_and_says_so(stacking):
    driver = SimDriver()
    report = Executor(stacking, driver, log=None).run(_flip_plan(stacking))
    roll = report.objects[0]
    assert roll.ok, roll.reason
    assert roll.symmetry in ("x", "y") and roll.to_dict()["symmetry"] == roll.symmetry
    assert roll.position_error < 0.01  # released at its twin's goal
    goal = np.asarray(roll.to_dict()["goal_pose"])
    assert np.allclose(goal[:2], [0.0, -0.1], atol=1e-6)
    final = np.asarray(driver.snapshots()[-1].objects["tape_roll"], dtype=float)
    assert np.linalg.norm(final[:2] - goal[:2]) < 0.02, final
    up = Rotation.from_quat(np.roll(final[3:], -1)).apply([0.0, 0.0, 1.0])
    assert up[2] > 0.99, final  # it stands as it stood: upright


def test_no_grasp_narrower_than_the_minimum_is_planned(stacking):
    """A tape roll's 1-1.5 cm wall is still grasped; nothing under MIN_GRASP_WIDTH is."""
    from robot.pick_planning import MIN_GRASP_WIDTH, _GraspPool

    roll = stacking.object("tape_roll")
    pool = _GraspPool(roll, ExecuteConfig(), failed=())
    widths = np.array([g.width for g in pool.grasps + pool.denser()])
    assert widths.min() >= MIN_GRASP_WIDTH
    assert np.mean(widths < 0.016) > 0.5  # the wall grasps


def test_a_pose_registered_inside_the_table_is_raised_onto_it(stacking):
    from robot.perception import above_table

    roll = stacking.object("tape_roll")
    resting = roll.initial_pose.as_array()  # its lowest point on the table top
    sunk = resting.copy()
    sunk[2] -= 0.005  # where ICP slid it: 5 mm into the table
    assert np.allclose(above_table(sunk, roll, stacking.table.top_z), resting, atol=1e-6)
    floating = resting.copy()
    floating[2] += 0.004  # above the table: perhaps on something; left alone
    assert np.array_equal(above_table(floating, roll, stacking.table.top_z), floating)
