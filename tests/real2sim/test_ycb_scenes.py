"""Tabletop scenes of real YCB scans: placement, cameras, occlusion levels and rendering."""

import numpy as np
import open3d as o3d
import pytest

from real2sim import ycb_scenes as ycb
from real2sim.depth_noise import DepthNoise
from real2sim.rgbd_renderer import BACKGROUND

HEIGHTS = {  # metres, the real objects' heights
    "003_cracker_box": 0.21,
    "006_mustard_bottle": 0.19,
    "019_pitcher_base": 0.24,
    "024_bowl": 0.055,
}
SCALE = 0.25  # 160 x 120 renders keep the tests fast


@pytest.mark.parametrize("name", ycb.PAPER_OBJECTS)
def test_canonical_objects_stand_on_the_origin(name):
    mesh = ycb.load_object(name)
    lo, hi = mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-9)
    assert (lo[:2] + hi[:2]) / 2 == pytest.approx([0.0, 0.0], abs=1e-9)
    assert hi[2] == pytest.approx(HEIGHTS[name], abs=0.01)
    mesh.apply_translation([1.0, 0.0, 0.0])  # a copy: the cache is untouched
    assert ycb.load_object(name).bounds[0][0] < 0


def test_placed_objects_have_their_lowest_point_on_the_table():
    scene = ycb.build_scene(
        [("006_mustard_bottle", 0.1, -0.05, 0.7), ("024_bowl", -0.15, 0.1, -2.0)]
    )
    for obj, (x, y) in zip(scene.objects, [(0.1, -0.05), (-0.15, 0.1)]):
        assert obj.mesh.bounds[0][2] == pytest.approx(0.0, abs=1e-9)
        assert obj.pose[:2, 3] == pytest.approx([x, y])
        back = obj.mesh.copy().apply_transform(np.linalg.inv(obj.pose))
        assert np.allclose(back.vertices, ycb.load_object(obj.name).vertices, atol=1e-9)
    assert scene.table.bounds[1][2] == pytest.approx(0.0, abs=1e-12)
    assert scene.table.bounds[0][2] < -0.01
    assert scene.index("024_bowl") == 2 and scene.names == ["006_mustard_bottle", "024_bowl"]
    with pytest.raises(ValueError, match="overlap"):
        ycb.build_scene([("003_cracker_box", 0.0, 0.0), ("024_bowl", 0.05, 0.0)])


def test_cameras_are_d435_like():
    intr = ycb.d435_intrinsics()
    assert (intr.width, intr.height, intr.fx, intr.fy) == (640, 480, 600.0, 600.0)
    for level, (dist, elev) in (("low", ycb.LOW_VIEW), ("high", ycb.HIGH_VIEW)):
        setup = ycb.occlusion_setup("006_mustard_bottle", level, image_scale=SCALE)
        look = np.array([0.0, 0.0, HEIGHTS["006_mustard_bottle"] / 2])
        eye = setup.camera.pose[:3, 3]
        assert np.linalg.norm(eye - look) == pytest.approx(dist, abs=0.01)
        assert 0.6 <= dist <= 0.8
        assert np.rad2deg(np.arcsin((eye - look)[2] / dist)) == pytest.approx(elev, abs=0.5)
        assert setup.camera.intrinsics.width == 160


@pytest.mark.parametrize("name", ycb.PAPER_OBJECTS)
def test_occlusion_levels(name):
    low = ycb.occlusion_setup(name, "low", image_scale=SCALE)
    high = ycb.occlusion_setup(name, "high", image_scale=SCALE)
    assert low.scene.names == [name] and low.occluded_fraction == 0.0
    assert len(high.scene.objects) == 2 and high.scene.names[0] == name
    assert 0.30 <= high.occluded_fraction <= 0.50  # aimed at 0.40
    assert high.occluded_fraction > low.occluded_fraction + 0.25
    # The occluder stands between camera and target: nearer to the camera.
    eye = high.camera.pose[:3, 3]
    near = [np.linalg.norm(o.mesh.centroid - eye) for o in high.scene.objects]
    assert near[1] < near[0]
    # The measured fraction is what the pictures show.
    shot = ycb.render_scene(high.scene, high.camera, None)
    alone = ycb.render_scene(low.scene, high.camera, None)  # same target, same pose
    seen, whole = (shot.instance == 1).sum(), (alone.instance == 1).sum()
    assert whole > 300
    assert 1 - seen / whole == pytest.approx(high.occluded_fraction, abs=1e-9)


def test_render_scene_ground_truth_and_determinism():
    setup = ycb.occlusion_setup("003_cracker_box", "high", image_scale=SCALE)
    noise = DepthNoise()
    a = ycb.render_scene(setup.scene, setup.camera, noise, rng=5)
    b = ycb.render_scene(setup.scene, setup.camera, noise, rng=5)
    c = ycb.render_scene(setup.scene, setup.camera, noise, rng=6)
    assert np.array_equal(a.noisy.depth, b.noisy.depth, equal_nan=True)
    assert not np.array_equal(a.noisy.depth, c.noisy.depth, equal_nan=True)
    assert set(np.unique(a.instance)) == {BACKGROUND, 0, 1, 2}
    assert sorted(a.meshes) == sorted(setup.scene.names)
    # Exact depth back-projects onto the ground-truth mesh; noisy depth close to it.
    target = a.instance == 1
    box = a.meshes["003_cracker_box"]
    gt = o3d.t.geometry.RaycastingScene()
    gt.add_triangles(
        o3d.core.Tensor(box.vertices.astype(np.float32)),
        o3d.core.Tensor(box.faces.astype(np.uint32)),
    )
    for frame, tol in ((a.exact, 1e-4), (a.noisy, 0.01)):
        pts = o3d.core.Tensor(frame.points_world(target).astype(np.float32))
        dist = gt.compute_distance(pts).numpy()
        assert np.median(dist) < tol / 2 and np.percentile(dist, 95) < tol
    # Table pixels lie on z = 0; the noise drops some target pixels (edges) but keeps most.
    table = a.exact.points_world(a.instance == 0)
    assert np.abs(table[:, 2]).max() < 1e-4
    kept = (a.noisy.valid & target).sum() / target.sum()
    assert 0.7 < kept < 0.99
    clean = ycb.render_scene(setup.scene, setup.camera, None)
    assert np.array_equal(clean.noisy.depth, clean.exact.depth, equal_nan=True)
    assert clean.noisy.depth is not clean.exact.depth
