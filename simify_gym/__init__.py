"""Simify's arrangement environments, tasks and built-in scenes.

``import simify_gym`` registers ``Simify-Stacking``, ``Simify-Cantilever``, ``Simify-Dominoes``
and ``Simify-Scene`` with Gymnasium (through ManiSkill's registry). The scene format itself is
the layer below, :mod:`simify_scene`; its main names are handed on here for convenience.
"""

import warnings

# SAPIEN warns on import when the system has no libvulkan and falls back to its own copy. Simify
# never renders with Vulkan (the envs run with render_backend="none"; pictures are ray-cast with
# open3d), so the warning only alarms users; anything else SAPIEN says still shows.
warnings.filterwarnings("ignore", message="Failed to find system libvulkan", category=UserWarning)

from simify_gym.codec import Arrangement, ArrangementCodec  # noqa: E402
from simify_gym.env import ArrangementEnv  # noqa: E402
from simify_gym.env_config import EnvConfig  # noqa: E402
from simify_gym.env_ids import ENV_IDS  # noqa: E402
from simify_gym.rollout import SettleConfig  # noqa: E402
from simify_scene.errors import SceneError, SimulationBuildError  # noqa: E402
from simify_scene.scene_format import SceneSpec, load_scene  # noqa: E402

__all__ = [
    "ENV_IDS",
    "Arrangement",
    "ArrangementCodec",
    "ArrangementEnv",
    "EnvConfig",
    "SceneError",
    "SceneSpec",
    "SettleConfig",
    "SimulationBuildError",
    "load_scene",
]
