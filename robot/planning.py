"""Collision-aware kinematics and path planning for the Panda over mplib 0.1.1.

Poses are ``[x, y, z, qw, qx, qy, qz]`` of the ``panda_hand_tcp`` frame (between the finger pads,
z along the fingers, pointing away from the hand) in the scene's world frame. mplib's kinematics
work in the robot base frame; :class:`Planner` converts. Paths are ``(N, 7)`` joint waypoints joined
by straight joint-space lines, collision-checked by mplib; :mod:`robot.timing` times them.

mplib 0.1.1 places an attached body with the base-frame link pose and checks it against the point
cloud only. So the mplib robot stays at the origin, every obstacle is moved into the base frame,
and boxes are also sampled into the point cloud (within reach) so that a held object sees them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from transforms3d.quaternions import qmult, quat2mat

from robot.timing import JointLimits, panda_asset
from robot.trajectory import GRIPPER_OPEN, PANDA_DOF
from simify_gym.geometry import matrix_to_pose, pose_to_matrix

#: ManiSkill's tabletop scenes: base 0.615 m behind the table centre, facing +x, at table height.
DEFAULT_BASE_POSE = (-0.615, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
#: A folded, collision-free configuration above the table (ManiSkill's Panda rest pose).
PANDA_REST_QPOS = (0.0, np.pi / 8, 0.0, -5 * np.pi / 8, 0.0, 3 * np.pi / 4, np.pi / 4)
#: The table's collision box sits this far below the table top: the base link stands on it.
TABLE_CLEARANCE = 0.002
#: Point-cloud points closer than this to the base's vertical axis, below 5 cm, are ignored.
BASE_RADIUS = 0.2
#: Shoulder (joint 2) height above the base, and a bound on its distance to the TCP (m).
SHOULDER_HEIGHT = 0.333
MAX_REACH = 1.05
#: Largest joint step between the configurations checked along a path edge (rad).
EDGE_RESOLUTION = 0.01


@dataclass(frozen=True)
class BoxObstacle:
    """A box in the world.

    Attributes:
        name: Unique name (collision reports use it).
        size: ``(3,)`` full extents (m).
        pose: ``(7,)`` pose of the box centre, world frame.
        margin: Clearance the arm keeps from the box (m): the collision box grows by it.
    """

    name: str
    size: tuple[float, float, float]
    pose: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    margin: float = 0.005


@dataclass
class Obstacles:
    """What the arm must not touch.

    Attributes:
        boxes: Boxes (the table, bounding boxes of objects).
        points: ``(N, 3)`` world points (e.g. object meshes from :func:`mesh_points`), or None.
        point_radius: Clearance kept from every point (m).
    """

    boxes: list[BoxObstacle] = field(default_factory=list)
    points: np.ndarray | None = None
    point_radius: float = 0.01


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


def table_box(top_z: float = 0.0, size: tuple[float, float] = (3.0, 3.0)) -> BoxObstacle:
    """The table as a 10 cm thick box whose top lies :data:`TABLE_CLEARANCE` below ``top_z``.

    Args:
        top_z: Height of the table top (m).
        size: Extents in x and y, centred on the world origin (m).
    """
    z = top_z - TABLE_CLEARANCE - 0.05
    return BoxObstacle("table", (size[0], size[1], 0.1), (0.0, 0.0, z, 1.0, 0.0, 0.0, 0.0), 0.0)


def box_surface_points(size, pose, spacing: float) -> np.ndarray:
    """Points on a box's surface on a grid of about ``spacing``, in the frame of ``pose``.

    Args:
        size: ``(3,)`` full extents.
        pose: ``(7,)`` pose of the box centre.
        spacing: Grid spacing (m).
    """
    half = np.asarray(size, dtype=float) / 2
    pts = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        gu = np.linspace(-half[u], half[u], max(2, int(np.ceil(2 * half[u] / spacing)) + 1))
        gv = np.linspace(-half[v], half[v], max(2, int(np.ceil(2 * half[v] / spacing)) + 1))
        uu, vv = np.meshgrid(gu, gv, indexing="ij")
        for sign in (-1.0, 1.0):
            face = np.zeros((uu.size, 3))
            face[:, u], face[:, v], face[:, axis] = uu.ravel(), vv.ravel(), sign * half[axis]
            pts.append(face)
    pose = np.asarray(pose, dtype=float)
    return np.concatenate(pts) @ quat2mat(pose[3:]).T + pose[:3]


def mesh_points(mesh, pose=None, spacing: float = 0.01) -> np.ndarray:
    """Points covering a mesh's surface (area-uniform, about one per ``spacing`` squared), world.

    Args:
        mesh: A ``trimesh.Trimesh`` in its object frame.
        pose: ``(7,)`` object pose in the world; None for the identity.
        spacing: Mean distance between points (m).

    Returns:
        ``(N, 3)`` points plus the mesh's vertices.
    """
    import trimesh

    n = int(np.clip(mesh.area / spacing**2, 32, 20000))
    pts, _ = trimesh.sample.sample_surface_even(mesh, n, seed=0)
    pts = np.vstack([pts, mesh.vertices])
    if pose is None:
        return np.asarray(pts, dtype=float)
    pose = np.asarray(pose, dtype=float)
    return pts @ quat2mat(pose[3:]).T + pose[:3]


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
        ik_restarts: Random restarts of each IK query.
        rrt_attempts: RRT tries before giving up.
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
        self.gripper_width = GRIPPER_OPEN
        self._full_lo, self._full_hi = self._mp.joint_limits[:, 0], self._mp.joint_limits[:, 1]
        self._boxes: list[str] = []
        self._has_points = False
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

    def attach_box(self, size, pose_in_ee) -> None:
        """Attach a box (a held object) to the end-effector link; ``pose_in_ee`` is ``(7,)``."""
        self._world.update_attached_box(np.asarray(size, float), self._ee, np.asarray(pose_in_ee))

    def detach(self) -> None:
        """Drop the attached box."""
        self._world.remove_attach()

    def _flags(self, attached: bool) -> None:
        self._world.set_use_point_cloud(self._has_points)
        self._world.set_use_attach(attached)

    def collisions(self, qpos, *, attached: bool = False) -> list[str]:
        """Colliding pairs ``"a-b"`` at ``qpos`` (self and environment); empty when free."""
        self._flags(attached)
        self._mp.robot.set_qpos(self._full(qpos), True)
        self._world.set_qpos_all(self._full(qpos)[:PANDA_DOF])  # also moves the attached box
        res = self._world.collide_full()
        return sorted({f"{c.link_name1}-{c.link_name2}" for c in res})

    def _collides(self, q: np.ndarray) -> bool:
        self._world.set_qpos_all(np.asarray(q[:PANDA_DOF], dtype=float))
        return bool(self._world.collide())

    # -- kinematics -------------------------------------------------------------------------
    def solve_ik(
        self, pose, q_seed=None, *, attached: bool = False
    ) -> np.ndarray | PlanningFailure:
        """Collision-free IK of a world pose, the solution nearest ``q_seed``.

        Args:
            pose: ``(7,)`` goal pose of the end-effector, world frame.
            q_seed: ``(7,)`` configuration to stay near; default the rest pose.
            attached: Also keep the attached box free of collisions.

        Returns:
            ``(7,)`` joint positions within the limits, or the failure with mplib's reason.
        """
        seed = np.asarray(PANDA_REST_QPOS if q_seed is None else q_seed, dtype=float)
        shoulder = self._base_m @ np.array([0.0, 0.0, SHOULDER_HEIGHT, 1.0])
        dist = float(np.linalg.norm(np.asarray(pose[:3], dtype=float) - shoulder[:3]))
        if dist > MAX_REACH:
            return PlanningFailure(f"pose {np.round(pose, 3).tolist()} out of reach: {dist:.2f} m "
                                   f"from the shoulder, the arm reaches {MAX_REACH:.2f} m")
        self._flags(attached)
        goal = self.to_base(pose)
        status, sols = self._mp.IK(goal, self._full(seed), n_init_qpos=self.ik_restarts)
        if status != "Success" or not sols:
            return PlanningFailure(f"no collision-free IK for pose {np.round(pose, 3).tolist()} "
                                   f"({dist:.2f} m from the shoulder): {status}")
        sols = [np.clip(s[:PANDA_DOF], self.limits.lower, self.limits.upper) for s in sols]
        return min(sols, key=lambda s: float(np.linalg.norm(s - seed[:PANDA_DOF])))

    def ik(self, pose, q_seed=None, *, attached: bool = False) -> np.ndarray | None:
        """Like :meth:`solve_ik`, None when unreachable (a cheap reachability test for grasps)."""
        out = self.solve_ik(pose, q_seed, attached=attached)
        return None if isinstance(out, PlanningFailure) else out

    # -- paths ------------------------------------------------------------------------------
    def plan_to_qpos(
        self, q_start, q_goal, *, attached: bool = False
    ) -> np.ndarray | PlanningFailure:
        """RRTConnect path ``(N, 7)`` between two configurations, or the failure."""
        q0, q1 = np.asarray(q_start, float)[:PANDA_DOF], np.asarray(q_goal, float)[:PANDA_DOF]
        for name, q in (("start", q0), ("goal", q1)):
            hits = self.collisions(q, attached=attached)
            if hits:
                return PlanningFailure(f"{name} configuration in collision: {', '.join(hits)}")
        if np.allclose(q0, q1, atol=1e-6):
            return np.stack([q0, q1])
        reason = ""
        for _ in range(self.rrt_attempts):
            self._flags(attached)
            self._mp.robot.set_qpos(self._full(q0), True)
            status, path = self._mp.planner.plan(
                q0, [q1], range=0.1, time=self.planning_time, planner_name="RRTConnect",
                no_simplification=True,
            )
            if status != "Exact solution":
                reason = f"RRTConnect found no collision-free path: {status}"
                continue
            path = np.asarray(path, dtype=float)
            path[0], path[-1] = q0, q1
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
        self, q_start, pose, obstacles: Obstacles | None = None, *, attached: bool = False
    ) -> np.ndarray | PlanningFailure:
        """Collision-free path ``(N, 7)`` from ``q_start`` to a world pose, or the failure.

        Args:
            q_start: ``(7,)`` start configuration.
            pose: ``(7,)`` goal end-effector pose, world frame.
            obstacles: Replace the world's obstacles first; None keeps the current ones.
            attached: Also keep the attached box free of collisions.
        """
        if obstacles is not None:
            self.set_obstacles(obstacles)
        goal = self.solve_ik(pose, q_start, attached=attached)
        if isinstance(goal, PlanningFailure):
            return goal
        return self.plan_to_qpos(q_start, goal, attached=attached)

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
            target = self.to_base(_interp_pose(a, b, i / n))
            q_new, ok, _ = self._pin.compute_IK_CLIK_JL(
                self._ee, target, q, self._full_lo, self._full_hi
            )
            at = f"{i / n:.0%} along the line"
            if not ok:
                return PlanningFailure(f"line leaves the reachable workspace {at}")
            if np.max(np.abs(q_new[:PANDA_DOF] - q[:PANDA_DOF])) > max_joint_step:
                return PlanningFailure(f"line passes near a singularity {at}")
            if check_collision and self._collides(q_new):
                hits = self.collisions(q_new, attached=attached)
                return PlanningFailure(f"line collides {at}: {', '.join(hits)}")
            q = q_new
            path.append(q[:PANDA_DOF].copy())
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
