"""What the executor perceives of an object's pose: the driver's, optionally with pose noise.

A real arm gets object poses from a pose estimate, which is off by about as much as the
placement noise a plan's expected score averages over (``plan.json``'s ``placement_noise``).
:class:`NoisyPoses` models that: each time a pose is perceived it is perturbed by Gaussian noise
— a position offset with ``position_std`` per axis (m) and a world-frame rotation vector with
``rotation_std`` per axis (rad), applied as the optimiser applies its placement noise
(:func:`simify_gym.geometry.perturb_poses`) — from a seeded generator, so a run replays exactly. The
driver, and the simulation behind it, keep the true poses.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from simify_gym.geometry import perturb_poses


def plan_noise(plan: dict[str, Any]) -> tuple[float, float]:
    """The plan's placement noise ``(position_std m, rotation_std rad)``."""
    noise = plan["placement_noise"]
    return float(noise["position_std"]), float(noise["rotation_std"])


def parse_perception_noise(text: str | None, plan: dict[str, Any]) -> tuple[float, float] | None:
    """``--perception-noise``: None/``off`` (off), ``plan`` or ``POS_STD,ROT_STD`` (m, rad)."""
    if text is None or text.strip().lower() in ("", "off", "none"):
        return None
    if text.strip().lower() == "plan":
        return plan_noise(plan)
    try:
        pos, rot = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(
            f"--perception-noise must be 'plan' or POS_STD,ROT_STD (m, rad), got {text!r}"
        ) from None
    if not (pos >= 0 and rot >= 0):
        raise ValueError(f"--perception-noise stds must be >= 0, got {text!r}")
    return pos, rot


class NoisyPoses:
    """A pose source: ``source(name)``'s pose plus Gaussian pose-estimate noise, seeded.

    Args:
        source: The true pose of an object, ``[x, y, z, qw, qx, qy, qz]`` (a driver's
            ``object_pose``).
        position_std: Std of the position error per axis (m).
        rotation_std: Std of the rotation error per axis (rad, a world-frame rotation vector).
        seed: Seed of the noise; every call draws fresh noise from it.
    """

    def __init__(
        self,
        source: Callable[[str], np.ndarray],
        position_std: float,
        rotation_std: float,
        seed: int = 0,
    ):
        self.source = source
        self.position_std = float(position_std)
        self.rotation_std = float(rotation_std)
        self.rng = np.random.default_rng(seed)

    def __call__(self, name: str) -> np.ndarray:
        """The perceived pose ``[x, y, z, qw, qx, qy, qz]`` of ``name`` (fresh noise)."""
        noise = self.rng.standard_normal(6)
        noise[:3] *= self.position_std
        noise[3:] *= self.rotation_std
        pose = perturb_poses(self.source(name), noise)
        pose[3:] /= np.linalg.norm(pose[3:])
        return pose
