"""A plan of a reconstructed scene executed in its true world: the sim driver's ``world``.

The "found" scene is a copy of the built-in stacking scene with its objects renamed and each
moved a few millimetres (as a reconstruction places them): the driver simulates the truth, and
answers the executor in the found names and frames.
"""

import numpy as np
import pytest

from real2sim.frames import look_at
from robot.cameras import SimCamera
from robot.drivers.base import DriverError
from robot.drivers.dry_run import DryRunDriver
from robot.drivers.sim import SimDriver
from robot.executor import ExecuteConfig, Executor
from robot.perception import RegisteredPoses, pose_surface_error
from robot.pick_planning import READY
from robot.planning import Planner
from simify_gym.builtin import builtin_scene_dir
from simify_gym.tasks import SettledScene, make_task
from simify_scene.correspondence import match_scenes
from simify_scene.scene_format import load_scene
from tests.found_scenes import RENAME, shifted_stacking

#: Where each found object stands relative to its true body (m); the bottle 6 mm high, so that
#: the found scene's tower (the bottle's top) is not the world's.
SHIFT = {
    "camera_box": (0.003, -0.002, 0.0),
    "glass_bottle": (-0.002, 0.003, 0.006),
    "tape_roll": (0.0, 0.004, 0.0),
}


def found_scene(tmp_path, shift=SHIFT):
    """The stacking scene, renamed, each object moved by ``shift`` (same meshes)."""
    return shifted_stacking(tmp_path, shift)


@pytest.fixture(scope="module")
def truth():
    return load_scene(builtin_scene_dir("stacking"))


def test_the_world_driver_simulates_the_truth_and_answers_in_found_frames(tmp_path, truth):
    far = {**SHIFT, "tape_roll": (0.08, 0.0, 0.0)}  # found 8 cm off: no true body within 5 cm
    found = found_scene(tmp_path, far)
    world = match_scenes(found, truth)
    assert world.pairs == {"object_1": "camera_box", "object_2": "glass_bottle"}
    driver = SimDriver(world=world)
    with pytest.raises(DriverError, match="found scene"):
        driver.start(truth, READY)  # the world's own scene is not the one the executor knows
    driver.start(found, READY)
    try:
        assert driver.world_scene is truth
        assert sorted(driver.env.objects) == sorted(o.name for o in truth.objects)
        driver.hold(0.5)  # the physics runs the truth: every true body rests where it starts
        for name, true_name in world.pairs.items():
            raw = driver.world_pose(true_name)
            start = truth.object(true_name).initial_pose.as_array()
            assert np.allclose(raw[:3], start[:3], atol=5e-4), true_name
            mine = driver.object_pose(name)
            assert np.allclose(mine, world.to_found(name, raw))
            # the found frame is the true body's, moved by the reconstruction's offset
            offset = mine[:3] - raw[:3]
            assert np.allclose(offset, SHIFT[true_name], atol=1e-4), (name, offset)
            assert np.allclose(mine[:3], found.object(name).initial_pose.p, atol=5e-4)
        with pytest.raises(DriverError, match="'object_3' has no true body"):
            driver.object_pose("object_3")
        with pytest.raises(DriverError, match="'camera_box' is no found object"):
            driver.object_pose("camera_box")
        # the snapshots hold the simulated bodies: the true ones, by their own names
        assert sorted(driver.snapshots()[-1].objects) == sorted(RENAME)
    finally:
        driver.close()
    # without a world, the world is the scene started, and its poses are the objects'
    plain = SimDriver()
    plain.start(truth, READY)
    try:
        assert plain.world_scene is truth and plain.world is None
        assert np.array_equal(plain.world_pose("tape_roll"), plain.object_pose("tape_roll"))
    finally:
        plain.close()


#: Found names and goals: the box to the tower's spot, the roll onto it, the bottle beside them
#: (the last look sees the box and the roll on it, which the segmenter takes for one object).
GOALS = {
    "object_1": (0.0, 0.0, 0.046),
    "object_3": (0.0, 0.0, 0.117),
    "object_2": (0.0, 0.15, 0.111),
}


def _plan(goals):
    return {
        "order": list(goals),
        "objects": [
            {"name": name, "goal_pose": {"p": list(goal), "q": [1.0, 0.0, 0.0, 0.0]}}
            for name, goal in goals.items()
        ],
        "expected": {"task_score_mean": 50.0},
    }


def test_a_segmented_execution_in_the_world_builds_a_tower_and_scores_the_world(tmp_path, truth):
    found = found_scene(tmp_path)
    world = match_scenes(found, truth)
    assert world.complete
    driver = SimDriver(world=world)
    executor = Executor(found, driver, config=ExecuteConfig(perception="segmented"), log=None)
    report = executor.run(_plan(GOALS))
    assert [o.ok for o in report.objects] == [True] * 3, [o.reason for o in report.objects]
    assert all(o.position_error < 0.01 for o in report.objects)
    # the executor saw the true box (its mesh registered on the segmenter's pixels of it),
    # which stands the reconstruction's offset (3.6 mm) from where the found frame puts it
    error = report.objects[0].perception_error
    assert 0.001 < error["position_m"] < 0.006, error
    looks = executor.perceive.looks
    assert all(look["fitness"] > 0.95 for look in looks if look["points"])
    # the camera draws the arm: the hand back from placing object_1 hid object_2 (look 2);
    # the look before its own pick saw it
    hidden = [(k["name"], k["look"]) for k in looks if not k["points"]]
    assert hidden and {name for name, _ in hidden} == {"object_2"}
    last_look = max(k["look"] for k in looks)
    assert ("object_2", last_look) not in hidden
    last = driver.snapshots()[-1].objects  # the true bodies, at rest
    for name in ("object_1", "object_3"):  # the last look's tower: both found where they are
        seen = executor.perceive(name)  # the last frame's estimate
        true = last[world.true_name(name)]
        assert np.linalg.norm(seen[:3] - true[:3]) < 0.003, (name, seen, true)
        assert pose_surface_error(found.object(name).visual, seen, true) < 0.002, name
    # the score is the world's task of the true bodies where they came to rest
    true_poses = np.stack([last[o.name] for o in truth.dynamic])[None]
    settled = SettledScene(poses=true_poses, fell=np.zeros((1, len(truth.dynamic)), bool))
    world_reward = float(make_task(truth).reward(settled)[0])
    assert report.executed_reward == pytest.approx(world_reward, abs=1e-3)
    found_poses = [world.to_found(o.name, last[world.true_name(o.name)]) for o in found.dynamic]
    in_found = SettledScene(np.stack(found_poses)[None], settled.fell)
    found_reward = float(make_task(found).reward(in_found)[0])
    assert found_reward - world_reward == pytest.approx(0.006, abs=1e-3)  # the bottle's top
    assert report.perception == "segmented"


def test_registered_perception_is_refused_in_another_world(tmp_path, truth):
    found = found_scene(tmp_path)
    world = match_scenes(found, truth)
    driver = SimDriver(world=world)
    executor = Executor(found, driver, config=ExecuteConfig(perception="registered"), log=None)
    with pytest.raises(ValueError, match="renderer's ids.*use perception 'segmented'"):
        executor.run(_plan(GOALS))
    assert driver.env is None  # refused before the simulation was built
    # the renderer's masks number the camera's (the world's) objects, not the found scene's
    camera = SimCamera(truth, lambda name: truth.object(name).initial_pose.as_array(), np.eye(4))
    with pytest.raises(ValueError, match="use masks='segmenter'"):
        RegisteredPoses(found, camera, "renderer")


def test_an_object_the_hand_hides_is_looked_at_again_from_the_ready_pose(tmp_path, truth):
    """Back from placing the box, the hand stands between the camera and the roll: the arm
    goes to the ready pose and looks again before it plans the roll's pick."""
    found = found_scene(tmp_path)
    goals = {"object_1": (-0.1, -0.26, 0.046), "object_3": (0.0, 0.15, 0.026)}
    # where the hand stands after the box's retreat (as planned: a dry run plans the same)
    rehearsal = Executor(found, DryRunDriver(tmp_path / "rehearsal.json"), log=None)
    report = rehearsal.run(_plan(goals))
    retreat = next(r for s, r in rehearsal.sent if s.name == "retreat")
    hand = Planner(report.base_pose).link_poses(retreat.qpos, 0.08)["panda_hand"][:3]
    roll = np.asarray(found.object("object_3").initial_pose.p)
    camera = look_at(roll + 2.5 * (hand - roll), roll)  # the hand on the line of sight
    said = []
    executor = Executor(
        found, SimDriver(world=match_scenes(found, truth)), log=said.append,
        config=ExecuteConfig(perception="segmented", camera_pose=camera),
    )  # fmt: skip
    report = executor.run(_plan(goals))
    assert [o.ok for o in report.objects] == [True, True], [o.reason for o in report.objects]
    assert "object_3: not seen with the arm in view; looking again from the ready pose" in said
    points = [k["points"] for k in executor.perceive.looks if k["name"] == "object_3"]
    assert points[1] < 50 < 1000 < points[2], points  # hidden by the hand, then seen
    sent = [s.name for s, _ in executor.sent]
    to_ready = sent.index("retreat") + 1  # the move out of the way, right after the retreat
    segment, result = executor.sent[to_ready]
    assert segment.name == "approach" and result.ok
    assert np.allclose(segment.trajectory.qpos[-1], READY)
