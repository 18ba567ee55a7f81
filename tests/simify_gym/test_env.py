"""The arrangement envs: Gymnasium API, codec, known rewards, batching, seeding, bad input.

``SIMIFY_TEST_SIM_BACKEND=gpu`` runs the envs these tests make on the GPU backend (default
``cpu``; ``benchmarks/gpu_check.py`` sets it on a GPU machine). Tests marked with the ``bodies``
parameter also run their rollouts through ``GpuBodies`` over the fake GPU scene of
``fake_gpu_scene.py``, on the CPU.
"""

import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper
from scipy import stats

import simify_gym
from simify_gym import Arrangement
from simify_gym.builtin import builtin_scene_dir
from tests.conftest import SIDE_X, TOWER_HEIGHT, UP, YAW_90, tile
from tests.simify_gym.fake_gpu_scene import fake_gpu_bodies

BUILTIN_IDS = ["Simify-Stacking", "Simify-Cantilever", "Simify-Dominoes"]
#: The backend of the envs made here (not of those that name one).
TEST_BACKEND = os.environ.get("SIMIFY_TEST_SIM_BACKEND", "cpu")
#: Body-state backends of a CPU-built env: ``CpuBodies``, or ``GpuBodies`` on the fake scene.
BODIES = ["cpu", "fake-gpu"]


def make(env_id, bodies="cpu", **kwargs):
    if env_id == "Simify-Scene":
        kwargs.setdefault("scene", str(builtin_scene_dir("cantilever")))
    if bodies == "fake-gpu":
        kwargs.update(sim_backend="cpu", bodies_factory=fake_gpu_bodies)
    kwargs.setdefault("sim_backend", TEST_BACKEND)
    return gym.make(env_id, **kwargs)


def exact(env_id, n, bodies="cpu", **kwargs):
    """An env without placement noise, unwrapped."""
    return make(
        env_id, bodies, num_envs=n, placement_noise=0.0, rotation_noise=0.0, **kwargs
    ).unwrapped


def test_all_ids_are_registered():
    assert set(simify_gym.ENV_IDS) == set(BUILTIN_IDS) | {"Simify-Scene"}
    for env_id in simify_gym.ENV_IDS:
        assert env_id in gym.registry


@pytest.mark.parametrize("env_id", simify_gym.ENV_IDS)
def test_check_env(env_id):
    env = CPUGymWrapper(make(env_id, num_envs=1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # The close check re-makes the env through ManiSkill's TimeLimitWrapper, which gym
        # cannot rebuild; closing twice is tested below instead.
        check_env(env, skip_render_check=True, skip_close_check=True)
    env.close()
    env.close()


@pytest.mark.parametrize("env_id", simify_gym.ENV_IDS)
@pytest.mark.parametrize("num_envs", [1, 64])
def test_make_reset_step(env_id, num_envs):
    env = make(env_id, num_envs=num_envs)
    base = env.unwrapped
    obs, info = env.reset(seed=3)
    assert obs.shape == (num_envs, len(base.scene_spec.dynamic) * 7)
    assert env.action_space.shape == (num_envs, base.codec.dim)
    action = env.action_space.sample()
    obs, reward, terminated, truncated, info = env.step(action)
    assert reward.shape == (num_envs,)
    assert torch.isfinite(reward).all()
    assert terminated.all() and not truncated.any()
    score = info["task_score"]
    assert score.shape == (num_envs,) and (score >= 0).all() and (score <= 100).all()
    for key in ("settled", "failed"):
        assert info[key].shape == (num_envs,) and info[key].dtype == torch.bool
    assert info["final_poses"].shape == (num_envs, len(base.scene_spec.dynamic), 7)
    env.close()


@pytest.mark.parametrize("env_id", BUILTIN_IDS)
def test_decode_encode_round_trip(env_id):
    env = make(env_id, num_envs=1).unwrapped
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (32, env.codec.dim))
    first = env.decode(actions)
    again = env.decode(env.encode(first))
    np.testing.assert_array_equal(again.order, first.order)
    np.testing.assert_allclose(again.poses[..., :3], first.poses[..., :3], atol=1e-9)
    # q and -q are one rotation.
    dots = np.abs(np.sum(again.poses[..., 3:] * first.poses[..., 3:], axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    # The free dofs survive encode(decode(x)); only the keys are re-spaced.
    width = env.codec.width
    re = env.encode(first).reshape(32, -1, width)
    np.testing.assert_allclose(re[..., 1:], actions.reshape(32, -1, width)[..., 1:], atol=1e-9)
    env.close()


def test_decode_maps_bounds_and_fixed_dofs():
    env = make("Simify-Dominoes", num_envs=1).unwrapped
    task = env.scene_spec.task
    low = env.decode(-np.ones(env.codec.dim))
    high = env.decode(np.ones(env.codec.dim))
    for j, dof in enumerate(("x", "y", "z")):
        np.testing.assert_allclose(low.poses[0, :, j], task.bounds[dof][0])
        np.testing.assert_allclose(high.poses[0, :, j], task.bounds[dof][1])
    # Orientation is not free in dominoes: the can keeps lying on its side.
    can = [o.name for o in env.scene_spec.movable].index("tin_can")
    initial = env.scene_spec.movable[can].initial_pose.as_array()[3:]
    np.testing.assert_allclose(low.poses[0, can, 3:], initial, atol=1e-6)
    w, x, y, z = initial  # the can's axis (its local z) must lie flat
    axis_z = 1 - 2 * (x * x + y * y)
    assert abs(axis_z) < 1e-6
    env.close()


def test_order_is_the_argsort_of_keys():
    env = make("Simify-Stacking", num_envs=1).unwrapped
    action = np.zeros(env.codec.dim)
    action[:: env.codec.width] = [0.5, -0.9, 0.1]  # keys of box, bottle, tape
    np.testing.assert_array_equal(env.decode(action).order[0], [1, 2, 0])
    env.close()


def test_out_of_range_actions_are_clipped():
    env = make("Simify-Stacking", num_envs=1).unwrapped
    action = np.full(env.codec.dim, 0.3)
    action[1] = 7.0
    clipped = action.copy()
    clipped[1] = 1.0
    np.testing.assert_allclose(env.decode(action).poses, env.decode(clipped).poses)
    env.close()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_raise(bad):
    env = make("Simify-Stacking", num_envs=2).unwrapped
    env.reset(seed=0)
    action = np.zeros((2, env.codec.dim))
    action[1, 4] = bad
    with pytest.raises(ValueError, match=r"NaN or inf.*\(1, 4\)"):
        env.step(action)
    env.close()


@pytest.mark.parametrize("shape", [(3, 12), (2, 11), (12,), (2, 3, 4)])
def test_wrong_action_shape_raises(shape):
    env = make("Simify-Stacking", num_envs=2).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected \(2, 12\)"):
        env.step(np.zeros(shape))
    env.close()


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        make("Simify-Stacking", num_envs=0)
    with pytest.raises(ValueError, match="sim_backend"):
        make("Simify-Stacking", sim_backend="tpu")
    with pytest.raises(ValueError, match="placement_noise"):
        make("Simify-Stacking", placement_noise=-0.1)
    with pytest.raises(TypeError, match="scene=DIR"):
        gym.make("Simify-Scene")
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="CUDA"):
            make("Simify-Stacking", sim_backend="gpu")


# ---------------------------------------------------------------- known rewards


@pytest.mark.parametrize("bodies", BODIES)
def test_stacking_tower_of_known_height(tower, bodies):
    env = exact("Simify-Stacking", 2, bodies)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.encode(tower(2)))
    np.testing.assert_allclose(reward.numpy(), TOWER_HEIGHT, atol=0.004)
    assert info["settled"].all() and not info["failed"].any()
    expected = 100 * TOWER_HEIGHT / env.scene_spec.task.score_range[1]
    np.testing.assert_allclose(info["task_score"].numpy(), expected, atol=1.5)
    env.close()


def test_stacking_lying_objects_score_their_own_height():
    env = exact("Simify-Stacking", 1)
    env.reset(seed=0)
    # Each object flat on the table at the same (x, y) would collide: stack only the box
    # flat on the tape, and lay the bottle on its side on top.
    poses = [
        [0.0, 0.0, 0.05 + 0.045 + 0.002, *UP],
        [0.0, 0.0, 0.05 + 0.09 + 0.035 + 0.003, *SIDE_X],
        [0.0, 0.0, 0.026, *UP],
    ]
    _, reward, *_ = env.step(env.encode(tile([2, 0, 1], poses, 1)))
    np.testing.assert_allclose(reward.numpy(), 0.05 + 0.09 + 0.07, atol=0.006)
    env.close()


CANTILEVER_GOOD = [
    # smoothie bottle upright on the inner end of the paper box, box across the edge (+y)
    [0.0, 0.02, 0.2 + 0.045 + 0.10 + 0.003, *UP],
    [0.0, 0.10, 0.2 + 0.0225 + 0.002, *YAW_90],
]


def test_cantilever_that_stands_scores_its_reach():
    env = exact("Simify-Cantilever", 1)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.encode(tile([1, 0], CANTILEVER_GOOD, 1)))
    # The paper box reaches from y = 0.10 - 0.165 to 0.10 + 0.165; the support edge is at 0.15.
    np.testing.assert_allclose(reward.numpy(), 0.10 + 0.165 - 0.15, atol=0.01)
    assert info["task_score"].item() > 20
    env.close()


@pytest.mark.parametrize("bodies", BODIES)
def test_cantilever_that_falls_scores_zero(bodies):
    env = exact("Simify-Cantilever", 2, bodies)
    env.reset(seed=0)
    falls = [
        [0.0, 0.02, 0.2 + 0.10 + 0.003, *UP],  # bottle on the support
        [0.0, 0.30, 0.2 + 0.0225 + 0.002, *YAW_90],  # box almost entirely past the edge
    ]
    _, reward, _, _, info = env.step(env.encode(tile([1, 0], falls, 2)))
    np.testing.assert_array_equal(reward.numpy(), 0.0)
    env.close()


def test_dominoes_that_never_reach_the_target_score_about_zero():
    env = exact("Simify-Dominoes", 2)
    env.reset(seed=0)
    # Tall bottle upright on the flat top of the pile, can lying on the table beyond the target.
    poses = [[0.0, 0.0, 0.10 + 0.14 + 0.003, *UP], [0.70, 0.0, 0.041, *SIDE_X]]
    _, reward, _, _, info = env.step(env.encode(tile([0, 1], poses, 2)))
    assert (reward.numpy() < 0.003).all()
    assert (info["task_score"].numpy() < 3).all()
    env.close()


def test_dominoes_knocking_the_target_over_scores_high():
    """Heavy cans dropped onto the target's shoulder: the ones that topple it score high."""
    n = 32
    env = exact("Simify-Dominoes", n)
    env.reset(seed=0)
    grid = np.stack(np.meshgrid(np.linspace(0.025, 0.05, 8), np.linspace(0.45, 0.7, 4)), -1)
    poses = np.zeros((n, 2, 7))
    poses[:, 0] = [0.0, 0.0, 0.10 + 0.14 + 0.003, *UP]  # tall bottle out of the way on the pile
    poses[:, 1, :3] = 0.56, 0.0, 0.0
    poses[:, 1, 1:3] = grid.reshape(-1, 2)
    poses[:, 1, 3:] = SIDE_X
    _, reward, _, _, info = env.step(env.encode(Arrangement(np.tile([0, 1], (n, 1)), poses)))
    score = info["task_score"].numpy()
    target_q = info["final_poses"].numpy()[:, 2, 3:]
    # Tilt of the target's axis from vertical.
    tilt = np.degrees(2 * np.arcsin(np.clip(np.linalg.norm(target_q[:, 1:3], axis=-1), 0, 1)))
    assert score.max() > 80
    assert (tilt[score > 80] > 45).all()
    assert (score[tilt < 5] < 20).all()
    env.close()


# ---------------------------------------------------------------- batching and seeding


def test_batched_matches_single_statistically(tower):
    n = 48
    batched = make("Simify-Stacking", num_envs=n, placement_noise=0.01).unwrapped
    batched.reset(seed=1)
    _, rb, *_ = batched.step(batched.encode(tower(n)))
    single = make("Simify-Stacking", num_envs=1, placement_noise=0.01).unwrapped
    single.reset(seed=2)
    rs = [single.step(single.encode(tower(1)))[1].item() for _ in range(n)]
    rb = rb.numpy()
    assert stats.ks_2samp(rb, rs).pvalue > 0.001
    assert abs(rb.mean() - np.mean(rs)) < 0.03
    batched.close()
    single.close()


def test_same_seed_same_result():
    rng = np.random.default_rng(5)
    runs = []
    for _ in range(2):
        env = make("Simify-Dominoes", num_envs=16).unwrapped
        env.reset(seed=11)
        actions = rng.uniform(-1, 1, (16, env.codec.dim)) if not runs else runs[0][0]
        r1 = env.step(actions)[1].numpy()
        r2 = env.step(actions)[1].numpy()
        env.reset(seed=11)
        r3 = env.step(actions)[1].numpy()
        runs.append((actions, r1, r2, r3))
        env.close()
    np.testing.assert_array_equal(runs[0][1], runs[1][1])  # fresh env, same seed
    np.testing.assert_array_equal(runs[0][1], runs[0][3])  # reset replays the noise
    assert not np.array_equal(runs[0][1], runs[0][2])  # the next step draws new noise


def test_noise_moves_the_goals(tower):
    env = make("Simify-Stacking", num_envs=64, placement_noise=0.02).unwrapped
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.encode(tower(64)))
    offsets = info["goal_poses"].numpy()[..., :3] - np.asarray(tower(64).poses)[..., :3]
    assert 0.015 < offsets.std() < 0.025
    env.close()


@pytest.mark.parametrize("bodies", BODIES)
def test_blow_up_is_flagged_and_isolated(tower, bodies):
    """A copy whose body exceeds the blow-up speed gets the task minimum; the others go on."""
    settle = {"blowup_lin_vel": 0.5}  # a drop from 0.45 m reaches ~3 m/s
    env = exact("Simify-Stacking", 3, bodies, settle=settle)
    env.reset(seed=0)
    arrangement = tower(3)
    poses = np.array(arrangement.poses)
    poses[1, 1, 2] = 0.45  # copy 1 drops its bottle from high up
    _, reward, _, _, info = env.step(env.encode(Arrangement(arrangement.order, poses)))
    assert info["failed"].tolist() == [False, True, False]
    assert reward[1].item() == env.task.min_reward
    np.testing.assert_allclose(reward[[0, 2]].numpy(), TOWER_HEIGHT, atol=0.004)
    assert torch.isfinite(reward).all()
    env.close()


@pytest.mark.parametrize("env_id", BUILTIN_IDS)
def test_rollout_scores_count_a_nan_as_the_task_minimum(env_id):
    env = exact(env_id, 1)
    task = env.task
    low, high = task.score_min, task.score_max
    rewards = np.array([np.nan, low, (low + high) / 2, high, high + 1.0])
    np.testing.assert_allclose(task.rollout_scores(rewards), [0.0, 0.0, 50.0, 100.0, 100.0])
    np.testing.assert_array_equal(task.rollout_scores(rewards[1:]), task.score(rewards[1:]))
    env.close()


def test_workers_spread_copies(tower):
    env = make(
        "Simify-Stacking", num_envs=6, placement_noise=0.0, num_workers=2, sim_backend="cpu"
    ).unwrapped
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.encode(tower(6)))
    assert reward.shape == (6,)
    np.testing.assert_allclose(reward.numpy(), TOWER_HEIGHT, atol=0.004)
    env.close()


# ---------------------------------------------------------------- drop heights


@pytest.mark.parametrize("bodies", BODIES)
def test_drop_mode_builds_the_tower_from_gaps_alone(tower, bodies):
    """With drop heights a z of "2 mm above whatever is below" stacks the objects."""
    env = exact("Simify-Stacking", 2, bodies, height_mode="drop")
    env.reset(seed=0)
    arrangement = tower(2)
    poses = np.array(arrangement.poses)
    poses[..., 2] = 0.002  # the gap, not a height
    _, reward, _, _, info = env.step(env.encode(Arrangement(arrangement.order, poses)))
    np.testing.assert_allclose(reward.numpy(), TOWER_HEIGHT, atol=0.004)
    # The resolved goals are absolute heights: tape, box, bottle bottoms 2 mm above their support.
    goals = info["goal_poses"].numpy()[0]
    np.testing.assert_allclose(
        goals[:, 2], [0.05 + 0.045 + 0.002, 0.14 + 0.11 + 0.002, 0.027], atol=0.003
    )
    env.close()


def test_drop_mode_finds_static_supports():
    """A can dropped over the book pile lands on the pile, not inside it."""
    env = exact("Simify-Dominoes", 1, height_mode="drop")
    env.reset(seed=0)
    poses = [[0.0, 0.0, 0.002, *UP], [0.6, 0.3, 0.002, *SIDE_X]]
    _, _, _, _, info = env.step(env.encode(tile([0, 1], poses, 1)))
    bottle_z = info["goal_poses"].numpy()[0, 0, 2]
    np.testing.assert_allclose(
        bottle_z, 0.10 + 0.14 + 0.002, atol=0.003
    )  # on top of the 10 cm pile
    env.close()


def test_drop_mode_encodes_gaps_in_its_own_range():
    env = make("Simify-Stacking", num_envs=1, height_mode="drop", drop_gap=(0.0, 0.1)).unwrapped
    low = env.decode(-np.ones(env.codec.dim))
    high = env.decode(np.ones(env.codec.dim))
    np.testing.assert_allclose(low.poses[0, :, 2], 0.0)
    np.testing.assert_allclose(high.poses[0, :, 2], 0.1)
    with pytest.raises(ValueError, match="height_mode"):
        make("Simify-Stacking", height_mode="float")
    with pytest.raises(ValueError, match="drop_gap"):
        make("Simify-Stacking", height_mode="drop", drop_gap=(0.1, 0.0))
    env.close()


@pytest.mark.parametrize("bodies", BODIES)
def test_refilling_runs_more_rollouts_than_copies(tower, bodies):
    """40 rollouts on 16 copies: finished copies take the next episode; nothing is lost."""
    env = exact("Simify-Stacking", 40, bodies, max_copies=16)
    assert env.num_copies == 16 and env.num_envs == 40
    env.reset(seed=0)
    arrangement = tower(40)
    poses = np.array(arrangement.poses)
    poses[::2, 1] = [0.0, 0.0, 0.14 + 0.035 + 0.003, *SIDE_X]  # every other bottle lies down
    _, reward, _, _, info = env.step(env.encode(Arrangement(arrangement.order, poses)))
    assert reward.shape == (40,)
    np.testing.assert_allclose(reward[1::2].numpy(), TOWER_HEIGHT, atol=0.004)
    np.testing.assert_allclose(reward[::2].numpy(), 0.14 + 0.07, atol=0.006)
    goals = info["goal_poses"].numpy()
    np.testing.assert_allclose(goals[::2, 1, 2], 0.14 + 0.035 + 0.003, atol=1e-6)
    with pytest.raises(ValueError, match="max_copies"):
        make("Simify-Stacking", max_copies=0)
    env.close()


def test_drop_heights_with_refilling_build_every_tower(tower):
    """Drop heights and refilled copies together: 24 towers on 8 copies all stand."""
    env = exact("Simify-Stacking", 24, max_copies=8, height_mode="drop")
    env.reset(seed=0)
    arrangement = tower(24)
    poses = np.array(arrangement.poses)
    poses[..., 2] = 0.002
    _, reward, _, _, info = env.step(env.encode(Arrangement(arrangement.order, poses)))
    np.testing.assert_allclose(reward.numpy(), TOWER_HEIGHT, atol=0.004)
    np.testing.assert_allclose(info["goal_poses"].numpy()[:, 2, 2], 0.027, atol=0.002)
    env.close()


def test_worker_processes_without_a_main_guard_fail_with_a_clear_error(tmp_path):
    # Spawned workers import the main script again; without a __main__ guard they die while
    # starting. The parent must say so, not fail with a bare EOFError.
    import subprocess
    import sys

    script = tmp_path / "unguarded.py"
    script.write_text(
        "import gymnasium as gym\nimport simify_gym\n"
        "gym.make('Simify-Stacking', num_envs=2, num_workers=2, sim_backend='cpu')\n"
    )
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode != 0
    assert "exited before it was ready" in done.stderr
    assert '__name__ == "__main__"' in done.stderr
