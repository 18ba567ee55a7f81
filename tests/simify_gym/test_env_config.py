"""EnvConfig: the env's settings in one dataclass, from keywords or whole, and into workers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import simify_gym  # noqa: F401  (registers the ids)
from simify_gym.builtin import builtin_scene_dir
from simify_gym.env import ArrangementEnv
from simify_gym.env_config import EnvConfig
from simify_gym.rollout import SettleConfig


def test_keywords_split_into_the_config_and_the_rest():
    config, rest = EnvConfig.from_kwargs(
        EnvConfig(max_copies=8), {"placement_noise": 0.003, "render_mode": None}
    )
    assert config.max_copies == 8 and config.placement_noise == 0.003
    assert rest == {"render_mode": None}


def test_settle_may_be_a_dict_and_drop_gap_any_pair():
    config = EnvConfig(settle={"max_time": 1.0}, drop_gap=[0.001, 0.01])
    assert config.settle == SettleConfig(max_time=1.0)
    assert config.drop_gap == (0.001, 0.01)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("num_workers", 0, "num_workers must be a positive integer"),
        ("max_copies", 2.5, "max_copies must be a positive integer"),
        ("placement_noise", -0.01, "placement_noise and rotation_noise must be >= 0"),
        ("height_mode", "float", "unknown height_mode 'float'"),
        ("drop_gap", (0.05, 0.01), "drop_gap must satisfy 0 <= low < high"),
    ],
)
def test_bad_settings_name_the_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        EnvConfig(**{field: value})


def test_a_worker_gets_the_same_physics_on_one_cpu_process():
    config = EnvConfig(sim_backend="auto", num_workers=2, max_copies=16, max_penetration=0.01)
    worker = config.for_worker()
    assert (worker.sim_backend, worker.num_workers) == ("cpu", 1)
    assert (worker.max_copies, worker.max_penetration) == (16, 0.01)


def test_keywords_and_a_whole_config_build_the_same_env():
    settings = {"placement_noise": 0.004, "max_copies": 3, "height_mode": "drop"}
    by_keywords = gym.make("Simify-Stacking", num_envs=4, sim_backend="cpu", **settings).unwrapped
    whole = ArrangementEnv(
        builtin_scene_dir("stacking"), num_envs=4, config=EnvConfig(sim_backend="cpu", **settings)
    )
    through_gym = gym.make("Simify-Stacking", num_envs=4, config=whole.config).unwrapped
    through_gym.close()
    try:
        assert by_keywords.config == whole.config == through_gym.config
        assert whole.num_copies == 3 and whole.height_mode == "drop"
        actions = np.random.default_rng(0).uniform(-1, 1, (4, whole.codec.dim))
        rewards = []
        for env in (by_keywords, whole):
            env.reset(seed=7)
            rewards.append(env.step(actions)[1].numpy())
        np.testing.assert_array_equal(rewards[0], rewards[1])
    finally:
        by_keywords.close()
        whole.close()
