"""Dominoes: how far the target moved from where it stood."""

from __future__ import annotations

import numpy as np

from simify_gym.tasks.base import TASKS, SettledScene, Task
from simify_scene.geometry import transform_points


@TASKS.register("dominoes")
class Dominoes(Task):
    """Reward = distance (m) the target's centre of mass moved, up to a saturation distance.

    The scene needs exactly one object with role ``target``. ``task.params.saturation`` (m,
    default: the top of the score range) caps the reward: a target knocked over has done its
    job, and an uncapped distance would make a search prefer targets launched across the
    room (by objects placed inside each other) over ones reliably toppled.
    """

    def __init__(self, scene):
        super().__init__(scene)
        targets = scene.by_role("target")
        if len(targets) != 1:
            raise self.fail(
                "objects", f"dominoes needs exactly one 'target' object, found {len(targets)}"
            )
        target = targets[0]
        self.index = len(scene.movable)  # targets follow the movable objects in scene.dynamic
        if target.center_of_mass is not None:
            self.com_local = np.asarray(target.center_of_mass, dtype=np.float64)
        else:
            self.com_local = np.asarray(target.visual.convex_hull.center_mass, dtype=np.float64)
        self.com_initial = transform_points(target.initial_pose.as_array(), self.com_local[None])[0]
        self.saturation = self.param("saturation", default=scene.task.score_range[1])
        if not self.saturation > 0:
            raise self.fail("task.params.saturation", f"must be > 0, got {self.saturation}")

    def reward(self, settled: SettledScene) -> np.ndarray:
        """Target displacement per copy."""
        pose = settled.poses[:, self.index]  # (N, 7)
        com = transform_points(pose, self.com_local[None])[:, 0]
        return np.minimum(np.linalg.norm(com - self.com_initial, axis=-1), self.saturation)
