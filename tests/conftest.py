from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from simify_gym import Arrangement
from simify_gym.builtin import builtin_scene_dir

UP = [1.0, 0.0, 0.0, 0.0]
SIDE_X = [0.7071068, 0.7071068, 0.0, 0.0]  # 90 degrees about x
YAW_90 = [0.7071068, 0.0, 0.0, 0.7071068]  # 90 degrees about z

# Movable objects in scene.json order: camera_box, glass_bottle, tape_roll.
TOWER_ORDER = [2, 0, 1]
TOWER_POSES = [
    [0.0, 0.0, 0.05 + 0.045 + 0.002, *UP],  # camera box flat on the tape
    [0.0, 0.0, 0.05 + 0.09 + 0.11 + 0.003, *UP],  # bottle upright on the box
    [0.0, 0.0, 0.026, *UP],  # tape flat on the table
]
TOWER_HEIGHT = 0.05 + 0.09 + 0.22


def tile(order, poses, n) -> Arrangement:
    """The same arrangement n times."""
    return Arrangement(
        order=np.tile(np.asarray(order), (n, 1)), poses=np.tile(np.asarray(poses), (n, 1, 1))
    )


@pytest.fixture
def tower():
    return lambda n: tile(TOWER_ORDER, TOWER_POSES, n)


# --- writable copies of the shipped scenes --------------------------------------------------
class SceneCopy:
    """A writable copy of a shipped scene: edit ``data`` and call ``save``."""

    def __init__(self, root: Path):
        self.root = root
        self.file = root / "scene.json"
        self.data = json.loads(self.file.read_text())

    def save(self) -> SceneCopy:
        self.file.write_text(json.dumps(self.data, indent=2))
        return self

    def obj(self, index: int) -> dict:
        return self.data["objects"][index]


@pytest.fixture
def copy_scene(tmp_path):
    def make(name: str = "dominoes") -> SceneCopy:
        root = tmp_path / name
        shutil.copytree(builtin_scene_dir(name), root)
        return SceneCopy(root)

    return make


@pytest.fixture
def dominoes(copy_scene) -> SceneCopy:
    return copy_scene("dominoes")
