"""Task rewards, one per module, and their registry."""

from __future__ import annotations

from simify_gym.errors import SceneError
from simify_gym.tasks.base import SettledScene, Task
from simify_gym.tasks.cantilever import Cantilever
from simify_gym.tasks.dominoes import Dominoes
from simify_gym.tasks.stacking import Stacking

TASKS: dict[str, type[Task]] = {cls.name: cls for cls in (Stacking, Cantilever, Dominoes)}


def make_task(scene) -> Task:
    """The task named by ``scene.task.name``, checked against the scene."""
    cls = TASKS.get(scene.task.name)
    if cls is None:
        raise SceneError(
            scene.scene_file,
            "task.name",
            f"unknown task {scene.task.name!r}; known: {sorted(TASKS)}",
        )
    return cls(scene)


__all__ = ["TASKS", "SettledScene", "Task", "make_task", "Cantilever", "Dominoes", "Stacking"]
