"""Why planning failed: :class:`PlanningFailure`, what the planner's parts return instead.

It lives apart from :mod:`robot.planning` so that the planner's parts (:mod:`robot.ik`,
:mod:`robot.paths`) can return it without importing the planner that composes them.
"""

from __future__ import annotations

from dataclasses import dataclass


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
