"""What the planner hands to a driver: timed joint trajectories, one per motion segment.

Conventions shared by ``robot``: joint order is the Panda's ``panda_joint1..7``; positions in rad,
times in s; the gripper is a separate command per segment (width of the opening in m, 0.08 wide
open); poses are ``[x, y, z, qw, qx, qy, qz]`` in the scene's world frame (table top at z = 0) with
the robot base at ``base_pose``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: The stages an object goes through, in order; a failure is reported as the stage reached.
STAGES = ("planning", "grasp", "transfer", "placement")
#: Motion segments of one pick-and-place, in order.
SEGMENTS = (
    "approach",
    "grasp",
    "lift",
    "transfer",
    "pre_place",
    "descent",  # guarded: stops when the measured contact force passes a threshold
    "release",
    "retreat",
)
PANDA_DOF = 7
GRIPPER_OPEN = 0.08  # m, the Panda hand's full opening


@dataclass
class TimedTrajectory:
    """A joint trajectory sampled at fixed times.

    Attributes:
        times: ``(T,)`` increasing times from 0 (s).
        qpos: ``(T, 7)`` joint positions (rad).
        qvel: ``(T, 7)`` joint velocities (rad/s).
        qacc: ``(T, 7)`` joint accelerations (rad/s^2).
    """

    times: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    qacc: np.ndarray

    @property
    def duration(self) -> float:
        """Length in seconds."""
        return float(self.times[-1]) if len(self.times) else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready lists."""
        return {k: np.asarray(getattr(self, k)).tolist() for k in ("times", "qpos", "qvel", "qacc")}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TimedTrajectory:
        """Inverse of :meth:`to_dict`."""
        return cls(
            **{k: np.asarray(data[k], dtype=np.float64) for k in ("times", "qpos", "qvel", "qacc")}
        )


@dataclass
class Segment:
    """One motion of a pick-and-place.

    Attributes:
        name: One of :data:`SEGMENTS`.
        trajectory: The timed arm motion (may be empty for a gripper-only segment).
        gripper: Gripper opening to command at the end of the segment (m), or None to keep it.
        guarded: Stop early when the contact force passes ``force_threshold`` (N).
        force_threshold: See ``guarded``.
    """

    name: str
    trajectory: TimedTrajectory | None
    gripper: float | None = None
    guarded: bool = False
    force_threshold: float = 10.0


@dataclass
class ObjectMotion:
    """Everything needed to move one object of the plan."""

    object_name: str
    grasp_pose: np.ndarray  # (7,) gripper TCP pose at the pick, world frame
    place_pose: np.ndarray  # (7,) gripper TCP pose at the place, world frame
    segments: list[Segment] = field(default_factory=list)
