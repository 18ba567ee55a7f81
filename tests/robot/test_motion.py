import numpy as np
import pytest
from transforms3d.quaternions import quat2mat

from robot.motion import (
    PANDA_REST_QPOS,
    BoxObstacle,
    Obstacles,
    Planner,
    PlanningFailure,
    check_trajectory,
    plan_pick_and_place,
    plan_retreat,
    table_box,
    time_checked,
    time_path,
)
from robot.trajectory import GRIPPER_OPEN, SEGMENTS, TimedTrajectory

DOWN = [0.0, 1.0, 0.0, 0.0]  # TCP z axis pointing down: a top grasp
Q0 = np.array(PANDA_REST_QPOS)


@pytest.fixture(scope="module")
def planner():
    pl = Planner()
    pl.set_obstacles(Obstacles([table_box()]))
    return pl


def assert_pose_close(a, b, pos_tol=1e-3, rot_tol=1e-3):
    a, b = np.asarray(a), np.asarray(b)
    assert np.linalg.norm(a[:3] - b[:3]) < pos_tol
    assert np.abs(quat2mat(a[3:]) - quat2mat(b[3:])).max() < rot_tol


def assert_at_rest(traj):
    assert np.abs(traj.qvel[0]).max() < 1e-6 and np.abs(traj.qvel[-1]).max() < 1e-6


def test_ik_reachable_matches_fk(planner):
    goal = np.array([0.05, 0.1, 0.15, *DOWN])
    q = planner.ik(goal, Q0)
    assert q is not None and q.shape == (7,)
    assert np.all(q >= planner.limits.lower) and np.all(q <= planner.limits.upper)
    assert_pose_close(planner.fk(q), goal)
    assert planner.collisions(q) == []


def test_ik_far_pose_fails_with_reason(planner):
    out = planner.solve_ik([2.0, 0.0, 0.1, *DOWN], Q0)
    assert isinstance(out, PlanningFailure)
    assert out.stage == "planning" and "out of reach" in out.reason
    assert planner.ik([2.0, 0.0, 0.1, *DOWN], Q0) is None


def test_ik_inside_table_fails(planner):
    out = planner.solve_ik([0.0, 0.0, -0.05, *DOWN], Q0)
    assert isinstance(out, PlanningFailure) and "IK" in out.reason


def test_plan_and_timing_respect_limits(planner):
    goal = np.array([0.1, -0.25, 0.1, *DOWN])
    path = planner.plan_to_pose(Q0, goal)
    assert not isinstance(path, PlanningFailure), path
    assert np.allclose(path[0], Q0)
    assert_pose_close(planner.fk(path[-1]), goal)
    for speed in (1.0, 0.3):
        traj = time_path(path, planner.limits, speed=speed, dt=0.01)
        assert check_trajectory(traj, planner.limits.scaled(speed)) == []
        assert_at_rest(traj)
        assert np.allclose(traj.qpos[0], Q0) and np.allclose(traj.qpos[-1], path[-1])
        assert np.allclose(np.diff(traj.times)[:-1], 0.01)
    slow = time_path(path, planner.limits, speed=0.3)
    fast = time_path(path, planner.limits, speed=1.0)
    assert slow.duration > 2 * fast.duration


# A random joint path whose timing, stretched to the limits on toppra's fine grid only, broke
# joint 5's scaled acceleration limit by 0.003 % at an output sample (between the fine ones).
SPIKY_PATH = [
    [-1.1572665524772459, -1.2210375582460664, 1.3836969452765722, -2.819716139138116,
     -1.991525819072457, 2.060377554033337, 2.468806606721091],
    [-0.6379783393623248, -0.49578290233625033, 1.2848305983778658, -2.0890547622892015,
     -0.8717882971687398, 2.27864835387067, 1.1637307758914701],
    [-0.6113812740541965, -0.6049069539119766, 1.4429280223139136, -2.1536733011207954,
     -1.35884942662859, 1.7906366582448712, 1.46868195290999],
    [-0.5799665978970895, -0.8288799869684125, 1.2169451987513702, -2.0649487599996235,
     -0.5900093968158415, 2.360499399964373, 2.084681504709211],
    [-0.9268928301116, -0.5277692276533033, 0.7280340596805177, -2.309645635349579,
     -0.7099194078701849, 2.0884118925294186, 1.5238478965426132],
    [-1.344674917858723, -0.6589107343378321, 0.8739325249619283, -2.750435612995214,
     -1.5713542588613545, 2.396451492210235, 2.4363575667590416],
]  # fmt: skip


def test_timing_holds_the_limits_at_its_own_samples():
    from robot.timing import JointLimits

    limits = JointLimits.panda()
    traj = time_path(np.array(SPIKY_PATH), limits, speed=0.5, dt=0.01)
    assert check_trajectory(traj, limits.scaled(0.5)) == []


def test_violations_detected():
    from robot.timing import JointLimits

    limits = JointLimits.panda()
    t = np.linspace(0.0, 1.0, 11)
    q = np.tile(np.array(PANDA_REST_QPOS), (11, 1))
    good = TimedTrajectory(t, q, np.zeros_like(q), np.zeros_like(q))
    assert check_trajectory(good, limits) == []

    q_bad = q.copy()
    q_bad[5, 3] = 0.5  # joint 4 must stay below -0.0698: out of its limits, and a jump
    qd = np.zeros_like(q)
    qd[3, 0] = 3.0  # over joint 1's 2.175 rad/s
    qdd = np.zeros_like(q)
    qdd[4, 1] = -9.0  # over joint 2's 7.5 rad/s^2
    bad = check_trajectory(TimedTrajectory(t, q_bad, qd, qdd), limits)
    kinds = {(v.kind, v.joint) for v in bad}
    assert {("position", 3), ("velocity", 0), ("acceleration", 1)} <= kinds

    # fine at full speed, too fast at 10 %
    qd_ok = np.zeros_like(q)
    qd_ok[5, 0] = 1.0
    assert check_trajectory(TimedTrajectory(t, q, qd_ok, qdd * 0), limits) == []
    assert check_trajectory(TimedTrajectory(t, q, qd_ok, qdd * 0), limits.scaled(0.1))

    # a jump hidden behind zero velocities is caught by the finite differences
    jump = q.copy()
    jump[6:, 0] += 1.0
    zero = np.zeros_like(q)
    hidden = check_trajectory(TimedTrajectory(t, jump, zero, zero), limits)
    assert any(v.kind == "velocity" for v in hidden)
    # not at rest at the end
    moving = np.zeros_like(q)
    moving[-1, 2] = 0.1
    not_rest = check_trajectory(TimedTrajectory(t, q, moving, zero), limits)
    assert any(v.kind == "rest" for v in not_rest)
    assert str(hidden[0])  # readable


def test_pick_and_place_segments(planner):
    grasp = np.array([0.05, -0.15, 0.025, *DOWN])
    place = np.array([0.05, 0.2, 0.025, *DOWN])
    cube = BoxObstacle("cube", (0.05, 0.05, 0.05), (0.05, -0.15, 0.025, 1.0, 0.0, 0.0, 0.0))
    other = BoxObstacle("other", (0.06, 0.06, 0.12), (0.2, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0))
    obstacles = Obstacles([table_box(), other])
    # its speed is benchmarks/execution.py's to measure: a timed test fails on a busy machine
    motion = plan_pick_and_place(
        planner, Q0, grasp, place, obstacles, held_object=cube, object_name="cube", speed=0.5
    )
    assert not isinstance(motion, PlanningFailure), motion
    assert [s.name for s in motion.segments] == list(SEGMENTS)
    q_prev = Q0
    for seg in motion.segments:
        tr = seg.trajectory
        assert tr is not None and len(tr.times) >= 1
        assert np.abs(tr.qpos[0] - q_prev).max() < 1e-9, seg.name
        speed = 0.05 if seg.name == "descent" else 0.5
        assert check_trajectory(tr, planner.limits.scaled(speed)) == [], seg.name
        assert_at_rest(tr)
        q_prev = tr.qpos[-1]
    by = {s.name: s for s in motion.segments}
    # the way down is guarded (the held object may have slid in the hand); the approach is
    # guarded only when asked (approach_force), as the executor does
    assert {s.name for s in motion.segments if s.guarded} == {"pre_place", "descent"}
    assert by["grasp"].gripper == 0.0 and by["release"].gripper == GRIPPER_OPEN
    assert_pose_close(planner.fk(by["approach"].trajectory.qpos[-1]), grasp)
    assert_pose_close(planner.fk(by["lift"].trajectory.qpos[-1]), grasp + [0, 0, 0.10, 0, 0, 0, 0])
    below = planner.fk(by["descent"].trajectory.qpos[-1])
    assert below[2] < place[2] and np.linalg.norm(below[:2] - place[:2]) < 1e-3
    # the descent is a vertical straight line
    xy = np.array([planner.fk(q)[:2] for q in by["descent"].trajectory.qpos])
    assert np.abs(xy - place[:2]).max() < 2e-3


def test_unreachable_place_fails_at_planning(planner):
    grasp = np.array([0.05, -0.15, 0.025, *DOWN])
    out = plan_pick_and_place(planner, Q0, grasp, [1.6, 0.0, 0.1, *DOWN], Obstacles([table_box()]))
    assert isinstance(out, PlanningFailure)
    assert out.stage == "planning" and out.segment == "transfer" and "reach" in out.reason


def test_obstacle_on_straight_path_is_avoided(planner):
    a = np.array([0.0, -0.25, 0.05, *DOWN])
    b = np.array([0.0, 0.25, 0.05, *DOWN])
    qa = planner.ik(a, Q0)
    qb = planner.ik(b, qa)
    wall = BoxObstacle("wall", (0.3, 0.04, 0.3), (0.0, 0.0, 0.15, 1.0, 0.0, 0.0, 0.0))
    planner.set_obstacles(Obstacles([table_box(), wall]))
    try:
        # the wall blocks the straight joint-space line between the two poses
        assert planner.first_collision(np.stack([qa, qb])) is not None
        # mplib's RRTConnect goes over the wall. It is not seeded, and about one plan in 15
        # grazes the wall (its paths clip it, or their timed samples do), which the executor
        # answers by planning again: so does the test, three times at most.
        failures = []
        for _ in range(3):
            path = planner.plan_to_qpos(qa, qb)
            if isinstance(path, PlanningFailure):
                failures.append(path)
                continue
            assert planner.first_collision(path) is None
            # timed, the spline through the path may cut a corner into the wall: time_checked
            # re-times it on denser waypoints, and fails where its samples still collide
            traj = time_checked(planner, path, speed=0.5)
            if not isinstance(traj, PlanningFailure):
                break
            failures.append(traj)
        else:
            raise AssertionError(f"three plans over the wall failed: {failures}")
        assert check_trajectory(traj, planner.limits.scaled(0.5)) == []
        assert planner.first_collision(traj.qpos) is None
        assert max(planner.fk(q)[2] for q in traj.qpos) > 0.3  # it went over the wall
        # walled in on every side and from above, the goal cannot be reached: a clear failure
        lid = BoxObstacle("lid", (0.4, 0.4, 0.02), (0.0, 0.25, 0.25, 1.0, 0.0, 0.0, 0.0))
        sides = [
            BoxObstacle(f"side{i}", sz, (*c, 1.0, 0.0, 0.0, 0.0))
            for i, (sz, c) in enumerate(
                [
                    ((0.4, 0.02, 0.25), (0.0, 0.45, 0.125)),
                    ((0.4, 0.02, 0.25), (0.0, 0.05, 0.125)),
                    ((0.02, 0.4, 0.25), (0.2, 0.25, 0.125)),
                    ((0.02, 0.4, 0.25), (-0.2, 0.25, 0.125)),
                ]
            )
        ]
        planner.set_obstacles(Obstacles([table_box(), lid, *sides]))
        out = planner.plan_to_pose(qa, b)
        assert isinstance(out, PlanningFailure) and out.reason
    finally:
        planner.set_obstacles(Obstacles([table_box()]))


def test_held_box_is_checked_against_the_arms_own_links():
    """mplib checks an attached box against the point cloud only; the planner adds the arm."""
    pl = Planner()  # no obstacles at all: only the held box can collide
    q = np.array(PANDA_REST_QPOS)
    pl.attach_box([0.5, 0.5, 0.5], [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    hits = pl.collisions(q, attached=True)
    assert "panda_link5-held_object" in hits and pl.collisions(q) == []
    assert pl.first_collision(np.stack([q, q]), attached=True) is not None
    # links the box already overlaps where it is grasped are exempt (a conservative box)
    pl.attach_box([0.5, 0.5, 0.5], [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], q)
    assert pl.collisions(q, attached=True) == []
    pl.detach()
    assert pl.collisions(q, attached=True) == []


def test_reach_test_is_exact_where_the_ik_succeeds():
    """The reach test never rejects a pose the arm reaches (FK of random configurations)."""
    from robot.kinematics import reach_problem
    from simify_scene.geometry import pose_to_matrix

    pl = Planner(base_pose=(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    lo, hi = pl.limits.lower, pl.limits.upper
    for q in lo + rng.random((300, 7)) * (hi - lo):
        assert reach_problem(pose_to_matrix(pl.fk(q))) is None
    far = pose_to_matrix([0.0, 1.2, 0.3, 1.0, 0.0, 0.0, 0.0])
    assert "reaches" in reach_problem(far)
    assert pl.ik([0.0, 1.2, 0.3, 1.0, 0.0, 0.0, 0.0]) is None


def square_ring(outer: float = 0.2, bar: float = 0.015, height: float = 0.03) -> list:
    """A square frame as its four convex bars, object frame at its centre."""
    import trimesh

    long, off = (outer, bar, height), (outer - bar) / 2
    parts = []
    for axis in (0, 1):
        for sign in (-1.0, 1.0):
            size = long if axis == 0 else (bar, outer, height)
            centre = np.zeros(3)
            centre[1 - axis] = sign * off
            parts.append(
                trimesh.creation.box(size, trimesh.transformations.translation_matrix(centre))
            )
    return parts


def test_a_ring_is_lowered_over_a_peg_as_its_own_shape_not_its_box(planner):
    """A held frame goes down around a peg; its bounding box would cover the peg."""
    import trimesh

    from robot.motion import HeldObject, mesh_points

    parts = square_ring()
    pick, place = (0.1, -0.25, 0.015, 1.0, 0.0, 0.0, 0.0), (0.1, 0.1, 0.015, 1.0, 0.0, 0.0, 0.0)
    peg = trimesh.creation.cylinder(radius=0.012, height=0.04)
    obstacles = Obstacles([table_box()], mesh_points(peg, (0.1, 0.1, 0.02, 1, 0, 0, 0)))
    # a top grasp across the bar at +y (the fingers close along the world y axis)
    off = np.array([0.0, 0.0925, 0.0])
    grasp = np.array([*(np.array(pick[:3]) + off), *DOWN])
    goal = np.array([*(np.array(place[:3]) + off), *DOWN])
    ring = HeldObject("ring", tuple(parts), pick)
    motion = plan_pick_and_place(planner, Q0, grasp, goal, obstacles, held_object=ring)
    assert not isinstance(motion, PlanningFailure), motion
    assert [s.name for s in motion.segments] == list(SEGMENTS)

    box = HeldObject.box("ring", trimesh.util.concatenate(parts).extents, pick)
    boxed = plan_pick_and_place(planner, Q0, grasp, goal, obstacles, held_object=box)
    assert isinstance(boxed, PlanningFailure)
    assert boxed.segment == "pre_place" and "point_cloud" in boxed.reason


def test_held_parts_are_checked_against_the_boxes_and_the_cloud():
    """mplib checks an attached body against the point cloud only; the world adds the rest."""
    pl = Planner()
    q = np.array(PANDA_REST_QPOS)
    tcp = pl.fk(q)
    below = BoxObstacle("block", (0.1, 0.1, 0.1), (*(tcp[:3] - [0, 0, 0.12]), 1, 0, 0, 0), 0.0)
    pl.set_obstacles(Obstacles([below]), reach=0.0)  # no box points in the cloud
    pl.attach_box([0.04, 0.04, 0.2], [0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0])  # pokes 10 cm down
    assert pl.collisions(q) == []
    assert "block-held_object" in pl.collisions(q, attached=True)
    cloud = mesh_points_of_box((0.1, 0.1, 0.1), tcp[:3] - [0, 0, 0.12])
    pl.set_obstacles(Obstacles([], cloud))
    assert "point_cloud-held_object" in pl.collisions(q, attached=True)
    pl.detach()
    assert pl.collisions(q, attached=True) == []


def mesh_points_of_box(size, centre) -> np.ndarray:
    import trimesh

    from robot.motion import mesh_points

    return mesh_points(trimesh.creation.box(size), (*centre, 1.0, 0.0, 0.0, 0.0))


def test_a_retreat_from_below_the_place_rises_to_it_before_its_checked_line():
    """The descent aims 1 cm below the place pose, unchecked; from down there the fingertips
    are within the clearance of the support the object was let go on, and the straight
    retreat was refused at its first samples (a cup set on a Stacking tower, end to end)."""
    pl = Planner()
    support = mesh_points_of_box((0.12, 0.12, 0.05), (0.05, 0.2, 0.025))
    pl.set_obstacles(Obstacles([table_box()], support))
    place = np.array([0.05, 0.2, 0.07, *DOWN])  # the fingertips clear the support's top
    q = pl.solve_ik(place, Q0)
    low = pl.plan_line(q, pl.offset_pose(place, [0, 0, -0.01]), check_collision=False)[-1]
    assert pl.collisions(low)  # the fingers within the points' clearance
    refused = plan_retreat(pl, low, 0.08)
    assert isinstance(refused, PlanningFailure) and "finger-point_cloud" in refused.reason
    back = plan_retreat(pl, low, 0.08, place=place)
    assert not isinstance(back, PlanningFailure), back
    assert np.abs(back.qpos[0] - low).max() < 1e-9
    heights = [pl.fk(q)[2] for q in back.qpos]
    assert heights[-1] == pytest.approx(0.07 + 0.08, abs=1e-3)  # up to the place, then 8 cm
    assert min(heights) >= 0.06 - 1e-4 and np.all(np.diff(heights) > -1e-4)
    # an arm at or above the place pose retreats as before
    at = plan_retreat(pl, q, 0.08, place=place)
    assert pl.fk(at.qpos[-1])[2] == pytest.approx(0.15, abs=1e-3)
