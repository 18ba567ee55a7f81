"""Collision-aware kinematics and path planning for the Panda over mplib 0.1.1: :class:`Planner`.

Poses are ``[x, y, z, qw, qx, qy, qz]`` of the ``panda_hand_tcp`` frame (between the finger pads,
z along the fingers, pointing away from the hand) in the scene's world frame. mplib's kinematics
work in the robot base frame; :class:`Planner` converts. Paths are ``(N, 7)`` joint waypoints joined
by straight joint-space lines, collision-checked by mplib; :mod:`robot.timing` times them.

:class:`Planner` is the one object callers hold; it composes three parts, each in its own module:

- :class:`~robot.collision_world.CollisionWorld`: obstacles moved into the base frame, the held
  object as its convex parts, collision checks (mplib's, and the held parts' own);
- :class:`~robot.ik.IKSolver`: FK and seeded, joint-limited, collision-free IK;
- :class:`~robot.paths.PathPlanner`: straight joint lines, RRTConnect, Cartesian lines.

The names callers import from here (the obstacles, :class:`PlanningFailure`, the constants,
:func:`compose`) are re-exported from those modules.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robot.collision_world import (  # noqa: F401  (re-exported)
    BASE_RADIUS,
    EDGE_RESOLUTION,
    HELD_BY,
    CollisionWorld,
)
from robot.ik import LIMIT_MARGIN, PANDA_REST_QPOS, IKSolver  # noqa: F401  (re-exported)
from robot.obstacles import (  # noqa: F401  (re-exported: the planner's world)
    TABLE_CLEARANCE,
    BoxObstacle,
    Obstacles,
    box_surface_points,
    mesh_points,
    table_box,
)
from robot.paths import GOAL_ALTERNATIVES, PathPlanner  # noqa: F401  (re-exported)
from robot.planning_failure import PlanningFailure
from robot.poses import compose, offset_pose  # noqa: F401  (re-exported)
from robot.timing import JointLimits, panda_asset
from simify_scene.geometry import matrix_to_pose, pose_to_matrix  # noqa: F401  (re-exported)

#: ManiSkill's tabletop scenes: base 0.615 m behind the table centre, facing +x, at table height.
DEFAULT_BASE_POSE = (-0.615, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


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

    Attributes:
        limits: The arm's joint limits (:class:`~robot.timing.JointLimits`).
        world: The collision world (obstacles, held box, checks).
        kinematics: FK and IK.
        paths: Path planning.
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
        mp = mplib.Planner(urdf=urdf, srdf=srdf, move_group=ee_link)
        self.limits = JointLimits.panda(urdf)
        self.world = CollisionWorld(mp, base_pose)
        self.kinematics = IKSolver(self.world, ik_restarts=ik_restarts, seed=seed)
        self.paths = PathPlanner(
            self.world, self.kinematics, planning_time=planning_time, rrt_attempts=rrt_attempts
        )

    # -- the base ---------------------------------------------------------------------------
    @property
    def base_pose(self) -> np.ndarray:
        """``(7,)`` robot base pose in the world (fixed at construction)."""
        return self.world.base_pose.copy()

    # -- kinematics -------------------------------------------------------------------------
    def to_base(self, pose) -> np.ndarray:
        """A world pose in the base frame."""
        return self.kinematics.to_base(pose)

    def fk(self, qpos) -> np.ndarray:
        """World pose ``(7,)`` of the end-effector link at joint positions ``qpos`` ``(7,)``."""
        return self.kinematics.fk(qpos)

    def link_poses(self, qpos, gripper_width: float | None = None) -> dict[str, np.ndarray]:
        """World pose ``(7,)`` of every link at ``qpos`` (:meth:`robot.ik.IKSolver.link_poses`)."""
        return self.kinematics.link_poses(qpos, gripper_width)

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
        return self.kinematics.solve_ik(pose, q_seed, attached=attached, seeds=seeds, first=first)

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

        See :meth:`robot.ik.IKSolver.ik_solutions` for the arguments and the search.
        """
        return self.kinematics.ik_solutions(
            pose, q_seed, attached=attached, seeds=seeds, first=first
        )

    def ik(
        self, pose, q_seed=None, *, attached: bool = False, seeds: Sequence[np.ndarray] = ()
    ) -> np.ndarray | None:
        """The first solution :meth:`solve_ik` finds, None when unreachable (for grasp ranking)."""
        return self.kinematics.ik(pose, q_seed, attached=attached, seeds=seeds)

    # -- the world --------------------------------------------------------------------------
    def set_obstacles(self, obstacles: Obstacles, *, reach: float = 1.1) -> None:
        """Replace the world's obstacles (see :meth:`CollisionWorld.set_obstacles`)."""
        self.world.set_obstacles(obstacles, reach=reach)

    def set_tcp_box(self, low, high) -> None:
        """Keep the TCP inside a box (world frame); see :meth:`CollisionWorld.set_tcp_box`."""
        self.world.set_tcp_box(low, high)

    def set_ceiling(self, height: float | None) -> None:
        """Keep every link under ``height`` (world z, m); see :meth:`CollisionWorld.set_ceiling`."""
        self.world.set_ceiling(height)

    def attach(self, parts, pose_in_ee, q=None) -> None:
        """Attach a held object, as its convex parts, to the end-effector link.

        See :meth:`robot.collision_world.CollisionWorld.attach`.
        """
        self.world.attach(parts, pose_in_ee, q)

    def attach_box(self, size, pose_in_ee, q=None) -> None:
        """Attach a box (a held object) to the end-effector link (see :meth:`attach`)."""
        self.world.attach_box(size, pose_in_ee, q)

    def detach(self) -> None:
        """Drop the attached object."""
        self.world.detach()

    def collisions(self, qpos, *, attached: bool = False) -> list[str]:
        """Colliding pairs ``"a-b"`` at ``qpos`` (self and environment); empty when free."""
        return self.world.collisions(qpos, attached=attached)

    def first_collision(self, path, *, attached: bool = False) -> str | None:
        """The first collision along a path's straight joint-space edges, None when free.

        See :meth:`robot.collision_world.CollisionWorld.first_collision`.
        """
        return self.world.first_collision(path, attached=attached)

    # -- paths ------------------------------------------------------------------------------
    def plan_to_qpos(
        self, q_start, q_goal, *, attached: bool = False, via=None
    ) -> np.ndarray | PlanningFailure:
        """A collision-free path ``(N, 7)`` from a configuration to a goal one, or the failure.

        See :meth:`robot.paths.PathPlanner.plan_to_qpos` for the arguments.
        """
        return self.paths.plan_to_qpos(q_start, q_goal, attached=attached, via=via)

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

        See :meth:`robot.paths.PathPlanner.plan_to_pose` for the arguments.
        """
        return self.paths.plan_to_pose(q_start, pose, obstacles, attached=attached, seeds=seeds)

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

        See :meth:`robot.paths.PathPlanner.plan_line` for the arguments.
        """
        return self.paths.plan_line(
            q_start, pose, step=step, check_collision=check_collision, attached=attached,
            max_joint_step=max_joint_step,
        )  # fmt: skip

    def offset_pose(self, pose, offset, *, local: bool = False) -> np.ndarray:
        """``pose`` moved by ``offset`` ``(3,)``: world axes, or the pose's own if ``local``."""
        return offset_pose(pose, offset, local=local)
