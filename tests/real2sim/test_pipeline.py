"""real2sim end to end: rendered RGB-D -> scene directory -> env; roles; the CLI; bad input."""

import json

import gymnasium as gym
import numpy as np
import pytest
import trimesh

import simify_gym  # noqa: F401  (registers Simify-Scene)
from real2sim.frames import Intrinsics, Real2SimError, look_at
from real2sim.inputs import write_input
from real2sim.pipeline import Real2SimConfig, run_real2sim, safe_name
from real2sim.rgbd_renderer import render
from real2sim.roles import Roles, TaskObject, default_task, load_roles
from simify.cli import main
from simify_scene.scene_format import load_scene

BOX = (0.12, 0.08, 0.10)  # x, y, z extents (m)
CAN = (0.035, 0.12)  # radius, height


def tabletop(box_size=BOX, can_size=CAN):
    """A table with a box (x, y, z extents) and a can (radius, height) standing on it."""
    table = trimesh.creation.box((1.0, 1.0, 0.04))
    table.apply_translation((0, 0, -0.02))
    box = trimesh.creation.box(box_size)
    box.apply_translation((-0.10, 0.0, box_size[2] / 2))
    can = trimesh.creation.cylinder(radius=can_size[0], height=can_size[1], sections=48)
    can.apply_translation((0.10, 0.03, can_size[1] / 2))
    return [table, box, can]


def write_capture(folder, meshes):
    """One exact 320 x 240 view of ``meshes``, written as a ``simify real2sim`` input folder."""
    intrinsics = Intrinsics(fx=300, fy=300, cx=160, cy=120, width=320, height=240)
    pose = look_at((0.05, -0.55, 0.45), (0.0, 0.0, 0.05))
    return write_input(folder, [render(meshes, intrinsics, pose).frame])


@pytest.fixture(scope="module")
def input_dir(tmp_path_factory):
    return write_capture(tmp_path_factory.mktemp("r2s") / "input", tabletop())


@pytest.fixture(scope="module")
def scene_dir(input_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("r2s_out") / "scene"
    run_real2sim(input_dir, out, Real2SimConfig(task="stacking"), log=None)
    return out


def test_scene_loads_with_the_objects_measured(scene_dir):
    scene = load_scene(scene_dir)
    assert [o.role for o in scene.objects] == ["movable", "movable"]
    box, can = scene.objects  # numbered by x
    np.testing.assert_allclose(np.sort(box.visual.extents), np.sort(BOX), atol=0.006)
    assert can.visual.extents[2] == pytest.approx(CAN[1], abs=0.006)
    assert can.visual.extents[0] == pytest.approx(2 * CAN[0], abs=0.008)
    # Standing on the table: each object's lowest point at z = 0.
    for obj in scene.objects:
        low = obj.initial_pose.p[2] + obj.visual.bounds[0, 2]
        assert abs(low) < 0.004
    assert scene.task.name == "stacking"
    assert scene.provenance["generator"] == "simify real2sim"


def test_scene_steps_in_the_env(scene_dir):
    env = gym.make("Simify-Scene", scene=str(scene_dir), num_envs=4).unwrapped
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros((4, env.codec.dim)))
    assert np.isfinite(reward.numpy()).all()
    assert info["task_score"].numpy().min() >= 0
    env.close()


def test_report_and_stage_outputs(scene_dir):
    for name in ("masks.png", "objects.png", "report.json", "report.md"):
        assert (scene_dir / "report" / name).stat().st_size > 0
    report = json.loads((scene_dir / "report" / "report.json").read_text())
    assert [r["number"] for r in report["objects"]] == [1, 2]
    assert all(r["watertight"] and r["mass_kg"] > 0 and r["parts"] >= 1 for r in report["objects"])
    stages = np.load(scene_dir / "stages" / "segmentation.npz")
    assert stages["masks_view0"].shape == (2, 240, 320)
    assert (scene_dir / "stages" / "object_1_mesh.obj").exists()


def test_rerun_after_segmentation_from_saved_masks(input_dir, scene_dir, tmp_path):
    """stages/masks feeds the masks backend: the later stages rerun on the same objects."""
    masks = scene_dir / "stages" / "masks"
    out = tmp_path / "again"
    physics = tmp_path / "physics.json"  # one hull per object: CoACD on open TSDF meshes is slow
    physics.write_text(json.dumps({"decomposition": "convex_hull"}))
    code = main(["real2sim", str(input_dir), "--out", str(out), "--segmenter", "masks",
                 "--masks", str(masks), "--completer", "tsdf", "--physics", str(physics),
                 "--quiet"])  # fmt: skip
    assert code == 0
    first, again = load_scene(scene_dir), load_scene(out)
    assert [o.name for o in again.objects] == [o.name for o in first.objects]
    for a, b in zip(first.objects, again.objects):
        np.testing.assert_allclose(a.initial_pose.p[:2], b.initial_pose.p[:2], atol=0.01)
    fits = json.loads((out / "report" / "report.json").read_text())["objects"]
    assert {r["fit"] for r in fits} == {"tsdf"}


def test_cli_with_roles(input_dir, tmp_path, capsys):
    roles = tmp_path / "roles.json"
    roles.write_text(json.dumps({"roles": {"2": "target"}, "names": {"1": "box", "2": "can"}}))
    out = tmp_path / "scene"
    code = main(["real2sim", str(input_dir), "--out", str(out), "--task", "dominoes",
                 "--roles", str(roles), "--quiet"])  # fmt: skip
    assert code == 0
    assert "simify optimize Simify-Scene" in capsys.readouterr().out
    scene = load_scene(out)
    assert scene.task.name == "dominoes"
    assert scene.object("can").role == "target"
    assert scene.object("box").role == "movable"


@pytest.mark.parametrize(
    ("roles", "message"),
    [
        ({"roles": {"7": "static"}}, "no object 7"),
        ({"roles": {"1": "floating"}}, "role must be one of"),
        ({"roles": {"one": "static"}}, "object numbers"),
        ({"colour": {}}, "unknown key"),
    ],
)
def test_bad_roles_write_nothing(input_dir, tmp_path, capsys, roles, message):
    path = tmp_path / "roles.json"
    path.write_text(json.dumps(roles))
    out = tmp_path / "scene"
    assert main(["real2sim", str(input_dir), "--out", str(out), "--roles", str(path)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cantilever_without_a_support_writes_no_scene_but_the_numbers(input_dir, tmp_path, capsys):
    out = tmp_path / "scene"
    assert main(["real2sim", str(input_dir), "--out", str(out), "--task", "cantilever"]) == 2
    err = capsys.readouterr().err
    assert "static support" in err and "scene-masks.png" in err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["scene-masks.png"]  # to write roles.json


def test_existing_output_is_kept(input_dir, tmp_path, capsys):
    out = tmp_path / "scene"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["real2sim", str(input_dir), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "mine"


def test_missing_input_is_a_clear_error(tmp_path, capsys):
    assert main(["real2sim", str(tmp_path / "nothing"), "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert "nothing" in err and "simify real2sim: error" in err
    assert not (tmp_path / "s").exists()


def test_bad_roles_file(tmp_path):
    path = tmp_path / "roles.json"
    path.write_text("{not json")
    with pytest.raises(Real2SimError, match="not readable JSON"):
        load_roles(path)
    with pytest.raises(Real2SimError, match="file not found"):
        load_roles(tmp_path / "missing.json")


def test_default_tasks_from_sizes():
    box = trimesh.creation.box((0.3, 0.3, 0.2))
    box.apply_translation((0, 0, 0.1))
    stick = trimesh.creation.box((0.3, 0.04, 0.04))
    stick.apply_translation((0.5, 0, 0.02))
    objects = [TaskObject("support", "static", box), TaskObject("stick", "movable", stick)]
    cantilever = default_task("cantilever", objects)
    assert cantilever["params"]["support"] == "support"
    assert cantilever["bounds"]["z"][0] == pytest.approx(0.2)
    assert cantilever["score_range"] == [0.0, 0.3]
    stacking = default_task(
        "stacking", objects, Roles(task={"bounds": {"z": [0.0, 0.2]}, "score_range": [0, 0.5]})
    )
    assert stacking["bounds"]["z"] == [0.0, 0.2] and stacking["score_range"] == [0, 0.5]
    assert stacking["bounds"]["roll"][1] == pytest.approx(np.pi)  # the rest of bounds stays
    with pytest.raises(Real2SimError, match="exactly one target"):
        default_task("dominoes", objects)
    with pytest.raises(Real2SimError, match="unknown task"):
        default_task("juggling", objects)


def test_safe_names_are_unique_and_valid():
    taken = set()
    names = [safe_name(s, taken) for s in ("red mug", "red mug", "ß/?", "")]
    assert names == ["red_mug", "red_mug_2", "object", "object_2"]


def box_and_points(offset):
    true = trimesh.creation.box(BOX)
    true.apply_translation((0.0, 0.0, BOX[2] / 2))
    points = trimesh.sample.sample_surface(true, 3000, seed=0)[0]
    points = points[points[:, 1] < 0.0]  # the half a camera on the -y side sees
    fitted = true.copy()
    fitted.apply_translation(offset)
    return fitted, points


def test_refine_pulls_a_drifted_mesh_back():
    from real2sim.refine import refine_pose

    fitted, points = box_and_points((0.006, -0.004, 0.0))
    moved, fitness, rmse = refine_pose(fitted, points)
    assert np.abs(moved.bounds.mean(axis=0)[:2]).max() < 0.002
    assert moved.bounds[0, 2] == pytest.approx(0.0, abs=1e-9)  # still on the table
    assert fitness > 0.95 and rmse < 0.002


def test_refine_refuses_a_large_jump():
    from real2sim.refine import refine_pose

    fitted, points = box_and_points((0.05, 0.0, 0.0))
    moved, _, _ = refine_pose(fitted, points)
    np.testing.assert_allclose(moved.vertices, fitted.vertices)
