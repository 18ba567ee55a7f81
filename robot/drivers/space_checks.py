"""Where a Franka's commands take the arm: which commands to check, and the planner's checks.

Workspace and collision checks cost 0.05-1 ms per configuration, too much for every command of
a 1 kHz stream; :func:`check_indices` picks the commands to check so that what the others can
miss is bounded. A joint turning by ``dq`` moves no point of the links after it farther than
``dq * R`` (``R``: the farthest such point from the joint's axis), so from one command to the
next no point of the arm, the hand or a held object moves more than ``sum_j |dq_j| * R_j``
(:data:`PANDA_REACH`: Franka's kinematic chain from each joint to the flange, plus
:data:`HAND_EXTENT`). The checked commands are chosen so that this bound, summed since the last
checked command, stays within a tolerance ``delta``: every point of the arm at any command lies
within ``delta`` of where it was at a checked one. A collision the checks miss is therefore a
contact less than ``delta`` deep, and a TCP inside the workspace box shrunk by ``delta`` at the
checked commands is inside the box at all of them.

:class:`PlannerChecks` checks configurations in the planner's world (the scene's obstacles) and,
while the hand carries an object, the object's convex parts too, as the planner did when it
planned the transfer and the approach to the place (``robot.motion``); the planned descent is
checked too, but for its last centimetres, where the hand is planned to meet the support, and
so is the retreat, but for the fingers' contacts over their first :data:`FINGER_LENGTH`: they
slide back out along their own length from around the object just released, which the look
after the release adds to the planner's world. The approach to a grasp likewise may end with the
fingers touching over their last :data:`FINGER_LENGTH`, where they slide in around the object.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.trajectory import Segment

#: Distance (m) along Franka's kinematic chain (DH offsets: 0.316, 0.0825, 0.0825 + 0.384,
#: 0.088, 0.107) from each joint's origin to the flange: no point of a later link's frame
#: origin is farther from the joint's axis.
CHAIN_TO_FLANGE = (1.06, 1.06, 0.744, 0.6615, 0.195, 0.195, 0.107)
#: The farthest point of a link or the hand from its frame origin along the chain, past the
#: flange (m): the hand is 0.2 m wide, its TCP 0.1034 m out, the links' shells under 0.08 m.
HAND_EXTENT = 0.17
#: The TCP's distance from the flange (m).
TCP_OFFSET = 0.1034
#: ``(7,)`` bound on the distance of any arm point from each joint's axis (m), empty hand.
PANDA_REACH = tuple(c + HAND_EXTENT for c in CHAIN_TO_FLANGE)
#: Segments whose commands are checked with the held object, as the planner planned them.
CARRYING = ("transfer", "pre_place")
#: How far the fingers reach past the palm (m; the Franka Hand's fingertips are 5.4 cm long, the
#: TCP at their middle 4.6 cm past the palm, rounded up).
FINGER_LENGTH = 0.05
#: The finger links, whose contacts a retreat may start with and an approach end with.
FINGER_LINKS = ("panda_leftfinger", "panda_rightfinger")


def reach(held_radius: float = 0.0) -> np.ndarray:
    """``(7,)`` :data:`PANDA_REACH`, widened for a held object reaching ``held_radius`` m
    from the TCP.
    """
    extra = max(0.0, TCP_OFFSET + float(held_radius) - HAND_EXTENT)
    return np.asarray(PANDA_REACH, dtype=float) + extra


def check_indices(
    commands: np.ndarray,
    start: np.ndarray,
    radii: np.ndarray,
    delta: float,
    max_stride: int,
) -> np.ndarray:
    """The commands to check so that no arm point moves more than ``delta`` between checks.

    Args:
        commands: ``(K, 7)`` joint commands.
        start: ``(7,)`` the pose before the first command (checked before).
        radii: ``(7,)`` reach of each joint (:func:`reach`), m.
        delta: The tolerance (m).
        max_stride: Check at least every this many commands.

    Returns:
        Increasing indices, the first and the last command among them.
    """
    commands = np.asarray(commands, dtype=float)
    if not len(commands):
        return np.zeros(0, dtype=int)
    steps = np.abs(np.diff(np.vstack([start, commands]), axis=0)) @ np.asarray(radii, float)
    swept = np.cumsum(steps)
    index, last = [0], 0
    for i in range(1, len(commands)):
        if swept[i] - swept[last] > delta or i - last >= max_stride:
            index.append(i)
            last = i
    if index[-1] != len(commands) - 1:
        index.append(len(commands) - 1)
    return np.asarray(index, dtype=int)


def max_sweep(commands: np.ndarray, start: np.ndarray, radii: np.ndarray, index) -> float:
    """The largest bound on how far an arm point gets from where it was at the last checked
    command (what :func:`check_indices` keeps within ``delta``), m.
    """
    commands = np.asarray(commands, dtype=float)
    steps = np.abs(np.diff(np.vstack([start, commands]), axis=0)) @ np.asarray(radii, float)
    swept = np.cumsum(steps)
    checked = np.zeros(len(commands), dtype=bool)
    checked[np.asarray(index, dtype=int)] = True
    last = np.maximum.accumulate(np.where(checked, np.arange(len(commands)), 0))
    return float(np.max(swept - swept[last])) if len(commands) else 0.0


def tcp_position(pose: np.ndarray) -> np.ndarray:
    """``(3,)`` the position of a forward-kinematics result: a position, a pose or a 4x4."""
    pose = np.asarray(pose, dtype=float)
    return pose[:3, 3] if pose.shape == (4, 4) else pose.reshape(-1)[:3]


@dataclass
class Carried:
    """An object in the hand, as the planner attaches it.

    Attributes:
        name: The object's name (in messages).
        parts: Its convex parts (``trimesh.Trimesh``), object frame.
        pose_in_tcp: ``(7,)`` the object frame in the TCP frame.
        q_grasp: ``(7,)`` the configuration it was grasped in (links it overlaps there are
            exempt, as the planner's attach makes them).
        radius: Farthest point of its parts from the TCP (m).
    """

    name: str
    parts: tuple
    pose_in_tcp: np.ndarray
    q_grasp: np.ndarray
    radius: float


class PlannerChecks:
    """Collision checks of commands in a :class:`robot.planning.Planner`'s world.

    Args:
        planner: The planner; its world holds the obstacles while a segment runs.
        contact_allowance: The planned descent is not collision-checked where its TCP is
            within this distance (m) of the descent's planned end: the descent aims 1 cm
            below the place pose (``robot.motion``'s ``overshoot``) to meet the support.
    """

    def __init__(self, planner: Any, contact_allowance: float = 0.015):
        self.planner = planner
        self.contact_allowance = float(contact_allowance)
        self.carried: Carried | None = None

    def first_hit(
        self,
        qs: np.ndarray,
        segment: Segment,
        tcp: np.ndarray,
        end_tcp: np.ndarray,
        start_tcp: np.ndarray | None = None,
    ) -> tuple[int, list[str]] | None:
        """The first of ``qs`` that collides and its colliding pairs, None when all are free.

        Args:
            qs: ``(N, 7)`` configurations.
            segment: The segment they belong to.
            tcp: ``(N, 3)`` their TCP positions.
            end_tcp: ``(3,)`` the segment's planned end TCP position.
            start_tcp: ``(3,)`` the TCP position before the segment (a retreat's fingers may
                touch within :data:`FINGER_LENGTH` of it, an approach's within that of
                ``end_tcp``); None: no such allowance.
        """
        tcp = np.asarray(tcp, dtype=float)
        skip = np.zeros(len(qs), dtype=bool)
        if segment.guarded and segment.name == "descent":
            skip = np.linalg.norm(tcp - np.asarray(end_tcp), axis=1) <= self.contact_allowance
        fingers_free = np.zeros(len(qs), dtype=bool)
        if segment.name in ("retreat", "approach") and start_tcp is not None:
            anchor = start_tcp if segment.name == "retreat" else end_tcp
            fingers_free = np.linalg.norm(tcp - np.asarray(anchor), axis=1) <= FINGER_LENGTH
        carried = self.carried if segment.name in CARRYING else None
        planner = self.planner
        if carried is not None:
            planner.attach(carried.parts, carried.pose_in_tcp, carried.q_grasp)
        try:
            for i, q in enumerate(qs):
                if skip[i]:
                    continue
                pairs = planner.collisions(q, attached=carried is not None)
                if fingers_free[i]:
                    pairs = [pair for pair in pairs if not _fingers_only(pair)]
                if pairs:
                    return i, list(pairs)
        finally:
            if carried is not None:
                planner.detach()
        return None


def _fingers_only(pair: str) -> bool:
    """Whether a colliding pair (``"a-b"``, either order) is a finger against something other
    than the arm.
    """
    for finger in FINGER_LINKS:
        if pair.startswith(finger + "-"):
            return not pair[len(finger) + 1 :].startswith("panda_")
        if pair.endswith("-" + finger):
            return not pair[: -len(finger) - 1].startswith("panda_")
    return False


def find_carried(
    scene: Any, object_pose: Any, tcp_pose: np.ndarray, q: np.ndarray, reach_m: float = 0.03
) -> Carried | None:
    """The object between the fingers after a grasp: the movable one nearest the TCP.

    Args:
        scene: A :class:`~simify_scene.scene_format.SceneSpec` (its objects' convex parts).
        object_pose: ``name -> (7,)`` world pose (the driver's :meth:`object_pose`).
        tcp_pose: ``(7,)`` the TCP's world pose.
        q: ``(7,)`` the grasp configuration.
        reach_m: The TCP must lie within this distance of the object's bounding box (m).

    Returns:
        The carried object, or None when no object is that near (or nothing is known).
    """
    from simify_scene.geometry import matrix_to_pose, pose_to_matrix

    tcp = pose_to_matrix(np.asarray(tcp_pose, dtype=float))
    best: tuple[float, Carried] | None = None
    for obj in getattr(scene, "movable", ()):
        try:
            pose = pose_to_matrix(np.asarray(object_pose(obj.name), dtype=float))
        except Exception:  # an object the pose source does not know cannot be the held one
            continue
        parts = tuple(obj.convex_parts)
        vertices = np.concatenate([np.asarray(p.vertices) for p in parts])
        low, high = vertices.min(axis=0), vertices.max(axis=0)
        local = (np.linalg.inv(pose) @ np.append(tcp[:3, 3], 1.0))[:3]
        gap = float(np.linalg.norm(np.maximum(0.0, np.maximum(low - local, local - high))))
        if gap > reach_m or (best is not None and gap >= best[0]):
            continue
        in_tcp = np.linalg.inv(tcp) @ pose
        world = vertices @ pose[:3, :3].T + pose[:3, 3]
        radius = float(np.linalg.norm(world - tcp[:3, 3], axis=1).max())
        carried = Carried(obj.name, parts, matrix_to_pose(in_tcp), np.asarray(q, float), radius)
        best = (gap, carried)
    return None if best is None else best[1]
