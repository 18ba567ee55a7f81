"""The executor end to end: a box placed by the simulated Panda; failures; the CLI."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from robot.drivers import make_driver
from robot.drivers.dry_run import validate_file
from robot.executor import Executor, choose_base_pose
from simify.cli import main
from simify_scene.scene_format import FORMAT, load_scene
from simify_scene.scene_writer import write_scene_dir

START = [0.0, -0.15, 0.025]
GOAL = [0.05, 0.15, 0.025]


def box_scene(tmp_path):
    scene = {
        "format": FORMAT,
        "name": "one_box",
        "gravity": [0.0, 0.0, -9.81],
        "table": {
            "type": "box",
            "size": [1.6, 1.6, 0.05],
            "top_z": 0.0,
            "friction": 0.6,
            "restitution": 0.0,
        },
        "objects": [
            {
                "name": "box",
                "role": "movable",
                "visual_mesh": "box.obj",
                "mass": 0.1,
                "friction": 0.8,
                "restitution": 0.0,
                "initial_pose": {"p": START, "q": [1.0, 0.0, 0.0, 0.0]},
            }
        ],
        "task": {
            "name": "stacking",
            "free_dofs": ["x", "y"],
            "bounds": {"x": [-0.3, 0.3], "y": [-0.3, 0.3]},
            "fixed": {"z": 0.026, "roll": 0.0, "pitch": 0.0, "yaw": 0.0},
            "params": {},
            "score_range": [0.0, 0.1],
        },
        "placement_noise": {"position_std": 0.01, "rotation_std": 0.02},
        "provenance": {"generator": "test"},
    }
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    return load_scene(write_scene_dir(tmp_path / "one_box", scene, {"box.obj": box}))


def plan_for(scene, goal, expected=100.0):
    return {
        "scene": {"env_id": "Simify-Scene", "path": str(scene.root), "name": scene.name,
                  "sha256": scene.sha256},
        "order": ["box"],
        "objects": [{"name": "box", "goal_pose": {"p": list(goal), "q": [1.0, 0.0, 0.0, 0.0]}}],
        "expected": {"task_score_mean": expected},
    }  # fmt: skip


def full_plan(scene, goal, path):
    """A complete simify-plan/1 file (what ``simify optimize`` writes), without optimising."""
    from simify_scene.plan_format import FORMAT as PLAN_FORMAT
    from simify_scene.plan_format import write_plan

    plan = plan_for(scene, goal)
    plan["format"] = PLAN_FORMAT
    plan["expected"] = {"reward_mean": 0.05, "reward_std": 0.0, "task_score_mean": 50.0,
                        "task_score_std": 0.0, "rollouts": 1}  # fmt: skip
    plan.update(
        placement_noise={"position_std": 0.0, "rotation_std": 0.0},
        optimizer={"name": "none", "settings": {}, "generations": 0, "popsize": 1, "rollouts": 0},
        validation=None,
        seed=0,
        timings={"optimize_s": 0.0, "validate_s": 0.0, "total_s": 0.0},
        height_mode="absolute",
        created="2026-01-01T00:00:00+00:00",
    )
    return write_plan(path, plan)


def test_sim_places_a_box_at_its_goal(tmp_path):
    from robot.execution_pictures import frame_camera, render, scene_parts

    scene = box_scene(tmp_path)
    driver = make_driver("sim")
    report = Executor(scene, driver, log=None).run(plan_for(scene, GOAL))
    (outcome,) = report.objects
    assert outcome.ok and outcome.stage == "done", outcome.reason
    assert outcome.position_error < 0.01
    segments = [s["segment"] for s in outcome.segments]
    assert segments == ["approach", "grasp", "lift", "transfer", "pre_place", "descent",
                        "release", "retreat"]  # fmt: skip
    # The descent aims 1 cm into the table: the guard stops it at contact, or the box slips
    # that centimetre in the fingers (mplib's plans are not seeded); either way it is down.
    descent = outcome.segments[segments.index("descent")]
    assert descent["status"] in ("stopped", "reached")
    assert outcome.planning_seconds > 0.0  # recorded; its target (2 s) is a benchmark's
    assert report.executed_score == pytest.approx(50.0, abs=1.0)  # the box's 5 cm of 10 cm

    # snapshots for the pictures: the start, each segment's end, periodic ones in between
    snaps = driver.snapshots()
    labels = [s.label for s in snaps if s.label]
    assert labels == ["start", *segments]
    assert len(snaps) > len(labels) and np.all(np.diff([s.time for s in snaps]) >= 0)
    grasped = snaps[[s.label for s in snaps].index("grasp")]
    assert np.linalg.norm(grasped.objects["box"][:3] - np.array(START)) < 0.01
    # the arm is drawn where the sim says: with it, many pixels change (hand over the box)
    camera = frame_camera(scene, snaps, report.base_pose, width=160, height=120)
    with_arm = render(scene_parts(scene, grasped), camera)
    without = render(scene_parts(scene, grasped, arm=False), camera)
    changed = np.any(with_arm != without, axis=-1)
    assert 0.03 < changed.mean() < 0.9
    assert len(np.unique(without.reshape(-1, 3), axis=0)) > 10  # table and box shaded, too


def test_unreachable_goal_fails_at_planning_and_moves_nothing(tmp_path):
    scene = box_scene(tmp_path)
    driver = make_driver("dry-run", path=tmp_path / "traj.json")
    base = choose_base_pose(scene, {"box": np.array([*GOAL, 1, 0, 0, 0])})
    far = [base[0] + 2.0, base[1], 0.025]
    report = Executor(scene, driver, base_pose=base, log=None).run(plan_for(scene, far))
    (outcome,) = report.objects
    assert not outcome.ok and outcome.stage == "planning"
    assert outcome.segments == []
    assert json.loads((tmp_path / "traj.json").read_text())["segments"] == []  # nothing sent


def test_goal_in_collision_fails_at_planning_and_moves_nothing(tmp_path):
    scene = box_scene(tmp_path)
    driver = make_driver("dry-run", path=tmp_path / "traj.json")
    sunk = [GOAL[0], GOAL[1], -0.05]  # the box's goal 7.5 cm into the table
    report = Executor(scene, driver, log=None).run(plan_for(scene, sunk))
    (outcome,) = report.objects
    assert not outcome.ok and outcome.stage == "planning"
    assert outcome.reason == "no collision-free, reachable grasp"
    sampled, free, tried = outcome.grasps
    assert sampled > 0 and free == 0 and tried == 0  # every hand at the place is in the table
    assert json.loads((tmp_path / "traj.json").read_text())["segments"] == []  # nothing sent


def test_dry_run_writes_valid_trajectories(tmp_path):
    from robot.drivers.dry_run import DryRunDriver

    class Spy(DryRunDriver):  # records the planner the executor hands over (franka checks it)
        planner = None

        def use_planner(self, planner):
            assert self.scene is None  # before start
            self.planner = planner

    scene = box_scene(tmp_path)
    path = tmp_path / "traj.json"
    driver = Spy(path=path)
    report = Executor(scene, driver, log=None).run(plan_for(scene, GOAL))
    assert report.objects[0].ok and report.executed_score is None
    assert np.allclose(driver.planner.base_pose, report.base_pose)
    # its world holds the table after planning: a hand pushed below the table top collides
    planner = driver.planner
    high = planner.ik(np.array([*GOAL[:2], 0.2, 0.0, 1.0, 0.0, 0.0]))
    assert high is not None and planner.collisions(high) == []
    down = planner.plan_line(high, [*GOAL[:2], -0.02, 0.0, 1.0, 0.0, 0.0], check_collision=False)
    assert any("table" in pair for pair in planner.collisions(down[-1]))
    assert validate_file(path) == []
    data = json.loads(path.read_text())
    assert len(data["segments"]) == 8


def test_cli_execute_and_refusals(tmp_path, capsys):
    scene = box_scene(tmp_path)
    plan_path = tmp_path / "plan.json"
    plan = plan_for(scene, GOAL)
    plan_path.write_text(json.dumps(plan))
    # Not a full simify-plan/1 file: load_plan refuses it and names the problem.
    assert main(["execute", str(plan_path), "--driver", "dry-run"]) == 2
    assert "simify execute: error" in capsys.readouterr().err


def test_cli_execute_in_sim_writes_pictures(tmp_path, capsys):
    from PIL import Image

    scene = box_scene(tmp_path)
    plan = full_plan(scene, GOAL, tmp_path / "plan.json")
    run = tmp_path / "run"
    assert main(["execute", str(plan), "--out", str(run)]) == 0
    assert "pictures" in capsys.readouterr().out
    report = json.loads((run / "execution.json").read_text())
    names = [
        "00_start.png", "01_box_approach.png", "02_box_grasp.png", "03_box_lift.png",
        "04_box_transfer.png", "05_box_release.png", "06_end.png", "execution.png",
        "execution.gif",
    ]  # fmt: skip
    assert report["pictures"] == [f"pictures/{n}" for n in names]
    for name in names[:-1]:
        image = Image.open(run / "pictures" / name)
        assert image.format == "PNG" and image.size[0] >= 480
        assert len(np.unique(np.asarray(image).reshape(-1, 3), axis=0)) > 50  # not blank
    grid = Image.open(run / "pictures" / "execution.png")
    assert grid.size == (4 * 480, 2 * 360)  # 7 tiles, 4 a row
    assert Image.open(run / "pictures" / "execution.gif").n_frames > 5
    # the motion as it ran, for simify view: every segment sent, on one clock with the report
    from robot.drivers.dry_run import load_trajectories

    q_start, segments = load_trajectories(run / "trajectories.json")
    ran = [s for o in report["objects"] for s in o["segments"] if s["time"] > 0]
    moving = [s for s in segments if s.trajectory is not None]
    assert [s.name for s in moving] == [s["segment"] for s in ran if s["segment"] in
                                        {m.name for m in moving}]  # fmt: skip
    assert np.allclose(moving[0].trajectory.qpos[0], q_start, atol=1e-3)
    assert np.allclose(moving[-1].trajectory.qpos[-1], ran[-1]["qpos"], atol=0.02)


def test_a_stopped_segment_is_recorded_as_far_as_it_ran():
    from robot.drivers.base import SegmentResult
    from robot.drivers.dry_run import as_ran
    from robot.trajectory import Segment, TimedTrajectory

    times = np.linspace(0.0, 2.0, 21)
    qpos = np.outer(times, np.ones(7)) * 0.1
    traj = TimedTrajectory(times, qpos, np.full((21, 7), 0.1), np.zeros((21, 7)))
    segment = Segment("descent", traj, guarded=True)
    stopped = SegmentResult("descent", "stopped", qpos[7] + 0.001, time=0.75)
    cut = as_ran(segment, stopped)
    assert cut.trajectory.times[-1] == 0.75 and len(cut.trajectory.times) == 9  # 0 .. 0.7, 0.75
    assert np.allclose(cut.trajectory.qpos[-1], stopped.qpos) and not cut.trajectory.qvel[-1].any()
    assert as_ran(segment, SegmentResult("descent", "error", qpos[0], time=0.0)) is None
    assert as_ran(segment, SegmentResult("descent", "reached", qpos[-1], time=2.0)) is segment


def test_cli_refuses_a_plan_of_another_scene(tmp_path, capsys):
    from simify_gym.builtin import builtin_scene_dir

    plan_file = tmp_path / "plan.json"
    args = ["--num-envs", "8", "--generations", "1", "--no-validation", "--processes", "1"]
    assert main(["optimize", "Simify-Stacking", *args, "--out", str(tmp_path), "--quiet"]) == 0
    code = main(["execute", str(plan_file), "--scene", str(builtin_scene_dir("dominoes")),
                 "--driver", "dry-run"])  # fmt: skip
    assert code == 2
    assert "refusing" in capsys.readouterr().err


def test_execute_real_example_rehearses_from_a_frame(tmp_path, monkeypatch):
    """examples/execute_real.py --dry-run: poses from a saved capture (simify execute --camera
    DIR), commands checked."""
    import runpy
    import sys

    from real2sim.frames import Intrinsics, look_at
    from real2sim.inputs import write_input
    from real2sim.rgbd_renderer import render
    from simify_scene.geometry import transform_points

    scene = box_scene(tmp_path)
    table = trimesh.creation.box((1.0, 1.0, 0.04))
    table.apply_translation((0, 0, -0.02))
    box = scene.objects[0].visual.copy()
    box.vertices = transform_points(scene.objects[0].initial_pose.as_array(), box.vertices)
    intrinsics = Intrinsics(fx=300, fy=300, cx=160, cy=120, width=320, height=240)
    frame = render([table, box], intrinsics, look_at((0.1, -0.6, 0.5), (0, -0.1, 0))).frame
    write_input(tmp_path / "frame", [frame])
    args = ["--num-envs", "8", "--generations", "1", "--no-validation", "--processes", "1"]
    out = tmp_path / "opt"
    assert main(["optimize", "Simify-Scene", "--scene", str(scene.root), *args,
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    monkeypatch.setattr(sys, "argv", [
        "execute_real.py", str(out / "plan.json"), "--scene", str(scene.root),
        "--frame", str(tmp_path / "frame"), "--base-pose", "-0.5", "0", "0", "--dry-run",
        "--out", str(tmp_path / "real")])  # fmt: skip
    example = Path(__file__).resolve().parents[2] / "examples" / "execute_real.py"
    runpy.run_path(str(example), run_name="__main__")
    report = json.loads((tmp_path / "real" / "execution.json").read_text())
    assert report["driver"] == "dry-run" and report["objects"][0]["ok"]
    # one look, before the pick (a dry run moves nothing: nothing to check after it)
    (look,) = report["objects"][0]["looks"]
    assert look["purpose"] == "pick" and look["fitness"] > 0.9
    assert report["checks"] == "none" and report["camera"].startswith("FolderCamera")
    assert validate_file(tmp_path / "real" / "trajectories.json") == []


def test_perception_noise_perturbs_only_the_perceived_poses(tmp_path, capsys):
    from robot.drivers.dry_run import DryRunDriver
    from robot.executor import ExecuteConfig
    from robot.perception import NoisyPoses, parse_perception_noise
    from simify_scene.geometry import quat_angle

    true = np.array([0.1, -0.2, 0.3, 1.0, 0.0, 0.0, 0.0])
    noisy = NoisyPoses(lambda name: true, 0.01, 0.02, seed=3)
    seen = np.stack([noisy("box") for _ in range(2000)])
    assert np.allclose(np.std(seen[:, :3] - true[:3], axis=0), 0.01, rtol=0.1)
    assert np.allclose(np.mean(seen[:, :3] - true[:3], axis=0), 0.0, atol=0.001)
    assert np.allclose(np.linalg.norm(seen[:, 3:], axis=1), 1.0)
    # the angle of a rotation vector with std 0.02 rad per axis: RMS 0.02 * sqrt(3)
    angle = quat_angle(seen[:, 3:], true[3:])
    assert np.sqrt(np.mean(angle**2)) == pytest.approx(0.02 * np.sqrt(3), rel=0.1)
    # seeded: the same seed replays the same poses; the source's pose is left alone
    again = NoisyPoses(lambda name: true, 0.01, 0.02, seed=3)
    assert np.array_equal(np.stack([again("box") for _ in range(2000)]), seen)
    assert np.array_equal(true, [0.1, -0.2, 0.3, 1.0, 0.0, 0.0, 0.0])

    # the executor plans from the perceived poses; the driver keeps the true ones
    scene = box_scene(tmp_path)
    driver = DryRunDriver(tmp_path / "traj.json", pose_source=lambda name: true)
    off = Executor(scene, driver, log=None)
    assert np.array_equal(off._poses()["box"], true)
    on = Executor(scene, driver, config=ExecuteConfig(perception_noise=(0.01, 0.02)), log=None)
    assert not np.allclose(on._poses()["box"], true)
    assert np.array_equal(driver.object_pose("box"), true)

    plan = {"placement_noise": {"position_std": 0.01, "rotation_std": 0.02}}
    assert parse_perception_noise(None, plan) is None
    assert parse_perception_noise("plan", plan) == (0.01, 0.02)
    assert parse_perception_noise("0.005,0.01", plan) == (0.005, 0.01)
    for bad in ("1cm", "0.01", "-0.01,0.02"):
        with pytest.raises(ValueError, match="perception-noise"):
            parse_perception_noise(bad, plan)
    plan_path = full_plan(scene, GOAL, tmp_path / "plan.json")
    args = ["execute", str(plan_path), "--driver", "dry-run", "--perception-noise", "lots"]
    assert main(args) == 2
    assert "--perception-noise" in capsys.readouterr().err


def test_sim_places_a_box_from_a_registered_depth_frame(tmp_path, capsys):
    from robot.executor import ExecuteConfig

    scene = box_scene(tmp_path)
    config = ExecuteConfig(perception="registered")
    report = Executor(scene, make_driver("sim"), config=config, log=None).run(plan_for(scene, GOAL))
    (outcome,) = report.objects
    assert outcome.ok, outcome.reason
    assert outcome.position_error < 0.01
    # the box was found by ICP on a noisy depth frame, millimetres from where the sim had it
    error = outcome.perception_error
    assert error is not None and error["position_m"] < 0.003 and error["surface_m"] < 0.002
    assert report.to_dict()["perception"] == "registered"
    # the perception noise is for exact poses only: the CLI says so
    plan_path = full_plan(scene, GOAL, tmp_path / "plan.json")
    args = ["execute", str(plan_path), "--driver", "dry-run", "--perception", "registered"]
    assert main([*args, "--perception-noise", "plan"]) == 2
    assert "exact poses only" in capsys.readouterr().err


def _blind(grasp_closes: bool = True):
    """The simulated arm, which the executor must never ask where an object is (a real arm
    cannot tell it); ``grasp_closes=False``: its hand stays open at the grasp."""
    import dataclasses

    from robot.drivers.sim import SimDriver
    from robot.trajectory import GRIPPER_OPEN

    class Blind(SimDriver):
        def object_pose(self, name):
            raise AssertionError(f"the executor asked the driver where {name!r} is")

        def execute(self, segment):
            if segment.name == "grasp" and not grasp_closes:
                segment = dataclasses.replace(segment, gripper=GRIPPER_OPEN)
            return super().execute(segment)

    return Blind()


def _looking(scene, driver, **config):
    """An executor that sees the driver's world only through a rendered camera."""
    from robot.camera_sources import RenderedCamera
    from robot.cameras import default_camera_pose
    from robot.executor import ExecuteConfig

    goals = {"box": np.array([*GOAL, 1.0, 0.0, 0.0, 0.0])}
    base = choose_base_pose(scene, goals)
    camera = RenderedCamera.of_world(driver, scene, default_camera_pose(scene, goals, base))
    return Executor(scene, driver, base, ExecuteConfig(**config), log=None, camera=camera)


def test_sim_places_a_box_by_its_looks_without_asking_the_driver(tmp_path):
    scene = box_scene(tmp_path)
    driver = _blind()
    report = _looking(scene, driver).run(plan_for(scene, GOAL))
    (outcome,) = report.objects
    assert outcome.ok, outcome.reason
    # a look before the pick, after the lift (in the hand?), before the release (placed where
    # the hand lets go?) and after it
    assert [k["purpose"] for k in outcome.looks] == ["pick", "lift", "place", "release"]
    assert all(k["fitness"] > 0.95 and 0 < k["rmse"] < 0.003 for k in outcome.looks)
    data = report.to_dict()
    assert data["objects"][0]["look_count"] == 4 and data["checks"] == "looks"
    assert data["perception"] == "segmented" and data["camera"].startswith("RenderedCamera")
    # a hold seen where it was planned (a box a quarter turn off is the same box) is not
    # planned for again
    hold = data["objects"][0]["hold"]
    assert not hold["replanned"] and hold["turn_deg"] < 3.0 and hold["position_m"] < 0.005, hold
    # no oracle: no perception error against the truth, and the score is the last look's
    assert outcome.perception_error is None and data["score_from"] == "looks"
    assert report.executed_score == pytest.approx(50.0, abs=1.0)
    # the look after the release saw the box where the simulation has it at rest
    rest = driver.snapshots()[-1].objects["box"]
    assert np.linalg.norm(np.add(GOAL, outcome.release_offset) - rest[:3]) < 0.003
    assert outcome.position_error < 0.01


def test_the_look_after_the_lift_sees_a_box_left_on_the_table(tmp_path):
    scene = box_scene(tmp_path)
    report = _looking(scene, _blind(grasp_closes=False), grasp_attempts=1).run(
        plan_for(scene, GOAL)
    )
    (outcome,) = report.objects
    assert not outcome.ok and outcome.stage == "grasp", outcome.reason
    assert "not in the hand after the lift" in outcome.reason
    assert [k["purpose"] for k in outcome.looks] == ["pick", "lift"]
    # not near the hand, where it would be if held: found on the table instead, still there
    lift = outcome.looks[-1]
    assert lift["source"] == "refound" and lift["fitness"] > 0.95


def test_cli_execute_with_the_sim_camera_checks_by_looks_and_reports_the_truth(tmp_path, capsys):
    scene = box_scene(tmp_path)
    plan = full_plan(scene, GOAL, tmp_path / "plan.json")
    out = tmp_path / "run"
    assert main(["execute", str(plan), "--camera", "sim", "--no-pictures", "--out", str(out)]) == 0
    assert "box: placed [4 looks, fitness" in capsys.readouterr().out
    report = json.loads((out / "execution.json").read_text())
    (box,) = report["objects"]
    assert report["checks"] == "looks" and report["perception"] == "segmented"
    # a simulation knows the truth: the pick's perception error, and the score, are its
    assert report["score_from"] == "driver" and box["perception_error"]["position_m"] < 0.005
    assert [k["purpose"] for k in box["looks"]] == ["pick", "lift", "place", "release"]


class _FirstLookOff:
    """Perceives the box 2.5 cm off (along x and y) at the first look, exactly after it."""

    def __init__(self, driver):
        self.driver, self.calls = driver, 0

    def __call__(self, name):
        self.calls += 1
        pose = self.driver.object_pose(name)
        if self.calls == 1:
            pose[:2] += 0.025  # a finger comes down on the box instead of beside it
        return pose


def test_an_approach_stopped_by_a_misperceived_object_backs_out_and_tries_again(tmp_path):
    from robot.executor import ExecuteConfig

    scene = box_scene(tmp_path)
    driver = make_driver("sim")
    executor = Executor(scene, driver, log=None)
    executor.perceive = _FirstLookOff(driver)
    report = executor.run(plan_for(scene, GOAL))
    (outcome,) = report.objects
    assert outcome.ok, (outcome.reason, outcome.earlier_failures)
    assert outcome.attempts == 2 and executor.perceive.calls == 2
    (first,) = outcome.earlier_failures
    assert first.startswith("grasp: approach")
    assert outcome.position_error < 0.01

    # with one attempt the stopped approach is the failure, reported at the grasp stage
    driver = make_driver("sim")
    executor = Executor(scene, driver, config=ExecuteConfig(grasp_attempts=1), log=None)
    executor.perceive = _FirstLookOff(driver)
    (outcome,) = executor.run(plan_for(scene, GOAL)).objects
    assert not outcome.ok and outcome.stage == "grasp" and outcome.attempts == 1
    assert "approach" in outcome.reason
    approach = outcome.segments[0]
    assert approach["segment"] == "approach" and approach["status"] in ("stopped", "error")
    # it stopped at the guard: the box was pushed at most a little
    box = driver.snapshots()[-1].objects["box"]
    assert np.linalg.norm(box[:2] - np.array(START[:2])) < 0.02
    with pytest.raises(ValueError, match="grasp_attempts"):
        ExecuteConfig(grasp_attempts=0)


def test_an_approach_whose_straight_way_back_is_refused_backs_out_the_way_it_came(
    tmp_path, monkeypatch
):
    """Where the straight line back is refused (a run of the roll-over-neck plan below, after
    an approach stopped by the table: 'no way back out: ... panda_link7-point_cloud'), the arm
    backs along the approach it ran, to where the approach began, and tries again."""
    import robot.executor as executor_module
    from robot.drivers.sim import SimDriver
    from robot.planning_failure import PlanningFailure

    class Recording(SimDriver):
        sent = []

        def execute(self, segment):
            result = super().execute(segment)
            self.sent.append((segment, result))
            return result

    refused, straight_line = [], executor_module.plan_retreat

    def first_straight_line_refused(planner, q, distance, **kwargs):
        if refused:  # the later ones (a retreat after a guarded stop on the way down) plan
            return straight_line(planner, q, distance, **kwargs)
        refused.append(q)
        return PlanningFailure("line collides 29% along the line: panda_link7-point_cloud")

    monkeypatch.setattr(executor_module, "plan_retreat", first_straight_line_refused)
    scene = box_scene(tmp_path)
    driver = Recording()
    executor = Executor(scene, driver, log=None)
    executor.perceive = _FirstLookOff(driver)
    (outcome,) = executor.run(plan_for(scene, GOAL)).objects
    assert outcome.ok, (outcome.reason, outcome.earlier_failures)
    assert outcome.attempts == 2 and len(refused) == 1
    names = [segment.name for segment, _ in driver.sent]
    stop = names.index("approach")
    (approach, stopped), (back, backed) = driver.sent[stop : stop + 2]
    assert stopped.status == "stopped" and back.name == "retreat" and backed.ok
    came = approach.trajectory.qpos
    assert np.abs(back.trajectory.qpos[0] - stopped.qpos).max() < 1e-6
    assert np.abs(back.trajectory.qpos[-1] - came[0]).max() < 1e-6  # where the approach began
    assert np.abs(backed.qpos - came[0]).max() < 0.02


def test_a_contact_on_the_way_down_releases_there(tmp_path):
    """pre_place is guarded: where it stops (the object slid in the hand), the hand lets go."""
    import dataclasses

    from robot.drivers.sim import SimDriver
    from robot.trajectory import TimedTrajectory

    class StoppedHalfWayDown(SimDriver):
        def execute(self, segment):
            if segment.name != "pre_place":
                return super().execute(segment)
            traj, k = segment.trajectory, len(segment.trajectory.times) // 2
            half = TimedTrajectory(traj.times[:k], traj.qpos[:k], traj.qvel[:k], traj.qacc[:k])
            result = super().execute(dataclasses.replace(segment, trajectory=half))
            return dataclasses.replace(result, status="stopped", reason="contact: 12.0 N > 10 N")

    scene = box_scene(tmp_path)
    report = Executor(scene, StoppedHalfWayDown(), log=None).run(plan_for(scene, GOAL))
    (outcome,) = report.objects
    names = [s["segment"] for s in outcome.segments]
    assert "descent" not in names and names[-2:] == ["release", "retreat"], names
    # let go 4 cm above the goal (half of the 8 cm down to the guard height): judged there
    assert outcome.stage == "placement" and "released" in outcome.reason
    assert outcome.release_offset[2] > 0.03


def test_grasps_stop_when_the_planning_budget_is_spent(tmp_path, monkeypatch):
    import time

    import robot.pick_planning as pick_planning
    from robot.executor import ExecuteConfig
    from robot.planning import PlanningFailure

    def slow_failure(*args, **kwargs):
        time.sleep(0.05)
        return PlanningFailure("RRTConnect found no collision-free path", "approach")

    monkeypatch.setattr(pick_planning, "plan_pick_and_place", slow_failure)
    scene = box_scene(tmp_path)
    driver = make_driver("dry-run", path=tmp_path / "traj.json")
    config = ExecuteConfig(planning_budget=0.12, grasps_to_try=16)
    (outcome,) = Executor(scene, driver, config=config, log=None).run(plan_for(scene, GOAL)).objects
    assert outcome.stage == "planning" and "planning budget ran out" in outcome.reason
    sampled, free, tried = outcome.grasps
    assert free > 16 and 2 <= tried <= 4  # about 0.12 s / 0.05 s of them, not 16
    assert len(outcome.planning_failures) == tried


def test_a_roll_over_a_bottle_neck_is_placed(tmp_path):
    """A plan from a 5-generation Simify-Stacking search (README defaults otherwise) puts the tape
    roll over the bottle's neck: the planner holds it as its convex parts, so the way down exists
    (held as its bounding box, it collided with the neck: 2 of 3 placed)."""
    from simify_gym.builtin import builtin_scene_dir
    from simify_scene.plan_format import load_plan

    plan = load_plan(Path(__file__).parent / "data" / "stacking_roll_over_neck.plan.json")
    scene = load_scene(builtin_scene_dir(plan["scene"]["name"]))
    report = Executor(scene, make_driver("sim"), log=None).run(plan)
    assert [o.ok for o in report.objects] == [True, True, True], [o.reason for o in report.objects]
    assert report.objects[-1].name == "tape_roll"


def test_cli_execute_stands_the_arm_where_the_plans_check_did(tmp_path):
    """A plan from ``optimize --executable`` names the base pose its check planned from."""
    from simify_scene.plan_format import write_plan

    scene = box_scene(tmp_path)
    plan = json.loads(full_plan(scene, GOAL, tmp_path / "plan.json").read_text())
    plan["feasibility"] = {"ok": True, "chosen": 0, "checked": [], "base_pose": [-0.1, -0.5, 1.2]}
    path = write_plan(tmp_path / "checked.json", plan)
    out = tmp_path / "run"
    assert main(["execute", str(path), "--driver", "dry-run", "--out", str(out)]) == 0
    base = json.loads((out / "execution.json").read_text())["base_pose"]
    yaw = 2 * np.arctan2(base[6], base[3])
    assert np.allclose(base[:2], [-0.1, -0.5]) and np.isclose(yaw, 1.2)
    # --base-pose still wins
    assert main(["execute", str(path), "--driver", "dry-run", "--out", str(out),
                 "--base-pose", "-0.6", "0", "0"]) == 0  # fmt: skip
    base = json.loads((out / "execution.json").read_text())["base_pose"]
    assert np.allclose(base[:2], [-0.6, 0.0])


def test_a_drop_from_out_of_view_is_judged_where_the_hand_lets_go(tmp_path):
    scene = box_scene(tmp_path)
    high = [GOAL[0], GOAL[1], 0.55]  # let go 55 cm up, above the camera's view
    report = _looking(scene, _blind()).run(plan_for(scene, high))
    (outcome,) = report.objects
    place = next(k for k in outcome.looks if k["purpose"] == "place")
    assert place["points"] == 0  # the hand held it out of view
    assert outcome.ok, outcome.reason  # judged by the hand's pose, not where the box fell
    assert outcome.position_error < 0.01


def turn_in_the_hand(sim, name: str, degrees: float) -> None:
    """Turn object ``name`` in a sim driver's closed hand by ``degrees`` about the axis the
    fingers pinch along (through the TCP), as an object grasped off its centre of mass pivots
    in a pinch."""
    from mani_skill.utils.structs.pose import Pose
    from scipy.spatial.transform import Rotation

    from simify_scene.geometry import matrix_to_pose, pose_to_matrix

    tcp = pose_to_matrix(sim.tcp_pose())
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec(np.radians(degrees) * tcp[:3, 1]).as_matrix()
    turn[:3, 3] = tcp[:3, 3] - turn[:3, :3] @ tcp[:3, 3]
    pose = matrix_to_pose(turn @ pose_to_matrix(sim.world_pose(name)))
    sim.env.objects[name].set_pose(Pose.create_from_pq(pose[:3], pose[3:]))


def _turning_in_the_hand(degrees: float):
    """The simulated arm, blind to the executor, whose fingers turn the box as they close."""
    from robot.drivers.sim import SimDriver

    class Turning(SimDriver):
        def object_pose(self, name):
            raise AssertionError(f"the executor asked the driver where {name!r} is")

        def execute(self, segment):
            result = super().execute(segment)
            if segment.name == "grasp":
                turn_in_the_hand(self, "box", degrees)
            return result

    return Turning()


def _tilt_deg(pose) -> float:
    """Degrees between a pose's z axis and the world's."""
    from simify_scene.geometry import pose_to_matrix

    return float(np.degrees(np.arccos(np.clip(pose_to_matrix(pose)[2, 2], -1.0, 1.0))))


def test_a_box_turned_in_the_hand_is_carried_and_placed_as_the_look_after_the_lift_saw_it(
    tmp_path,
):
    """The transfer and the place are planned again from the hold the look after the lift saw:
    the hand tilts to put the turned box on its goal upright, instead of releasing it tilted."""
    scene = box_scene(tmp_path)
    driver = _turning_in_the_hand(20.0)
    report = _looking(scene, driver).run(plan_for(scene, GOAL))
    (outcome,) = report.objects
    assert outcome.ok, outcome.reason
    hold = report.to_dict()["objects"][0]["hold"]
    assert hold["replanned"] and 12.0 < hold["turn_deg"] < 24.0
    # where the hand let go (the snapshot at the end of the descent), the box stood upright
    # on its goal: released from the plan made for the hold at the grasp, it was tilted 20 deg
    descent = [s for s in driver.snapshots() if s.label == "descent"][-1]
    released = descent.objects["box"]
    assert _tilt_deg(released) < 5.0
    assert np.linalg.norm(released[:2] - np.asarray(GOAL[:2])) < 0.01


def test_an_object_knocked_off_the_table_by_the_grasp_is_not_grasped_again(tmp_path):
    # In an end-to-end run the closing fingers flung a can off the table (a simulated world
    # has no floor: it fell 4 m by the end of the lift); the executor called it "rose -420 cm"
    # and grasped at the empty table again.
    import sapien

    from robot.drivers.sim import SimDriver

    class Knocking(SimDriver):
        def execute(self, segment):
            if segment.name == "grasp":  # the box leaves the hand's reach, under the table
                self._require().objects["box"].set_pose(sapien.Pose([0.6, 0.6, -0.3]))
            return super().execute(segment)

    scene = box_scene(tmp_path)
    report = Executor(scene, Knocking(), log=None).run(plan_for(scene, GOAL))
    (outcome,) = report.objects
    assert outcome.stage == "grasp" and outcome.reason.startswith("object knocked away"), outcome
    assert "below where it stood" in outcome.reason
    assert outcome.attempts == 1  # not grasped again where it stood
