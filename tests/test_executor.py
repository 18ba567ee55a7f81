"""The executor end to end: a box placed by the simulated Panda; failures; the CLI."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from robot.drivers import make_driver
from robot.drivers.dry_run import validate_file
from robot.executor import Executor, choose_base_pose
from simify_gym.cli import main
from simify_gym.scene_format import FORMAT, load_scene
from simify_gym.scene_writer import write_scene_dir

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


def test_sim_places_a_box_at_its_goal(tmp_path):
    scene = box_scene(tmp_path)
    report = Executor(scene, make_driver("sim"), log=None).run(plan_for(scene, GOAL))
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
    assert outcome.planning_seconds < 10.0  # the target (2 s) is a benchmark's, not a test's
    assert report.executed_score == pytest.approx(50.0, abs=1.0)  # the box's 5 cm of 10 cm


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


def test_dry_run_writes_valid_trajectories(tmp_path):
    scene = box_scene(tmp_path)
    path = tmp_path / "traj.json"
    report = Executor(scene, make_driver("dry-run", path=path), log=None).run(
        plan_for(scene, GOAL)
    )
    assert report.objects[0].ok and report.executed_score is None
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


def test_cli_refuses_a_plan_of_another_scene(tmp_path, capsys):
    from simify_gym.builtin import builtin_scene_dir

    plan_file = tmp_path / "plan.json"
    args = ["--num-envs", "8", "--generations", "1", "--no-validation", "--workers", "1"]
    assert main(["optimize", "Simify-Stacking", *args, "--out", str(tmp_path), "--quiet"]) == 0
    code = main(["execute", str(plan_file), "--scene", str(builtin_scene_dir("dominoes")),
                 "--driver", "dry-run"])  # fmt: skip
    assert code == 2
    assert "refusing" in capsys.readouterr().err


def test_execute_real_example_rehearses_from_a_frame(tmp_path, monkeypatch):
    """examples/execute_real.py --dry-run: poses from a rendered frame, commands checked."""
    import runpy
    import sys

    from real2sim.frames import Intrinsics, look_at
    from real2sim.inputs import write_input
    from real2sim.rendering import render
    from simify_gym.geometry import transform_points

    scene = box_scene(tmp_path)
    table = trimesh.creation.box((1.0, 1.0, 0.04))
    table.apply_translation((0, 0, -0.02))
    box = scene.objects[0].visual.copy()
    box.vertices = transform_points(scene.objects[0].initial_pose.as_array(), box.vertices)
    intrinsics = Intrinsics(fx=300, fy=300, cx=160, cy=120, width=320, height=240)
    frame = render([table, box], intrinsics, look_at((0.1, -0.6, 0.5), (0, -0.1, 0))).frame
    write_input(tmp_path / "frame", [frame])
    args = ["--num-envs", "8", "--generations", "1", "--no-validation", "--workers", "1"]
    out = tmp_path / "opt"
    assert main(["optimize", "Simify-Scene", "--scene", str(scene.root), *args,
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    monkeypatch.setattr(sys, "argv", [
        "execute_real.py", str(out / "plan.json"), "--scene", str(scene.root),
        "--frame", str(tmp_path / "frame"), "--base-pose", "-0.5", "0", "0", "--dry-run",
        "--out", str(tmp_path / "real")])  # fmt: skip
    example = Path(__file__).resolve().parents[1] / "examples" / "execute_real.py"
    runpy.run_path(str(example), run_name="__main__")
    report = json.loads((tmp_path / "real" / "execution.json").read_text())
    assert report["driver"] == "dry-run" and report["objects"][0]["ok"]
    assert validate_file(tmp_path / "real" / "trajectories.json") == []
