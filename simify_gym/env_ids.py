"""Registered env ids: the three built-in scenes and ``Simify-Scene`` for any scene directory.

Each id is registered twice in one call (:func:`register`): with ManiSkill, so that
``gym.make(id, ...)`` builds it, and in :data:`ENVS`, the project's registry of env ids, from
which :data:`ENV_IDS` is read.
"""

from __future__ import annotations

from mani_skill.utils.registration import register_env

from simify_gym.builtin import builtin_scene_dir
from simify_gym.env import ArrangementEnv
from simify_scene.registry import Registry

#: Env id -> env class.
ENVS: Registry[type[ArrangementEnv]] = Registry("env id")


def register(env_id: str, cls: type[ArrangementEnv]) -> type[ArrangementEnv]:
    """Register ``cls`` as ``env_id`` with ManiSkill (for ``gym.make``) and in :data:`ENVS`."""
    return ENVS.register(env_id, register_env(env_id)(cls))


class SceneArrangementEnv(ArrangementEnv):
    """Arrangement search on a scene directory: ``gym.make("Simify-Scene", scene=DIR)``."""

    def __init__(self, scene=None, **kwargs):
        if scene is None:
            raise TypeError(
                'Simify-Scene needs scene=DIR, e.g. gym.make("Simify-Scene", scene="my_scene/")'
            )
        super().__init__(scene=scene, **kwargs)


def _builtin(env_id: str, scene_name: str) -> type[ArrangementEnv]:
    def __init__(self, **kwargs):
        if "scene" in kwargs:
            raise TypeError(f"{env_id} uses its built-in scene; use Simify-Scene for scene=DIR")
        ArrangementEnv.__init__(self, scene=builtin_scene_dir(scene_name), **kwargs)

    cls = type(
        f"{scene_name.capitalize()}Env",
        (ArrangementEnv,),
        {
            "__init__": __init__,
            "__doc__": f"The built-in {scene_name} scene ({env_id}).",
            "__module__": __name__,
        },
    )
    return register(env_id, cls)


StackingEnv = _builtin("Simify-Stacking", "stacking")
CantileverEnv = _builtin("Simify-Cantilever", "cantilever")
DominoesEnv = _builtin("Simify-Dominoes", "dominoes")
register("Simify-Scene", SceneArrangementEnv)

#: Every registered id, in registration order.
ENV_IDS: tuple[str, ...] = ENVS.names()
