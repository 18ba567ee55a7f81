"""Errors raised by simify_gym."""

from __future__ import annotations


class SceneError(ValueError):
    """A scene directory that cannot be loaded.

    The message always names the file, the field (a JSON path such as
    ``objects[2].initial_pose.q``) and the reason, so a user can fix the input.

    Attributes:
        file: The offending file.
        field: The JSON path of the offending field, or ``"-"`` for the file as a whole.
        reason: What is wrong.

    """

    def __init__(self, file: object, field: str, reason: str):
        self.file = str(file)
        self.field = field or "-"
        self.reason = reason
        super().__init__(f"{self.file}: {self.field}: {reason}")


class SimulationBuildError(RuntimeError):
    """The physics scene could not be built as the scene file describes it."""
