"""Placements that start inside another body are rejected (the pop-out exploit)."""

import numpy as np
import pytest

from simify_gym import Arrangement
from simify_gym.builtin import builtin_scene_dir
from simify_gym.penetration import PenetrationCheck
from simify_scene.scene_format import load_scene
from tests.conftest import SIDE_X, UP
from tests.simify_gym.test_env import exact

TARGET_X = 0.56  # the tea bottle (r = 3 cm) stands there; the tall bottle has r = 3.5 cm
ON_PILE = [0.0, 0.0, 0.10 + 0.14 + 0.003, *UP]  # tall bottle upright on the book pile


@pytest.fixture(scope="module")
def dominoes():
    scene = load_scene(builtin_scene_dir("dominoes"))
    return scene, np.stack([o.initial_pose.as_array() for o in scene.dynamic])


@pytest.mark.parametrize(
    ("position", "deep"),
    [
        ([TARGET_X, 0.0, 0.14], True),  # tall bottle around the target
        ([0.30, 0.30, 0.12], True),  # 2 cm into the table
        ([0.30, 0.30, 0.139], False),  # 1 mm into the table: within tolerance
        ([TARGET_X - 0.066, 0.0, 0.141], False),  # touching the target's side
        ([TARGET_X - 0.035, 0.0, 0.141], True),  # 3 cm into its side
        ([0.0, 0.0, 0.15], True),  # inside the static book pile
        ([0.3, 0.0, 0.5], False),  # in the air
    ],
)
def test_depth_of_known_placements(dominoes, position, deep):
    scene, initial = dominoes
    check = PenetrationCheck(scene, tolerance=0.02)
    present = np.array([[False, False, True]])  # only the target stands
    goals = np.array([[*position, *UP]])
    depth = check.depth(np.array([0]), goals, initial[None], present)
    assert check.rejects(np.array([0]), goals, initial[None], present)[0] == deep
    assert (depth[0] > 0.02) == deep


def test_absent_bodies_are_ignored(dominoes):
    scene, initial = dominoes
    check = PenetrationCheck(scene)
    goals = np.array([[TARGET_X, 0.0, 0.14, *UP]])
    gone = np.array([[False, False, False]])  # the target fell off the table
    assert check.depth(np.array([0]), goals, initial[None], gone)[0] == 0.0


def test_bad_tolerance():
    scene = load_scene(builtin_scene_dir("dominoes"))
    with pytest.raises(ValueError, match="tolerance"):
        PenetrationCheck(scene, tolerance=-0.01)


@pytest.mark.parametrize("max_penetration", [0.02, None])
def test_env_fails_placements_inside_the_target(max_penetration):
    env = exact("Simify-Dominoes", 2, max_penetration=max_penetration)
    env.reset(seed=0)
    inside = [[TARGET_X, 0.0, 0.14, *UP], [0.70, 0.0, 0.041, *SIDE_X]]
    fine = [ON_PILE, [0.70, 0.0, 0.041, *SIDE_X]]
    arrangement = Arrangement(order=np.array([[0, 1], [0, 1]]), poses=np.array([inside, fine]))
    _, reward, _, _, info = env.step(env.encode(arrangement))
    rejected = info["rejected"].numpy()
    if max_penetration is None:
        assert not rejected.any()
        assert reward[0].item() > 0.01  # the target is pushed out of the bottle
    else:
        assert rejected.tolist() == [True, False]
        assert info["failed"].numpy().tolist() == [True, False]
        assert reward[0].item() == env.task.min_reward
    assert reward[1].item() < 0.003  # the clean copy is unaffected
    env.close()
