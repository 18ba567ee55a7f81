"""Actions <-> arrangements: random-key order plus each movable object's free degrees of freedom.

An action is a flat vector in ``[-1, 1]``. For movable object ``i`` (in scene-file order) it
holds ``1 + F`` numbers: an order key, then the ``F`` free dofs of the task scaled into their
bounds. The placement order is the argsort of the keys ("random keys"), so any continuous
optimizer can search over the discrete order. Values outside ``[-1, 1]`` are clipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simify_scene.geometry import euler_to_quat, quat_to_euler
from simify_scene.plan_format import DEFAULT_DROP_GAP, check_drop_gap
from simify_scene.scene_format import DOFS, SceneSpec

_ANGLES = ("roll", "pitch", "yaw")


@dataclass(frozen=True)
class Arrangement:
    """A batch of arrangements.

    Attributes:
        order: ``(N, M)`` int; ``order[n, k]`` is the movable object placed k-th in copy n.
        poses: ``(N, M, 7)`` goal pose ``[x, y, z, qw, qx, qy, qz]`` of each movable object
            (scene-file order), in the scene frame.

    """

    order: np.ndarray
    poses: np.ndarray

    def __len__(self) -> int:
        return len(self.order)


HEIGHT_MODES = ("absolute", "drop")


class ArrangementCodec:
    """Maps flat actions to arrangements of one scene and back.

    Args:
        scene: The scene whose movable objects are arranged.
        height_mode: ``"absolute"`` (the paper's: z is the height of the object's origin, in
            the task's z bounds) or ``"drop"`` (z is a gap in ``drop_gap`` above the surface
            under the object, resolved at placement time; see :mod:`simify_gym.heights`).
        drop_gap: ``(low, high)`` range of the gap in drop mode (m); a fixed z uses ``low``.
    """

    def __init__(
        self,
        scene: SceneSpec,
        height_mode: str = "absolute",
        drop_gap: tuple[float, float] = DEFAULT_DROP_GAP,
    ):
        if height_mode not in HEIGHT_MODES:
            raise ValueError(
                f"unknown height_mode {height_mode!r}; choose one of {list(HEIGHT_MODES)}"
            )
        drop_gap = check_drop_gap(drop_gap)
        task = scene.task
        self.height_mode = height_mode
        self.free_dofs = task.free_dofs
        self.num_objects = len(scene.movable)
        self.width = 1 + len(self.free_dofs)
        self.dim = self.num_objects * self.width
        bounds = dict(task.bounds)
        if height_mode == "drop":
            bounds["z"] = drop_gap
        self.low = np.array([bounds[d][0] for d in self.free_dofs], dtype=np.float64)
        self.high = np.array([bounds[d][1] for d in self.free_dofs], dtype=np.float64)
        # Base dof values per object: task.fixed, else the object's initial pose.
        base = np.zeros((self.num_objects, len(DOFS)))
        for i, obj in enumerate(scene.movable):
            base[i, :3] = obj.initial_pose.p
            base[i, 3:] = quat_to_euler(np.asarray(obj.initial_pose.q))
            for dof, value in task.fixed.items():
                base[i, DOFS.index(dof)] = value
            if height_mode == "drop" and "z" not in self.free_dofs:
                base[i, 2] = drop_gap[0]
        self.base_dofs = base
        self.free_index = np.array([DOFS.index(d) for d in self.free_dofs], dtype=int)

    def check(self, action: np.ndarray, num_envs: int | None = None) -> np.ndarray:
        """Validate and clip a batch of actions.

        Args:
            action: ``(N, dim)`` or, for a single arrangement, ``(dim,)``.
            num_envs: If given, the batch size the caller expects.

        Returns:
            A float64 ``(N, dim)`` copy clipped to ``[-1, 1]``.

        Raises:
            ValueError: Wrong shape, or a NaN or infinite entry (its index is named).

        """
        arr = np.asarray(action, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[None]
        expected = f"({num_envs if num_envs is not None else 'N'}, {self.dim})"
        if arr.ndim != 2 or arr.shape[1] != self.dim:
            raise ValueError(f"action has shape {np.shape(action)}, expected {expected}")
        if num_envs is not None and arr.shape[0] != num_envs:
            raise ValueError(f"action has shape {np.shape(action)}, expected {expected}")
        bad = ~np.isfinite(arr)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"action contains NaN or inf (first at index {where})")
        return np.clip(arr, -1.0, 1.0)

    def decode(self, action: np.ndarray) -> Arrangement:
        """Actions to arrangements (actions are clipped to ``[-1, 1]``)."""
        arr = self.check(action).reshape(-1, self.num_objects, self.width)
        # A stable sort keeps ties (e.g. all keys clipped to 1) in file order.
        order = np.argsort(arr[..., 0], axis=-1, kind="stable")
        unit = (arr[..., 1:] + 1.0) / 2.0
        dofs = np.broadcast_to(self.base_dofs, (len(arr), *self.base_dofs.shape)).copy()
        dofs[..., self.free_index] = self.low + unit * (self.high - self.low)
        poses = np.concatenate([dofs[..., :3], euler_to_quat(dofs[..., 3:])], axis=-1)
        return Arrangement(order=order, poses=poses)

    def encode(self, arrangement: Arrangement) -> np.ndarray:
        """Arrangements to actions: evenly spaced order keys, free dofs scaled into ``[-1, 1]``.

        Free dofs outside their bounds are clipped; fixed dofs are not represented.
        """
        order = np.asarray(arrangement.order)
        poses = np.asarray(arrangement.poses, dtype=np.float64)
        n = len(order)
        keys = np.empty((n, self.num_objects))
        ranks = -1.0 + 2.0 * (np.arange(self.num_objects) + 0.5) / self.num_objects
        np.put_along_axis(keys, order, np.broadcast_to(ranks, (n, self.num_objects)), axis=-1)
        dofs = np.concatenate([poses[..., :3], quat_to_euler(poses[..., 3:])], axis=-1)
        free = dofs[..., self.free_index]
        for j, dof in enumerate(self.free_dofs):
            if dof in _ANGLES:
                # Bring angles into their bounds modulo a full turn before scaling.
                lo = self.low[j]
                free[..., j] = lo + np.mod(free[..., j] - lo, 2 * np.pi)
        unit = (free - self.low) / (self.high - self.low)
        values = np.clip(2.0 * unit - 1.0, -1.0, 1.0)
        return np.concatenate([keys[..., None], values], axis=-1).reshape(n, self.dim)
