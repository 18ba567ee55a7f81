"""Stacking: the height of the highest point above the table."""

from __future__ import annotations

import numpy as np

from simify_gym.tasks.base import TASKS, SettledScene, Task


@TASKS.register("stacking")
class Stacking(Task):
    """Reward = height (m) of the highest point of any dynamic body above the table top.

    Bodies that fell off the table do not count.
    """

    def reward(self, settled: SettledScene) -> np.ndarray:
        """Highest point above the table per copy."""
        top = self.world_hulls(settled.poses)[..., 2].max(axis=-1)  # (N, B)
        top = np.where(settled.fell, -np.inf, top)
        return np.maximum(top.max(axis=-1) - self.table_top, 0.0)
