"""One object's pick-and-place as timed segments: plan every path, time it, check it.

The segments (``robot.trajectory.SEGMENTS``), each a :class:`~robot.trajectory.TimedTrajectory`
starting where the previous one ended, at rest at both ends:

- ``approach``: RRT to the pre-grasp (``approach`` m back along the TCP's z axis), then a straight
  line into the grasp;
- ``grasp``: hold while the gripper closes (``gripper=0.0``);
- ``lift``: straight up by ``lift``;
- ``transfer``: RRT (or a straight joint-space line where one is free), carrying the held
  object, to the hover pose ``lift`` above the place pose;
- ``pre_place``: straight down to ``guard_height`` above the place pose, guarded like the
  descent (an object that slid in the hand meets its support early: it is released there);
- ``descent``: guarded, slow, straight down to ``overshoot`` below the place pose, so that a
  force guard stops it at contact;
- ``release``: hold while the gripper opens;
- ``retreat``: straight back ``approach`` along the TCP's z axis.

The grasp configuration is the first of a few IK solutions (nearest the arm first) from which
both the approach line (planned backwards, out of the grasp) and the lift line exist, and the
hover configurations are the tops of straight lines up from place configurations; so neither a
configuration near a singularity nor one on a branch that cannot go straight in is chosen.

Planning and timing live in :mod:`robot.planning` and :mod:`robot.timing`; this module re-exports
their public names.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from robot.held_object import HELD_NAME, HeldObject
from robot.planning import (
    DEFAULT_BASE_POSE,
    GOAL_ALTERNATIVES,
    PANDA_REST_QPOS,
    BoxObstacle,
    Obstacles,
    Planner,
    PlanningFailure,
    compose,
    matrix_to_pose,
    mesh_points,
    pose_to_matrix,
    table_box,
)
from robot.timing import MAX_STEP, JointLimits, Violation, check_trajectory, hold, time_path
from robot.trajectory import GRIPPER_OPEN, ObjectMotion, Segment, TimedTrajectory

__all__ = [
    "DEFAULT_BASE_POSE",
    "PANDA_REST_QPOS",
    "BoxObstacle",
    "HeldObject",
    "JointLimits",
    "Obstacles",
    "Planner",
    "PlanningFailure",
    "Violation",
    "check_trajectory",
    "concat",
    "hold",
    "mesh_points",
    "plan_pick_and_place",
    "plan_place_from_hold",
    "plan_retreat",
    "table_box",
    "time_checked",
    "time_path",
]

GRIPPER_TIME = 0.5  # s, a gripper-only segment's hold
GUARD_HEIGHT = 0.02  # m above the place pose where the guarded descent begins
OVERSHOOT = 0.01  # m below the place pose the descent is aimed, to meet the support
DESCENT_SPEED = 0.05  # the guarded descent's speed factor
FORCE_THRESHOLD = 10.0  # N: the contact force that stops the way down


def concat(trajs: list[TimedTrajectory]) -> TimedTrajectory:
    """Trajectories played one after another (each must start where the previous ended).

    Args:
        trajs: At least one trajectory.

    Returns:
        One trajectory; the duplicated joint samples are dropped.
    """
    times, parts = [trajs[0].times], [(trajs[0].qpos, trajs[0].qvel, trajs[0].qacc)]
    t0 = trajs[0].duration
    for tr in trajs[1:]:
        times.append(tr.times[1:] + t0)
        parts.append((tr.qpos[1:], tr.qvel[1:], tr.qacc[1:]))
        t0 += tr.duration
    q, qd, qdd = (np.concatenate([p[i] for p in parts]) for i in range(3))
    return TimedTrajectory(np.concatenate(times), q, qd, qdd)


def _timed(
    planner: Planner,
    path: np.ndarray | PlanningFailure,
    segment: str,
    speed: float,
    dt: float,
    attached: bool | None = None,
) -> TimedTrajectory | PlanningFailure:
    """Time and check a path; with ``attached`` not None, also collision-check the samples.

    The spline toppra times follows the path's edges closely but not exactly, so a path that
    grazes an obstacle can come out clipping it: then it is timed again on waypoints four times
    as dense (:func:`robot.timing.time_path`'s ``max_step``), which hugs the edges 16 times
    closer, before the segment fails.
    """
    if isinstance(path, PlanningFailure):
        return path.as_segment(segment)
    hit = None
    for max_step in (MAX_STEP, MAX_STEP / 4):
        try:
            traj = time_path(path, planner.limits, speed=speed, dt=dt, max_step=max_step)
        except RuntimeError as err:
            return PlanningFailure(str(err), segment)
        bad = check_trajectory(traj, planner.limits.scaled(speed))
        if bad:
            return PlanningFailure(f"timed path breaks limits: {bad[0]}", segment)
        if attached is None:
            return traj
        hit = planner.first_collision(traj.qpos, attached=attached)
        if hit is None:
            return traj
    return PlanningFailure(f"timed path collides: {hit}", segment)


def time_checked(
    planner: Planner, path: np.ndarray, *, speed: float = 0.5, dt: float = 0.01, attached=False
) -> TimedTrajectory | PlanningFailure:
    """Time a collision-free path so that the timed samples stay collision-free too.

    Args:
        planner: The robot, its world set.
        path: ``(N, 7)`` waypoints (e.g. from :meth:`Planner.plan_to_qpos`).
        speed: Speed factor.
        dt: Sample period (s).
        attached: Check the attached box too.

    Returns:
        The trajectory, or the failure (segment ``"path"``).
    """
    return _timed(planner, path, "path", speed, dt, bool(attached))


#: Waypoints kept of a stopped approach's samples when :func:`retrace` backs along it.
RETRACE_WAYPOINTS = 12


def plan_retreat(
    planner: Planner,
    q,
    distance: float,
    *,
    place=None,
    speed: float = 0.5,
    dt: float = 0.01,
) -> TimedTrajectory | PlanningFailure:
    """A straight, collision-checked retreat of ``distance`` back along the TCP's z axis from ``q``.

    Out of the grasp the way the hand came in. The executor uses it after a guarded stop, when
    the planned retreat no longer starts where the arm is. (Straight up instead, for a side
    grasp, slid the open fingers up along a placed bottle and left the hand around its neck:
    the next object's plans all started in collision.)

    With ``place`` (the TCP's place pose ``(7,)``), an arm below it first rises straight up to
    its height, unchecked as the descent's overshoot below it was: down there the fingertips
    are within the planner's clearance of the support the object was let go on (the retreat
    from a cup set on a tower was refused 6 % along, each time).
    """
    q = np.asarray(q, dtype=float)
    up = q[None] if place is None else _up_to(planner, q, np.asarray(place, dtype=float))
    line = _retreat_line(planner, up[-1], distance)
    if isinstance(line, PlanningFailure):
        return _timed(planner, line, "retreat", speed, dt)
    return _timed(planner, np.vstack([up, line[1:]]), "retreat", speed, dt)


def _up_to(planner: Planner, q: np.ndarray, place: np.ndarray) -> np.ndarray:
    """The joint path from ``q`` straight up to the height of ``place`` (``q`` alone where it
    is at that height or above, or where no line leads up).
    """
    tcp = planner.fk(q)
    rise = float(place[2] - tcp[2])
    if rise <= 1e-4:
        return q[None]
    path = planner.plan_line(q, planner.offset_pose(tcp, [0.0, 0.0, rise]), check_collision=False)
    return q[None] if isinstance(path, PlanningFailure) else np.asarray(path, dtype=float)


def retrace(
    planner: Planner, came: np.ndarray, q, *, speed: float = 0.5, dt: float = 0.01
) -> TimedTrajectory | PlanningFailure:
    """Back from ``q`` along the joint path ``came`` (a stopped approach's samples) to its start.

    The way the arm just came, for when :func:`plan_retreat`'s straight line is refused: the
    line is checked against the other objects as the planner holds them, and it need not be
    the way the arm came (a run of the roll-over-neck Stacking plan stopped an approach on the
    table, then refused the line back: 'panda_link7-point_cloud'). The path is not checked:
    every configuration on it was the arm's own, with the fingers as open as now.
    """
    came = np.asarray(came, dtype=float)
    q = np.asarray(q, dtype=float)
    here = int(np.argmin(np.abs(came - q).max(axis=1)))  # how far down the approach got
    back = came[here::-1]
    step = max(1, len(back) // RETRACE_WAYPOINTS)  # the samples are dt apart: keep a few
    path = np.vstack([q, back[::step][1:], back[-1]])
    return _timed(planner, path, "retreat", speed, dt)


def _retreat_line(planner: Planner, q: np.ndarray, distance: float) -> np.ndarray | PlanningFailure:
    """The retreat's joint path (see :func:`plan_retreat`)."""
    goal = planner.offset_pose(planner.fk(q), [0.0, 0.0, -distance], local=True)
    return planner.plan_line(q, goal)


def plan_pick_and_place(
    planner: Planner,
    q_start,
    grasp_pose_world,
    place_pose_world,
    obstacles: Obstacles,
    *,
    lift: float = 0.10,
    approach: float = 0.08,
    speed: float = 0.5,
    held_object: HeldObject | BoxObstacle | None = None,
    held_points: np.ndarray | None = None,
    object_name: str = "object",
    guard_height: float = GUARD_HEIGHT,
    overshoot: float = OVERSHOOT,
    descent_speed: float = DESCENT_SPEED,
    force_threshold: float = FORCE_THRESHOLD,
    dt: float = 0.01,
    ik_seeds: Sequence[np.ndarray] = (),
    approach_force: float | None = None,
    via: np.ndarray | None = None,
) -> ObjectMotion | PlanningFailure:
    """Plan, time and check the eight segments of one pick-and-place.

    Args:
        planner: The robot.
        q_start: ``(7,)`` where the arm is.
        grasp_pose_world: ``(7,)`` TCP pose at the grasp, world frame.
        place_pose_world: ``(7,)`` TCP pose when the object rests at its goal, world frame.
        obstacles: Everything but the picked object (the table, the other objects).
        lift: Height of the lift and of the hover above the place pose (m).
        approach: Pre-grasp distance and retreat distance along the TCP's z axis (m).
        speed: Speed factor of every segment but the descent (0 < speed <= 1).
        held_object: The picked object at the pick (its convex parts, or a box): the obstacle
            the approach avoids, attached to the hand, as those parts, from the transfer on.
            None plans without it.
        held_points: ``(P, 3)`` the picked object's surface points at the pick (world): the
            obstacle the approach to the pre-grasp avoids; default: points on ``held_object``'s
            parts.
        object_name: Name recorded in the result.
        guard_height: Height above the place pose where the guarded descent begins (m).
        overshoot: How far below the place pose the descent is aimed (m).
        descent_speed: Speed factor of the guarded descent.
        force_threshold: Contact force that stops the descent (N).
        dt: Sample period of the trajectories (s).
        ik_seeds: More IK start configurations for every goal (e.g. the solutions the grasp's
            reachability test found); the arm's configuration is always tried first.
        approach_force: Guard the approach: stop it when the contact force on the hand passes
            this (N), as a finger landing on a misperceived object does. None: unguarded.
        via: A hub configuration the free-space paths may detour through before RRTConnect is
            tried (:meth:`Planner.plan_to_qpos`), e.g. the ready pose.

    Returns:
        The motion, or the failure (stage ``"planning"``, the segment and the reason); on a
        failure nothing is produced. Either way the planner's world holds ``obstacles`` again,
        with nothing attached, so reachability tests after it see the same world as before.
    """
    if isinstance(held_object, BoxObstacle):
        held_object = HeldObject.box(held_object.name, held_object.size, held_object.pose)
    if held_points is None and held_object is not None:
        held_points = held_object.surface_points()
    try:
        job = _PickPlace(
            np.asarray(grasp_pose_world, dtype=float), np.asarray(place_pose_world, dtype=float),
            np.asarray(q_start, dtype=float), obstacles, lift, approach, speed, held_object,
            held_points, object_name, guard_height, overshoot, descent_speed, force_threshold,
            dt, ik_seeds, approach_force, via,
        )  # fmt: skip
        return _pick_and_place(planner, job)
    finally:
        planner.detach()
        planner.set_obstacles(obstacles)


@dataclass(frozen=True)
class _PickPlace:
    """The arguments of one :func:`plan_pick_and_place` (see there), poses as arrays."""

    grasp: np.ndarray
    place: np.ndarray
    q0: np.ndarray
    obstacles: Obstacles
    lift: float
    approach: float
    speed: float
    held_object: HeldObject | None
    held_points: np.ndarray | None
    object_name: str
    guard_height: float
    overshoot: float
    descent_speed: float
    force_threshold: float
    dt: float
    ik_seeds: Sequence[np.ndarray]
    approach_force: float | None
    via: np.ndarray | None


def _pick_and_place(planner: Planner, job: _PickPlace) -> ObjectMotion | PlanningFailure:
    """:func:`plan_pick_and_place` without restoring the planner's world.

    The segments are planned in their order, each from where the previous one ends; the first
    failure is returned.
    """
    configs = _goal_configs(planner, job)
    if isinstance(configs, PlanningFailure):
        return configs
    # a grasp configuration whose straight approach and lift exist: both lines start from it,
    # so a configuration near a singularity on the way in or up is never chosen
    pre_grasp = planner.offset_pose(job.grasp, [0.0, 0.0, -job.approach], local=True)
    segs = ("approach", "lift")
    lines = _lines_from(planner, configs["approach"], [pre_grasp, "lift"], job.lift, segs)
    if isinstance(lines, PlanningFailure):
        return lines
    into_path, lift_path = lines[0][::-1], lines[1]

    segments = _approach_and_grasp(planner, job, into_path)
    if isinstance(segments, PlanningFailure):
        return segments
    q_grasp = segments[-1].trajectory.qpos[-1]  # the grasp segment holds the grasp configuration
    lifted = _timed(planner, lift_path, "lift", job.speed, job.dt)
    if isinstance(lifted, PlanningFailure):
        return lifted
    segments.append(Segment("lift", lifted))

    transfer = _transfer(planner, job, configs["transfer"], lifted.qpos[-1], q_grasp)
    if isinstance(transfer, PlanningFailure):
        return transfer
    segments.append(Segment("transfer", transfer))
    rest = _place_and_retreat(planner, job, transfer.qpos[-1])
    if isinstance(rest, PlanningFailure):
        return rest
    return ObjectMotion(job.object_name, job.grasp, job.place, segments + rest)


def _place_and_retreat(
    planner: Planner, job: _PickPlace, q: np.ndarray
) -> list[Segment] | PlanningFailure:
    """The ``pre_place``, ``descent``, ``release`` and ``retreat`` from the hover ``q``."""
    placing = _place(planner, job, q)
    if isinstance(placing, PlanningFailure):
        return placing
    planner.detach()
    q = placing[-1].trajectory.qpos[-1]  # the descent's end: its overshoot below the place
    back = plan_retreat(planner, q, job.approach, place=job.place, speed=job.speed, dt=job.dt)
    if isinstance(back, PlanningFailure):
        return back
    return [*placing, Segment("retreat", back)]


def plan_place_from_hold(
    planner: Planner,
    q_lifted,
    q_grasp,
    held_object: HeldObject,
    goal,
    obstacles: Obstacles,
    *,
    lift: float = 0.10,
    approach: float = 0.08,
    speed: float = 0.5,
    ik_seeds: Sequence[np.ndarray] = (),
    via: np.ndarray | None = None,
    guard_height: float = GUARD_HEIGHT,
    overshoot: float = OVERSHOOT,
    descent_speed: float = DESCENT_SPEED,
    force_threshold: float = FORCE_THRESHOLD,
    dt: float = 0.01,
) -> ObjectMotion | PlanningFailure:
    """The segments after the lift again, for the object where the hand truly holds it.

    :func:`plan_pick_and_place` plans the transfer and the place for the object held where it
    was grasped; a grasp that turns or shifts it as the fingers close leaves it elsewhere in the
    hand, and the transfer planned past a neighbour then carries it into that neighbour, and
    the release puts it off its goal. Planned from where a look after the lift saw it, the
    hand's place pose puts the object at its goal, and the held object is its own shape where
    it now is.

    Args:
        planner: The robot.
        q_lifted: ``(7,)`` where the lift ended.
        q_grasp: ``(7,)`` the grasp configuration (links the object overlaps there are exempt).
        held_object: The object, its ``pose`` where it is at ``q_lifted`` (world frame).
        goal: ``(7,)`` the object's pose at the release.
        obstacles: Everything but the held object.
        lift: Height of the hover above the place pose (m).
        approach: The retreat's distance (m).
        speed: Speed factor of every segment but the descent.
        ik_seeds: More IK start configurations for the place pose.
        via: A hub configuration the transfer may detour through.
        guard_height: Height above the place pose where the guarded descent begins (m).
        overshoot: How far below the place pose the descent is aimed (m).
        descent_speed: Speed factor of the guarded descent.
        force_threshold: Contact force that stops the way down (N).
        dt: Sample period of the trajectories (s).

    Returns:
        The ``transfer`` to ``retreat`` segments as a motion (its grasp pose: the TCP at
        ``q_lifted``; its place pose: the hand's at the goal), or the failure. The planner's
        world holds ``obstacles`` again afterwards, with nothing attached.
    """
    tcp = pose_to_matrix(planner.fk(np.asarray(q_lifted, dtype=float)))
    in_tcp = np.linalg.inv(tcp) @ pose_to_matrix(np.asarray(held_object.pose, dtype=float))
    goal_m = pose_to_matrix(np.asarray(goal, dtype=float))
    place_pose = matrix_to_pose(goal_m @ np.linalg.inv(in_tcp))
    job = _PickPlace(
        matrix_to_pose(tcp), place_pose, np.asarray(q_lifted, dtype=float), obstacles, lift,
        approach, speed, held_object, None, held_object.name, guard_height, overshoot,
        descent_speed, force_threshold, dt, ik_seeds, None, via,
    )  # fmt: skip
    try:
        planner.detach()
        planner.set_obstacles(obstacles)
        places = _place_configs(planner, job)
        if isinstance(places, PlanningFailure):
            return places
        transfer = _transfer(planner, job, places, job.q0, np.asarray(q_grasp, dtype=float))
        if isinstance(transfer, PlanningFailure):
            return transfer
        rest = _place_and_retreat(planner, job, transfer.qpos[-1])
        if isinstance(rest, PlanningFailure):
            return rest
        segments = [Segment("transfer", transfer), *rest]
        return ObjectMotion(job.object_name, job.grasp, job.place, segments)
    finally:
        planner.detach()
        planner.set_obstacles(obstacles)


def _goal_configs(
    planner: Planner, job: _PickPlace
) -> dict[str, list[np.ndarray]] | PlanningFailure:
    """IK solutions of the grasp (``"approach"``) and place (``"transfer"``) poses.

    Reachability of every goal comes first: an unreachable goal fails before any path is
    planned. The place configurations kept are those the hand can retreat from after the
    release.
    """
    planner.detach()
    planner.set_obstacles(job.obstacles)
    found = planner.ik_solutions(job.grasp, job.q0, seeds=job.ik_seeds)
    if isinstance(found, PlanningFailure):
        return PlanningFailure(found.reason, "approach")
    places = _place_configs(planner, job)
    if isinstance(places, PlanningFailure):
        return places
    return {"approach": found[:GOAL_ALTERNATIVES], "transfer": places}


def _place_configs(planner: Planner, job: _PickPlace) -> list[np.ndarray] | PlanningFailure:
    """IK solutions of the place pose the hand can retreat from after the release."""
    found = planner.ik_solutions(job.place, job.q0, seeds=job.ik_seeds)
    if isinstance(found, PlanningFailure):
        return PlanningFailure(found.reason, "transfer")
    # checked before any path is planned (a retreat into a neighbour used to fail only after
    # all the rest planned, 0.4-0.5 s per grasp)
    configs = found[:GOAL_ALTERNATIVES]
    outs = [_retreat_line(planner, p, job.approach) for p in configs]
    exits = [p for p, out in zip(configs, outs) if not isinstance(out, PlanningFailure)]
    if not exits:
        return PlanningFailure(f"no way out after the release: {outs[0].reason}", "retreat")
    return exits


def _approach_obstacles(job: _PickPlace) -> Obstacles:
    """The world of the path to the pre-grasp: the obstacles and the object to be picked."""
    obstacles = job.obstacles
    if job.held_points is not None:
        points = job.held_points
        cloud = points if obstacles.points is None else np.vstack([obstacles.points, points])
        return Obstacles(obstacles.boxes, cloud, obstacles.point_radius)
    return obstacles


def _approach_and_grasp(
    planner: Planner, job: _PickPlace, into_path: np.ndarray
) -> list[Segment] | PlanningFailure:
    """The ``approach`` (to the pre-grasp, then the line in) and ``grasp`` segments."""
    planner.set_obstacles(_approach_obstacles(job))
    to_pre = planner.plan_to_qpos(job.q0, into_path[0], via=job.via)
    to_pre = _timed(planner, to_pre, "approach", job.speed, job.dt, False)
    if isinstance(to_pre, PlanningFailure):
        return to_pre
    # the line in ends touching the object: checked against the world without it
    planner.set_obstacles(job.obstacles)
    into = _timed(planner, into_path, "approach", job.speed, job.dt)
    if isinstance(into, PlanningFailure):
        return into
    approach = Segment("approach", concat([to_pre, into]))
    if job.approach_force is not None:
        approach.guarded, approach.force_threshold = True, float(job.approach_force)
    grasp = Segment("grasp", hold(into.qpos[-1], GRIPPER_TIME, job.dt), gripper=0.0)
    return [approach, grasp]


def _transfer(
    planner: Planner,
    job: _PickPlace,
    places: list[np.ndarray],
    q: np.ndarray,
    q_grasp: np.ndarray,
) -> TimedTrajectory | PlanningFailure:
    """The ``transfer``: from ``q`` (lifted), carrying the held object, to a hover configuration.

    Args:
        planner: The robot.
        job: The request.
        places: Place configurations (the hovers are straight above them: the way down exists).
        q: Where the lift ended.
        q_grasp: The grasp configuration (the links the held object overlaps there are exempt).
    """
    held = job.held_object
    if held is not None:
        in_tcp = np.linalg.inv(pose_to_matrix(job.grasp)) @ pose_to_matrix(np.asarray(held.pose))
        planner.attach(held.parts, matrix_to_pose(in_tcp), q_grasp)
    hover = planner.offset_pose(job.place, np.array([0.0, 0.0, 1.0]) * job.lift)
    ups = [planner.plan_line(p, hover) for p in places]
    hovers = [path[-1] for path in ups if not isinstance(path, PlanningFailure)]
    if not hovers:
        reason = f"no straight way down to the place pose: {ups[0].reason}"
        return PlanningFailure(reason, "transfer")
    carry = held is not None
    to_hover = planner.plan_to_qpos(q, np.stack(hovers), attached=carry, via=job.via)
    return _timed(planner, to_hover, "transfer", job.speed, job.dt, carry)


def _place(planner: Planner, job: _PickPlace, q: np.ndarray) -> list[Segment] | PlanningFailure:
    """The ``pre_place``, ``descent`` and ``release`` segments from the hover ``q``."""
    up = np.array([0.0, 0.0, 1.0])
    guard = planner.offset_pose(job.place, up * job.guard_height)
    below = planner.offset_pose(job.place, -up * job.overshoot)
    carry = job.held_object is not None
    line = planner.plan_line(q, guard, attached=carry)
    pre = _timed(planner, line, "pre_place", job.speed, job.dt)
    if isinstance(pre, PlanningFailure):
        if carry and pre.held_object_blocked(HELD_NAME):  # the goal itself is taken
            reason = f"{pre.reason} (the goal puts {job.object_name} into what is there)"
            return replace(pre, reason=reason, grasp_independent=True)
        return pre
    # guarded too: an object that slid in the hand during the transfer meets its support early
    threshold = job.force_threshold
    segments = [Segment("pre_place", pre, guarded=True, force_threshold=threshold)]
    q = pre.qpos[-1]

    # the held object touches its support at the place pose: check the arm alone, and only down
    # to the place pose; the overshoot below it is where the force guard stops the motion
    down = planner.plan_line(q, job.place)
    if not isinstance(down, PlanningFailure):
        rest = planner.plan_line(down[-1], below, check_collision=False)
        down = rest if isinstance(rest, PlanningFailure) else np.vstack([down, rest[1:]])
    descent = _timed(planner, down, "descent", job.descent_speed, job.dt)
    if isinstance(descent, PlanningFailure):
        return descent
    segments.append(Segment("descent", descent, guarded=True, force_threshold=threshold))
    q = descent.qpos[-1]
    segments.append(Segment("release", hold(q, GRIPPER_TIME, job.dt), gripper=GRIPPER_OPEN))
    return segments


def _lines_from(
    planner: Planner, starts: list[np.ndarray], goals: list, lift: float, names: tuple[str, str]
) -> list[np.ndarray] | PlanningFailure:
    """Straight lines from the first of ``starts`` from which every line exists.

    Args:
        planner: The robot, its world set.
        starts: Candidate start configurations, preferred first.
        goals: Line goals: a world pose, or ``"lift"`` for ``lift`` m straight up from the start.
        lift: See ``goals``.
        names: The segment each line belongs to (for the failure).

    Returns:
        One ``(N, 7)`` path per goal, or the failure of the first start's first failed line.
    """
    first: PlanningFailure | None = None
    for q in starts:
        paths = []
        for goal, name in zip(goals, names):
            if isinstance(goal, str):
                goal = planner.offset_pose(planner.fk(q), [0.0, 0.0, lift])
            path = planner.plan_line(q, goal)
            if isinstance(path, PlanningFailure):
                first = first or PlanningFailure(path.reason, name)
                break
            paths.append(path)
        else:
            return paths
    assert first is not None
    return first


def motion_duration(motion: ObjectMotion) -> float:
    """Total duration of a motion's segments (s)."""
    return float(sum(s.trajectory.duration for s in motion.segments if s.trajectory is not None))


__all__ += ["compose", "motion_duration"]
