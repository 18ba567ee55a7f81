"""The world a capture came from, written as a scene, and reconstructions scored against it."""

import json
import math
import shutil

import numpy as np
import pytest

from real2sim.ground_truth import reconstruction_f1, write_true_scene
from real2sim.physics import PhysicsConfig
from real2sim.roles import TaskObject, tower_spot
from real2sim.ycb_scenes import build_scene
from simify_scene.scene_format import load_scene

LAYOUT = [("004_sugar_box", -0.1, 0.0, 35.0), ("009_gelatin_box", 0.1, 0.02, 60.0)]


@pytest.fixture(scope="module")
def true_scene(tmp_path_factory):
    world = build_scene([(n, x, y, math.radians(a)) for n, x, y, a in LAYOUT])
    folder = tmp_path_factory.mktemp("truth") / "truth"
    write_true_scene(world, folder, "stacking", physics=PhysicsConfig(decomposition="convex_hull"))
    return world, folder


def test_the_true_scene_holds_the_true_meshes_where_they_stand(true_scene):
    world, folder = true_scene
    scene = load_scene(folder)
    assert [o.name for o in scene.objects] == world.names
    for placed, obj in zip(world.objects, scene.objects):
        centre = placed.mesh.bounds.mean(axis=0)
        np.testing.assert_allclose(obj.initial_pose.as_array()[:3], centre, atol=1e-6)
        assert obj.visual.extents == pytest.approx(placed.mesh.extents, abs=1e-6)
        assert obj.role == "movable" and obj.mass > 0
    data = json.loads((folder / "scene.json").read_text())
    assert data["provenance"]["input"] == "ground truth"
    # the task block real2sim would make from these meshes: the tower on free table
    fixed = data["task"]["fixed"]
    assert (fixed["x"], fixed["y"]) == pytest.approx(tower_spot_of(world), abs=1e-4)


def tower_spot_of(world):
    return tower_spot([TaskObject(o.name, "movable", o.mesh) for o in world.objects])


def test_f1_is_one_for_the_truth_and_drops_for_a_mesh_two_centimetres_off(true_scene, tmp_path):
    _, folder = true_scene
    same = reconstruction_f1(folder, folder)
    assert same["matched"] == 2 and same["mean_f1"] == pytest.approx(1.0)
    moved = tmp_path / "moved"
    shutil.copytree(folder, moved)
    data = json.loads((moved / "scene.json").read_text())
    data["objects"][1]["initial_pose"]["p"][0] += 0.02  # inside the match gate, 2 cm off
    (moved / "scene.json").write_text(json.dumps(data))
    off = reconstruction_f1(moved, folder)
    assert off["matched"] == 2
    assert off["f1"]["004_sugar_box"] == pytest.approx(1.0)
    assert off["f1"]["009_gelatin_box"] < 0.8
    assert off["mean_f1"] == pytest.approx((1.0 + off["f1"]["009_gelatin_box"]) / 2, abs=1e-3)
