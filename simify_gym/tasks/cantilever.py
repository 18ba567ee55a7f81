"""Cantilever: how far the structure reaches past the support edge, never touching the table."""

from __future__ import annotations

import numpy as np

from simify_gym.tasks.base import TASKS, SettledScene, Task
from simify_scene.geometry import transform_points

_AXES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0)}


@TASKS.register("cantilever")
class Cantilever(Task):
    """Reward = reach (m) of the movable objects past the support edge; 0 if one touches the table.

    Parameters (``task.params``): ``support`` — name of the static support object; ``edge`` —
    the direction the structure grows, one of ``+x, -x, +y, -y``; ``touch_tolerance`` — a movable
    point closer than this (m) to the table top counts as touching (default 0.005).
    """

    def __init__(self, scene):
        super().__init__(scene)
        support_name = self.param("support", kind=str)
        edge = self.param("edge", kind=str)
        if edge not in _AXES:
            raise self.fail("task.params.edge", f"must be one of {sorted(_AXES)}, got {edge!r}")
        try:
            support = scene.object(support_name)
        except KeyError:
            raise self.fail("task.params.support", f"no object named {support_name!r}") from None
        if support.role != "static":
            raise self.fail(
                "task.params.support", f"object {support_name!r} must have role 'static'"
            )
        self.axis, self.sign = _AXES[edge]
        self.touch_tolerance = self.param("touch_tolerance", default=0.005)
        points = transform_points(support.initial_pose.as_array(), support.hull_vertices)
        self.edge = float(np.max(self.sign * points[:, self.axis]))

    def reward(self, settled: SettledScene) -> np.ndarray:
        """Reach beyond the edge per copy; 0 where a movable object touches the table or fell."""
        points = self.world_hulls(settled.poses)[:, self.movable_mask]  # (N, M, V, 3)
        reach = (self.sign * points[..., self.axis]).max(axis=(-1, -2)) - self.edge
        lowest = points[..., 2].min(axis=-1)  # (N, M)
        touches = (lowest < self.table_top + self.touch_tolerance) | settled.fell[
            :, self.movable_mask
        ]
        return np.where(touches.any(axis=-1), 0.0, np.maximum(reach, 0.0))
