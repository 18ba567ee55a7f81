"""The project's errors about its inputs: a file's field, a scene, a simulation build."""

from __future__ import annotations


class FileFieldError(ValueError):
    """Bad input in a file: the message names the file, the field and the reason.

    Attributes:
        file: The offending file.
        field: The JSON path of the offending field (such as ``objects[2].initial_pose.q``),
            or ``"-"`` for the file as a whole.
        reason: What is wrong.
    """

    def __init__(self, file: object, field: str, reason: str):
        self.file = str(file)
        self.field = field or "-"
        self.reason = reason
        super().__init__(f"{self.file}: {self.field}: {reason}")


class SceneError(FileFieldError):
    """A scene directory that cannot be loaded."""


class SimulationBuildError(RuntimeError):
    """The physics scene could not be built as the scene file describes it."""
