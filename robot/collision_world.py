"""The Panda's collision world over mplib 0.1.1: obstacles, a held object, collision checks.

mplib 0.1.1 places an attached body with the base-frame link pose and checks it against the point
cloud only. So the mplib robot stays at the origin, every obstacle is moved into the base frame,
boxes are also sampled into the point cloud (within reach), and :class:`CollisionWorld` checks a
held object's convex parts (:mod:`robot.held_object`) against the arm's own links, the boxes and
the point cloud itself.
"""

from __future__ import annotations

import numpy as np

from robot.held_object import HELD_NAME, HeldShape
from robot.obstacles import Obstacles, box_surface_points
from robot.trajectory import GRIPPER_OPEN, PANDA_DOF
from simify_scene.geometry import matrix_to_pose, pose_to_matrix

#: The name collision reports give the point cloud (mplib's own name for it).
CLOUD_NAME = "point_cloud"
#: Voxel size of the held object's own cloud checks (m). mplib's cloud, which the arm's links
#: and the RRT see, has the obstacles' point radius (1 cm voxels, which reach up to 1 cm past a
#: surface); a held object set down beside a neighbour's corner needs less.
HELD_CLOUD_RESOLUTION = 0.005

#: Point-cloud points closer than this to the base's vertical axis, below 5 cm, are ignored.
BASE_RADIUS = 0.2
#: Largest joint step between the configurations checked along a path edge (rad).
EDGE_RESOLUTION = 0.01
#: Links that hold an attached object: never checked against it.
HELD_BY = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
#: The name and extents (m) of the slab over the cell (:meth:`CollisionWorld.set_ceiling`).
CEILING = "workspace_ceiling"
#: The pair a configuration whose TCP leaves the box of :meth:`CollisionWorld.set_tcp_box`
#: collides as.
TCP_BOX = "panda_hand_tcp-workspace_box"
CEILING_SIZE = (6.0, 6.0, 1.0)


class CollisionWorld:
    """The arm, fixed at its base pose, among obstacles: what collides where.

    It owns the mplib planner's planning world and the robot model's configuration; the IK
    (:mod:`robot.ik`) and path (:mod:`robot.paths`) parts check their configurations here.

    Args:
        mp: The ``mplib.Planner`` of the arm.
        base_pose: ``(7,)`` robot base pose in the world.

    Attributes:
        mp: The ``mplib.Planner``.
        pin: Its pinocchio model (kinematics of the base-frame robot).
        ee: The planned link's index in ``pin``.
        gripper_width: Finger opening the fingers' joints are set to (m).
        base_matrix: ``(4, 4)`` the base pose; ``base_inverse`` is its inverse.
    """

    def __init__(self, mp, base_pose) -> None:
        self.mp = mp
        self._world = mp.planning_world
        self.pin = mp.pinocchio_model
        self.ee = mp.move_group_link_id
        self.gripper_width = GRIPPER_OPEN
        self._boxes: dict = {}  # name -> fcl object, base frame
        self._ceiling = False
        self._tcp_box: tuple[np.ndarray, np.ndarray] | None = None  # world frame, see set_tcp_box
        self._cloud: tuple[np.ndarray, float] | None = None  # points (base frame), resolution
        self._cloud_object = None  # its OcTree, built when a held object is first checked
        self._attached = False
        self._held: HeldShape | None = None
        self._exempt: set[str] = set()
        fcl_model = mp.robot.get_fcl_model()
        self._link_names = list(fcl_model.get_collision_link_names())
        self._link_objects = list(fcl_model.get_collision_objects())
        self.base_pose = np.asarray(base_pose, dtype=float)
        self.base_matrix = pose_to_matrix(self.base_pose)
        self.base_inverse = np.linalg.inv(self.base_matrix)

    def full(self, q) -> np.ndarray:
        """The model's configuration: the arm's 7 joints of ``q``, then the fingers' two."""
        q = np.asarray(q, dtype=float)[:PANDA_DOF]
        return np.concatenate([q, [self.gripper_width / 2] * 2])

    def prepare(self, q, *, attached: bool) -> None:
        """Set the checks' flags (the held box or not) and put the robot model at ``q``."""
        self.set_flags(attached)
        self.mp.robot.set_qpos(self.full(q), True)

    # -- obstacles --------------------------------------------------------------------------
    def set_obstacles(self, obstacles: Obstacles, *, reach: float = 1.1) -> None:
        """Replace the world's obstacles.

        Args:
            obstacles: Boxes and points, world frame.
            reach: Box surfaces are sampled into the point cloud within this distance of the base.
        """
        for name in self._boxes:
            self._world.remove_normal_object(name)
        self._boxes = {}
        res = float(obstacles.point_radius)
        clouds = [self._add_box(box, res, reach) for box in obstacles.boxes]
        if obstacles.points is not None and len(obstacles.points):
            pts = np.asarray(obstacles.points, dtype=float).reshape(-1, 3)
            clouds.append(pts @ self.base_inverse[:3, :3].T + self.base_inverse[:3, 3])
        cloud = np.concatenate(clouds) if clouds else np.zeros((0, 3))
        # what lies under the base (the table it stands on) is no obstacle
        under = (np.linalg.norm(cloud[:, :2], axis=1) < BASE_RADIUS) & (cloud[:, 2] < 0.05)
        cloud = cloud[~under]
        self._cloud = (cloud, res) if len(cloud) else None
        self._cloud_object = None
        if self._cloud is not None:
            self._world.update_point_cloud(cloud, res)

    def set_ceiling(self, height: float | None) -> None:
        """A slab no link may reach, over the whole cell from ``height`` (world z, m) up; it
        stays through :meth:`set_obstacles`. None removes it.
        """
        from mplib.pymp.collision_detection import fcl

        if self._ceiling:
            self._world.remove_normal_object(CEILING)
            self._ceiling = False
        if height is None:
            return
        centre = np.array([0.0, 0.0, float(height) + CEILING_SIZE[2] / 2, 1.0, 0.0, 0.0, 0.0])
        p = matrix_to_pose(self.base_inverse @ pose_to_matrix(centre))
        slab = fcl.CollisionObject(fcl.Box(*CEILING_SIZE), p[:3], p[3:])
        self._world.set_normal_object(CEILING, slab)
        self._ceiling = True

    def set_tcp_box(self, low, high) -> None:
        """Keep the end-effector link's origin (the TCP) inside the box ``low`` .. ``high``
        (world frame, m): a configuration with the TCP outside collides with
        :data:`TCP_BOX`. ``None, None`` removes the bound.
        """
        if low is None or high is None:
            self._tcp_box = None
            return
        self._tcp_box = (np.asarray(low, dtype=float), np.asarray(high, dtype=float))

    def tcp_matrix(self, q) -> np.ndarray:
        """``(4, 4)`` world pose of the end-effector link (the TCP) at ``q`` ``(7,)``."""
        self.pin.compute_forward_kinematics(self.full(q))
        return self.base_matrix @ pose_to_matrix(self.pin.get_link_pose(self.ee))

    def tcp_outside(self, q) -> bool:
        """Whether the TCP at ``q`` lies outside the box of :meth:`set_tcp_box` (False: none)."""
        if self._tcp_box is None:
            return False
        tcp = self.tcp_matrix(q)[:3, 3]
        low, high = self._tcp_box
        return bool(np.any(tcp < low) or np.any(tcp > high))

    def _add_box(self, box, res: float, reach: float) -> np.ndarray:
        """Add one box obstacle to the world; its surface points within ``reach``, base frame."""
        from mplib.pymp.collision_detection import fcl

        p = matrix_to_pose(self.base_inverse @ pose_to_matrix(box.pose))
        size = np.asarray(box.size, dtype=float) + 2 * box.margin
        obj = fcl.CollisionObject(fcl.Box(*size), p[:3], p[3:])
        self._world.set_normal_object(box.name, obj)
        self._boxes[box.name] = obj
        # voxels spill up to one resolution past their points: sample a box shrunk by that
        inner = np.maximum(size - res, 1e-3)
        pts = box_surface_points(inner, p, max(2 * res, 0.02))
        return pts[np.linalg.norm(pts, axis=1) < reach]

    def attach(self, parts, pose_in_ee, q=None) -> None:
        """Attach a held object, as its convex parts, to the end-effector link.

        mplib checks the parts' triangles against the point cloud (inside its RRT); the world
        checks the solid parts against the arm's own links (all but the hand and fingers that
        hold it, and any link the parts already overlap at ``q``, the configuration it is grasped
        in), the box obstacles and the point cloud.

        Args:
            parts: Convex parts (``trimesh.Trimesh``) in the object's frame.
            pose_in_ee: ``(7,)`` the object frame's pose in the end-effector frame.
            q: ``(7,)`` the grasp configuration, or None.
        """
        held = HeldShape(parts, pose_to_matrix(np.asarray(pose_in_ee, dtype=float)))
        self._world.update_attached_tool(held.triangles, self.ee, held.pose_in_ee)
        self._held, self._exempt = held, set(HELD_BY)
        if q is not None:
            self._exempt |= set(self._touched(q, links_only=True))

    def attach_box(self, size, pose_in_ee, q=None) -> None:
        """Attach a box of full extents ``size`` centred at ``pose_in_ee`` (see :meth:`attach`)."""
        import trimesh

        self.attach([trimesh.creation.box(np.asarray(size, dtype=float))], pose_in_ee, q)

    def detach(self) -> None:
        """Drop the attached object."""
        self._world.remove_attach()
        self._held = None

    # -- checks -----------------------------------------------------------------------------
    def set_flags(self, attached: bool) -> None:
        """Check the point cloud when there is one, and the held object if ``attached``."""
        self._world.set_use_point_cloud(self._cloud is not None)
        self._world.set_use_attach(attached)
        self._attached = attached

    def held_hits(self, q: np.ndarray) -> list[str]:
        """What the held object's parts overlap at ``q``: pairs ``"<thing>-held_object"``.

        Args:
            q: ``(7,)`` or the model's full configuration.
        """
        return [f"{name}-{HELD_NAME}" for name in self._touched(q)]

    def _touched(self, q: np.ndarray, *, links_only: bool = False) -> list[str]:
        """Names of what the held parts overlap at ``q``: the arm's links not exempt, and
        (unless ``links_only``) the box obstacles and the point cloud.
        """
        if self._held is None:
            return []
        self._world.set_qpos_all(np.asarray(q[:PANDA_DOF], dtype=float))
        self.pin.compute_forward_kinematics(self.full(q))
        self._held.place(self.pin.get_link_pose(self.ee))
        things = [
            (name, link)
            for name, link in zip(self._link_names, self._link_objects)
            if name not in self._exempt
        ]
        if not links_only:
            things += [*self._boxes.items(), *self._cloud_things()]
        return [name for name, obj in things if self._held.touches(obj)]

    def _cloud_things(self) -> list[tuple[str, object]]:
        """The point cloud as an fcl OcTree (mplib's is not exposed), built on first use."""
        from mplib.pymp.collision_detection import fcl

        if self._cloud is None:
            return []
        if self._cloud_object is None:
            points, res = self._cloud
            tree = fcl.OcTree(points, min(res, HELD_CLOUD_RESOLUTION))
            self._cloud_object = fcl.CollisionObject(tree)
        return [(CLOUD_NAME, self._cloud_object)]

    def collisions(self, qpos, *, attached: bool = False) -> list[str]:
        """Colliding pairs ``"a-b"`` at ``qpos`` (self and environment); empty when free."""
        self.prepare(qpos, attached=attached)
        self._world.set_qpos_all(self.full(qpos)[:PANDA_DOF])
        self._world.set_use_attach(False)  # the held object: its own, finer checks below
        try:
            res = self._world.collide_full()
        finally:
            self._world.set_use_attach(self._attached)
        pairs = {f"{c.link_name1}-{c.link_name2}" for c in res}
        if attached:
            pairs |= set(self.held_hits(self.full(qpos)))
        if self.tcp_outside(qpos):
            pairs.add(TCP_BOX)
        return sorted(pairs)

    def collides(self, q: np.ndarray) -> bool:
        """Whether ``q`` collides, with the flags the last :meth:`set_flags` set (a fast test).

        mplib checks the arm; the held object's parts are checked here (mplib's attached body
        is for its RRT's own checks only).
        """
        self._world.set_qpos_all(np.asarray(q[:PANDA_DOF], dtype=float))
        self._world.set_use_attach(False)
        try:
            if self._world.collide():
                return True
        finally:
            self._world.set_use_attach(self._attached)
        if self.tcp_outside(q):
            return True
        return bool(self._attached and self._held is not None and self.held_hits(q))

    def first_collision(self, path, *, attached: bool = False) -> str | None:
        """The first collision along a path's straight joint-space edges, None when free.

        Args:
            path: ``(N, 7)`` waypoints.
            attached: Include the held object.

        Returns:
            The colliding pairs at the first colliding configuration, or None.
        """
        path = np.asarray(path, dtype=float)
        self.prepare(path[0], attached=attached)
        for a, b in zip(path[:-1], path[1:]):
            n = max(1, int(np.ceil(np.max(np.abs(b - a)) / EDGE_RESOLUTION)))
            for k in range(n + 1):
                q = a + (b - a) * k / n
                if self.collides(q):
                    return ", ".join(self.collisions(q, attached=attached))
        return None
