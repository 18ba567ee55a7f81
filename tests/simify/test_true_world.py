"""A plan of a reconstruction scored in its true world: goals moved into the true frames."""

import json

import numpy as np
import pytest

from simify.cli import main
from simify.true_world import score_in_world, world_goals
from simify_gym.builtin import builtin_scene_dir
from simify_scene.correspondence import match_scenes
from simify_scene.scene_format import load_scene
from tests.found_scenes import RENAME, shifted_stacking

SHIFTS = {"camera_box": (0.003, -0.002, 0.0), "glass_bottle": (-0.002, 0.003, 0.004),
          "tape_roll": (0.0, 0.004, 0.0)}  # fmt: skip


@pytest.fixture(scope="module")
def searched(tmp_path_factory):
    """A short search in the found scene (drop heights, the stacking config) and its pairing."""
    tmp = tmp_path_factory.mktemp("true_world")
    found = shifted_stacking(tmp, SHIFTS)
    out = tmp / "search"
    argv = ["optimize", "Simify-Scene", "--scene", str(found.root), "--out", str(out),
            "--num-envs", "32", "--generations", "2", "--validation-candidates", "8",
            "--processes", "1"]  # fmt: skip
    assert main(argv) == 0
    plan = json.loads((out / "plan.json").read_text())
    truth = load_scene(builtin_scene_dir("stacking"))
    return plan, match_scenes(found, truth), found


def test_goals_move_into_the_true_frames_with_the_drop_gaps(searched):
    plan, pairing, found = searched
    assert plan["height_mode"] == "drop"
    names, poses = world_goals(plan, pairing)
    assert names == [RENAME_BACK[o["name"]] for o in plan["objects"]]
    for obj, pose in zip(plan["objects"], poses):
        goal = np.array([*obj["goal_pose"]["p"], *obj["goal_pose"]["q"]])
        moved = pairing.to_true(obj["name"], goal)
        np.testing.assert_allclose(pose[:2], moved[:2], atol=1e-9)
        np.testing.assert_allclose(pose[3:], moved[3:], atol=1e-9)
        low, high = plan["drop_gap"]
        assert low - 1e-9 <= pose[2] <= high + 1e-9  # a gap, not the found goal's height


def test_the_true_score_of_a_plan_whose_meshes_are_true_is_its_own(searched):
    plan, pairing, found = searched
    true = score_in_world(plan, pairing, builtin_scene_dir("stacking"), repeats=64, num_envs=32)
    assert true["rollouts"] == 64
    # the same meshes a few mm apart: the true world scores what the search expected
    assert abs(true["task_score_mean"] - plan["expected"]["task_score_mean"]) < 12.0
    assert true["task_score_mean"] > 20.0


def test_a_plan_with_an_object_the_world_lacks_is_refused(searched):
    plan, pairing, found = searched
    lost = match_scenes(found, pairing.truth, gate=0.0038)  # the tape roll moved 4 mm
    assert lost.unmatched_found == ["object_3"]
    with pytest.raises(ValueError, match="object_3"):
        world_goals(plan, lost)


RENAME_BACK = {v: k for k, v in RENAME.items()}
