"""The ``simify`` console script, end to end on tiny budgets."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simify.cli import main
from simify.search_configs import search_config
from simify_gym.builtin import builtin_scene_dir


def test_envs_lists_every_id(capsys):
    assert main(["envs"]) == 0
    out = capsys.readouterr().out.split()
    assert out == ["Simify-Stacking", "Simify-Cantilever", "Simify-Dominoes", "Simify-Scene"]


def test_check_scene_accepts_a_good_scene_and_names_what_is_wrong(tmp_path, capsys):
    scene = tmp_path / "scene"
    shutil.copytree(builtin_scene_dir("cantilever"), scene)
    assert main(["check-scene", str(scene)]) == 0
    assert "ok" in capsys.readouterr().out
    data = json.loads((scene / "scene.json").read_text())
    data["objects"][1]["mass"] = -1
    (scene / "scene.json").write_text(json.dumps(data))
    assert main(["check-scene", str(scene)]) == 2
    err = capsys.readouterr().err
    assert "scene.json: objects[1].mass:" in err


def test_random_writes_a_summary(tmp_path):
    out = tmp_path / "summary.json"
    args = ["random", "Simify-Cantilever", "--rollouts", "8", "--num-envs", "4", "--out", str(out)]
    assert main(args) == 0
    summary = json.loads(out.read_text())
    assert summary["rollouts"] == 8
    assert 0 <= summary["task_score_mean"] <= 100


@pytest.mark.parametrize(
    "argv, message",
    [
        (["random", "Simify-Nope"], "valid ids: Simify-Stacking"),
        (["random", "Simify-Scene"], "needs --scene"),
        (["random", "Simify-Stacking", "--rollouts", "0"], "must be positive"),
    ],
)
def test_bad_arguments_fail_clearly(argv, message):
    with pytest.raises(SystemExit, match=message):
        main(argv)


def test_console_script_is_installed():
    script = Path(sys.executable).parent / "simify"
    result = subprocess.run([str(script), "envs"], capture_output=True, text=True, check=True)
    assert "Simify-Dominoes" in result.stdout


def test_optimize_then_evaluate_end_to_end(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["optimize", "Simify-Cantilever", "--num-envs", "8", "--generations", "2"]
    args += ["--validation-candidates", "2", "--validation-repeats", "4", "--processes", "1"]
    args += ["--out", str(out), "--quiet"]
    assert main(args) == 0
    for name in ("plan.json", "history.csv", "rewards.png", "arrangement.png", "checkpoint.pkl"):
        assert (out / name).is_file(), name
    plan = json.loads((out / "plan.json").read_text())
    assert plan["format"] == "simify-plan/1" and plan["scene"]["env_id"] == "Simify-Cantilever"
    assert len(plan["objects"]) == 2
    result = tmp_path / "eval.json"
    evaluate = ["evaluate", str(out / "plan.json"), "--repeats", "16", "--num-envs", "8"]
    assert main([*evaluate, "--processes", "1", "--out", str(result)]) == 0
    summary = json.loads(result.read_text())
    assert summary["repeats"] == 16 and 0 <= summary["task_score_mean"] <= 100
    assert summary["placement_noise"] == {"position_std": 0.01, "rotation_std": 0.02}
    # the validation's penetration tolerance, recorded in the plan and scored with again
    assert plan["max_penetration"] == summary["max_penetration"] == 0.02
    # Resume a finished run: it re-validates and writes the plan again.
    assert main([*args, "--resume"]) == 0
    # ... but not in another height encoding: its population would decode differently.
    assert main([*args, "--resume", "--drop-gap", "0.002,0.02"]) == 2
    assert "action_encoding" in capsys.readouterr().err


def test_optimize_takes_the_task_config_and_evaluate_replays_a_drop_plan(tmp_path):
    # Stacking's search config searches drop gaps; flags given on the command line win.
    out = tmp_path / "stack"
    args = ["optimize", "Simify-Stacking", "--num-envs", "4", "--generations", "1"]
    args += ["--validation-candidates", "2", "--validation-repeats", "2", "--processes", "1"]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    plan = json.loads((out / "plan.json").read_text())
    assert plan["height_mode"] == "drop" and len(plan["action"]) == 12
    assert plan["drop_gap"] == list(search_config("Simify-Stacking").drop_gap)
    assert plan["optimizer"]["popsize"] == 4
    # The config's 4 rounds of successive halving on a pool of 2: both once, then the better
    # one twice more (3 rollouts behind its expectation).
    assert plan["validation"] == {"candidates": 2, "repeats": 3, "rounds": [[2, 1], [1, 2]]}
    result = tmp_path / "eval.json"
    evaluate = ["evaluate", str(out / "plan.json"), "--repeats", "4", "--num-envs", "4"]
    assert main([*evaluate, "--processes", "1", "--out", str(result)]) == 0
    summary = json.loads(result.read_text())
    assert summary["height_mode"] == "drop"
    # scored under another noise (an arm's precision): the env is built with it
    quiet = tmp_path / "quiet.json"
    assert (
        main([*evaluate, "--processes", "1", "--placement-noise", "0,0", "--out", str(quiet)]) == 0
    )
    exact = json.loads(quiet.read_text())
    assert exact["placement_noise"] == {"position_std": 0.0, "rotation_std": 0.0}
    for bad in ("1cm", "0.01", "-1,0"):
        with pytest.raises(SystemExit, match="placement-noise"):
            main([*evaluate, f"--placement-noise={bad}"])
    absolute = tmp_path / "abs"
    assert main([*args, "--height-mode", "absolute", "--out", str(absolute), "--quiet"]) == 0
    assert json.loads((absolute / "plan.json").read_text())["height_mode"] == "absolute"
    # Another gap range: the plan records it, and evaluate builds its env with it (a replay
    # in the default range would refuse the plan).
    wide = tmp_path / "wide"
    assert main([*args, "--drop-gap", "0.001,0.08", "--out", str(wide), "--quiet"]) == 0
    assert json.loads((wide / "plan.json").read_text())["drop_gap"] == [0.001, 0.08]
    evaluate[1] = str(wide / "plan.json")
    assert main([*evaluate, "--processes", "1"]) == 0
    # Another penetration tolerance, or none: recorded, and evaluate scores with the same.
    for flag, tolerance in (("0.004", 0.004), ("off", None)):
        tight = tmp_path / f"pen_{flag}"
        assert main([*args, "--max-penetration", flag, "--out", str(tight), "--quiet"]) == 0
        assert json.loads((tight / "plan.json").read_text())["max_penetration"] == tolerance
        evaluate[1] = str(tight / "plan.json")
        assert main([*evaluate, "--processes", "1", "--out", str(result)]) == 0
        assert json.loads(result.read_text())["max_penetration"] == tolerance


def test_optimize_rejects_bad_budgets_and_optimizers(tmp_path):
    base = ["optimize", "Simify-Cantilever", "--out", str(tmp_path / "x"), "--processes", "1"]
    with pytest.raises(SystemExit, match="valid: evo, random, cma"):
        main([*base, "--optimizer", "nelder-mead"])
    with pytest.raises(SystemExit, match="--generations >= 1"):
        main([*base, "--generations", "0"])
    for flag in ("--validation-candidates", "--validation-repeats", "--validation-rounds"):
        with pytest.raises(SystemExit, match="--validation-rounds must be >= 1"):
            main([*base, flag, "0"])
    for bad, message in (
        ("2mm,5cm", "LOW,HIGH"),
        ("0.05", "LOW,HIGH"),
        ("0.05,0.01", "LOW < HIGH"),
    ):
        with pytest.raises(SystemExit, match=f"--drop-gap must .*{message}"):
            main([*base, "--drop-gap", bad])
    for bad in ("5mm", "-0.01", "nan"):
        with pytest.raises(SystemExit, match="--max-penetration must be metres >= 0 or 'off'"):
            main([*base, "--max-penetration", bad])
    assert not (tmp_path / "x").exists()


def test_evaluate_refuses_a_plan_for_another_scene(tmp_path, capsys):
    scene = tmp_path / "scene"
    shutil.copytree(builtin_scene_dir("cantilever"), scene)
    out = tmp_path / "run"
    args = ["optimize", "Simify-Scene", "--scene", str(scene), "--num-envs", "4"]
    args += [
        "--generations",
        "1",
        "--no-validation",
        "--processes",
        "1",
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(args) == 0
    data = json.loads((scene / "scene.json").read_text())
    data["objects"][1]["friction"] = 0.9  # the scene changed after planning
    (scene / "scene.json").write_text(json.dumps(data))
    assert main(["evaluate", str(out / "plan.json"), "--repeats", "4", "--processes", "1"]) == 2
    assert "refusing" in capsys.readouterr().err


def test_evaluate_reports_a_broken_plan(tmp_path, capsys):
    plan = tmp_path / "plan.json"
    plan.write_text("{not json")
    assert main(["evaluate", str(plan)]) == 2
    assert "plan.json" in capsys.readouterr().err


def test_resume_without_or_with_a_broken_checkpoint_fails_clearly(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["optimize", "Simify-Cantilever", "--num-envs", "4", "--generations", "1"]
    args += ["--processes", "1", "--out", str(out), "--quiet", "--resume"]
    assert main(args) == 2
    assert "checkpoint.pkl: file does not exist" in capsys.readouterr().err
    out.mkdir()
    (out / "checkpoint.pkl").write_bytes(b"not a pickle")
    assert main(args) == 2
    assert "cannot resume" in capsys.readouterr().err
    assert (out / "checkpoint.pkl").read_bytes() == b"not a pickle"  # left as it was


def test_optimize_help_names_each_task_config(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")  # argparse wraps help at the terminal's width
    with pytest.raises(SystemExit) as exit_:
        main(["optimize", "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    low, high = search_config("Simify-Stacking").drop_gap
    assert f"Simify-Stacking: {low},{high}" in text
    assert f"Simify-Dominoes: {search_config('Simify-Dominoes').generations}" in text


def test_optimize_names_the_valid_env_ids_and_evaluate_a_missing_plan(tmp_path, capsys):
    out = tmp_path / "x"
    with pytest.raises(SystemExit, match="unknown env id 'Simify-Nope'; valid ids: Simify-"):
        main(["optimize", "Simify-Nope", "--out", str(out), "--quiet"])
    assert not out.exists()
    missing = tmp_path / "no_plan.json"
    assert main(["evaluate", str(missing)]) == 2
    err = capsys.readouterr().err
    assert "no_plan.json" in err and "does not exist" in err


def test_execute_on_a_real_arm_needs_a_camera_and_says_so_before_it_connects(
    tmp_path, capsys, monkeypatch
):
    from tests.robot.test_executor import GOAL, box_scene, full_plan

    plan = full_plan(box_scene(tmp_path), GOAL, tmp_path / "plan.json")
    arm = ["execute", str(plan), "--driver", "franka", "--host", "172.16.0.2",
           "--base-pose", "-0.5", "0", "0", "--out", str(tmp_path / "run")]  # fmt: skip

    def refused(*extra) -> str:
        assert main([*arm, *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith("simify execute: error:"), err
        return err

    for extra in ((), ("--perception", "exact")):  # no camera: no poses on a real arm
        err = refused(*extra)
        assert "franka driver sees the objects only through a camera (none was given)" in err
        assert "--camera realsense --camera-pose camera_pose.json, or --camera DIR" in err
    for extra in (("--camera", "sim"), ("--perception", "segmented")):  # no simulation to draw
        assert "--camera sim draws a simulation" in refused(*extra)
    assert "needs its pose" in refused("--camera", "realsense")
    pose = tmp_path / "camera_pose.json"
    pose.write_text(json.dumps({"world_from_camera": np.eye(4).tolist()}))
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # the extra is not installed
    assert "pip install 'simify[realsense]'" in refused("--camera", "realsense", "--camera-pose",
                                                          str(pose))  # fmt: skip
    assert "unknown camera" in refused("--camera", str(tmp_path / "no_captures"))
    capture = tmp_path / "captures"
    capture.mkdir()
    assert "no capture folders" in refused("--camera", str(capture))
    assert "--perception registered takes the renderer's masks" in refused(
        "--camera", str(capture), "--perception", "registered"
    )
    assert "--perception exact takes the driver's poses" in refused(
        "--camera", str(capture), "--perception", "exact"
    )
    # a camera that works: then the arm is connected to (here: its extra is missing)
    from real2sim.frames import Intrinsics, RGBDFrame
    from real2sim.inputs import write_input

    k = Intrinsics(fx=50.0, fy=50.0, cx=16.0, cy=12.0, width=32, height=24)
    frame = RGBDFrame(np.zeros((24, 32, 3), np.uint8), np.full((24, 32), 0.8, np.float32), k,
                      np.eye(4))  # fmt: skip
    write_input(capture / "look_000", [frame])
    monkeypatch.setitem(sys.modules, "pylibfranka", None)
    assert "pip install 'simify[franka]'" in refused("--camera", str(capture))
    assert not (tmp_path / "run").exists()  # nothing was executed, nothing written
