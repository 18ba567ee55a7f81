"""simify run: a rendered capture becomes a scene, a plan, its score and a simulated execution;
a rerun reuses what finished; bad input stops at its stage and keeps what came before.
"""

from __future__ import annotations

import json
import shutil

import pytest

from simify.cli import main
from simify.pipeline import PipelineConfig, PipelineError, run_pipeline, summary_text
from tests.real2sim.test_pipeline import tabletop, write_capture

#: A short search: the chain is under test here, not the search's score.
QUICK = PipelineConfig(
    task="stacking", num_envs=16, generations=2, validation_candidates=4, repeats=32,
    pictures=False,
)  # fmt: skip


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    # A box and a can that the Panda's 8 cm hand can take.
    meshes = tabletop(box_size=(0.09, 0.055, 0.07), can_size=(0.03, 0.10))
    return write_capture(tmp_path_factory.mktemp("run") / "capture", meshes)


@pytest.fixture(scope="module")
def job(capture, tmp_path_factory):
    out = tmp_path_factory.mktemp("run_out") / "job"
    return out, run_pipeline(capture, out, QUICK, log=None)


def test_every_stage_writes_its_folder_and_the_summary_reads_them(job):
    out, summary = job
    assert summary["stages"] == {s: "done" for s in ("real2sim", "search", "evaluation",
                                                      "execution")}  # fmt: skip
    for path in ("scene/scene.json", "search/plan.json", "evaluation/evaluate.json",
                 "execution/execution.json", "pipeline.json"):  # fmt: skip
        assert (out / path).stat().st_size > 0, path
    # Two objects found in the capture (a box and a can), both movable for stacking.
    assert sorted(summary["objects"].values()) == ["movable", "movable"]
    plan = json.loads((out / "search" / "plan.json").read_text())
    assert plan["scene"]["path"] == str(out / "scene")
    # A stacking scene from a capture is searched as Simify-Stacking is: drop gaps of 2-5 mm.
    assert plan["height_mode"] == "drop" and plan["drop_gap"] == [0.002, 0.005]
    assert sorted(summary["order"]) == sorted(summary["objects"])
    assert 0 <= summary["evaluated_score"] <= 100
    # The simulated arm carried the plan out; what it could not place is named with its stage.
    execution = json.loads((out / "execution" / "execution.json").read_text())
    assert execution["driver"] == "sim"
    outcomes = [*summary["placed"], *summary["failures"], *summary["not_tried"]]
    assert sorted(outcomes) == sorted(summary["order"])
    assert set(summary["failures"]) == {o["name"] for o in execution["objects"] if not o["ok"]}
    text = summary_text(summary)
    assert "found 2 objects" in text and "executed: placed" in text
    record = json.loads((out / "pipeline.json").read_text())
    assert record["summary"] == summary
    assert record["stages"]["search"]["argv"][:2] == ["optimize", "Simify-Scene"]


def test_a_rerun_reuses_every_finished_stage(job, capture):
    out, summary = job
    plan = (out / "search" / "plan.json").read_bytes()
    lines: list[str] = []
    again = run_pipeline(capture, out, QUICK, log=lines.append)
    assert set(again["stages"].values()) == {"reused"}
    assert (out / "search" / "plan.json").read_bytes() == plan
    assert again["expected_score"] == summary["expected_score"]
    assert any("search: reused" in line for line in lines)


def test_until_stops_after_its_stage_and_a_later_run_goes_on(job, capture, tmp_path, capsys):
    done, _ = job
    out = tmp_path / "job"
    shutil.copytree(done / "scene", out / "scene")
    shutil.copytree(done / "search", out / "search")
    argv = ["run", str(capture), "--out", str(out), "--num-envs", "16", "--generations", "2",
            "--validation-candidates", "4", "--repeats", "32", "--no-pictures"]  # fmt: skip
    assert main([*argv, "--until", "search"]) == 0
    record = json.loads((out / "pipeline.json").read_text())
    assert record["summary"]["stages"] == {"real2sim": "reused", "search": "reused"}
    assert not (out / "evaluation").exists() and not (out / "execution").exists()
    assert "plan:" in capsys.readouterr().out
    with pytest.raises(ValueError, match="'plan' is no stage"):
        PipelineConfig(until="plan")


def test_a_rerun_with_record_reuses_every_finished_stage(job, capture):
    """A recording changes nothing a stage makes: its flag is no other setting."""
    out, _ = job
    recorded = PipelineConfig(**{**QUICK.__dict__, "record": True})
    again = run_pipeline(capture, out, recorded, log=None)
    assert set(again["stages"].values()) == {"reused"}


def test_record_gives_real2sim_the_search_and_the_execution_their_recording(tmp_path):
    from simify.cli import build_parser
    from simify.pipeline import stage_arguments

    out = tmp_path / "out"
    stages = stage_arguments(tmp_path, out, PipelineConfig(record=True))
    parser = build_parser()
    assert parser.parse_args(stages["search"]).record == str(out / "recordings" / "search.rrd")
    execution = parser.parse_args(stages["execution"]).record
    assert execution == str(out / "recordings" / "execution.rrd")
    assert parser.parse_args(stages["real2sim"]).record == str(out / "recordings" / "scene.rrd")
    assert "--record" not in stages["evaluation"]
    assert "--record" not in stage_arguments(tmp_path, out, PipelineConfig())["search"]


def test_a_rerun_with_other_settings_is_refused_and_changes_nothing(job, capture):
    out, _ = job
    record = (out / "pipeline.json").read_bytes()
    other = PipelineConfig(**{**QUICK.__dict__, "generations": 3})
    with pytest.raises(PipelineError, match="search stage had other settings"):
        run_pipeline(capture, out, other, log=None)
    assert (out / "pipeline.json").read_bytes() == record


def test_a_capture_without_depth_stops_at_real2sim(capture, tmp_path, capsys):
    broken = tmp_path / "capture"
    shutil.copytree(capture, broken)
    for depth in broken.glob("depth.*"):
        depth.unlink()
    out = tmp_path / "job"
    assert main(["run", str(broken), "--out", str(out), "--generations", "1"]) == 2
    err = capsys.readouterr().err
    assert "stage real2sim failed" in err
    assert not (out / "search").exists() and not (out / "scene").exists()
    record = json.loads((out / "pipeline.json").read_text())
    assert record["stages"]["real2sim"]["status"] == "failed"


def test_a_capture_with_no_table_stops_at_real2sim(tmp_path, capsys):
    # The box and the can, floating: the largest plane is a face of the box, standing upright,
    # which real2sim refuses as the table (a camera pose gives it the world's z-up).
    objects_alone = tabletop()[1:]
    capture = write_capture(tmp_path / "capture", objects_alone)
    out = tmp_path / "job"
    assert main(["run", str(capture), "--out", str(out), "--generations", "1"]) == 2
    err = capsys.readouterr().err
    assert "camera_pose: the table plane is tilted" in err and "stage real2sim failed" in err
    assert not (out / "scene").exists() and not (out / "search").exists()


def test_a_missing_capture_is_named(tmp_path):
    with pytest.raises(PipelineError, match="not a folder"):
        run_pipeline(tmp_path / "nothing", tmp_path / "job", QUICK, log=None)
    assert not (tmp_path / "job").exists()


def test_the_search_checks_that_the_arm_can_carry_its_plan_out(job):
    out, summary = job
    record = summary["feasibility"]
    assert record == json.loads((out / "search" / "plan.json").read_text())["feasibility"]
    assert record["checked"] and 0 <= record["chosen"] < len(record["checked"])
    assert "executable:" in summary_text(summary)


def test_an_arm_that_reaches_nothing_fails_at_planning_and_keeps_the_rest(job, capture, tmp_path):
    done, _ = job
    out = tmp_path / "far"
    shutil.copytree(done / "scene", out / "scene")  # real2sim's output, reused
    scene = (out / "scene" / "scene.json").read_bytes()
    far = (1.6, 0.0, 3.14159)  # 1.6 m from the objects: beyond the Panda's 0.85 m reach
    summary = run_pipeline(capture, out, PipelineConfig(**{**QUICK.__dict__, "base_pose": far}),
                           log=None)  # fmt: skip
    assert summary["stages"] == {"real2sim": "reused", "search": "done", "evaluation": "done",
                                 "execution": "done"}  # fmt: skip
    # the search found no candidate the arm can carry out, and says so
    assert summary["feasibility"]["ok"] is False
    assert all(not c["ok"] for c in summary["feasibility"]["checked"])
    first, *rest = summary["order"]
    assert summary["failures"][first]["stage"] == "planning"
    assert summary["not_tried"] == rest and summary["placed"] == []
    text = summary_text(summary)
    assert "executable: none of the" in text and f"{first}: failed at planning" in text
    assert (out / "scene" / "scene.json").read_bytes() == scene


def test_a_plan_the_executor_refuses_fails_the_execution_stage_and_keeps_the_rest(
    job, capture, tmp_path, capsys
):
    done, _ = job
    out = tmp_path / "job"
    shutil.copytree(done, out)
    (out / "pipeline.json").unlink()  # its arguments name the other folder
    shutil.rmtree(out / "execution")
    plan_file = out / "search" / "plan.json"
    plan = json.loads(plan_file.read_text())
    plan["scene"]["sha256"] = "0" * 64  # as if made for another scene
    plan_file.write_text(json.dumps(plan))
    kept = {p: (out / p).read_bytes() for p in ("scene/scene.json", "search/plan.json",
                                               "evaluation/evaluate.json")}  # fmt: skip
    argv = ["run", str(capture), "--out", str(out), "--num-envs", "16", "--generations", "2",
            "--validation-candidates", "4", "--repeats", "32", "--no-pictures"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "simify execute: error:" in err and "sha256" in err
    record = json.loads((out / "pipeline.json").read_text())
    assert record["stages"]["execution"]["status"] == "failed"
    assert not (out / "execution" / "execution.json").exists()
    assert {p: (out / p).read_bytes() for p in kept} == kept


def test_the_search_stage_passes_the_executable_time_limit(tmp_path):
    from simify.cli import build_parser
    from simify.pipeline import stage_arguments

    default = stage_arguments(tmp_path, tmp_path / "out", PipelineConfig())["search"]
    assert "--executable" in default and "--executable-seconds" not in default
    search = stage_arguments(tmp_path, tmp_path / "out", PipelineConfig(executable_seconds=0))
    args = build_parser().parse_args(search["search"])
    assert args.executable and args.executable_seconds == 0.0  # 0: no limit
    with pytest.raises(SystemExit, match="--executable-seconds must be >= 0"):
        main([*search["search"][:-2], "--executable-seconds", "-1"])
    assert args.executable_for == "any"  # the simulated arm plans without a workspace box
    for driver in ("franka", "fake-franka"):  # their planner keeps the TCP inside theirs
        franka = stage_arguments(tmp_path, tmp_path / "out", PipelineConfig(driver=driver))
        assert build_parser().parse_args(franka["search"]).executable_for == "franka"


def test_run_passes_its_camera_to_the_execution_stage(tmp_path, monkeypatch):
    import simify.pipeline as pipeline

    configs = []

    def recorded(capture, out, config, **_):
        configs.append(config)
        return {"stages": {stage: "done" for stage in pipeline.STAGES}}

    monkeypatch.setattr(pipeline, "run_pipeline", recorded)
    pose = tmp_path / "camera_pose.json"
    argv = ["run", str(tmp_path), "--out", str(tmp_path / "out"), "--driver", "fake-franka"]
    assert main([*argv, "--camera", "sim", "--camera-pose", str(pose)]) == 0
    (config,) = configs
    stages = pipeline.stage_arguments(tmp_path, tmp_path / "out", config)
    from simify.cli import build_parser

    execution = build_parser().parse_args(stages["execution"])
    assert (execution.driver, execution.camera, execution.camera_pose) == (
        "fake-franka", "sim", str(pose),
    )  # fmt: skip
    assert "--camera" not in stages["search"]
