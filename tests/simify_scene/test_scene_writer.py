"""The atomic scene-directory writer: it writes only what loads, and never half a folder."""

import json

import pytest
import trimesh

from simify_scene.errors import SceneError
from simify_scene.scene_format import FORMAT, load_scene
from simify_scene.scene_writer import write_scene_dir


def scene_json(p=(0.0, 0.0, 0.05)):
    return {
        "format": FORMAT,
        "name": "one_box",
        "gravity": [0.0, 0.0, -9.81],
        "table": {"type": "plane", "top_z": 0.0, "friction": 0.6, "restitution": 0.0},
        "objects": [
            {
                "name": "box",
                "role": "movable",
                "visual_mesh": "box.obj",
                "collision_mesh": "box.collision.obj",
                "mass": 0.2,
                "friction": 0.5,
                "restitution": 0.0,
                "initial_pose": {"p": list(p), "q": [1.0, 0.0, 0.0, 0.0]},
            }
        ],
        "task": {
            "name": "stacking",
            "free_dofs": ["z"],
            "bounds": {"z": [0.0, 0.3]},
            "fixed": {"x": 0.0, "y": 0.0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0},
            "params": {},
            "score_range": [0.0, 0.1],
        },
        "placement_noise": {"position_std": 0.01, "rotation_std": 0.02},
        "provenance": {"generator": "test"},
    }


def files():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    halves = [trimesh.creation.box((0.05, 0.1, 0.1)) for _ in range(2)]
    halves[0].apply_translation((-0.025, 0, 0))
    halves[1].apply_translation((0.025, 0, 0))
    return {"box.obj": box}, {"box.collision.obj": halves}


def test_written_scene_loads_with_its_parts(tmp_path):
    meshes, parts = files()
    out = write_scene_dir(tmp_path / "scene", scene_json(), meshes, parts)
    scene = load_scene(out)
    assert len(scene.object("box").convex_parts) == 2
    assert [p.name for p in tmp_path.iterdir()] == ["scene"]  # no temporary folder left


def test_bad_scene_writes_nothing_and_names_the_field(tmp_path):
    meshes, parts = files()
    bad = scene_json()
    bad["objects"][0]["initial_pose"]["q"] = [2.0, 0.0, 0.0, 0.0]
    with pytest.raises(SceneError) as err:
        write_scene_dir(tmp_path / "scene", bad, meshes, parts)
    assert str(tmp_path / "scene" / "scene.json") in str(err.value)
    assert "objects[0].initial_pose.q" in str(err.value)
    assert list(tmp_path.iterdir()) == []


def test_existing_folder_is_kept_without_overwrite(tmp_path):
    meshes, parts = files()
    out = write_scene_dir(tmp_path / "scene", scene_json(), meshes, parts)
    before = (out / "scene.json").read_text()
    with pytest.raises(FileExistsError):
        write_scene_dir(out, scene_json(p=(0.0, 0.0, 0.2)), meshes, parts, overwrite=False)
    assert (out / "scene.json").read_text() == before
    write_scene_dir(out, scene_json(p=(0.0, 0.0, 0.2)), meshes, parts)
    assert json.loads((out / "scene.json").read_text())["objects"][0]["initial_pose"]["p"][2] == 0.2
