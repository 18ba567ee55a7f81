"""Grasp sampling, collision filtering and ranking (robot.grasps, robot.gripper)."""

import itertools

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.optimize import linprog

from robot import gripper
from robot.grasps import (
    Grasp,
    filter_grasps,
    filter_pick_place,
    iter_ranked,
    rank_grasps,
    sample_grasps,
    world_parts,
)
from simify_scene.geometry import matrix_to_pose, pose_to_matrix, quat_to_matrix

FRICTION = 0.5
CONE = np.arctan(FRICTION)
BOX = (0.06, 0.04, 0.10)
UPRIGHT = np.array([0.0, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0])  # the 10 cm box standing on the table
LYING = np.array([0.0, 0.0, 0.02, 0.7071068, 0.7071068, 0.0, 0.0])  # object y -> world z


def box_mesh(extents=BOX):
    return trimesh.creation.box(extents=extents)


def cylinder_mesh():
    return trimesh.creation.cylinder(radius=0.03, height=0.10, sections=48)


SHAPES = {"box": box_mesh, "cylinder": cylinder_mesh}


def surface_distance(mesh, points):
    """Unsigned distance to the surface (open3d: trimesh's proximity queries need rtree)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)),
        o3d.core.Tensor(mesh.faces.astype(np.uint32)),
    )
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, dtype=np.float32))).numpy()


@pytest.fixture(scope="module")
def box_grasps():
    return sample_grasps(box_mesh(), num_samples=300, seed=0)


def hand_corners(tcp_world, **kwargs):
    """World corners of every hand box, (B*8, 3), computed independently of gripper.world_boxes."""
    out = []
    for box in gripper.hand_boxes(**kwargs):
        for corner in itertools.product(*zip(box.lower, box.upper)):
            out.append(tcp_world[:3, :3] @ np.array(corner) + tcp_world[:3, 3])
    return np.array(out)


def hand_grid(tcp_world, n=6, **kwargs):
    """World points on a grid filling every hand box."""
    out = []
    for box in gripper.hand_boxes(**kwargs):
        axes = [np.linspace(lo, hi, n) for lo, hi in zip(box.lower, box.upper)]
        local = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        out.append(local @ tcp_world[:3, :3].T + tcp_world[:3, 3])
    return np.concatenate(out)


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_grasps_are_antipodal_and_fit_the_opening(shape):
    mesh = SHAPES[shape]()
    grasps = sample_grasps(mesh, num_samples=300, seed=1)
    assert len(grasps) > 50
    qualities = [g.quality for g in grasps]
    assert qualities == sorted(qualities, reverse=True)
    for g in grasps:
        rot = g.pose[:3, :3]
        assert np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) and np.linalg.det(rot) > 0.999
        assert 0.0 <= g.quality <= 1.0
        assert 0.0 < g.width <= 0.08
        c_left, c_right = g.contacts
        assert np.linalg.norm(c_left - c_right) == pytest.approx(g.width, abs=1e-6)
        # Contacts lie on the surface, with outward normals that oppose each other.
        assert np.all(surface_distance(mesh, g.contacts) < 1e-5)
        axis = (c_left - c_right) / g.width  # from the right finger (-y) to the left (+y)
        n_left, n_right = g.normals
        assert np.arccos(np.clip(n_left @ axis, -1, 1)) <= CONE + 1e-6
        assert np.arccos(np.clip(-n_right @ axis, -1, 1)) <= CONE + 1e-6
        # Fingers close along the TCP's y axis, on opposite sides of the object.
        assert rot[:, 1] @ axis == pytest.approx(1.0, abs=1e-6)
        local = (g.contacts - g.pose[:3, 3]) @ rot
        assert local[0, 1] == pytest.approx(g.width / 2, abs=1e-6)
        assert local[1, 1] == pytest.approx(-g.width / 2, abs=1e-6)
        assert np.allclose(local[:, [0, 2]], 0.0, atol=1e-6)  # both at the pad centres
        centre = (mesh.center_mass - g.pose[:3, 3]) @ rot
        assert abs(centre[1]) < g.width / 2  # the object lies between the fingers


def test_box_grasps_span_opposite_faces(box_grasps):
    widths = np.array([g.width for g in box_grasps])
    assert np.all(np.isclose(widths, 0.06, atol=1e-4) | np.isclose(widths, 0.04, atol=1e-4))
    for width in (0.06, 0.04):
        assert np.any(np.isclose(widths, width, atol=1e-4))
    for g in box_grasps:
        assert g.normals[0] @ g.normals[1] == pytest.approx(-1.0, abs=1e-6)


def test_open_hand_does_not_pass_through_the_object(box_grasps):
    for g in box_grasps[::10]:
        points = hand_grid(g.pose, n=7, approach=0.05)
        inside = np.all(np.abs(points) < np.array(BOX) / 2 - 1e-4, axis=1)
        assert not inside.any()


def test_too_wide_object_has_no_grasp():
    assert sample_grasps(box_mesh((0.09, 0.09, 0.09)), num_samples=300, seed=0) == []
    assert sample_grasps(box_mesh(), num_samples=300, seed=0, max_opening=0.035) == []


def open_cup(outer=0.029, wall=0.005, height=0.064, bottom=0.006):
    """A cup open at the top: its profile (radius, height) revolved about z, closed."""
    inner = outer - wall
    profile = [[0, 0], [outer, 0], [outer, height], [inner, height], [inner, bottom], [0, bottom]]
    return trimesh.creation.revolve(np.array(profile, dtype=float), sections=48)


def test_an_open_cup_is_grasped_across_its_walls_from_above():
    """The far finger touches the outside of the far wall, not the inside of the near one: in
    the end-to-end Cantilever benchmark a reconstructed cup's only pairs above its solid bottom
    were its 5 mm walls (narrower than the executor's 1 cm minimum), so it had no grasp from
    above, and no plan that stacks it was executable."""
    cup = open_cup()
    assert cup.is_watertight and cup.volume > 0
    grasps = sample_grasps(cup, num_samples=400, seed=0, min_width=0.01)
    from_above = [g for g in grasps if g.pose[:3, 2] @ np.array([0.0, 0.0, -1.0]) > 0.9]
    high = [g for g in from_above if g.pose[2, 3] > 0.032]  # the TCP in the cup's upper half
    assert len(high) > 20
    for g in high:  # pinching the whole cup: a diameter across, from outside to outside
        assert g.width == pytest.approx(0.058, abs=0.003)
        assert np.linalg.norm(g.contacts[:, :2], axis=1) == pytest.approx([0.029] * 2, abs=0.002)


def test_inside_out_mesh_still_gives_grasps():
    mesh = box_mesh()
    inverted = trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1])  # normals point inwards
    assert inverted.volume < 0
    grasps = sample_grasps(inverted, num_samples=200, seed=0)
    assert len(grasps) > 50
    for g in grasps:  # the normals reported are the outward ones
        assert g.normals[0] @ (g.contacts[0] - g.contacts[1]) > 0


def test_bad_arguments():
    with pytest.raises(ValueError, match="faces"):
        sample_grasps(trimesh.Trimesh(), num_samples=10, seed=0)
    with pytest.raises(ValueError):
        sample_grasps(box_mesh(), num_samples=0, seed=0)


def test_deterministic_per_seed():
    a = sample_grasps(cylinder_mesh(), num_samples=150, seed=7)
    b = sample_grasps(cylinder_mesh(), num_samples=150, seed=7)
    c = sample_grasps(cylinder_mesh(), num_samples=150, seed=8)
    assert len(a) == len(b)
    assert all(np.array_equal(x.pose, y.pose) and x.quality == y.quality for x, y in zip(a, b))
    assert len(a) != len(c) or not all(np.array_equal(x.pose, y.pose) for x, y in zip(a, c))


def test_up_direction_prefers_top_down():
    up = quat_to_matrix(LYING[3:]).T @ np.array([0.0, 0.0, 1.0])  # world up in the object frame
    grasps = sample_grasps(box_mesh(), num_samples=300, seed=0, up=up)
    best = grasps[0].world_matrix(LYING)
    assert best[:3, 2] @ np.array([0.0, 0.0, -1.0]) > 0.99  # approach straight down


def test_table_removes_grasps_from_below():
    up = quat_to_matrix(LYING[3:]).T @ np.array([0.0, 0.0, 1.0])
    grasps = sample_grasps(box_mesh(), num_samples=300, seed=0, up=up)
    approach_z = np.array([g.world_matrix(LYING)[2, 2] for g in grasps])
    assert np.any(approach_z > 0.5)  # the sampler knows no table: some come from below
    kept = filter_grasps(grasps, LYING, [], table_z=0.0)
    assert 0 < len(kept) < len(grasps)
    for g in kept:
        tcp = g.world_matrix(LYING)
        assert tcp[2, 2] <= 1e-6  # nothing approaches from below
        assert hand_corners(tcp, approach=0.05)[:, 2].min() >= 0.0
    # Every grasp whose hand model dips below the table is gone.
    dropped = [g for g in grasps if g not in kept]
    assert all(hand_corners(g.world_matrix(LYING), approach=0.05, margin=0.002)[:, 2].min() < 0
               for g in dropped)  # fmt: skip
    # Without a table nothing is removed.
    assert len(filter_grasps(grasps, LYING, [], table_z=None)) == len(grasps)


def test_obstacle_beside_the_object_removes_that_side(box_grasps):
    # A 10 cm cube 1 cm from the box's +x face.
    wall = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    wall.apply_translation([0.03 + 0.01 + 0.05, 0.0, 0.05])
    kept = filter_grasps(box_grasps, UPRIGHT, [wall], table_z=0.0)
    table_only = filter_grasps(box_grasps, UPRIGHT, [], table_z=0.0)
    assert 0 < len(kept) < len(table_only)

    def from_plus_x(g):
        tcp = g.world_matrix(UPRIGHT)
        return tcp[0, 2] < -0.9  # a side approach from the wall's side (towards -x)

    def finger_on_plus_x(g):
        world = g.contacts @ quat_to_matrix(UPRIGHT[3:]).T + UPRIGHT[:3]
        return np.any(world[:, 0] > 0.03 - 1e-4)

    assert any(from_plus_x(g) for g in table_only)
    assert any(finger_on_plus_x(g) for g in table_only)
    assert not any(from_plus_x(g) or finger_on_plus_x(g) for g in kept)
    lo, hi = wall.bounds
    for g in kept:
        points = hand_grid(g.world_matrix(UPRIGHT), n=8, approach=0.05)
        assert not np.any(np.all((points > lo) & (points < hi), axis=1))
    # Grasps from the other sides survive: top-down ones across the 4 cm faces among them.
    assert any(abs(g.width - 0.04) < 1e-4 and g.world_matrix(UPRIGHT)[2, 2] < -0.99 for g in kept)
    # The same wall far away removes nothing.
    wall.apply_translation([0.5, 0.0, 0.0])
    assert len(filter_grasps(box_grasps, UPRIGHT, [wall], table_z=0.0)) == len(table_only)


def test_pick_and_place_both_checked(box_grasps):
    base = box_mesh((0.12, 0.12, 0.04))  # the box goes onto this block at the place
    base_pose = np.array([0.3, 0.0, 0.02, 1.0, 0.0, 0.0, 0.0])
    place = np.array([0.3, 0.0, 0.04 + 0.05, 1.0, 0.0, 0.0, 0.0])
    place_obstacles = world_parts([base], base_pose)
    at_pick = filter_grasps(box_grasps, UPRIGHT, [], table_z=0.0)
    at_place = filter_grasps(box_grasps, place, place_obstacles, table_z=0.0)
    both = filter_pick_place(box_grasps, UPRIGHT, [], place, place_obstacles, table_z=0.0)
    assert {id(g) for g in both} == {id(g) for g in at_pick} & {id(g) for g in at_place}
    assert 0 < len(both)
    # The block is wider than the box: no finger may reach below the box's bottom face there.
    for g in both:
        tcp = g.world_matrix(place)
        assert hand_corners(tcp, approach=0.05)[:, 2].min() >= 0.04


def test_rank_by_quality_and_reachability(box_grasps):
    shuffled = list(box_grasps)[::-3]
    ranked = rank_grasps(shuffled)
    assert [g.quality for g in ranked] == sorted((g.quality for g in shuffled), reverse=True)
    assert len(rank_grasps(shuffled, limit=5)) == 5

    def reachable(pose):  # a wrist that only turns one way: the TCP x axis must face world +x
        return quat_to_matrix(pose[3:])[0, 0] > 0.1

    picked = rank_grasps(shuffled, reachable, object_poses=[UPRIGHT])
    assert picked and all(reachable(g.world_pose(UPRIGHT)) for g in picked)
    assert [g.quality for g in picked] == sorted((g.quality for g in picked), reverse=True)
    originals = {id(g) for g in box_grasps}
    turned = [g for g in picked if id(g) not in originals]
    assert turned  # some came back turned half a turn about the approach axis ...
    for g in turned:  # ... holding the same contacts, fingers swapped
        assert any(np.allclose(o.contacts[::-1], g.contacts) for o in box_grasps)
    strict = rank_grasps(shuffled, reachable, object_poses=[UPRIGHT], try_flipped=False)
    assert len(strict) < len(picked)
    assert rank_grasps(shuffled, lambda p: False) == []

    # lazily: the first reachable grasp costs only the tests of the grasps before it
    calls = []

    def counted(pose):
        calls.append(pose)
        return reachable(pose)

    first = next(iter_ranked(shuffled, counted, object_poses=[UPRIGHT, UPRIGHT]))
    assert first.quality == picked[0].quality
    best_first = sorted(shuffled, key=lambda g: -g.quality)
    skipped = best_first.index(next(g for g in best_first if g.quality == first.quality))
    assert len(calls) <= 2 * (2 * skipped + 2)  # two poses each, and maybe the flipped one


def test_seeded_reach_starts_from_the_nearest_solved_pose():
    from robot.kinematics import SeededReach

    seen = []

    def ik(pose, q_seed, seeds):
        seen.append((np.asarray(q_seed).copy(), list(seeds)))
        return None if pose[0] > 0.9 else np.full(7, pose[0])  # "solution" = x, everywhere

    home = np.zeros(7)
    reach = SeededReach(ik, home)
    pose = np.array([0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    assert reach(pose) and np.allclose(seen[-1][0], home) and seen[-1][1] == []
    assert reach(pose + [0.4, 0, 0, 0, 0, 0, 0])
    assert np.allclose(seen[-1][0], 0.1)  # seeded from the pose solved before
    assert not reach(pose + [0.9, 0, 0, 0, 0, 0, 0])  # x = 1.0 > 0.9: unreachable
    assert np.allclose(seen[-1][0], 0.5) and np.allclose(seen[-1][1][0], home)  # nearest: 0.5
    assert reach.queries == 3 and reach.reached == 2
    assert [q[0] for q in reach.solutions(2)] == [0.5, 0.1]  # newest first


def test_flipped_grasp_is_the_same_hold(box_grasps):
    g = box_grasps[0]
    f = g.flipped()
    assert np.allclose(f.pose[:3, 3], g.pose[:3, 3])
    assert np.allclose(f.pose[:3, 2], g.pose[:3, 2]) and np.allclose(f.pose[:3, 1], -g.pose[:3, 1])
    local = (f.contacts - f.pose[:3, 3]) @ f.pose[:3, :3]
    assert local[0, 1] > 0 > local[1, 1]


def test_pose_conversions_round_trip(box_grasps):
    g: Grasp = box_grasps[3]
    assert np.allclose(pose_to_matrix(g.pose7), g.pose, atol=1e-9)
    world = g.world_pose(LYING)
    assert world[3] >= 0 and np.linalg.norm(world[3:]) == pytest.approx(1.0)
    assert np.allclose(pose_to_matrix(world), pose_to_matrix(LYING) @ g.pose, atol=1e-9)
    assert np.allclose(matrix_to_pose(np.eye(4)), [0, 0, 0, 1, 0, 0, 0])


def _halfspaces(vertices):
    hull = trimesh.convex.convex_hull(vertices)
    normals = hull.face_normals
    return normals, np.sum(normals * hull.triangles[:, 0], axis=1)


def test_box_against_convex_matches_linear_programming():
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    disagreements, hits = 0, 0
    for _ in range(100):
        obstacle = trimesh.convex.convex_hull(rng.normal(size=(12, 3)) * 0.03)
        prepared = gripper.ConvexObstacle(obstacle)
        center = rng.normal(size=3) * 0.04
        rot = Rotation.random(random_state=rng).as_matrix()
        half = rng.uniform(0.005, 0.03, size=3)
        hit = prepared.hits_boxes(center[None], rot[None], half[None])[0]
        corners = np.array(
            [center + rot @ (half * s) for s in itertools.product((-1, 1), repeat=3)]
        )
        a1, b1 = _halfspaces(corners)
        a2, b2 = _halfspaces(obstacle.vertices)
        # Feasible iff the two polytopes share a point; the slack t > 0 means proper overlap.
        res = linprog(
            c=[0, 0, 0, -1],
            A_ub=np.hstack([np.vstack([a1, a2]), np.ones((len(a1) + len(a2), 1))]),
            b_ub=np.concatenate([b1, b2]),
            bounds=[(None, None)] * 3 + [(None, 1.0)],
        )
        slack = -res.fun
        if abs(slack) < 1e-6:
            continue  # touching: either answer is fine
        hits += slack > 0
        disagreements += hit != (slack > 0)
    assert disagreements == 0
    assert 15 < hits < 85  # the cases cover both outcomes
