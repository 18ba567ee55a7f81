"""Task rewards, one per module, and their registry (:data:`TASKS`)."""

from __future__ import annotations

from simify_gym.tasks.base import TASKS, SettledScene, Task
from simify_gym.tasks.cantilever import Cantilever
from simify_gym.tasks.dominoes import Dominoes
from simify_gym.tasks.stacking import Stacking
from simify_scene.errors import SceneError


def make_task(scene) -> Task:
    """The task named by ``scene.task.name``, its parameters checked against the scene.

    Raises:
        SceneError: An unknown task name (the message lists the known ones) or a bad
            parameter, naming ``scene.json`` and the field.
    """
    if scene.task.name not in TASKS:
        raise SceneError(
            scene.scene_file,
            "task.name",
            f"unknown task {scene.task.name!r}; known: {sorted(TASKS)}",
        )
    return TASKS.make(scene.task.name, scene)


__all__ = ["TASKS", "SettledScene", "Task", "make_task", "Cantilever", "Dominoes", "Stacking"]
