"""Pairing a reconstruction's objects with its world's, and moving poses between their frames."""

import numpy as np
import pytest

from simify_gym.builtin import builtin_scene_dir
from simify_scene.correspondence import MATCH_GATE, match_scenes
from simify_scene.geometry import euler_to_quat, pose_to_matrix
from simify_scene.scene_format import load_scene
from tests.found_scenes import RENAME, shifted_stacking


@pytest.fixture(scope="module")
def truth():
    return load_scene(builtin_scene_dir("stacking"))


def test_objects_pair_by_position_and_far_ones_stay_unmatched(tmp_path, truth):
    shifts = {"camera_box": (0.01, 0.0, 0.0), "glass_bottle": (0.0, -0.02, 0.0),
              "tape_roll": (MATCH_GATE + 0.01, 0.0, 0.0)}  # fmt: skip
    pairing = match_scenes(shifted_stacking(tmp_path, shifts), truth)
    assert pairing.pairs == {"object_1": "camera_box", "object_2": "glass_bottle"}
    assert pairing.distances["object_2"] == pytest.approx(0.02)
    assert pairing.unmatched_found == ["object_3"] and pairing.unmatched_true == ["tape_roll"]
    assert not pairing.complete
    with pytest.raises(KeyError, match="object_3"):
        pairing.to_true("object_3", np.array([0, 0, 0, 1, 0, 0, 0.0]))


def test_a_pose_moves_between_frames_with_the_objects_offset(tmp_path, truth):
    shift = np.array([0.004, -0.003, 0.002])
    found = shifted_stacking(tmp_path, {n: tuple(shift) for n in RENAME})
    pairing = match_scenes(found, truth)
    assert pairing.complete
    start = found.object("object_2").initial_pose.as_array()
    np.testing.assert_allclose(
        pairing.to_true("object_2", start), truth.object("glass_bottle").initial_pose.as_array(),
        atol=1e-9,
    )  # fmt: skip
    # a goal lying on its side: the true frame is the found one moved by -shift, turned along
    goal = np.array([0.1, 0.2, 0.3, *euler_to_quat(np.array([np.pi / 2, 0.0, 0.4]))])
    moved = pairing.to_true("object_2", goal)
    expected = goal[:3] + pose_to_matrix(goal)[:3, :3] @ -shift
    np.testing.assert_allclose(moved[:3], expected, atol=1e-9)
    np.testing.assert_allclose(np.abs(moved[3:] @ goal[3:]), 1.0, atol=1e-9)
    np.testing.assert_allclose(pairing.to_found("object_2", moved), goal, atol=1e-9)
    stack = np.stack([goal, start])
    assert pairing.to_true("object_2", stack).shape == (2, 7)
    assert pairing.true_name("object_2") == "glass_bottle"
