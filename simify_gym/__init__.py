"""Simify's scene format, arrangement environments and tasks.

``import simify_gym`` registers ``Simify-Stacking``, ``Simify-Cantilever``, ``Simify-Dominoes``
and ``Simify-Scene`` with Gymnasium (through ManiSkill's registry).
"""

from simify_gym.codec import Arrangement, ArrangementCodec
from simify_gym.env import ArrangementEnv
from simify_gym.errors import SceneError, SimulationBuildError
from simify_gym.registration import ENV_IDS
from simify_gym.rollout import SettleConfig
from simify_gym.scene_format import SceneSpec, load_scene

__all__ = [
    "ENV_IDS",
    "Arrangement",
    "ArrangementCodec",
    "ArrangementEnv",
    "SceneError",
    "SceneSpec",
    "SettleConfig",
    "SimulationBuildError",
    "load_scene",
]
