"""Collision-free joint paths for the Panda: straight lines, RRTConnect, Cartesian lines.

Paths are ``(N, 7)`` joint waypoints joined by straight joint-space lines, each checked every
:data:`~robot.collision_world.EDGE_RESOLUTION` rad in the
:class:`~robot.collision_world.CollisionWorld`; :mod:`robot.timing` times them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robot.collision_world import CollisionWorld
from robot.ik import IKSolver
from robot.obstacles import Obstacles
from robot.planning_failure import PlanningFailure
from robot.poses import interpolate_pose
from robot.trajectory import PANDA_DOF

#: IK solutions of a goal pose a path may end at (nearest the start first).
GOAL_ALTERNATIVES = 4


class PathPlanner:
    """Joint-space and Cartesian paths of the arm through its collision world.

    Args:
        world: The arm's collision world.
        ik: The arm's kinematics (goal poses, line waypoints).
        planning_time: RRTConnect's time limit per plan (s).
        rrt_attempts: RRT tries before giving up (when a path found clips an obstacle; a try
            that connects nothing in ``planning_time`` ends the search).

    Attributes:
        planning_time: See Args.
        rrt_attempts: See Args.
    """

    def __init__(
        self,
        world: CollisionWorld,
        ik: IKSolver,
        *,
        planning_time: float = 1.0,
        rrt_attempts: int = 3,
    ) -> None:
        self.world = world
        self.ik = ik
        self.planning_time = planning_time
        self.rrt_attempts = rrt_attempts

    # -- joint space ------------------------------------------------------------------------
    def plan_to_qpos(
        self, q_start, q_goal, *, attached: bool = False, via=None
    ) -> np.ndarray | PlanningFailure:
        """A collision-free path ``(N, 7)`` from a configuration to a goal one, or the failure.

        The straight joint-space line to each goal is tried first (checked every
        :data:`~robot.collision_world.EDGE_RESOLUTION` rad); then RRTConnect towards all goals
        at once, whose path is checked as finely and shortened.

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
        free = self._free_goals(q0, goals, attached)
        if isinstance(free, PlanningFailure):
            return free
        straight = self._straight(q0, free, attached, via)
        if straight is not None:
            return straight
        return self._rrt(q0, free, attached)

    def _free_goals(
        self, q0: np.ndarray, goals: np.ndarray, attached: bool
    ) -> list[np.ndarray] | PlanningFailure:
        """The goals free of collisions; the failure when the start or every goal collides."""
        hits = self.world.collisions(q0, attached=attached)
        if hits:
            return PlanningFailure(f"start configuration in collision: {', '.join(hits)}")
        free = [g for g in goals if not self.world.collisions(g, attached=attached)]
        if not free:
            hits = self.world.collisions(goals[0], attached=attached)
            return PlanningFailure(f"goal configuration in collision: {', '.join(hits)}")
        return free

    def _straight(
        self, q0: np.ndarray, free: list[np.ndarray], attached: bool, via
    ) -> np.ndarray | None:
        """The first free straight line to a goal, else through ``via``; None when all collide."""
        for goal in free:
            if np.allclose(q0, goal, atol=1e-6):
                return np.stack([q0, goal])
            if self.world.first_collision(np.stack([q0, goal]), attached=attached) is None:
                return np.stack([q0, goal])
        if via is not None:
            hub = np.asarray(via, float)[:PANDA_DOF]
            for goal in free:
                detour = np.stack([q0, hub, goal])
                if self.world.first_collision(detour, attached=attached) is None:
                    return detour
        return None

    def _rrt(
        self, q0: np.ndarray, free: list[np.ndarray], attached: bool
    ) -> np.ndarray | PlanningFailure:
        """RRTConnect towards all free goals, its path checked finely and shortened."""
        reason = ""
        for _ in range(self.rrt_attempts):
            self.world.prepare(q0, attached=attached)
            status, path = self.world.mp.planner.plan(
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
            hit = self.world.first_collision(path, attached=attached)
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
                if self.world.first_collision(path[[i, hi]], attached=attached) is None:
                    lo = hi
                    break
                hi = lo + (hi - lo) // 2
            i = lo
            out.append(path[i])
        return np.asarray(out)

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
            seeds: More IK start configurations for the goal (see :meth:`IKSolver.solve_ik`).
        """
        if obstacles is not None:
            self.world.set_obstacles(obstacles)
        goals = self.ik.ik_solutions(pose, q_start, attached=attached, seeds=seeds)
        if isinstance(goals, PlanningFailure):
            return goals
        return self.plan_to_qpos(q_start, np.stack(goals[:GOAL_ALTERNATIVES]), attached=attached)

    # -- Cartesian lines --------------------------------------------------------------------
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
        q = self.world.full(q_start)
        a, b = self.ik.fk(q), np.asarray(pose, dtype=float)
        ang = 2 * np.arccos(min(1.0, abs(float(np.dot(a[3:], b[3:])))))
        n = max(1, int(np.ceil(max(np.linalg.norm(b[:3] - a[:3]) / step, ang / 0.05))))
        self.world.prepare(q, attached=attached)
        path = [q[:PANDA_DOF].copy()]
        for i in range(1, n + 1):
            at = f"{i / n:.0%} along the line"
            subpath = self._line_step(q, a, b, (i, n), max_joint_step)
            if isinstance(subpath, PlanningFailure):
                return subpath
            for q_new in subpath:
                if check_collision and self.world.collides(q_new):
                    hits = self.world.collisions(q_new, attached=attached)
                    reason = f"line collides {at}: {', '.join(hits)}"
                    return PlanningFailure(reason, collisions=tuple(hits))
            q = self.world.full(subpath[-1])
            path.extend(subpath)
        return np.asarray(path)

    def _line_step(
        self, q: np.ndarray, a: np.ndarray, b: np.ndarray, step: tuple[int, int], max_joint_step
    ) -> list[np.ndarray] | PlanningFailure:
        """The waypoints of step ``i`` of ``n`` from ``a`` to ``b``, solved from the model's ``q``.

        A fast stretch (the joints move much for little TCP motion) is taken in four finer
        steps; a singularity stays fast however fine the steps.
        """
        i, n = step
        at = f"{i / n:.0%} along the line"
        why = ""
        for parts in (1, 4):
            q_try, subpath, why = q, [], ""
            for k in range(1, parts + 1):
                target = self.ik.to_base(interpolate_pose(a, b, (i - 1 + k / parts) / n))
                q_new, ok = self.ik.clik(target, q_try)
                if not ok:
                    return PlanningFailure(f"line leaves the reachable workspace {at}")
                if np.max(np.abs(q_new[:PANDA_DOF] - q_try[:PANDA_DOF])) > max_joint_step:
                    why = f"line passes near a singularity {at}"
                    break
                q_try = q_new
                subpath.append(q_try[:PANDA_DOF].copy())
            if not why:
                return subpath
        return PlanningFailure(why)
