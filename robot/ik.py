"""The Panda's kinematics in the world frame: FK, and collision-free IK over mplib's model.

IK is this package's own (:mod:`robot.kinematics`): an exact reach test, then seeded,
joint-limited CLIK restarts on mplib's pinocchio model, each solution checked in the
:class:`~robot.collision_world.CollisionWorld`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robot.collision_world import CollisionWorld
from robot.kinematics import CLIK_DT, CLIK_MAX_ITER, reach_problem, search_ik
from robot.planning_failure import PlanningFailure
from robot.trajectory import PANDA_DOF
from simify_scene.geometry import matrix_to_pose, pose_to_matrix

#: A folded, collision-free configuration above the table (ManiSkill's Panda rest pose).
PANDA_REST_QPOS = (0.0, np.pi / 8, 0.0, -5 * np.pi / 8, 0.0, 3 * np.pi / 4, np.pi / 4)
#: IK solutions and line waypoints stay this far inside the arm's joint limits (rad).
LIMIT_MARGIN = 0.005


class IKSolver:
    """Forward and collision-free inverse kinematics of the end-effector link, world frame.

    Args:
        world: The arm's collision world (its mplib model and base pose).
        ik_restarts: Random restarts of each IK query (after its seeds).
        seed: Seeds the random restarts.

    Attributes:
        ik_restarts: See Args.
        lower: ``(9,)`` the model's joint limits (fingers included), ``LIMIT_MARGIN`` inside the
            arm's; ``upper`` likewise.
    """

    def __init__(self, world: CollisionWorld, *, ik_restarts: int = 20, seed: int = 0) -> None:
        self.world = world
        self.ik_restarts = ik_restarts
        self._rng = np.random.default_rng(seed)
        # IK and straight lines keep LIMIT_MARGIN inside the arm's limits: a timed spline
        # through a waypoint on a limit overshoots it by a fraction of a milliradian
        joint_limits = world.mp.joint_limits
        margin = np.zeros(len(joint_limits))
        margin[:PANDA_DOF] = LIMIT_MARGIN
        self.lower = joint_limits[:, 0] + margin
        self.upper = joint_limits[:, 1] - margin

    def to_base(self, pose) -> np.ndarray:
        """A world pose in the base frame."""
        return matrix_to_pose(self.world.base_inverse @ pose_to_matrix(pose))

    def fk(self, qpos) -> np.ndarray:
        """World pose ``(7,)`` of the end-effector link at joint positions ``qpos`` ``(7,)``."""
        return matrix_to_pose(self.world.tcp_matrix(qpos))

    def link_poses(self, qpos, gripper_width: float | None = None) -> dict[str, np.ndarray]:
        """World pose ``(7,)`` of every link at ``qpos`` ``(7,)``, the hand opened to
        ``gripper_width`` m (None: the model's opening).
        """
        pin, world = self.world.pin, self.world
        full = world.full(qpos)
        if gripper_width is not None:
            full[PANDA_DOF:] = float(gripper_width) / 2
        pin.compute_forward_kinematics(full)
        return {
            name: matrix_to_pose(world.base_matrix @ pose_to_matrix(pin.get_link_pose(i)))
            for i, name in enumerate(pin.get_link_names())
        }

    def clik(self, target, q_full, **options) -> tuple[np.ndarray, bool]:
        """One joint-limited CLIK solve towards a base-frame pose from a model configuration.

        Args:
            target: ``(7,)`` goal pose of the end-effector, base frame.
            q_full: The model configuration to start from (see :meth:`CollisionWorld.full`).
            **options: ``dt``, ``max_iter`` of mplib's ``compute_IK_CLIK_JL`` (its own defaults
                when left out).

        Returns:
            The model configuration reached (within :attr:`lower`, :attr:`upper`), and whether
            it converged.
        """
        q, ok, _ = self.world.pin.compute_IK_CLIK_JL(
            self.world.ee, target, q_full, self.lower, self.upper, **options
        )
        return q, ok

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
        goal_m = self.world.base_inverse @ pose_to_matrix(pose)
        where = np.round(np.asarray(pose, dtype=float), 3).tolist()
        far = reach_problem(goal_m)
        if far is not None:
            return PlanningFailure(f"pose {where} out of reach: {far}")
        self.world.prepare(seed, attached=attached)
        goal = matrix_to_pose(goal_m)
        lo, hi = self.lower[:PANDA_DOF], self.upper[:PANDA_DOF]

        def solve(q0: np.ndarray) -> tuple[np.ndarray, bool]:
            q, ok = self.clik(goal, self.world.full(q0), dt=CLIK_DT, max_iter=CLIK_MAX_ITER)
            return np.clip(q[:PANDA_DOF], lo, hi), bool(ok)

        sols, converged = search_ik(
            solve,
            self.world.collides,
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
