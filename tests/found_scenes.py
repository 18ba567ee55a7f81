"""A "found" scene for tests of a reconstruction against its world: the built-in stacking scene
with its objects renamed as real2sim names them and moved a few millimetres, meshes unchanged.
"""

import json
import shutil

import numpy as np

from simify_gym.builtin import builtin_scene_dir
from simify_scene.scene_format import SceneSpec, load_scene

#: True name -> found name.
RENAME = {"camera_box": "object_1", "glass_bottle": "object_2", "tape_roll": "object_3"}


def shifted_stacking(tmp_path, shifts: dict[str, tuple[float, float, float]]) -> SceneSpec:
    """The stacking scene in ``tmp_path / "found"``, renamed, each object moved by its shift."""
    folder = tmp_path / "found"
    shutil.copytree(builtin_scene_dir("stacking"), folder)
    data = json.loads((folder / "scene.json").read_text())
    for obj in data["objects"]:
        obj["initial_pose"]["p"] = list(np.add(obj["initial_pose"]["p"], shifts[obj["name"]]))
        obj["name"] = RENAME[obj["name"]]
    (folder / "scene.json").write_text(json.dumps(data))
    return load_scene(folder)
