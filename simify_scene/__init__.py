"""The scene contract: Simify's file formats and the small tools every layer shares.

``simify-scene/1`` scene directories (:mod:`simify_scene.scene_format`, written by
:mod:`simify_scene.scene_writer`), ``simify-plan/1`` plans (:mod:`simify_scene.plan_format`),
their JSON Schemas, mesh loading and checks (:mod:`simify_scene.meshes`), pose geometry
(:mod:`simify_scene.geometry`), atomic files and JSON (:mod:`simify_scene.files`), the errors
that name a file's field (:mod:`simify_scene.errors`) and the one registry style of the project
(:mod:`simify_scene.registry`). It needs numpy, scipy, trimesh and jsonschema only: no
ManiSkill, no torch, so that reading a scene or a plan costs nothing to any package.
"""

from simify_scene.errors import FileFieldError, SceneError, SimulationBuildError
from simify_scene.plan_format import PlanError, load_plan, write_plan
from simify_scene.scene_format import SceneSpec, load_scene

__all__ = [
    "FileFieldError",
    "PlanError",
    "SceneError",
    "SceneSpec",
    "SimulationBuildError",
    "load_plan",
    "load_scene",
    "write_plan",
]
