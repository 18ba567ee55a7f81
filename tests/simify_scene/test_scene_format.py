"""The simify-scene/1 loader: shipped scenes load, and every corruption gives a clear SceneError.

Each corruption test copies a shipped built-in scene into tmp_path, breaks one thing and checks
that ``load_scene`` raises ``SceneError`` whose message names the file, the field (a JSON path)
and the reason.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import trimesh

from simify_gym.builtin import builtin_scene_dir
from simify_scene import meshes
from simify_scene.errors import SceneError
from simify_scene.scene_format import load_scene, schema

SHIPPED = ("stacking", "cantilever", "dominoes")

# Indices of the objects in the shipped dominoes scene.json.
BOOK_PILE, RAMP_BOOK, TEA_BOTTLE, TALL_BOTTLE, TIN_CAN = range(5)


def expect_error(
    scene_dir: Path, field: str, *reason: str, file: str = "scene.json", load=load_scene
) -> str:
    """Load ``scene_dir``; expect a SceneError naming ``file``, ``field`` and ``reason``."""
    with pytest.raises(SceneError) as info:
        load(scene_dir)
    exc = info.value
    msg = str(exc)
    assert Path(exc.file).name == file, msg
    assert exc.field == field, msg
    assert f"{file}: {field}: " in msg, msg
    for part in reason:
        assert part in msg, msg
    return msg


def obj_text(parts: list[tuple[np.ndarray, np.ndarray]]) -> str:
    """An OBJ file with one ``o`` group per (vertices, faces) part; faces are 0-based."""
    lines, offset = [], 0
    for i, (vertices, faces) in enumerate(parts):
        lines.append(f"o part_{i}")
        lines += ["v {:.17g} {:.17g} {:.17g}".format(*v) for v in vertices]
        lines += ["f {} {} {}".format(*(np.asarray(f) + 1 + offset)) for f in faces]
        offset += len(vertices)
    return "\n".join(lines) + "\n"


def box(extents, centre=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(centre)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


# --- shipped scenes ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, movable, static, target, multipart",
    [
        ("stacking", 3, 0, 0, ("glass_bottle", "tape_roll")),
        ("cantilever", 2, 1, 0, ("smoothie_bottle",)),
        ("dominoes", 2, 2, 1, ("tea_bottle", "tall_bottle")),
    ],
)
def test_shipped_scene_loads(name, movable, static, target, multipart):
    scene = load_scene(builtin_scene_dir(name))
    assert scene.name == name
    assert scene.task.name == name
    assert len(scene.by_role("movable")) == movable
    assert len(scene.by_role("static")) == static
    assert len(scene.by_role("target")) == target
    for obj in scene.objects:
        assert obj.collision_volume > 0
        if obj.name in multipart:
            assert obj.collision_mesh is not None
            assert len(obj.convex_parts) > 1, obj.name
        else:
            assert obj.collision_mesh is None
            assert len(obj.convex_parts) == 1, obj.name
    for obj in scene.dynamic:
        assert obj.resolved_mass == obj.mass > 0
    assert len(scene.sha256) == 64 and scene.sha256 == load_scene(builtin_scene_dir(name)).sha256


def test_hash_covers_the_mesh_files(tmp_path):
    copy = shutil.copytree(builtin_scene_dir("dominoes"), tmp_path / "dominoes")
    before = load_scene(copy).sha256
    assert before != hashlib.sha256((copy / "scene.json").read_bytes()).hexdigest()
    with open(copy / "tin_can.obj", "a") as f:
        f.write("# edited\n")
    assert load_scene(copy).sha256 != before


def test_schema_is_valid_json_schema():
    jsonschema.Draft202012Validator.check_schema(schema())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scene_validates_against_schema(name):
    data = json.loads((builtin_scene_dir(name) / "scene.json").read_text())
    validator = jsonschema.Draft202012Validator(schema())
    assert list(validator.iter_errors(data)) == []
    data["objects"][0]["role"] = "decor"  # and the schema is not vacuous
    assert not validator.is_valid(data)


# --- the directory and the JSON ------------------------------------------------------------


def test_missing_directory(tmp_path):
    missing = tmp_path / "no_such_scene"
    with pytest.raises(SceneError) as info:
        load_scene(missing)
    assert str(missing) in str(info.value)
    assert "does not exist" in str(info.value)


def test_missing_scene_json(dominoes):
    dominoes.file.unlink()
    expect_error(dominoes.root, "-", "scene.json is missing")


def test_invalid_json_names_line_and_column(dominoes):
    dominoes.file.write_text('{\n  "format": "simify-scene/1",\n  "name": "x",,\n}\n')
    expect_error(dominoes.root, "-", "not valid JSON", "line 3, column 15")


def test_wrong_format(dominoes):
    dominoes.data["format"] = "simify-scene/2"
    expect_error(dominoes.save().root, "format", "'simify-scene/1' was expected")


def test_missing_top_level_field(dominoes):
    del dominoes.data["gravity"]
    expect_error(dominoes.save().root, "-", "'gravity' is a required property")


@pytest.mark.parametrize(
    "field, old, new",
    [
        ("objects[3].mass", '"mass": 0.35', '"mass": NaN'),
        ("task.bounds.x[1]", '"x": [0.0, 0.7]', '"x": [0.0, Infinity]'),
        ("gravity[2]", '"gravity": [0.0, 0.0, -9.81]', '"gravity": [0.0, 0.0, -1e400]'),
    ],
)
def test_non_finite_number(dominoes, field, old, new):
    # Python's json reads NaN, Infinity and 1e400 (as inf); JSON Schema lets NaN through.
    text = json.dumps(dominoes.data)
    assert old in text
    dominoes.file.write_text(text.replace(old, new))
    expect_error(dominoes.root, field, "number must be finite")


# --- objects -------------------------------------------------------------------------------


def test_object_missing_friction(dominoes):
    del dominoes.obj(TEA_BOTTLE)["friction"]
    expect_error(dominoes.save().root, "objects[2]", "'friction' is a required property")


def test_movable_without_mass_or_density(dominoes):
    del dominoes.obj(TALL_BOTTLE)["mass"]
    expect_error(
        dominoes.save().root, "objects[3]", "exactly one of ['mass', 'density']", "found none"
    )


def test_movable_with_mass_and_density(dominoes):
    dominoes.obj(TALL_BOTTLE)["density"] = 300.0
    expect_error(dominoes.save().root, "objects[3]", "exactly one of", "found ['mass', 'density']")


def test_movable_with_density_only_loads(dominoes):
    del dominoes.obj(TALL_BOTTLE)["mass"]
    dominoes.obj(TALL_BOTTLE)["density"] = 300.0
    obj = load_scene(dominoes.save().root).object("tall_bottle")
    assert obj.mass is None
    assert obj.resolved_mass == pytest.approx(300.0 * obj.collision_volume)


def test_negative_mass(dominoes):
    dominoes.obj(TIN_CAN)["mass"] = -0.45
    expect_error(dominoes.save().root, "objects[4].mass", "less than or equal to the minimum of 0")


def test_unknown_role(dominoes):
    dominoes.obj(BOOK_PILE)["role"] = "decor"
    expect_error(dominoes.save().root, "objects[0].role", "'decor' is not one of")


@pytest.mark.parametrize("q", [[1.0, 0.0, 0.0, 0.5], [0.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.0]])
def test_non_unit_quaternion(dominoes, q):
    dominoes.obj(RAMP_BOOK)["initial_pose"]["q"] = q
    norm = f"{np.linalg.norm(q):.4f}"
    expect_error(dominoes.save().root, "objects[1].initial_pose.q", "unit length", norm)


def test_nearly_unit_quaternion_is_normalised(dominoes):
    dominoes.obj(BOOK_PILE)["initial_pose"]["q"] = [1.0005, 0.0, 0.0, 0.0]
    q = load_scene(dominoes.save().root).object("book_pile").initial_pose.q
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)


def test_duplicate_object_name(dominoes):
    dominoes.obj(TIN_CAN)["name"] = "tall_bottle"
    expect_error(
        dominoes.save().root, "objects[4].name", "duplicate name 'tall_bottle'", "objects[3]"
    )


def test_no_movable_object(dominoes):
    dominoes.obj(TALL_BOTTLE)["role"] = "static"
    dominoes.obj(TIN_CAN)["role"] = "static"
    expect_error(dominoes.save().root, "objects", "at least one object must have role 'movable'")


# --- the task ------------------------------------------------------------------------------


def test_free_dof_without_bounds(dominoes):
    del dominoes.data["task"]["bounds"]["z"]
    expect_error(dominoes.save().root, "task.bounds.z", "free dof 'z' has no bounds")


@pytest.mark.parametrize("bounds", [[0.7, 0.0], [0.3, 0.3]])
def test_bounds_low_not_below_high(dominoes, bounds):
    dominoes.data["task"]["bounds"]["x"] = bounds
    expect_error(dominoes.save().root, "task.bounds.x", "low < high", str(bounds[0]))


def test_dof_both_free_and_fixed(dominoes):
    dominoes.data["task"]["fixed"] = {"x": 0.1}
    expect_error(dominoes.save().root, "task.fixed.x", "both free and fixed")


def test_empty_score_range(dominoes):
    dominoes.data["task"]["score_range"] = [0.1, 0.1]
    expect_error(dominoes.save().root, "task.score_range", "min < max")


# --- mesh files ----------------------------------------------------------------------------


def test_missing_visual_mesh(dominoes):
    (dominoes.root / "tin_can.obj").unlink()
    expect_error(dominoes.root, "objects[4].visual_mesh", "'tin_can.obj' does not exist")


def test_missing_collision_mesh(dominoes):
    (dominoes.root / "tall_bottle.collision.obj").unlink()
    expect_error(
        dominoes.root, "objects[3].collision_mesh", "'tall_bottle.collision.obj' does not exist"
    )


def test_collision_mesh_must_be_obj(dominoes):
    shutil.copy(dominoes.root / "tin_can.obj", dominoes.root / "tin_can.stl")
    dominoes.obj(TIN_CAN)["collision_mesh"] = "tin_can.stl"
    expect_error(dominoes.save().root, "objects[4].collision_mesh", "'tin_can.stl' must be an OBJ")


@pytest.mark.parametrize("text", ["", "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\n"])
def test_empty_visual_mesh(dominoes, text):
    (dominoes.root / "tin_can.obj").write_text(text)
    expect_error(dominoes.root, "objects[4].visual_mesh", "'tin_can.obj' has no faces")


@pytest.mark.parametrize("text", ["", "o part_0\nv 0 0 0\nv 0.1 0 0\nv 0 0.1 0\n"])
def test_empty_collision_mesh(dominoes, text):
    (dominoes.root / "tall_bottle.collision.obj").write_text(text)
    expect_error(
        dominoes.root, "objects[3].collision_mesh", "'tall_bottle.collision.obj' has no faces"
    )


@pytest.mark.parametrize(
    "text",
    [
        "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",  # one triangle in the z = 0 plane
        obj_text([box((0.1, 0.1, 0.0001))]),  # a box 0.1 mm thick
    ],
    ids=["triangle", "thin-box"],
)
def test_degenerate_visual_mesh(dominoes, text):
    (dominoes.root / "tin_can.obj").write_text(text)
    expect_error(
        dominoes.root, "objects[4].visual_mesh", "'tin_can.obj' is degenerate", "at least 0.001 m"
    )


@pytest.mark.parametrize(
    "text, reason",
    [
        ("v 0 0 0\nv 0.1 0 0.1\nv 0 0.1 0.1\nf 1 2 3\n", "has no convex hull"),
        ("v 0 0 0\nv 0.1 0 0.1\nv 0 0.1 0.1\nv 0.1 0.1 0.2\nf 1 2 3\nf 2 4 3\n", "has no volume"),
    ],
    ids=["tilted-triangle", "tilted-quad"],
)
def test_tilted_flat_visual_mesh(dominoes, text, reason):
    # Flat but not axis-aligned: every bounding-box extent is 10 cm, yet there is no volume.
    (dominoes.root / "tin_can.obj").write_text(text)
    expect_error(dominoes.root, "objects[4].visual_mesh", "'tin_can.obj'", reason)


def test_visual_mesh_with_non_finite_vertex(dominoes):
    vertices, faces = box((0.1, 0.1, 0.1))
    vertices[0, 0] = np.nan
    (dominoes.root / "tin_can.obj").write_text(obj_text([(vertices, faces)]))
    expect_error(dominoes.root, "objects[4].visual_mesh", "'tin_can.obj' has non-finite vertices")


def test_collision_mesh_with_flat_part(dominoes):
    text = obj_text([box((0.07, 0.07, 0.28)), box((0.05, 0.05, 0.0), (0.0, 0.0, 0.2))])
    (dominoes.root / "tall_bottle.collision.obj").write_text(text)
    expect_error(
        dominoes.root,
        "objects[3].collision_mesh (part 1)",
        "'tall_bottle.collision.obj' is degenerate",
    )


def test_collision_mesh_with_tilted_flat_part(dominoes):
    # A flat quad in the plane z = x + y: every bounding-box extent is at least 10 cm.
    vertices = np.array([[0, 0, 0], [0.1, 0, 0.1], [0, 0.1, 0.1], [0.1, 0.1, 0.2]])
    tilted = (vertices, np.array([[0, 1, 2], [1, 3, 2]]))
    (dominoes.root / "tall_bottle.collision.obj").write_text(
        obj_text([box((0.07, 0.07, 0.28)), tilted])
    )
    expect_error(
        dominoes.root,
        "objects[3].collision_mesh",
        "part 1 of 'tall_bottle.collision.obj' has no volume",
    )


def test_collision_mesh_with_non_finite_vertex(dominoes):
    vertices, faces = box((0.07, 0.07, 0.28))
    vertices[3, 2] = np.inf
    (dominoes.root / "tall_bottle.collision.obj").write_text(obj_text([(vertices, faces)]))
    expect_error(
        dominoes.root, "objects[3].collision_mesh", "'tall_bottle.collision.obj'", "non-finite"
    )


def test_collision_mesh_with_bad_face_index(dominoes):
    (dominoes.root / "tall_bottle.collision.obj").write_text(
        "o a\nv 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 99\n"
    )
    expect_error(
        dominoes.root, "objects[3].collision_mesh", "cannot read mesh 'tall_bottle.collision.obj'"
    )


# --- OBJ groups and the scene hash ---------------------------------------------------------


def test_read_obj_objects_splits_groups(tmp_path):
    boxes = [
        box((0.1, 0.1, 0.1), (0.0, 0.0, 0.0)),
        box((0.02, 0.04, 0.06), (0.5, 0.0, 0.0)),
        box((0.3, 0.2, 0.01), (0.0, 1.0, 2.0)),
    ]
    path = tmp_path / "three.obj"
    path.write_text(obj_text(boxes))
    parts = meshes.read_obj_objects(path)
    assert len(parts) == 3
    for part, (vertices, _) in zip(parts, boxes):
        assert len(part.vertices) == 8  # no vertices of the other groups
        assert len(part.faces) == 12
        np.testing.assert_allclose(part.bounds, [vertices.min(0), vertices.max(0)], atol=1e-12)
    volumes = [p.volume for p in parts]
    np.testing.assert_allclose(volumes, [1e-3, 0.02 * 0.04 * 0.06, 0.3 * 0.2 * 0.01], rtol=1e-9)
    # trimesh alone would merge the groups, hiding the part count.
    assert len(trimesh.load(path, force="mesh").faces) == 36


def test_sha256_changes_with_scene_json(dominoes):
    before = load_scene(dominoes.root)
    assert before.sha256 == load_scene(builtin_scene_dir("dominoes")).sha256
    dominoes.obj(TIN_CAN)["description"] = "a slightly different tin can"
    after = load_scene(dominoes.save().root)
    assert after.sha256 != before.sha256


# --- PhysX's silent drop of collision shapes -----------------------------------------------
