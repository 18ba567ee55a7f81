"""Every env id's search config is complete and usable, as ``simify optimize`` reads it."""

import dataclasses

import numpy as np
import pytest

from optim.validation import round_sizes
from simify.search_configs import SEARCH_CONFIGS, SearchConfig, search_config
from simify_gym.builtin import builtin_scene_dir
from simify_gym.codec import HEIGHT_MODES
from simify_gym.env_ids import ENV_IDS
from simify_gym.penetration import PenetrationCheck
from simify_scene.scene_format import load_scene
from tests.conftest import UP
from tests.simify_gym.test_penetration import TARGET_X


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_env_id_has_a_usable_config(env_id):
    config = search_config(env_id)
    assert isinstance(config, SearchConfig)
    assert config.num_envs >= 2 and config.generations >= 1
    assert config.height_mode in HEIGHT_MODES
    low, high = config.drop_gap
    assert 0 <= low < high <= 0.1  # the codec's condition; a gap over 10 cm is a throw
    sizes = round_sizes(
        config.validation_candidates, config.validation_repeats, config.validation_rounds
    )
    assert sizes[0][0] == config.validation_candidates
    # The rounds spend the one-round budget, never more.
    assert sum(n * r for n, r in sizes) <= config.validation_candidates * config.validation_repeats
    assert set(config.to_dict()) == {f.name for f in dataclasses.fields(SearchConfig)}


def test_only_registered_ids_have_configs_and_each_says_why():
    assert set(SEARCH_CONFIGS) <= set(ENV_IDS)
    defaults = SearchConfig()
    for env_id, config in SEARCH_CONFIGS.items():
        changed = [
            f.name
            for f in dataclasses.fields(SearchConfig)
            if f.name != "why" and getattr(config, f.name) != getattr(defaults, f.name)
        ]
        assert not changed or config.why, f"{env_id} changes {changed} without saying why"
    assert search_config("Simify-Scene") == defaults  # a scene of no known task: the defaults
    assert search_config("Simify-Scene", "juggling") == defaults


@pytest.mark.parametrize("task", ["stacking", "cantilever", "dominoes"])
def test_a_scene_directory_is_searched_with_its_tasks_config(task):
    builtin = search_config(f"Simify-{task.capitalize()}")
    assert search_config("Simify-Scene", task) == builtin


@pytest.mark.parametrize(("inside", "rejected"), [(0.0, False), (0.01, True)])
def test_dominoes_goals_may_not_start_inside_the_target(inside, rejected):
    # Dominoes drops its objects onto the target, so a goal 1 cm into it is a push no arm
    # can make: its config refuses it where the default tolerance (2 cm) lets it pass.
    scene = load_scene(builtin_scene_dir("dominoes"))
    initial = np.stack([o.initial_pose.as_array() for o in scene.dynamic])
    present = np.array([[False, False, True]])  # only the target (a 3 cm tea bottle) stands
    touching = TARGET_X - 0.065 - 0.001  # the tall bottle (3.5 cm) beside it, 1 mm apart
    goals = np.array([[touching + inside, 0.0, 0.141, *UP]])
    tolerances = {
        "dominoes": search_config("Simify-Dominoes").max_penetration,
        "default": SearchConfig().max_penetration,
    }
    for name, tolerance in tolerances.items():
        check = PenetrationCheck(scene, tolerance=tolerance)
        refused = check.rejects(np.array([0]), goals, initial[None], present)[0]
        assert refused == (rejected and name == "dominoes"), name
