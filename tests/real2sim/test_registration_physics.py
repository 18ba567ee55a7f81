"""Registration of complete meshes to rendered partial views; mass, friction and convex parts."""

import logging

import numpy as np
import pytest
import trimesh

from real2sim import physics
from real2sim.frames import Intrinsics, Real2SimError, look_at
from real2sim.physics import (
    ObjectOverride,
    PhysicsConfig,
    collision_parts,
    physical_properties,
    resolve_mass,
)
from real2sim.registration import register
from real2sim.rgbd_renderer import render
from simify_scene.meshes import MIN_EXTENT_M

INTRINSICS = Intrinsics(fx=400.0, fy=400.0, cx=200.0, cy=150.0, width=400, height=300)
CAMERA = look_at([0.45, -0.35, 0.45], [0.0, 0.0, 0.03])
L_POLYGON = [(0, 0), (0.16, 0), (0.16, 0.05), (0.05, 0.05), (0.05, 0.11), (0, 0.11)]
L_HEIGHT = 0.06


def prism(polygon, height: float) -> trimesh.Trimesh:
    """A closed prism over a polygon that is star-shaped from its first vertex, bbox-centred."""
    poly = np.asarray(polygon, dtype=float)
    n = len(poly)
    vertices = np.vstack([np.c_[poly, np.zeros(n)], np.c_[poly, np.full(n, height)]])
    faces = [[0, k + 1, k] for k in range(1, n - 1)] + [
        [n, n + k, n + k + 1] for k in range(1, n - 1)
    ]
    for a in range(n):
        b = (a + 1) % n
        faces += [[a, b, n + b], [a, n + b, n + a]]
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    mesh.fix_normals()
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return mesh


def l_block() -> trimesh.Trimesh:
    return prism(L_POLYGON, L_HEIGHT)


def pose(yaw_deg: float, xy) -> np.ndarray:
    matrix = trimesh.transformations.rotation_matrix(np.radians(yaw_deg), [0, 0, 1])
    matrix[:2, 3] = xy
    return matrix


def partial_view(mesh: trimesh.Trimesh, world_from_mesh: np.ndarray) -> np.ndarray:
    """The object's visible points, rendered on a table (its bottom on z = 0)."""
    placed = mesh.copy()
    placed.apply_transform(world_from_mesh)
    table = trimesh.creation.box(extents=(1.0, 1.0, 0.02))
    table.apply_translation([0.0, 0.0, -0.01])
    view = render([table, placed], INTRINSICS, CAMERA)
    return view.frame.points_world(view.instance == 1)


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


def inside_l(local: np.ndarray) -> np.ndarray:
    x, y, z = local.T
    arms = ((x <= 0.16) & (y <= 0.05)) | ((x <= 0.05) & (y <= 0.11))
    return arms & (x >= 0) & (y >= 0) & (z >= 0) & (z <= L_HEIGHT)


def inside_convex(part: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    offsets = points @ part.face_normals.T - np.sum(
        part.face_normals * part.triangles[:, 0], axis=1
    )
    return np.all(offsets <= 1e-9, axis=1)


# ---------------------------------------------------------------- registration


@pytest.mark.parametrize("yaw", [150.0, -100.0, 35.0])
def test_registration_recovers_pose_of_an_asymmetric_block(yaw):
    mesh = l_block()
    truth = pose(yaw, [0.10, -0.04])
    truth[2, 3] = L_HEIGHT / 2
    points = partial_view(mesh, truth)
    reg = register(mesh, points)
    assert rotation_error_deg(reg.transform, truth) < 1.0
    assert np.linalg.norm(reg.transform[:3, 3] - truth[:3, 3]) < 0.003
    assert reg.scale == 1.0
    assert reg.fitness > 0.99 and reg.inlier_rmse < 0.001
    placed = reg.apply(mesh)
    expected = trimesh.transform_points(mesh.vertices, truth)
    assert np.abs(placed.vertices - expected).max() < 0.003


def test_registration_of_a_box_up_to_its_symmetry():
    mesh = trimesh.creation.box(extents=(0.12, 0.07, 0.09))
    truth = pose(-160.0, [-0.05, 0.08])
    truth[2, 3] = 0.045
    reg = register(mesh, partial_view(mesh, truth))
    assert np.linalg.norm(reg.transform[:3, 3] - truth[:3, 3]) < 0.003
    flip = pose(180.0, [0.0, 0.0])
    err = min(
        rotation_error_deg(reg.transform, truth), rotation_error_deg(reg.transform @ flip, truth)
    )
    assert err < 1.0


@pytest.mark.parametrize("start", [None, 1.25])
def test_registration_estimates_scale(start):
    """A mesh of unknown size (true scale 1.6); ``start`` is relative to the truth."""
    true_scale = 1.6
    mesh = l_block()
    truth = pose(120.0, [0.05, 0.0])
    truth[2, 3] = L_HEIGHT / 2
    points = partial_view(mesh, truth)
    unscaled = mesh.copy()
    unscaled.apply_scale(1 / true_scale)
    initial = None if start is None else start * true_scale
    reg = register(unscaled, points, with_scale=True, initial_scale=initial)
    assert reg.scale == pytest.approx(true_scale, rel=0.02)
    assert np.linalg.norm(reg.transform[:3, 3] - truth[:3, 3]) < 0.005
    assert rotation_error_deg(reg.transform, truth) < 2.0
    assert reg.fitness > 0.95


def test_registration_survives_depth_noise_and_flying_pixels():
    """1.5 mm depth noise, and 10 pixels that read the table far behind the object's edge."""
    mesh = l_block()
    truth = pose(-140.0, [0.08, 0.02])
    truth[2, 3] = L_HEIGHT / 2
    points = partial_view(mesh, truth)
    rng = np.random.default_rng(1)
    rays = points - CAMERA[:3, 3]
    stretch = 1 + rng.normal(0.0, 0.0015, len(points)) / np.linalg.norm(rays, axis=1)
    flying = rng.choice(len(points), 10, replace=False)
    stretch[flying] += rng.uniform(0.1, 0.3, 10)
    noisy = CAMERA[:3, 3] + rays * stretch[:, None]
    reg = register(mesh, noisy)
    assert rotation_error_deg(reg.transform, truth) < 1.0
    assert np.linalg.norm(reg.transform[:3, 3] - truth[:3, 3]) < 0.003
    assert reg.fitness > 0.98
    # The flying pixels would otherwise inflate the diameter behind the initial scale.
    unscaled = mesh.copy()
    unscaled.apply_scale(0.5)
    scaled = register(unscaled, noisy, with_scale=True)
    assert scaled.scale == pytest.approx(2.0, rel=0.02)


def test_registration_rejects_bad_input():
    with pytest.raises(ValueError, match="at least"):
        register(l_block(), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="max_correspondence"):
        register(l_block(), np.random.default_rng(0).random((100, 3)), max_correspondence=0)


# --------------------------------------------------------------------- physics


def test_mass_from_density_of_a_box():
    mesh = trimesh.creation.box(extents=(0.1, 0.2, 0.05))  # 1 litre
    props = physical_properties(mesh, "crate", config=PhysicsConfig(density=500.0))
    assert props.volume == pytest.approx(0.001)
    assert props.mass == pytest.approx(0.5)
    assert props.volume_source == "mesh"
    assert (props.friction, props.restitution) == (0.5, 0.0)
    assert props.collision.method == "coacd" and len(props.collision.parts) == 1
    mass, density, _, _ = resolve_mass(mesh, "crate", mass=0.25)
    assert (mass, density) == pytest.approx((0.25, 250.0))


def test_open_mesh_uses_its_hull_volume(caplog):
    mesh = trimesh.creation.box(extents=(0.1, 0.2, 0.05))
    mesh.update_faces(mesh.face_normals[:, 2] > -0.5)  # no bottom, like a TSDF
    with caplog.at_level(logging.WARNING):
        props = physical_properties(
            mesh, "tsdf_box", config=PhysicsConfig(decomposition="convex_hull")
        )
    assert props.volume_source == "convex_hull"
    assert props.volume == pytest.approx(0.001)
    assert any("not watertight" in n for n in props.notes)
    assert "tsdf_box" in caplog.text


def test_overrides_by_name_and_number():
    config = PhysicsConfig.from_dict(
        {
            "density": 400,
            "friction": 0.6,
            "objects": {"2": {"mass": 0.3, "friction": 0.9}, "mug": {"restitution": 0.2}},
        }
    )
    mug = config.for_object("mug", 2)
    assert (mug.mass, mug.density, mug.friction, mug.restitution) == (0.3, None, 0.9, 0.2)
    other = config.for_object("object_3", 3)
    assert (other.mass, other.density, other.friction, other.restitution) == (None, 400, 0.6, 0.0)
    # The name's override wins over the number's.
    config = PhysicsConfig(
        overrides={1: ObjectOverride(density=100.0), "can": ObjectOverride(mass=1.0)}
    )
    can = config.for_object("can", 1)
    assert (can.mass, can.density) == (1.0, None)


def test_coacd_parts_cover_a_non_convex_block():
    mesh = l_block()
    parts = collision_parts(mesh, "l_block", threshold=0.05, max_parts=8, seed=0)
    assert parts.method == "coacd" and parts.note is None
    assert 2 <= len(parts.parts) <= 8
    assert all(p.is_convex and p.volume > 0 for p in parts.parts)
    assert sum(p.volume for p in parts.parts) == pytest.approx(mesh.volume, rel=0.05)
    # The union of the parts is the L: Monte Carlo intersection over union.
    rng = np.random.default_rng(0)
    lo, hi = mesh.bounds
    samples = rng.uniform(lo - 0.01, hi + 0.01, size=(40000, 3))
    in_l = inside_l(samples - lo)  # the polygon's frame: corner at the origin, bottom at z = 0
    in_parts = np.any([inside_convex(p, samples) for p in parts.parts], axis=0)
    iou = (in_l & in_parts).sum() / (in_l | in_parts).sum()
    assert iou > 0.97
    hull_iou = in_l.sum() / inside_convex(mesh.convex_hull, samples).sum()
    assert hull_iou < 0.8  # the hull alone would fill the L's corner


def test_a_scanned_bottles_parts_are_cooked_by_physx_as_written(tmp_path):
    """The YCB mustard bottle's scan as one hull (CoACD's parts of it have up to 2444 vertices
    and take 20-40 s): over PhysX's GPU limit of 64 vertices, and reshaped by PhysX's cooking
    even on the CPU. Written, each part is cooked by SAPIEN with the same vertices and volume.
    """
    import sapien.physx as sapien_physx

    from real2sim import ycb_scenes
    from simify_scene.convex import gpu_problems

    mesh = ycb_scenes.load_object("006_mustard_bottle")
    assert len(mesh.convex_hull.vertices) > 64
    parts = collision_parts(mesh, "mustard", method="convex_hull").parts
    assert all(gpu_problems(p) == [] for p in parts)
    assert sum(p.volume for p in parts) == pytest.approx(mesh.convex_hull.volume, rel=0.08)
    path = tmp_path / "mustard.collision.obj"
    group = trimesh.Scene()  # as simify_scene.scene_writer writes a collision mesh
    for i, part in enumerate(parts):
        group.add_geometry(part, geom_name=f"part_{i}")
    group.export(path)
    material = sapien_physx.PhysxMaterial(0.5, 0.5, 0.0)
    shapes = sapien_physx.PhysxCollisionShapeConvexMesh.load_multiple(
        filename=str(path), scale=[1.0, 1.0, 1.0], material=material
    )
    assert len(shapes) == len(parts)
    for part, shape in zip(parts, shapes):
        cooked = trimesh.Trimesh(shape.get_vertices(), shape.get_triangles()).convex_hull
        assert len(cooked.vertices) == len(part.vertices)
        assert cooked.volume == pytest.approx(part.volume, rel=1e-3)


def test_coacd_failure_falls_back_to_the_hull(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(physics.coacd, "run_coacd", broken)
    parts = collision_parts(l_block(), "l_block")
    assert parts.method == "convex_hull" and len(parts.parts) == 1
    assert "boom" in parts.note and "l_block" in parts.note


def test_a_sliver_part_the_scene_loader_would_refuse_is_dropped(monkeypatch):
    """CoACD on the YCB soup can's scan returned an 8 x 16 x 0.2 mm part among its 16."""
    real = physics.coacd.run_coacd

    def with_sliver(*args, **kwargs):
        parts = real(*args, **kwargs)
        sliver = trimesh.creation.box(extents=(0.0083, 0.0156, 0.00018))
        return [*parts, (np.asarray(sliver.vertices), np.asarray(sliver.faces))]

    monkeypatch.setattr(physics.coacd, "run_coacd", with_sliver)
    mesh = l_block()
    parts = collision_parts(mesh, "l_block", threshold=0.05, max_parts=8, seed=0)
    assert parts.method == "coacd" and "dropped 1" in parts.note
    # the scene loader's bound: every part left loads as a collision part
    assert min(p.extents.min() for p in parts.parts) >= MIN_EXTENT_M


def test_bad_physics_inputs_name_the_object():
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    with pytest.raises(Real2SimError, match="mug: density: must be a positive"):
        resolve_mass(box, "mug", density=-1.0)
    with pytest.raises(Real2SimError, match="mug: mass"):
        resolve_mass(box, "mug", mass=0.0)
    with pytest.raises(Real2SimError, match=r"objects\.mug\.density"):
        PhysicsConfig(overrides={"mug": ObjectOverride(density=0.0)})
    with pytest.raises(Real2SimError, match="friction"):
        PhysicsConfig(friction=20.0)
    with pytest.raises(Real2SimError, match="not both"):
        PhysicsConfig.from_dict({"objects": {"3": {"mass": 1.0, "density": 2.0}}})
    with pytest.raises(Real2SimError, match="unknown key"):
        PhysicsConfig.from_dict({"densty": 3.0})
    with pytest.raises(Real2SimError, match="roles.json: objects.1.mass: must be a number"):
        PhysicsConfig.from_dict({"objects": {"1": {"mass": "heavy"}}}, source="roles.json")
    sheet = trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], [[0, 1, 2]])
    with pytest.raises(Real2SimError, match="sheet: mesh: too small or thin"):
        physical_properties(sheet, "sheet")
    tilted = trimesh.creation.box(extents=(0.1, 0.1, 0.0))  # flat, then tilted: extents pass
    tilted.apply_transform(trimesh.transformations.rotation_matrix(0.7, [1, 1, 0]))
    with pytest.raises(Real2SimError, match="tilted: mesh: too thin"):
        collision_parts(tilted, "tilted")
