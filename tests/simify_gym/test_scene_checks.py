"""The checks above the scene format: each task checks its own parameters (``make_task``), and
the env checks what PhysX made of the scene's meshes.
"""

from __future__ import annotations

import functools

import pytest
import sapien.physx as physx

from simify_gym.builtin import builtin_scene_dir
from simify_gym.tasks import make_task
from simify_scene.errors import SimulationBuildError
from simify_scene.scene_format import load_scene
from tests.simify_scene.test_scene_format import TEA_BOTTLE, TIN_CAN, box, obj_text
from tests.simify_scene.test_scene_format import expect_error as expect_scene_error

#: Load a scene, then build its task: the task's parameter errors are SceneErrors too.
expect_error = functools.partial(expect_scene_error, load=lambda d: make_task(load_scene(d)))


def test_shipped_scenes_build_their_tasks():
    for name in ("stacking", "cantilever", "dominoes"):
        assert make_task(load_scene(builtin_scene_dir(name))).name == name


def test_unknown_task_lists_known_tasks(dominoes):
    dominoes.data["task"]["name"] = "juggling"
    expect_error(
        dominoes.save().root,
        "task.name",
        "unknown task 'juggling'",
        "['cantilever', 'dominoes', 'stacking']",
    )


def test_cantilever_support_does_not_exist(copy_scene):
    scene = copy_scene("cantilever")
    scene.data["task"]["params"]["support"] = "no_such_box"
    expect_error(scene.save().root, "task.params.support", "no object named 'no_such_box'")


def test_cantilever_support_not_static(copy_scene):
    scene = copy_scene("cantilever")
    scene.data["task"]["params"]["support"] = "smoothie_bottle"
    expect_error(scene.save().root, "task.params.support", "must have role 'static'")


def test_cantilever_support_missing(copy_scene):
    scene = copy_scene("cantilever")
    del scene.data["task"]["params"]["support"]
    expect_error(scene.save().root, "task.params.support", "required parameter is missing")


@pytest.mark.parametrize("edge", ["+z", "y", ""])
def test_cantilever_bad_edge(copy_scene, edge):
    scene = copy_scene("cantilever")
    scene.data["task"]["params"]["edge"] = edge
    expect_error(
        scene.save().root, "task.params.edge", "must be one of ['+x', '+y', '-x', '-y']", repr(edge)
    )


def test_dominoes_without_target(dominoes):
    dominoes.obj(TEA_BOTTLE)["role"] = "movable"
    expect_error(dominoes.save().root, "objects", "exactly one 'target'", "found 0")


def test_dominoes_with_two_targets(dominoes):
    dominoes.obj(TIN_CAN)["role"] = "target"
    expect_error(dominoes.save().root, "objects", "exactly one 'target'", "found 2")


def test_env_builds_shipped_scene(dominoes):
    from simify_gym.env import ArrangementEnv

    env = ArrangementEnv(dominoes.root, num_envs=1, sim_backend="cpu")
    env.close()


def test_env_build_fails_when_physx_drops_a_part(dominoes):
    """A part 1000 km from the origin: in float32 its 1 cm box collapses and PhysX's hull
    cooking fails. SAPIEN's ``load_multiple`` then just leaves that part out (a logged warning,
    no exception), so the body would silently get fewer shapes than the file has parts.
    """
    from simify_gym.env import ArrangementEnv

    collision = dominoes.root / "tall_bottle.collision.obj"
    collision.write_text(
        obj_text([box((0.07, 0.07, 0.28)), box((0.01, 0.01, 0.01), (1e6, 0.0, 0.0))])
    )
    # The part passes the loader's checks ...
    assert len(load_scene(dominoes.root).object("tall_bottle").convex_parts) == 2
    # ... but SAPIEN cooks only one of the two, without raising.
    shapes = physx.PhysxCollisionShapeConvexMesh.load_multiple(
        filename=str(collision), scale=[1.0, 1.0, 1.0], material=physx.PhysxMaterial(0.5, 0.5, 0)
    )
    assert len(shapes) == 1
    with pytest.raises(SimulationBuildError) as info:
        ArrangementEnv(dominoes.root, num_envs=1, sim_backend="cpu")
    msg = str(info.value)
    assert "scene.json" in msg
    assert "'tall_bottle'" in msg
    assert "tall_bottle.collision.obj" in msg
    assert "2 convex part(s)" in msg and "cooked 1" in msg


@pytest.mark.parametrize("name", ["stacking", "cantilever", "dominoes"])
def test_shipped_parts_are_gpu_compatible_and_cooked_as_written(name):
    """Every collision part is within PhysX's GPU limits (so the GPU's cooking keeps it as the
    CPU's does) and SAPIEN's cooking keeps its vertices and volume: the simulation, the GPU's
    and the project's own reading of the parts see one shape.
    """
    import trimesh

    from simify_scene.convex import gpu_problems

    material = physx.PhysxMaterial(0.5, 0.5, 0.0)
    for obj in load_scene(builtin_scene_dir(name)).objects:
        source = obj.collision_mesh or obj.visual_mesh
        shapes = physx.PhysxCollisionShapeConvexMesh.load_multiple(
            filename=str(source), scale=[1.0, 1.0, 1.0], material=material
        )
        assert len(shapes) == len(obj.convex_parts), obj.name
        for part, shape in zip(obj.convex_parts, shapes):
            hull = part.convex_hull
            assert gpu_problems(hull) == [], obj.name
            cooked = trimesh.Trimesh(shape.get_vertices(), shape.get_triangles()).convex_hull
            assert len(cooked.vertices) == len(hull.vertices), obj.name
            assert cooked.volume == pytest.approx(hull.volume, rel=1e-3), obj.name


def test_builtin_scenes_regenerate_identically(tmp_path):
    """The shipped scenes are what ``python -m simify_gym.builtin`` writes (deterministic)."""
    from simify_gym.builtin import generate_all

    for folder in generate_all(tmp_path):
        shipped = builtin_scene_dir(folder.name)
        names = sorted(p.name for p in folder.iterdir())
        assert names == sorted(
            p.name for p in shipped.iterdir() if not p.name.endswith(".coacd.ply")
        )
        for name in names:
            assert (folder / name).read_bytes() == (shipped / name).read_bytes(), name
