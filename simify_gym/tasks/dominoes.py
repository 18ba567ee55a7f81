"""Dominoes: how far the target moved from where it stood."""

from __future__ import annotations

import numpy as np

from simify_gym.geometry import transform_points
from simify_gym.tasks.base import SettledScene, Task


class Dominoes(Task):
    """Reward = distance (m) the target's centre of mass moved from its initial position.

    The scene needs exactly one object with role ``target``.
    """

    name = "dominoes"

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

    def reward(self, settled: SettledScene) -> np.ndarray:
        """Target displacement per copy."""
        pose = settled.poses[:, self.index]  # (N, 7)
        com = transform_points(pose, self.com_local[None])[:, 0]
        return np.linalg.norm(com - self.com_initial, axis=-1)
