"""Convex parts within PhysX's GPU limits (simify_scene.convex), on shapes the module did not
make: trimesh's fine cylinder and a noisy scanned-like blob.
"""

from __future__ import annotations

import numpy as np
import trimesh

from simify_scene.convex import (
    MAX_VERTICES,
    MIN_PROMINENCE,
    TOLERANCE,
    Hull,
    gpu_compatible_hull,
    gpu_compatible_parts,
    gpu_problems,
)


def _prominences(hull: Hull) -> np.ndarray:
    return np.array([hull.without([v]).depth_of(p) for v, p in enumerate(hull.vertices)])


def _check(original: trimesh.Trimesh, pieces: list[trimesh.Trimesh]) -> float:
    """Every piece within the limits and cook-stable, inside the original, covering it within
    TOLERANCE; returns the pieces' volume over the original's.
    """
    whole = Hull.of(original.vertices)
    for piece in pieces:
        hull = Hull.of(piece.vertices)
        assert gpu_problems(hull) == []
        assert _prominences(hull).min() >= MIN_PROMINENCE
        assert whole.depth_of(piece.vertices) < 1e-9  # each piece lies inside the original
    # every original vertex lies within TOLERANCE of some piece
    depths = [min(Hull.of(p.vertices).depth_of(v) for p in pieces) for v in whole.vertices]
    assert max(depths) <= TOLERANCE + 1e-9
    return sum(p.volume for p in pieces) / original.volume


def test_a_fine_cylinder_becomes_gpu_parts_close_to_it():
    cylinder = trimesh.creation.cylinder(radius=0.035, height=0.2, sections=128)
    assert gpu_problems(cylinder)  # 256 vertices, a 128-gon at each end
    pieces = gpu_compatible_parts(cylinder)
    assert 0.95 < _check(cylinder, pieces) <= 1.0


def test_a_noisy_round_blob_keeps_its_volume():
    rng = np.random.default_rng(3)
    points = rng.normal(size=(600, 3))
    points = points / np.linalg.norm(points, axis=1, keepdims=True) * [0.04, 0.03, 0.06]
    points += rng.normal(scale=0.0005, size=points.shape)  # a scan's half-millimetre noise
    blob = trimesh.Trimesh(points).convex_hull
    assert len(blob.vertices) > MAX_VERTICES
    assert 0.93 < _check(blob, gpu_compatible_parts(blob)) <= 1.0


def test_a_box_is_left_as_it_is():
    box = trimesh.creation.box((0.1, 0.05, 0.02))
    (piece,) = gpu_compatible_parts(box)
    assert np.allclose(np.sort(piece.vertices, axis=0), np.sort(box.vertices, axis=0))


def test_a_thin_cap_whose_other_corners_are_flat_keeps_them():
    # a half cut off near a vertex: the cut's four points on the plane and that vertex 0.5 mm
    # beyond it; without the vertex qhull has no hull (the benchmark's real2sim crashed so)
    square = [[0, 0, 0], [0.013, 0, 0], [0.013, 0.013, 0], [0, 0.013, 0]]
    cap = gpu_compatible_hull(np.array([*square, [0.006, 0.007, 0.0005]]))
    assert len(cap.vertices) == 5 and cap.mesh().volume > 0
