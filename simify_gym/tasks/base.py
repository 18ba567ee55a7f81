"""The task interface: a reward over the settled poses of every copy, and its score in %."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from simify_scene.errors import SceneError
from simify_scene.geometry import transform_points
from simify_scene.registry import Registry
from simify_scene.scene_format import SceneSpec

#: Task name -> :class:`Task` subclass; each task module registers its class.
TASKS: Registry[type[Task]] = Registry("task")


@dataclass(frozen=True)
class SettledScene:
    """What a reward sees after the last placement has settled, for N copies.

    Attributes:
        poses: ``(N, B, 7)`` final poses of the dynamic bodies (``scene.dynamic`` order), in the
            copy's own frame. A body that fell off the table keeps the pose it had when it fell.
        fell: ``(N, B)`` True where a body left the table.

    """

    poses: np.ndarray
    fell: np.ndarray


class Task(ABC):
    """A reward on a scene: subclasses check their parameters and compute the reward.

    Args:
        scene: The scene the task is played on.

    """

    #: The registry name, set by ``TASKS.register``.
    name: str = ""

    def __init__(self, scene: SceneSpec):
        self.scene = scene
        self.table_top = scene.table.top_z
        dynamic = scene.dynamic
        # Pad the hull vertices of every body to one length so rewards are single array ops.
        hulls = [obj.hull_vertices for obj in dynamic]
        width = max(len(h) for h in hulls)
        self.hull = np.stack(
            [np.concatenate([h, np.repeat(h[:1], width - len(h), 0)]) for h in hulls]
        )
        self.movable_mask = np.array([o.role == "movable" for o in dynamic])
        self.score_min, self.score_max = scene.task.score_range

    @abstractmethod
    def reward(self, settled: SettledScene) -> np.ndarray:
        """The task reward of each copy, shape ``(N,)``, finite."""

    @property
    def min_reward(self) -> float:
        """The reward a failed rollout gets (the bottom of the score range)."""
        return self.score_min

    def score(self, reward: np.ndarray) -> np.ndarray:
        """Reward rescaled into a task score in %, clipped to [0, 100]."""
        unit = (np.asarray(reward, dtype=np.float64) - self.score_min) / (
            self.score_max - self.score_min
        )
        return 100.0 * np.clip(unit, 0.0, 1.0)

    def rollout_scores(self, rewards: np.ndarray) -> np.ndarray:
        """Task score in % per rollout; a NaN (blown-up) rollout counts as the task minimum."""
        return self.score(np.nan_to_num(np.asarray(rewards, dtype=np.float64), nan=self.min_reward))

    def world_hulls(self, poses: np.ndarray) -> np.ndarray:
        """Hull vertices of every body moved to its pose, ``(N, B, V, 3)``."""
        return transform_points(poses, self.hull[None])

    def param(self, key: str, default=None, kind=float):
        """A task parameter from scene.json, checked, with the field named on error."""
        params = self.scene.task.params
        if key not in params:
            if default is None:
                raise SceneError(
                    self.scene.scene_file, f"task.params.{key}", "required parameter is missing"
                )
            return default
        value = params[key]
        try:
            return kind(value)
        except (TypeError, ValueError) as exc:
            raise SceneError(
                self.scene.scene_file,
                f"task.params.{key}",
                f"expected {kind.__name__}, got {value!r}",
            ) from exc

    def fail(self, field: str, reason: str) -> SceneError:
        """An error about this task's part of scene.json."""
        return SceneError(self.scene.scene_file, field, reason)
