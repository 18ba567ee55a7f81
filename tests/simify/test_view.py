"""simify view: each kind of output folder is recognised, read and recorded (checked by reading
the .rrd back), the page is served on 127.0.0.1, and a bad folder is a clear error with exit 2.

The scene is made by real2sim from a rendered capture of three objects (the capture is built as
tests/real2sim/test_pipeline.py builds its own, without importing that module, which loads the
simulator); the search and execution folders around it are written here as the commands write
them, so that no search or simulation runs.
"""

from __future__ import annotations

import json
import shutil
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import trimesh

from simify.cli import main
from simify.view.errors import ViewError
from simify.view.folders import folder_kind

rerun = pytest.importorskip("rerun", reason='the view extra: pip install "simify[view]"')
from rerun.chunk import RrdReader  # noqa: E402

from simify.view.arm import panda  # noqa: E402
from simify.view.record import record_folder  # noqa: E402
from simify.view.recorder import Recorder  # noqa: E402
from simify.view.scene_reader import read_scene  # noqa: E402

SEGMENTS = (("approach", "grasp", 0.08), ("grasp", "grasp", 0.05), ("lift", "transfer", 0.05),
            ("transfer", "transfer", 0.05), ("pre_place", "placement", 0.05),
            ("descent", "placement", 0.05), ("release", "placement", 0.08),
            ("retreat", "placement", 0.08))  # fmt: skip
REST = [0.0, np.pi / 8, 0.0, -5 * np.pi / 8, 0.0, 3 * np.pi / 4, np.pi / 4]


def write_capture(folder: Path) -> Path:
    """One rendered 320 x 240 view of a box, a can and a block on a table (a real2sim input)."""
    from real2sim.frames import Intrinsics, look_at
    from real2sim.inputs import write_input
    from real2sim.rgbd_renderer import render

    table = trimesh.creation.box((1.0, 1.0, 0.04))
    table.apply_translation((0, 0, -0.02))
    box = trimesh.creation.box((0.09, 0.055, 0.07))
    box.apply_translation((-0.12, 0.0, 0.035))
    can = trimesh.creation.cylinder(radius=0.03, height=0.10, sections=32)
    can.apply_translation((0.10, 0.03, 0.05))
    block = trimesh.creation.box((0.05, 0.05, 0.05))
    block.apply_translation((0.0, 0.12, 0.025))
    intrinsics = Intrinsics(fx=300, fy=300, cx=160, cy=120, width=320, height=240)
    pose = look_at((0.05, -0.55, 0.45), (0.0, 0.0, 0.05))
    return write_input(folder, [render([table, box, can, block], intrinsics, pose).frame])


def write_search(folder: Path, scene_dir: Path) -> dict:
    """plan.json, history.csv and run.json as simify optimize writes them, for ``scene_dir``."""
    from simify_scene.plan_format import write_plan

    scene = read_scene(scene_dir)
    names = [o.name for o in scene.objects]
    goals = {name: [0.0, 0.0, 0.05 + 0.1 * i, 1.0, 0.0, 0.0, 0.0] for i, name in enumerate(names)}
    plan = {
        "format": "simify-plan/1",
        "scene": {
            "env_id": "Simify-Scene",
            "path": str(scene_dir),
            "name": "scene",
            "sha256": scene.sha256,
        },  # fmt: skip
        "objects": [
            {"name": n, "goal_pose": {"p": goals[n][:3], "q": goals[n][3:]}} for n in names
        ],  # fmt: skip
        "order": names,
        "expected": {
            "reward_mean": 0.15,
            "reward_std": 0.02,
            "task_score_mean": 65.0,
            "task_score_std": 9.0,
            "rollouts": 64,
        },  # fmt: skip
        "placement_noise": {"position_std": 0.01, "rotation_std": 0.02},
        "optimizer": {
            "name": "evo",
            "settings": {},
            "generations": 3,
            "popsize": 16,
            "rollouts": 48,
        },  # fmt: skip
        "validation": {"candidates": 4, "repeats": 64},
        "seed": 0,
        "timings": {"optimize_s": 1.0, "validate_s": 1.0, "total_s": 2.0},
        "height_mode": "absolute",
        "created": "2026-12-01T12:00:00+00:00",
    }
    write_plan(folder / "plan.json", plan)
    rows = ["generation,best_reward,gen_best,gen_mean,gen_std,nan_count,rollouts,seconds,"
            "rollouts_per_s"]  # fmt: skip
    rows += [
        f"{g},{0.1 + 0.01 * g},{0.1 + 0.01 * g},{0.05 * g},0.01,0,16,0.1,160" for g in (1, 2, 3)
    ]
    (folder / "history.csv").write_text("\n".join(rows) + "\n")
    validation = {"index": 1, "means": [0.1, 0.15, 0.12, None], "stds": [0.01] * 4,
                  "counts": [16, 64, 16, 16]}  # fmt: skip
    (folder / "run.json").write_text(json.dumps({"validation": validation}))
    return goals


def write_execution(folder: Path, goals: dict, *, dry_run: bool = False) -> dict:
    """execution.json of a run that placed all objects but the last (stopped at its grasp)."""
    names = list(goals)
    objects = []
    for i, name in enumerate(names):
        last = i == len(names) - 1
        kept = SEGMENTS[:1] if last else SEGMENTS
        segments = [
            {"segment": seg, "stage": stage, "status": "reached", "time": 0.5, "gripper": grip,
             "qpos": (np.array(REST) + 0.05 * (i + k)).tolist()}
            for k, (seg, stage, grip) in enumerate(kept)
        ]  # fmt: skip
        objects.append({
            "name": name, "stage": "grasp" if last else "done", "ok": not last,
            "reason": "no grasp held" if last else "", "position_error_m": None if last else 0.004,
            "release_offset_m": None if last else [0.001, -0.002, -0.003],
            "goal_pose": goals[name], "segments": segments,
            "looks": [{"look": 1, "purpose": "pick", "points": 120, "fitness": 0.9, "rmse": 0.002,
                       "source": "segmented"}] if i == 0 else [],
        })  # fmt: skip
    data = {"driver": "dry-run" if dry_run else "sim", "base_pose": [0.3, -0.4, 0, 1, 0, 0, 0],
            "objects": objects, "executed_score": 50.0, "expected_score": 65.0, "seconds": 3.0,
            "pictures": []}  # fmt: skip
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "execution.json").write_text(json.dumps(data))
    return data


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """A simify run folder: a real2sim scene, a search and an execution around it."""
    from real2sim.pipeline import Real2SimConfig, run_real2sim

    root = tmp_path_factory.mktemp("view")
    capture = write_capture(root / "capture")
    out = root / "job"
    run_real2sim(capture, out / "scene", Real2SimConfig(task="stacking"), log=None)
    (out / "search").mkdir()
    goals = write_search(out / "search", out / "scene")
    write_execution(out / "execution", goals)
    summary = {"stages": {"real2sim": "done", "search": "done", "execution": "done"}}
    (out / "pipeline.json").write_text(json.dumps({"stages": {}, "summary": summary}))
    return out


def entities(path: Path) -> dict[str, dict[str, list]]:
    """A recording read back: per entity path, per column, the values of every row (a row
    without the column counts as None, so that the columns of an entity stay aligned).
    """
    rows: dict[str, list[dict]] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch().to_pydict()
        count = len(next(iter(batch.values())))
        rows.setdefault(chunk.entity_path, []).extend(
            {k: v[i] for k, v in batch.items()} for i in range(count)
        )
    out = {}
    for entity, entity_rows in rows.items():
        keys = {k for r in entity_rows for k in r}
        out[entity] = {k: [r.get(k) for r in entity_rows] for k in keys}
    return out


def timed(columns: dict[str, list], name: str, timeline: str = "execution_s") -> list:
    """The values of column ``name`` on ``timeline``, in time order."""
    pairs = [(t, v) for t, v in zip(columns.get(timeline, []), columns[name]) if v is not None]
    return [v for t, v in sorted(pairs, key=lambda p: p[0]) if t is not None]


def record(folder: Path, tmp_path: Path, **kwargs) -> dict[str, dict[str, list]]:
    file = tmp_path / "view.rrd"
    recorder = Recorder(file=file)
    record_folder(folder, recorder, **kwargs)
    del recorder
    return entities(file)


def test_every_kind_of_folder_is_recognised(job, tmp_path):
    assert folder_kind(job) == "pipeline"
    assert folder_kind(job / "scene") == "scene"
    assert folder_kind(job / "search") == "search"
    assert folder_kind(job / "execution") == "execution"
    (tmp_path / "empty").mkdir()
    for bad, reason in ((tmp_path / "nothing", "no such folder"), (tmp_path / "empty", "empty"),
                        (job / "pipeline.json", "not a folder"), (job / "scene" / "stages",
                        "not an output folder")):  # fmt: skip
        with pytest.raises(ViewError, match=reason):
            folder_kind(bad)


def test_a_scene_shows_its_captured_points_over_each_mesh_with_its_fit(job, tmp_path):
    scene = read_scene(job / "scene")
    assert len(scene.objects) == 3 and all(o.points is not None for o in scene.objects)
    got = record(job / "scene", tmp_path)
    for obj in scene.objects:
        mesh = got[f"/scene/world/objects/{obj.name}/mesh"]
        assert len(mesh["Mesh3D:vertex_positions"][0]) == len(obj.vertices)
        assert len(mesh["Mesh3D:triangle_indices"][0]) == len(obj.faces)
        pose = got[f"/scene/world/objects/{obj.name}"]
        np.testing.assert_allclose(pose["Transform3D:translation"][0][0], obj.pose[:3], atol=1e-6)
        points = got[f"/scene/world/points/{obj.name}"]["Points3D:positions"][0]
        assert len(points) == len(obj.points) > 100
        # the points (world frame) lie on the posed mesh: inside its box, give or take 1 cm
        local = trimesh.transform_points(np.asarray(points), np.linalg.inv(_matrix(obj.pose)))
        low, high = obj.vertices.min(0) - 0.01, obj.vertices.max(0) + 0.01
        assert np.all((local > low) & (local < high))
    table = got["/scene/numbers"]["TextDocument:text"][0][0]
    assert all(o.name in table for o in scene.objects) and "residual" in table
    assert got["/scene/masks"]["EncodedImage:blob"]  # the numbered masks of the report


def _matrix(pose):
    from simify_scene.geometry import pose_to_matrix

    return pose_to_matrix(pose)


def test_a_search_shows_the_arrangement_rewards_and_candidates(job, tmp_path):
    plan = json.loads((job / "search" / "plan.json").read_text())
    got = record(job / "search", tmp_path, scene_dir=job / "scene")
    for step, obj in enumerate(plan["objects"], start=1):
        pose = got[f"/search/world/objects/{obj['name']}"]
        np.testing.assert_allclose(pose["Transform3D:translation"][0][0], obj["goal_pose"]["p"])
        assert got[f"/search/world/objects/{obj['name']}/label"]["Points3D:labels"][0] == [
            f"{step}. {obj['name']}"
        ]
    best = timed(got["/search/rewards/best_reward"], "Scalars:scalars", "generation")
    assert [v[0] for v in best] == pytest.approx([0.11, 0.12, 0.13])
    assert got["/search/validation"]["BarChart:values"][0][0]["shape"] == [4]
    summary = got["/search/summary"]["TextDocument:text"][0][0]
    assert "1 (chosen)" in summary and " → ".join(plan["order"]) in summary


def test_a_lone_search_whose_scene_is_elsewhere_needs_it_named(job, tmp_path, capsys):
    assert main(["view", str(job / "search"), "--save", str(tmp_path / "a.rrd"), "--no-serve"]) == 2
    err = capsys.readouterr().err
    assert "plan.json: scene.path names" in err and "--scene DIR" in err
    assert "Traceback" not in err and not list(tmp_path.glob("a.rrd*"))  # no half-written file


def test_an_execution_of_three_objects_records_the_arm_the_objects_and_the_stops(job, tmp_path):
    data = json.loads((job / "execution" / "execution.json").read_text())
    file = tmp_path / "execution.rrd"
    argv = ["view", str(job / "execution"), "--scene", str(job / "scene"), "--save", str(file)]
    assert main([*argv, "--no-serve"]) == 0
    assert file.stat().st_size < 20e6
    got = entities(file)
    frames = sum(len(o["segments"]) for o in data["objects"])
    arm_links = {m.link for m in panda().meshes}
    for link in arm_links:
        poses = timed(got[f"/execution/world/arm/{link}"], "Transform3D:translation")
        assert len(poses) == frames, link
    placed = data["objects"][0]
    rows = timed(got[f"/execution/world/objects/{placed['name']}"], "Transform3D:translation")
    expected = np.add(placed["goal_pose"][:3], placed["release_offset_m"])
    np.testing.assert_allclose(rows[-1][0], expected, atol=1e-6)  # one row a time
    log = " ".join(line[0] for line in timed(got["/execution/log"], "TextLog:text"))
    last = data["objects"][-1]["name"]
    assert f"{last}: stopped at grasp: no grasp held" in log and "fitness 0.90" in log
    assert len(timed(got["/execution/joints/joint1"], "Scalars:scalars")) == frames


def test_the_pipeline_folder_is_one_recording_of_every_stage(job, tmp_path):
    got = record(job, tmp_path)
    for root in ("scene", "search", "execution"):
        assert any(path.startswith(f"/{root}/world/objects/") for path in got), root
    assert "real2sim | done" in got["/pipeline/summary"]["TextDocument:text"][0][0]
    # each stage on its own timeline: the execution is not on the search's generations
    assert "generation" not in got["/execution/world/arm/panda_link1"]
    assert "execution_s" in got["/execution/world/arm/panda_link1"]


def test_the_page_is_served_on_localhost(job):
    from simify.view import server

    recorder = Recorder(relay_port=0)
    record_folder(job / "scene", recorder)
    from simify.view.canvas import free_port

    url = server.serve(recorder, free_port(), open_browser=False)
    assert url.startswith("http://127.0.0.1:") and "url=rerun+http://127.0.0.1:" in url
    page = urllib.request.urlopen(url, timeout=10).read().decode()
    assert "<html" in page.lower()


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda d: (d / "scene.json").write_text("{not json"), "scene.json: not valid JSON"),
        (lambda d: (d / "object_1.obj").unlink(), "mesh file 'object_1.obj' does not exist"),
        (lambda d: _edit(d / "scene.json", "visual_mesh", "../outside.obj"), "outside the folder"),
        (lambda d: (d / "stages" / "stages.json").write_text("[]"), "stages.json: objects"),
    ],
)
def test_a_damaged_scene_is_a_clear_error(job, tmp_path, capsys, damage, message):
    folder = tmp_path / "scene"
    shutil.copytree(job / "scene", folder)
    damage(folder)
    assert main(["view", str(folder), "--save", str(tmp_path / "x.rrd"), "--no-serve"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("simify view: error:") and message in err and "Traceback" not in err


def _edit(scene_file: Path, key: str, value: str) -> None:
    data = json.loads(scene_file.read_text())
    data["objects"][0][key] = value
    scene_file.write_text(json.dumps(data))


def test_a_corrupt_plan_or_report_is_named(job, tmp_path, capsys):
    search = tmp_path / "search"
    shutil.copytree(job / "search", search)
    (search / "plan.json").write_text('{"format": "simify-plan/1",')
    assert main(["view", str(search), "--scene", str(job / "scene"), "--no-serve",
                 "--save", str(tmp_path / "x.rrd")]) == 2  # fmt: skip
    assert "plan.json: not valid JSON (line 1" in capsys.readouterr().err
    execution = tmp_path / "execution"
    execution.mkdir()
    (execution / "execution.json").write_text(json.dumps({"objects": [{"segments": []}]}))
    assert main(["view", str(execution), "--no-serve", "--save", str(tmp_path / "y.rrd")]) == 2
    assert "execution.json: " in capsys.readouterr().err


def test_a_recorded_trajectory_is_shown_whole(job, tmp_path):
    folder = tmp_path / "dry"
    data = write_execution(folder, {"a": [0, 0, 0.05, 1, 0, 0, 0]}, dry_run=True)
    times = np.linspace(0.0, 1.0, 101).tolist()
    qpos = [REST] * 101
    traj = {"times": times, "qpos": qpos, "qvel": qpos, "qacc": qpos}
    doc = {"format": "simify-trajectories/1", "scene": "x", "q_start": REST,
           "segments": [{"name": "approach", "trajectory": traj, "gripper": 0.08}]}  # fmt: skip
    (folder / "trajectories.json").write_text(json.dumps(doc))
    got = record(folder, tmp_path)
    # 20 samples a second of the 100 Hz trajectory are shown: every 5th of its 101, the last too
    assert len(timed(got["/execution/world/arm/panda_link1"], "Transform3D:translation")) == 21
    assert "timed trajectory as it ran" in got["/execution/summary"]["TextDocument:text"][0][0]
    assert data["objects"][0]["name"] == "a"


def test_without_the_extra_the_command_says_what_to_install(job, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "rerun", None)  # as if rerun-sdk were not installed
    assert main(["view", str(job / "scene"), "--no-browser"]) == 2
    assert 'pip install "simify[view]"' in capsys.readouterr().err


def test_nothing_outside_simify_view_imports_rerun():
    import ast

    root = Path(__file__).resolve().parents[2]
    packages = ("simify_scene", "simify_gym", "optim", "real2sim", "robot", "simify", "examples")
    found = []
    for package in packages:
        for path in (root / package).rglob("*.py"):
            if path.is_relative_to(root / "simify" / "view"):
                continue
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names = [node.module]
                found += [f"{path}: {n}" for n in names if n.split(".")[0] in ("rerun", "viser")]
    assert not found


def test_the_arm_forward_kinematics_matches_the_panda():
    # At zero joints the flange is 0.088 m ahead and 0.926 m up; the TCP 0.1034 m below it.
    links = panda().link_matrices(np.zeros(7), 0.06, np.eye(4))
    np.testing.assert_allclose(links["panda_hand_tcp"][:3, 3], [0.088, 0.0, 0.8226], atol=1e-6)
    gap = links["panda_leftfinger"][:3, 3] - links["panda_rightfinger"][:3, 3]
    assert np.linalg.norm(gap) == pytest.approx(0.06)  # the fingers open by the gripper's width


def test_a_link_out_of_the_folder_is_not_followed(job, tmp_path, capsys):
    folder = tmp_path / "scene"
    shutil.copytree(job / "scene", folder)
    outside = tmp_path / "elsewhere.json"
    shutil.move(folder / "stages" / "stages.json", outside)
    (folder / "stages" / "stages.json").symlink_to(outside)
    assert main(["view", str(folder), "--save", str(tmp_path / "x.rrd"), "--no-serve"]) == 2
    assert "outside the folder given" in capsys.readouterr().err


def test_a_taken_port_is_named_before_anything_is_recorded(job, capsys):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["view", str(job / "scene"), "--port", str(port), "--no-browser"]) == 2
    assert f"port {port}: taken" in capsys.readouterr().err
