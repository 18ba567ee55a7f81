"""Reconstruction metrics on meshes whose distances are known."""

import numpy as np
import pytest
import trimesh

from real2sim.metrics import (
    ReconstructionMetrics,
    evaluate_reconstruction,
    format_table,
    mean_metrics,
)

R = 0.05  # sphere radius (m)
SAMPLE_NOISE = 1.5e-3  # two independent 20k-sample sets of a sphere are ~0.6 mm apart


def sphere(radius: float = R) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=radius)


def box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(0.10, 0.06, 0.15))


def moved(mesh: trimesh.Trimesh, angle_deg: float, axis, shift) -> trimesh.Trimesh:
    out = mesh.copy()
    matrix = trimesh.transformations.rotation_matrix(np.radians(angle_deg), axis)
    matrix[:3, 3] = shift
    out.apply_transform(matrix)
    return out


def test_identical_meshes_score_perfectly():
    m = evaluate_reconstruction(sphere(), sphere())
    assert m.completeness < SAMPLE_NOISE and m.accuracy < SAMPLE_NOISE
    assert m.precision == m.recall == m.f1 == 1.0
    assert m.normal_consistency > 0.99
    assert m.threshold == 0.01


@pytest.mark.parametrize("delta, f1", [(0.005, 1.0), (0.015, 0.0)])
def test_concentric_spheres_are_delta_apart(delta, f1):
    m = evaluate_reconstruction(sphere(R + delta), sphere(), align=False)
    assert m.completeness == pytest.approx(delta, abs=5e-4)
    assert m.accuracy == pytest.approx(delta, abs=5e-4)
    assert m.f1 == f1
    assert m.normal_consistency > 0.99  # same directions, only farther out
    # ICP is rigid: alignment cannot hide a wrong size.
    aligned = evaluate_reconstruction(sphere(R + delta), sphere(), align=True)
    assert aligned.f1 == f1
    assert aligned.completeness == pytest.approx(delta, abs=5e-4)


def test_half_a_mesh_is_accurate_but_incomplete():
    half = sphere()
    half.update_faces(half.triangles_center[:, 0] > 0)
    half.remove_unreferenced_vertices()
    m = evaluate_reconstruction(half, sphere())  # aligned: ICP must not move a partial mesh
    assert m.completeness > 0.01
    assert m.accuracy < SAMPLE_NOISE
    assert m.precision > 0.99
    assert 0.45 < m.recall < 0.7  # half the sphere, plus a band within 1 cm of the cut
    assert m.f1 < 0.8


def test_partial_point_cloud_prediction_stays_in_place():
    points, _ = trimesh.sample.sample_surface(box(), 8000, seed=3)
    top = points[points[:, 2] > 0]  # the upper half: what a camera above might see
    m = evaluate_reconstruction(top, box())
    assert m.accuracy < SAMPLE_NOISE
    assert m.precision > 0.99
    assert 0.45 < m.recall < 0.65
    assert m.completeness > 0.015


def test_small_misalignment_is_undone_by_icp():
    pred = moved(box(), 8.0, [1.0, 1.0, 0.3], [0.02, -0.015, 0.01])
    raw = evaluate_reconstruction(pred, box(), align=False)
    assert raw.f1 < 0.5
    m = evaluate_reconstruction(pred, box())
    assert m.completeness < SAMPLE_NOISE and m.accuracy < SAMPLE_NOISE
    assert m.f1 > 0.99
    assert m.normal_consistency > 0.97  # pairs across a box's edges cost about 1.5 %


def test_prediction_in_another_frame_is_found_from_its_centroid():
    pred = moved(box(), 3.0, [0.0, 0.0, 1.0], [0.3, 0.2, -0.1])
    m = evaluate_reconstruction(pred, box())
    assert m.f1 > 0.99 and m.accuracy < SAMPLE_NOISE


def test_normal_consistency_ignores_orientation_but_sees_crumpling():
    flipped = sphere()
    flipped.invert()  # normals point inwards
    assert evaluate_reconstruction(flipped, sphere()).normal_consistency > 0.99
    crumpled = sphere()
    rng = np.random.default_rng(0)
    crumpled.vertices = crumpled.vertices + crumpled.vertex_normals * rng.normal(
        0.0, 0.002, (len(crumpled.vertices), 1)
    )
    m = evaluate_reconstruction(crumpled, sphere())
    assert m.f1 == 1.0  # every point is within 1 cm ...
    assert m.normal_consistency < 0.85  # ... but the surface is not the sphere's


def test_seeded_and_serialisable():
    a = evaluate_reconstruction(sphere(R + 0.003), sphere(), seed=4)
    b = evaluate_reconstruction(sphere(R + 0.003), sphere(), seed=4)
    assert a == b
    d = a.to_dict()
    assert set(d) == {
        "completeness",
        "accuracy",
        "precision",
        "recall",
        "f1",
        "normal_consistency",
        "threshold",
    }
    assert all(isinstance(v, float) for v in d.values())
    assert a.chamfer == pytest.approx(0.5 * (a.completeness + a.accuracy))


def test_bad_inputs_raise():
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int))
    with pytest.raises(ValueError, match="prediction"):
        evaluate_reconstruction(empty, sphere())
    with pytest.raises(ValueError, match="ground truth"):
        evaluate_reconstruction(sphere(), empty)
    with pytest.raises(ValueError, match="threshold"):
        evaluate_reconstruction(sphere(), sphere(), threshold=0.0, align=False)
    with pytest.raises(ValueError, match="at least 3"):
        evaluate_reconstruction(np.full((5, 3), np.nan), sphere())


def test_table_in_the_papers_layout():
    def metrics(f1):
        return ReconstructionMetrics(0.01, 0.002, f1, f1, f1, 0.8)

    results = {
        "tsdf": {"bottle": metrics(0.6), "bowl": metrics(0.8)},
        "completion": {"bottle": metrics(0.9), "bowl": metrics(1.0)},
    }
    table = format_table(results).splitlines()
    assert "F1@1cm" in table[0] and "Completeness" in table[0]
    assert len(table) == 2 + 2 * 3  # header, rule, then two objects and a mean per method
    assert table[2] == "| tsdf | bottle | 0.010 | 0.002 | 0.600 | 0.800 |"
    assert table[4] == "| tsdf | *Mean* | 0.010 | 0.002 | 0.700 | 0.800 |"
    assert table[7].startswith("| completion | *Mean* |") and "0.950" in table[7]
    assert mean_metrics(results["completion"].values()).f1 == pytest.approx(0.95)
    with pytest.raises(ValueError):
        mean_metrics([])
