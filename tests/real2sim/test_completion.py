"""Completion backends on small rendered views with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from real2sim.completion import (
    COMPLETERS,
    BackendUnavailableError,
    Completion,
    CompletionError,
    make_completer,
)
from real2sim.completion.evidence import point_distances
from real2sim.completion.image_to_3d import ImageTo3DCompleter, _local_path, scale_to_observation
from real2sim.completion.primitives import extrude, round_edges
from real2sim.completion.revolution import lathe
from real2sim.depth_noise import DepthNoise
from real2sim.frames import Intrinsics, look_at
from real2sim.observations import ObjectObservation
from real2sim.rgbd_renderer import render

SMALL = Intrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)


def _table() -> trimesh.Trimesh:
    table = trimesh.creation.box([0.8, 0.8, 0.02])
    table.apply_translation([0, 0, -0.01])
    return table


def _view(mesh: trimesh.Trimesh, seed: int = 0, elevation: float = 40.0, distance: float = 0.6):
    """Noisy single view of ``mesh`` on a table: the observation and its frame."""
    target = np.array([0.0, 0.0, mesh.bounds[1, 2] / 2])
    e, a = np.radians(elevation), np.radians(-100.0)
    eye = target + distance * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    rendered = render([_table(), mesh], SMALL, look_at(eye, target))
    frame = DepthNoise().apply(rendered.frame, rng=seed, normals=rendered.normals)
    mask = rendered.instance == 1
    obs = ObjectObservation(
        number=1, points=frame.points_world(mask), colors=frame.colors(mask), masks=[mask]
    )
    return obs, [frame]


def _on_table(mesh: trimesh.Trimesh, yaw: float = 0.0) -> trimesh.Trimesh:
    mesh = mesh.copy()
    mesh.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
    return mesh


@pytest.fixture(scope="module")
def can():
    return _on_table(trimesh.creation.cylinder(radius=0.035, height=0.12, sections=64))


@pytest.fixture(scope="module")
def can_view(can):
    return _view(can)


def test_registry_lists_backends_on_error():
    assert {"geometric", "tsdf", "image_to_3d"} <= set(COMPLETERS)
    with pytest.raises(ValueError, match="valid: geometric, image_to_3d, tsdf"):
        make_completer("poisson")
    with pytest.raises(ValueError, match="bad config"):
        make_completer("geometric", wings=2)
    with pytest.raises(ValueError, match="unknown candidates"):
        make_completer("geometric", candidates=["sphere"])


def test_box_completed_to_its_size():
    truth = _on_table(trimesh.creation.box([0.08, 0.12, 0.06]), yaw=0.4)
    obs, frames = _view(truth)
    result = make_completer("geometric").complete(obs, frames)
    assert isinstance(result, Completion)
    assert result.fit in ("box", "extrusion")
    assert result.watertight
    assert result.residual < 0.003
    assert abs(result.mesh.bounds[1, 2] - 0.06) < 0.004
    assert abs(result.mesh.bounds[0, 2]) < 1e-6
    extents = np.sort(trimesh.bounds.oriented_bounds_2D(result.mesh.vertices[:, :2])[1])
    np.testing.assert_allclose(extents, [0.08, 0.12], atol=0.005)
    assert abs(result.mesh.volume - truth.volume) < 0.12 * truth.volume


def _flat_top(mesh: trimesh.Trimesh) -> np.ndarray:
    """The sorted (x, y) sides of the part of a mesh's top that is flat (at its full height)."""
    top = mesh.vertices[mesh.vertices[:, 2] > mesh.bounds[1, 2] - 1e-5]
    return np.sort(trimesh.bounds.oriented_bounds_2D(top[:, :2])[1])


def test_round_edges_keeps_the_faces_and_rounds_the_rest():
    box = _on_table(trimesh.creation.box([0.045, 0.092, 0.176]), yaw=0.3)
    rounded = round_edges(box, 0.004)
    assert rounded.is_watertight
    # every face stays where it was
    np.testing.assert_allclose(rounded.bounds[:, 2], [0.0, 0.176], atol=1e-9)
    sides = trimesh.bounds.oriented_bounds_2D(rounded.vertices[:, :2])[1]
    np.testing.assert_allclose(np.sort(sides), [0.045, 0.092], atol=1e-6)
    np.testing.assert_allclose(_flat_top(rounded), [0.037, 0.084], atol=1e-6)
    assert 0.98 * box.volume < rounded.volume < box.volume
    ell = extrude(
        np.array([[0, 0], [0.1, 0], [0.1, 0.03], [0.03, 0.03], [0.03, 0.1], [0, 0.1]]), 0.05
    )
    assert round_edges(ell, 0.004) is None  # not convex: its edges are left as they are
    assert round_edges(trimesh.creation.box([0.012, 0.05, 0.05]), 0.004) is None  # too thin


def test_a_box_fit_rounds_its_edges_when_asked():
    truth = _on_table(trimesh.creation.box([0.08, 0.12, 0.06]), yaw=0.4)
    obs, frames = _view(truth)
    sharp = make_completer("geometric").complete(obs, frames)
    rounded = make_completer("geometric", edge_radius=0.004).complete(obs, frames)
    assert rounded.fit == sharp.fit and rounded.fit in ("box", "extrusion")
    assert "edges rounded to 4 mm" in rounded.notes
    # the same fit; its top's flat part is 4 mm in from the edge on every side
    side = np.sort(trimesh.bounds.oriented_bounds_2D(sharp.mesh.vertices[:, :2])[1])
    np.testing.assert_allclose(_flat_top(sharp.mesh), side, atol=1e-4)
    np.testing.assert_allclose(_flat_top(rounded.mesh), side - 0.008, atol=1e-4)
    with pytest.raises(ValueError, match="edge_radius"):
        make_completer("geometric", edge_radius=-0.001)


def test_can_closed_at_the_bottom_tsdf_open(can_view):
    obs, frames = can_view
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    disc = np.vstack([np.zeros(2), 0.018 * np.column_stack([np.cos(angles), np.sin(angles)])])
    bottom = np.column_stack([disc, np.zeros(len(disc))])  # on the table, under the can
    geometric = make_completer("geometric").complete(obs, frames)
    assert geometric.watertight
    assert geometric.fit in ("revolution", "hull", "mirror")
    assert point_distances(geometric.mesh, bottom).max() < 0.004
    assert abs(geometric.mesh.volume - np.pi * 0.035**2 * 0.12) < 0.15 * np.pi * 0.035**2 * 0.12

    tsdf = make_completer("tsdf").complete(obs, frames)
    assert tsdf.fit == "tsdf"
    assert not tsdf.watertight
    assert point_distances(tsdf.mesh, bottom).min() > 0.01  # nothing under the can
    assert tsdf.residual < 0.003  # but the visible surface is right


def _oval_bottle() -> trimesh.Trimesh:
    """A bottle 9 x 5.6 cm across (its wide face to the camera), steep shoulders and a neck."""
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    ring = np.column_stack([0.045 * np.cos(t), 0.028 * np.sin(t)])
    collar = np.column_stack([0.012 * np.cos(t), 0.012 * np.sin(t)])
    body = trimesh.convex.convex_hull(
        np.vstack([np.column_stack([ring, np.full(64, z)]) for z in (0.0, 0.12)])
    )
    shoulder = trimesh.convex.convex_hull(
        np.vstack(
            [
                np.column_stack([ring, np.full(64, 0.12)]),
                np.column_stack([collar, np.full(64, 0.15)]),
            ]
        )
    )
    neck = trimesh.creation.cylinder(radius=0.012, height=0.05, sections=32)
    neck.apply_translation([0, 0, 0.17])
    return trimesh.boolean.union([body, shoulder, neck], engine="manifold")


def test_tall_bottle_gets_its_hidden_back_from_its_top():
    bottle = _oval_bottle()
    obs, frames = _view(bottle, elevation=45.0)
    depth_axis = np.array([np.cos(np.radians(-100.0)), np.sin(np.radians(-100.0))])

    def depth(mesh):  # extent along the line of sight
        d = mesh.vertices[:, :2] @ depth_axis
        return float(d.max() - d.min())

    seen = np.percentile(obs.points[:, :2] @ depth_axis, [1, 99])
    assert seen[1] - seen[0] < 0.8 * depth(bottle)  # the front hides the back
    result = make_completer("geometric").complete(obs, frames)
    assert result.fit == "sections"
    assert result.watertight
    assert abs(depth(result.mesh) - depth(bottle)) < 0.006
    hull = make_completer("geometric", candidates=["hull"]).complete(obs, frames)
    assert depth(hull.mesh) < depth(bottle) - 0.01
    assert abs(result.mesh.volume - bottle.volume) < 0.1 * bottle.volume
    neck = result.mesh.section(plane_origin=[0, 0, 0.17], plane_normal=[0, 0, 1])
    assert neck is not None
    reach = np.linalg.norm(neck.vertices[:, :2] - neck.vertices[:, :2].mean(0), axis=1)
    assert reach.max() < 0.02  # a 1.2 cm neck, not a hull bridged to the shoulders


def test_bottle_half_hidden_by_a_box_gets_its_hidden_side_by_symmetry():
    bottle = _oval_bottle()
    e, a = np.radians(45.0), np.radians(-100.0)
    toward = np.array([np.cos(a), np.sin(a)])  # from the bottle to the camera
    side = np.array([-toward[1], toward[0]])
    box = trimesh.creation.box([0.05, 0.03, 0.3])  # hides one side of the bottle, not its neck
    box.apply_transform(trimesh.transformations.rotation_matrix(a + np.pi / 2, [0, 0, 1]))
    box.apply_translation([*(0.09 * toward + 0.04 * side), 0.15])
    target = np.array([0.0, 0.0, 0.1])
    eye = target + 0.6 * np.array([np.cos(e) * toward[0], np.cos(e) * toward[1], np.sin(e)])
    rendered = render([_table(), bottle, box], SMALL, look_at(eye, target))
    frame = DepthNoise().apply(rendered.frame, rng=0, normals=rendered.normals)
    mask = rendered.instance == 1
    obs = ObjectObservation(1, frame.points_world(mask), frame.colors(mask), [mask])
    seen = obs.points[:, :2] @ side
    assert seen.max() < 0.02  # one side of the 9 cm bottle is not seen
    result = make_completer("geometric").complete(obs, [frame])
    assert result.fit == "sections"
    reach = result.mesh.vertices[:, :2] @ side
    assert reach.max() > 0.04  # the hidden side is rebuilt, as far as the seen one goes
    assert abs(result.mesh.volume - bottle.volume) < 0.15 * bottle.volume


def test_bowl_completion_is_concave():
    profile = np.array(
        [[0.0, 0.0], [0.04, 0.0], [0.07, 0.045], [0.066, 0.045], [0.037, 0.006], [0.0, 0.006]]
    )
    bowl = lathe(profile, np.zeros(2))
    assert bowl.is_watertight
    obs, frames = _view(bowl, elevation=50.0, distance=0.5)
    result = make_completer("geometric").complete(obs, frames)
    assert result.fit == "revolution"
    assert result.watertight
    assert result.mesh.volume < 0.4 * result.mesh.convex_hull.volume
    rim = np.array([[0.068, 0.0, 0.044], [0.0, -0.068, 0.044]])
    assert point_distances(result.mesh, rim).max() < 0.006


def test_degenerate_observations():
    completer = make_completer("geometric")
    few = ObjectObservation(
        number=3,
        points=np.random.default_rng(0).random((8, 3)) * 0.05,
        colors=np.zeros((8, 3)),
        masks=[],
    )
    with pytest.raises(CompletionError, match="object_3.*only 8 valid points"):
        completer.complete(few, [])
    rng = np.random.default_rng(1)
    flat = np.column_stack([rng.random((400, 2)) * 0.05, 0.001 + 0.001 * rng.random(400)])
    sheet = ObjectObservation(number=1, points=flat, colors=np.zeros_like(flat), masks=[])
    result = completer.complete(sheet, [])
    assert result.fit == "hull"
    assert result.watertight
    assert any("fallback" in note and "flat" in note for note in result.notes)


def test_image_to_3d_missing_package_and_path():
    completer = make_completer("image_to_3d", model_path="weights/hunyuan3d-2")
    assert isinstance(completer, ImageTo3DCompleter)
    with pytest.raises(BackendUnavailableError, match="hy3dgen"):
        completer.shape_pipeline()
    with pytest.raises(BackendUnavailableError, match="no Hunyuan3D-2 model_path given"):
        _local_path(None, "Hunyuan3D-2 model_path")
    with pytest.raises(BackendUnavailableError, match="does not exist"):
        _local_path("no/such/folder", "inpaint_model_path")


def test_image_to_3d_scale_step_on_a_partial_view():
    truth = _on_table(trimesh.creation.box([0.06, 0.10, 0.14]), yaw=0.3)
    obs, _ = _view(truth, seed=2)
    generated = trimesh.creation.box([0.6, 1.4, 1.0])  # y up, ten times too large
    placed, scale = scale_to_observation(generated, obs.points)
    assert scale == pytest.approx(0.1, rel=0.06)
    assert abs(placed.bounds[0, 2]) < 1e-6
    assert abs(placed.bounds[1, 2] - 0.14) < 0.008
    assert np.median(point_distances(placed, obs.points)) < 0.003
