"""Why planning failed: :class:`PlanningFailure`, what the planner's parts return instead.

It lives apart from :mod:`robot.planning` so that the planner's parts (:mod:`robot.ik`,
:mod:`robot.paths`) can return it without importing the planner that composes them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

#: What the robot's own bodies are called in collision pairs (mplib's Panda model).
ROBOT_PREFIX = "panda_"


@dataclass(frozen=True)
class PlanningFailure:
    """Why nothing could be planned.

    Attributes:
        reason: Human-readable cause.
        segment: The motion segment being planned (see ``robot.trajectory.SEGMENTS``), if any.
        stage: The stage reached; planning failures are always ``"planning"``.
        collisions: The colliding pairs ``"a-b"`` where a path was blocked, if any.
        grasp_independent: No other grasp or base pose changes it: the held object's own way
            down to its goal is blocked (see :meth:`held_object_blocked`).
    """

    reason: str
    segment: str | None = None
    stage: str = "planning"
    collisions: tuple[str, ...] = ()
    grasp_independent: bool = False

    def held_object_blocked(self, held_name: str) -> bool:
        """Whether only the held object collides, and only with the world (no arm link).

        The object's pose along a straight line of the hand above its goal is the goal's,
        whichever grasp holds it and wherever the arm stands.
        """
        pairs = [pair.split("-", 1) for pair in self.collisions]
        return bool(pairs) and all(
            len(p) == 2 and p[1] == held_name and not p[0].startswith(ROBOT_PREFIX) for p in pairs
        )

    def as_segment(self, segment: str) -> PlanningFailure:
        """The same failure, in ``segment``."""
        return replace(self, segment=segment)

    def __str__(self) -> str:
        seg = f" ({self.segment})" if self.segment else ""
        return f"{self.stage}{seg}: {self.reason}"
