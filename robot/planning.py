"""Collision-aware kinematics and path planning for the Panda over mplib 0.1.1.

Poses are ``[x, y, z, qw, qx, qy, qz]`` of the ``panda_hand_tcp`` frame (between the finger pads,
z along the fingers, pointing away from the hand) in the scene's world frame. mplib's kinematics
work in the robot base frame; :class:`Planner` converts. Paths are ``(N, 7)`` joint waypoints joined
by straight joint-space lines, collision-checked by mplib; :mod:`robot.timing` times them.

mplib 0.1.1 places an attached body with the base-frame link pose and checks it against the point
cloud only. So the mplib robot stays at the origin, every obstacle is moved into the base frame,
boxes are also sampled into the point cloud (within reach) so that a held object sees them, and
the planner checks a held box against the arm's own links itself. IK is this package's own
(:mod:`robot.kinematics`): an exact reach test, then seeded, joint-limited CLIK restarts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from transforms3d.quaternions import qmult, quat2mat

from robot.kinematics import CLIK_DT, CLIK_MAX_ITER, reach_problem, search_ik
from robot.obstacles import (  # noqa: F401  (re-exported: the planner's world)
    TABLE_CLEARANCE,
    BoxObstacle,
    Obstacles,
    box_surface_points,
    mesh_points,
    table_box,
)
from robot.timing import JointLimits, panda_asset
from robot.trajectory import GRIPPER_OPEN, PANDA_DOF
from simify_scene.geometry import matrix_to_pose, pose_to_matrix

#: ManiSkill's tabletop scenes: base 0.615 m behind the table centre, facing +x, at table height.
DEFAULT_BASE_POSE = (-0.615, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
#: A folded, collision-free configuration above the table (ManiSkill's Panda rest pose).
PANDA_REST_QPOS = (0.0, np.pi / 8, 0.0, -5 * np.pi / 8, 0.0, 3 * np.pi / 4, np.pi / 4)
#: Point-cloud points closer than this to the base's vertical axis, below 5 cm, are ignored.
BASE_RADIUS = 0.2
#: Largest joint step between the configurations checked along a path edge (rad).
EDGE_RESOLUTION = 0.01
#: IK solutions and line waypoints stay this far inside the arm's joint limits (rad).
LIMIT_MARGIN = 0.005
#: Links that hold an attached object: never checked against it.
HELD_BY = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
#: IK solutions of a goal pose a path may end at (nearest the start first).
GOAL_ALTERNATIVES = 4


@dataclass(frozen=True)
class PlanningFailure:
    """Why nothing could be planned.

    Attributes:
        reason: Human-readable cause.
        segment: The motion segment being planned (see ``robot.trajectory.SEGMENTS``), if any.
        stage: The stage reached; planning failures are always ``"planning"``.
    """

    reason: str
    segment: str | None = None
    stage: str = "planning"

    def __str__(self) -> str:
        seg = f" ({self.segment})" if self.segment else ""
        return f"{self.stage}{seg}: {self.reason}"


def _interp_pose(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    qa, qb = a[3:] / np.linalg.norm(a[3:]), b[3:] / np.linalg.norm(b[3:])
    dot = float(np.dot(qa, qb))
    if dot < 0:
        qb, dot = -qb, -dot
    if dot > 0.9995:
        q = qa + t * (qb - qa)
    else:
        th = np.arccos(dot)
        q = (np.sin((1 - t) * th) * qa + np.sin(t * th) * qb) / np.sin(th)
    return np.concatenate([a[:3] + t * (b[:3] - a[:3]), q / np.linalg.norm(q)])


class Planner:
    """The Panda in a world of obstacles: FK, IK, RRT plans and Cartesian lines.

    Args:
        base_pose: ``(7,)`` robot base pose in the world.
        urdf: Robot URDF; default mani-skill's ``panda_v2.urdf`` (its SRDF beside it).
        srdf: Robot SRDF (disabled collision pairs).
        ee_link: The planned link.
        planning_time: RRTConnect's time limit per plan (s).
        ik_restarts: Random restarts of each IK query (after its seeds).
        rrt_attempts: RRT tries before giving up (when a path found clips an obstacle; a try
            that connects nothing in ``planning_time`` ends the search).
        seed: Seeds the IK's random restarts.
    """

    def __init__(
        self,
        base_pose=DEFAULT_BASE_POSE,
        *,
        urdf=None,
        srdf=None,
        ee_link: str = "panda_hand_tcp",
        planning_time: float = 1.0,
        ik_restarts: int = 20,
        rrt_attempts: int = 3,
        seed: int = 0,
    ) -> None:
        import mplib

        urdf = str(urdf or panda_asset("panda_v2.urdf"))
        srdf = str(srdf or panda_asset("panda_v2.srdf"))
        self._mp = mplib.Planner(urdf=urdf, srdf=srdf, move_group=ee_link)
        self._world = self._mp.planning_world
        self._pin = self._mp.pinocchio_model
        self._ee = self._mp.move_group_link_id
        self.limits = JointLimits.panda(urdf)
        self.planning_time = planning_time
        self.ik_restarts = ik_restarts
        self.rrt_attempts = rrt_attempts
        self._rng = np.random.default_rng(seed)
        self.gripper_width = GRIPPER_OPEN
        # IK and straight lines keep LIMIT_MARGIN inside the arm's limits: a timed spline
        # through a waypoint on a limit overshoots it by a fraction of a milliradian
        margin = np.zeros(len(self._mp.joint_limits))
        margin[:PANDA_DOF] = LIMIT_MARGIN
        self._full_lo = self._mp.joint_limits[:, 0] + margin
        self._full_hi = self._mp.joint_limits[:, 1] - margin
        self._boxes: list[str] = []
        self._has_points = False
        self._attached = False
        self._held: tuple | None = None
        fcl_model = self._mp.robot.get_fcl_model()
        self._link_names = list(fcl_model.get_collision_link_names())
        self._link_objects = list(fcl_model.get_collision_objects())
        self._base = np.asarray(base_pose, dtype=float)
        self._base_m = pose_to_matrix(self._base)
        self._base_inv = np.linalg.inv(self._base_m)

    @property
    def base_pose(self) -> np.ndarray:
        """``(7,)`` robot base pose in the world (fixed at construction)."""
        return self._base.copy()

    def _full(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)[:PANDA_DOF]
        return np.concatenate([q, [self.gripper_width / 2] * 2])

    def to_base(self, pose) -> np.ndarray:
        """A world pose in the base frame."""
        return matrix_to_pose(self._base_inv @ pose_to_matrix(pose))

    def fk(self, qpos) -> np.ndarray:
        """World pose ``(7,)`` of the end-effector link at joint positions ``qpos`` ``(7,)``."""
        self._pin.compute_forward_kinematics(self._full(qpos))
        return matrix_to_pose(self._base_m @ pose_to_matrix(self._pin.get_link_pose(self._ee)))

    # -- obstacles --------------------------------------------------------------------------
    def set_obstacles(self, obstacles: Obstacles, *, reach: float = 1.1) -> None:
        """Replace the world's obstacles.

        Args:
            obstacles: Boxes and points, world frame.
            reach: Box surfaces are sampled into the point cloud within this distance of the base.
        """
        from mplib.pymp.collision_detection import fcl

        for name in self._boxes:
            self._world.remove_normal_object(name)
        self._boxes = []
        res = float(obstacles.point_radius)
        clouds = []
        for box in obstacles.boxes:
            p = matrix_to_pose(self._base_inv @ pose_to_matrix(box.pose))
            size = np.asarray(box.size, dtype=float) + 2 * box.margin
            obj = fcl.CollisionObject(fcl.Box(*size), p[:3], p[3:])
            self._world.set_normal_object(box.name, obj)
            self._boxes.append(box.name)
            # voxels spill up to one resolution past their points: sample a box shrunk by that
            inner = np.maximum(size - res, 1e-3)
            pts = box_surface_points(inner, p, max(2 * res, 0.02))
            clouds.append(pts[np.linalg.norm(pts, axis=1) < reach])
        if obstacles.points is not None and len(obstacles.points):
            pts = np.asarray(obstacles.points, dtype=float).reshape(-1, 3)
            clouds.append(pts @ self._base_inv[:3, :3].T + self._base_inv[:3, 3])
        cloud = np.concatenate(clouds) if clouds else np.zeros((0, 3))
        # what lies under the base (the table it stands on) is no obstacle
        under = (np.linalg.norm(cloud[:, :2], axis=1) < BASE_RADIUS) & (cloud[:, 2] < 0.05)
        cloud = cloud[~under]
        self._has_points = len(cloud) > 0
        if self._has_points:
            self._world.update_point_cloud(cloud, res)

    def attach_box(self, size, pose_in_ee, q=None) -> None:
        """Attach a box (a held object) to the end-effector link.

        mplib checks an attached box against the point cloud only; the planner also checks it
        against the arm's own links (all but the hand and fingers that hold it, and any link
        the box already overlaps at ``q``, the configuration it is grasped in).

        Args:
            size: ``(3,)`` full extents (m).
            pose_in_ee: ``(7,)`` the box centre's pose in the end-effector frame.
            q: ``(7,)`` the grasp configuration, or None.
        """
        from mplib.pymp.collision_detection import fcl

        self._world.update_attached_box(np.asarray(size, float), self._ee, np.asarray(pose_in_ee))
        box = fcl.CollisionObject(fcl.Box(*np.asarray(size, float)), np.zeros(3), [1, 0, 0, 0])
        self._held = (box, np.asarray(pose_in_ee, dtype=float), set(HELD_BY))
        if q is not None:
            self._held[2].update(self._held_hits(q))

    def detach(self) -> None:
        """Drop the attached box."""
        self._world.remove_attach()
        self._held = None

    def _flags(self, attached: bool) -> None:
        self._world.set_use_point_cloud(self._has_points)
        self._world.set_use_attach(attached)
        self._attached = attached

    def _held_hits(self, q: np.ndarray) -> list[str]:
        """The arm's links (not exempt) that the held box overlaps at ``q``."""
        from mplib.pymp.collision_detection import fcl

        if self._held is None:
            return []
        box, in_ee, exempt = self._held
        self._world.set_qpos_all(np.asarray(q[:PANDA_DOF], dtype=float))
        self._pin.compute_forward_kinematics(self._full(q))
        box.set_transformation(compose(self._pin.get_link_pose(self._ee), in_ee))
        request = fcl.CollisionRequest()
        return [
            name
            for name, link in zip(self._link_names, self._link_objects)
            if name not in exempt and fcl.collide(box, link, request).is_collision()
        ]

    def collisions(self, qpos, *, attached: bool = False) -> list[str]:
        """Colliding pairs ``"a-b"`` at ``qpos`` (self and environment); empty when free."""
        self._flags(attached)
        self._mp.robot.set_qpos(self._full(qpos), True)
        self._world.set_qpos_all(self._full(qpos)[:PANDA_DOF])  # also moves the attached box
        res = self._world.collide_full()
        pairs = {f"{c.link_name1}-{c.link_name2}" for c in res}
        if attached:
            pairs |= {f"{link}-held_object" for link in self._held_hits(self._full(qpos))}
        return sorted(pairs)

    def _collides(self, q: np.ndarray) -> bool:
        self._world.set_qpos_all(np.asarray(q[:PANDA_DOF], dtype=float))
        if self._world.collide():
            return True
        return bool(self._attached and self._held is not None and self._held_hits(q))

    # -- kinematics -------------------------------------------------------------------------
    def solve_ik(
        self,
        pose,
        q_seed=None,
        *,
        attached: bool = False,
        seeds: Sequence[np.ndarray] = (),
        first: bool = False,
    ) -> np.ndarray | PlanningFailure:
        """Collision-free IK of a world pose, the solution nearest ``q_seed``.

        See :meth:`ik_solutions` for the arguments.
        """
        sols = self.ik_solutions(pose, q_seed, attached=attached, seeds=seeds, first=first)
        return sols if isinstance(sols, PlanningFailure) else sols[0]

    def ik_solutions(
        self,
        pose,
        q_seed=None,
        *,
        attached: bool = False,
        seeds: Sequence[np.ndarray] = (),
        first: bool = False,
    ) -> list[np.ndarray] | PlanningFailure:
        """Distinct collision-free IK solutions of a world pose, nearest ``q_seed`` first.

        A pose that fails the exact reach test (:func:`robot.kinematics.reach_problem`) costs no
        IK at all; otherwise CLIK starts from ``q_seed``, then ``seeds``, then
        :attr:`ik_restarts` random configurations (seeded: the same queries in the same order
        get the same answers).

        Args:
            pose: ``(7,)`` goal pose of the end-effector, world frame.
            q_seed: ``(7,)`` configuration to stay near; default the rest pose.
            attached: Also keep the attached box free of collisions.
            seeds: More start configurations, tried after ``q_seed``.
            first: Stop at the first solution found (a reachability test) instead of trying
                every restart.

        Returns:
            ``(7,)`` joint positions within the limits, sorted by distance to ``q_seed``, or the
            failure and why.
        """
        seed = np.asarray(PANDA_REST_QPOS if q_seed is None else q_seed, dtype=float)[:PANDA_DOF]
        goal_m = self._base_inv @ pose_to_matrix(pose)
        where = np.round(np.asarray(pose, dtype=float), 3).tolist()
        far = reach_problem(goal_m)
        if far is not None:
            return PlanningFailure(f"pose {where} out of reach: {far}")
        self._flags(attached)
        goal = matrix_to_pose(goal_m)
        self._mp.robot.set_qpos(self._full(seed), True)
        lo, hi = self._full_lo[:PANDA_DOF], self._full_hi[:PANDA_DOF]

        def solve(q0: np.ndarray) -> tuple[np.ndarray, bool]:
            q, ok, _ = self._pin.compute_IK_CLIK_JL(
                self._ee, goal, self._full(q0), self._full_lo, self._full_hi,
                dt=CLIK_DT, max_iter=CLIK_MAX_ITER,
            )  # fmt: skip
            return np.clip(q[:PANDA_DOF], lo, hi), bool(ok)

        sols, converged = search_ik(
            solve,
            self._collides,
            [seed, *seeds],
            lambda: lo + self._rng.random(PANDA_DOF) * (hi - lo),
            self.ik_restarts,
            first=first,
        )
        if not sols:
            why = f"all {converged} solutions collide" if converged else "IK did not converge"
            return PlanningFailure(f"no collision-free IK for pose {where}: {why}")
        return sorted(sols, key=lambda s: float(np.linalg.norm(s - seed)))

    def ik(
        self, pose, q_seed=None, *, attached: bool = False, seeds: Sequence[np.ndarray] = ()
    ) -> np.ndarray | None:
        """The first solution :meth:`solve_ik` finds, None when unreachable (for grasp ranking)."""
        out = self.solve_ik(pose, q_seed, attached=attached, seeds=seeds, first=True)
        return None if isinstance(out, PlanningFailure) else out

    # -- paths ------------------------------------------------------------------------------
    def plan_to_qpos(
        self, q_start, q_goal, *, attached: bool = False, via=None
    ) -> np.ndarray | PlanningFailure:
        """A collision-free path ``(N, 7)`` from a configuration to a goal one, or the failure.

        The straight joint-space line to each goal is tried first (checked every
        :data:`EDGE_RESOLUTION` rad); then RRTConnect towards all goals at once, whose path is
        checked as finely and shortened.

        Args:
            q_start: ``(7,)`` start configuration.
            q_goal: ``(7,)`` goal configuration, or ``(K, 7)`` alternatives (e.g. IK solutions of
                one pose, preferred first): the path ends at whichever it reaches.
            attached: Include the attached box in the checks.
            via: ``(7,)`` a hub configuration (e.g. the ready pose): before RRTConnect, the two
                straight lines through it are tried (RRTConnect can spend its whole time limit
                failing where a detour through the hub is free).
        """
        q0 = np.asarray(q_start, float)[:PANDA_DOF]
        goals = np.atleast_2d(np.asarray(q_goal, float))[:, :PANDA_DOF]
        hits = self.collisions(q0, attached=attached)
        if hits:
            return PlanningFailure(f"start configuration in collision: {', '.join(hits)}")
        free = [g for g in goals if not self.collisions(g, attached=attached)]
        if not free:
            hits = self.collisions(goals[0], attached=attached)
            return PlanningFailure(f"goal configuration in collision: {', '.join(hits)}")
        for goal in free:
            if np.allclose(q0, goal, atol=1e-6):
                return np.stack([q0, goal])
            if self.first_collision(np.stack([q0, goal]), attached=attached) is None:
                return np.stack([q0, goal])
        if via is not None:
            hub = np.asarray(via, float)[:PANDA_DOF]
            for goal in free:
                detour = np.stack([q0, hub, goal])
                if self.first_collision(detour, attached=attached) is None:
                    return detour
        reason = ""
        for _ in range(self.rrt_attempts):
            self._flags(attached)
            self._mp.robot.set_qpos(self._full(q0), True)
            status, path = self._mp.planner.plan(
                q0, free, range=0.1, time=self.planning_time, planner_name="RRTConnect",
                no_simplification=True,
            )  # fmt: skip
            if status != "Exact solution":
                # the whole time limit spent without connecting: another try rarely connects,
                # and the next grasp usually does (a clipped path, below, is retried)
                reason = f"RRTConnect found no collision-free path: {status}"
                break
            path = np.asarray(path, dtype=float)
            reached = min(free, key=lambda g: float(np.abs(g - path[-1]).max()))
            path[0], path[-1] = q0, reached
            # OMPL checks its edges coarsely: check them again every EDGE_RESOLUTION rad
            hit = self.first_collision(path, attached=attached)
            if hit is None:
                return self._shortcut(path, attached)
            reason = f"every path found clips an obstacle ({hit})"
        return PlanningFailure(reason)

    def _shortcut(self, path: np.ndarray, attached: bool) -> np.ndarray:
        """Greedy shortcutting: from each kept waypoint jump to the farthest one in free sight."""
        out, i, n = [path[0]], 0, len(path)
        while i < n - 1:
            lo, hi = i + 1, n - 1  # lo is always in sight; bisect for a far one that is
            while hi > lo:
                if self.first_collision(path[[i, hi]], attached=attached) is None:
                    lo = hi
                    break
                hi = lo + (hi - lo) // 2
            i = lo
            out.append(path[i])
        return np.asarray(out)

    def first_collision(self, path, *, attached: bool = False) -> str | None:
        """The first collision along a path's straight joint-space edges, None when free.

        Args:
            path: ``(N, 7)`` waypoints.
            attached: Include the attached box.

        Returns:
            The colliding pairs at the first colliding configuration, or None.
        """
        path = np.asarray(path, dtype=float)
        self._flags(attached)
        self._mp.robot.set_qpos(self._full(path[0]), True)
        for a, b in zip(path[:-1], path[1:]):
            n = max(1, int(np.ceil(np.max(np.abs(b - a)) / EDGE_RESOLUTION)))
            for k in range(n + 1):
                q = a + (b - a) * k / n
                if self._collides(q):
                    return ", ".join(self.collisions(q, attached=attached))
        return None

    def plan_to_pose(
        self,
        q_start,
        pose,
        obstacles: Obstacles | None = None,
        *,
        attached: bool = False,
        seeds: Sequence[np.ndarray] = (),
    ) -> np.ndarray | PlanningFailure:
        """Collision-free path ``(N, 7)`` from ``q_start`` to a world pose, or the failure.

        Args:
            q_start: ``(7,)`` start configuration.
            pose: ``(7,)`` goal end-effector pose, world frame.
            obstacles: Replace the world's obstacles first; None keeps the current ones.
            attached: Also keep the attached box free of collisions.
            seeds: More IK start configurations for the goal (see :meth:`solve_ik`).
        """
        if obstacles is not None:
            self.set_obstacles(obstacles)
        goals = self.ik_solutions(pose, q_start, attached=attached, seeds=seeds)
        if isinstance(goals, PlanningFailure):
            return goals
        return self.plan_to_qpos(q_start, np.stack(goals[:GOAL_ALTERNATIVES]), attached=attached)

    def plan_line(
        self,
        q_start,
        pose,
        *,
        step: float = 0.005,
        check_collision: bool = True,
        attached: bool = False,
        max_joint_step: float = 0.1,
    ) -> np.ndarray | PlanningFailure:
        """A straight Cartesian line (position lerp, orientation slerp) of the end-effector.

        Each waypoint is solved by damped IK warm-started from the previous one, so the arm keeps
        its branch; a jump larger than ``max_joint_step`` (a singularity) or a waypoint out of
        reach, out of the joint limits or in collision fails the line.

        Args:
            q_start: ``(7,)`` start configuration.
            pose: ``(7,)`` world goal pose of the end-effector.
            step: Largest translation between waypoints (m); rotation steps are at most 0.05 rad.
            check_collision: Check every waypoint against the world.
            attached: Include the attached box in the checks.
            max_joint_step: Largest joint change between waypoints (rad).

        Returns:
            ``(N, 7)`` waypoints from ``q_start``, or the failure.
        """
        q = self._full(q_start)
        a, b = self.fk(q), np.asarray(pose, dtype=float)
        ang = 2 * np.arccos(min(1.0, abs(float(np.dot(a[3:], b[3:])))))
        n = max(1, int(np.ceil(max(np.linalg.norm(b[:3] - a[:3]) / step, ang / 0.05))))
        self._flags(attached)
        self._mp.robot.set_qpos(q, True)
        path = [q[:PANDA_DOF].copy()]
        for i in range(1, n + 1):
            at = f"{i / n:.0%} along the line"
            # a fast stretch (the joints move much for little TCP motion) is taken in finer
            # steps; a singularity stays fast however fine the steps
            for parts in (1, 4):
                q_try, subpath, why = q, [], ""
                for k in range(1, parts + 1):
                    t = (i - 1 + k / parts) / n
                    target = self.to_base(_interp_pose(a, b, t))
                    q_new, ok, _ = self._pin.compute_IK_CLIK_JL(
                        self._ee, target, q_try, self._full_lo, self._full_hi
                    )
                    if not ok:
                        return PlanningFailure(f"line leaves the reachable workspace {at}")
                    if np.max(np.abs(q_new[:PANDA_DOF] - q_try[:PANDA_DOF])) > max_joint_step:
                        why = f"line passes near a singularity {at}"
                        break
                    q_try = q_new
                    subpath.append(q_try[:PANDA_DOF].copy())
                if not why:
                    break
            if why:
                return PlanningFailure(why)
            for q_new in subpath:
                if check_collision and self._collides(q_new):
                    hits = self.collisions(q_new, attached=attached)
                    return PlanningFailure(f"line collides {at}: {', '.join(hits)}")
            q = self._full(subpath[-1])
            path.extend(subpath)
        return np.asarray(path)

    def offset_pose(self, pose, offset, *, local: bool = False) -> np.ndarray:
        """``pose`` moved by ``offset`` ``(3,)``: world axes, or the pose's own if ``local``."""
        pose = np.asarray(pose, dtype=float).copy()
        d = np.asarray(offset, dtype=float)
        pose[:3] += quat2mat(pose[3:]) @ d if local else d
        return pose


def compose(a, b) -> np.ndarray:
    """Pose product ``a * b`` of two ``[x, y, z, qw, qx, qy, qz]`` poses."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.concatenate([a[:3] + quat2mat(a[3:]) @ b[:3], qmult(a[3:], b[3:])])
