"""optim.run and friends: evaluate, validation, atomic checkpoints, resume, NaN, output files."""

import csv
import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch

from optim.base import Optimizer
from optim.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from optim.evaluate import action_dim, batch_size, evaluate, reset
from optim.run import HISTORY_FIELDS, RunResult, generation_seed, run
from optim.validation import round_sizes, validate, validation_seed

TIMING = {"seconds", "rollouts_per_s"}


class HillClimber(Optimizer):
    """Seeded Gaussian (1, lambda) hill-climber: sample around the best point so far."""

    name = "test-hill"

    def __init__(self, dim, popsize, seed=0, key_indices=None, sigma=0.3):
        super().__init__(dim, popsize, seed=seed, key_indices=key_indices)
        self.sigma = float(sigma)
        self.center = np.zeros(self.dim)
        self.center_reward = -np.inf

    def ask(self):
        pop = self.center + self.sigma * self.rng.standard_normal((self.popsize, self.dim))
        return np.clip(pop, -1.0, 1.0)

    def _tell(self, population, rewards):
        i = int(np.argmax(rewards))
        if rewards[i] > self.center_reward:
            self.center, self.center_reward = population[i].copy(), float(rewards[i])

    def _state(self):
        return {"center": self.center.copy(), "center_reward": self.center_reward}

    def _load_state(self, state):
        self.center = np.asarray(state["center"]).copy()
        self.center_reward = float(state["center_reward"])

    def settings(self):
        return {**super().settings(), "sigma": self.sigma}


class QuadraticEnv:
    """A batched one-step env: reward = -||a - target||^2 + noise, numpy (or torch) rewards.

    Args:
        num_envs: Rollouts per step.
        dim: Action size.
        noise: Std of the Gaussian reward noise, drawn from a generator seeded by ``reset``.
        nan_every: If set, every ``nan_every``-th rollout (counted over all steps since
            construction, padding included) returns NaN.
        fail_on_step: If set, the ``fail_on_step``-th call of ``step`` (1-based) raises.
        torch_reward: Return the reward as a torch tensor.
    """

    def __init__(
        self, num_envs=4, dim=3, noise=0.05, nan_every=None, fail_on_step=None, torch_reward=False
    ):
        self.num_envs = num_envs
        self.dim = dim
        self.action_space = gym.spaces.Box(-1.0, 1.0, (num_envs, dim), np.float32)
        self.target = np.linspace(-0.5, 0.5, dim)
        self.noise = noise
        self.nan_every = nan_every
        self.fail_on_step = fail_on_step
        self.torch_reward = torch_reward
        self.rng = np.random.default_rng(0)
        self.steps = 0
        self.rollouts = 0
        self.seen = []  # every action batch
        self.nans = []  # NaN rewards per step
        self.resets = []

    def reset(self, seed=None, options=None):
        self.rng = np.random.default_rng(seed)
        self.resets.append(seed)
        return np.zeros((self.num_envs, 1)), {}

    def clean_reward(self, actions):
        return -np.sum((np.asarray(actions) - self.target) ** 2, axis=1)

    def step(self, actions):
        self.steps += 1
        if self.fail_on_step is not None and self.steps == self.fail_on_step:
            raise RuntimeError("simulated crash in env.step")
        actions = np.asarray(actions, dtype=np.float64)
        assert actions.shape == (self.num_envs, self.dim)
        self.seen.append(actions.copy())
        reward = self.clean_reward(actions) + self.noise * self.rng.standard_normal(self.num_envs)
        if self.nan_every:
            index = self.rollouts + np.arange(self.num_envs)
            reward[index % self.nan_every == 0] = np.nan
        self.nans.append(int(np.isnan(reward).sum()))
        self.rollouts += self.num_envs
        done = np.ones(self.num_envs, dtype=bool)
        if self.torch_reward:
            reward = torch.as_tensor(reward)
        return np.zeros((self.num_envs, 1)), reward, done, ~done, {}


class HeteroEnv(QuadraticEnv):
    """reward = a0 + 5 * (a1 + 1) * N(0, 1): a0 sets the mean, a1 the spread."""

    def clean_reward(self, actions):
        return np.asarray(actions)[:, 0]

    def step(self, actions):
        self.steps += 1
        actions = np.asarray(actions, dtype=np.float64)
        scale = 5.0 * (actions[:, 1] + 1.0)
        reward = actions[:, 0] + scale * self.rng.standard_normal(self.num_envs)
        done = np.ones(self.num_envs, dtype=bool)
        return None, reward, done, ~done, {}


def strip_timing(history):
    return [{k: v for k, v in row.items() if k not in TIMING} for row in history]


def make_run(tmp_path, name, generations, env=None, **kwargs):
    env = env or QuadraticEnv()
    opt = HillClimber(env.dim, popsize=8, seed=11)
    kwargs.setdefault("validation_candidates", 4)
    kwargs.setdefault("validation_repeats", 8)
    kwargs.setdefault("progress", False)
    return run(env, opt, generations, tmp_path / name, seed=5, **kwargs)


# --------------------------------------------------------------------------- evaluate
def test_helpers():
    env = QuadraticEnv(num_envs=4, dim=3)
    assert batch_size(env) == 4 and action_dim(env) == 3
    reset(env, 17)
    assert env.resets == [17]
    with pytest.raises(ValueError, match="num_envs"):
        batch_size(object())


@pytest.mark.parametrize("n", [1, 3, 4, 7, 8, 9])
@pytest.mark.parametrize("torch_reward", [False, True])
def test_evaluate_splits_and_pads(n, torch_reward):
    env = QuadraticEnv(num_envs=4, noise=0.0, torch_reward=torch_reward)
    actions = np.random.default_rng(n).uniform(-1, 1, (n, 3))
    rewards = evaluate(env, actions)
    assert rewards.dtype == np.float64 and rewards.shape == (n,)
    np.testing.assert_allclose(rewards, env.clean_reward(actions))
    assert env.steps == -(-n // 4)
    sent = np.concatenate(env.seen)
    np.testing.assert_array_equal(sent[:n], actions)
    assert np.all(sent[n:] == actions[-1])  # padding repeats the last row


def test_evaluate_keeps_nan_and_checks_shape():
    env = QuadraticEnv(num_envs=4, noise=0.0, nan_every=3)
    rewards = evaluate(env, np.zeros((6, 3)))
    assert np.isnan(rewards).tolist() == [True, False, False, True, False, False]
    with pytest.raises(ValueError, match="shape"):
        evaluate(env, np.zeros((4, 2)))


class OneStep(gym.Env):
    """Unbatched one-step env for a gymnasium VectorEnv."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), -float(np.sum(np.square(action))), True, False, {}


def test_evaluate_gymnasium_vector_env():
    # Gymnasium's default next-step autoreset would turn every second batch into reset steps
    # with reward 0; evaluate must reset between batches instead.
    env = gym.vector.SyncVectorEnv([OneStep for _ in range(3)])
    assert batch_size(env) == 3 and action_dim(env) == 2
    reset(env, 0)
    actions = np.random.default_rng(0).uniform(0.2, 1, (7, 2)).astype(np.float32)
    rewards = evaluate(env, actions)
    np.testing.assert_allclose(rewards, -np.sum(actions.astype(np.float64) ** 2, 1), rtol=1e-6)
    env.close()


# --------------------------------------------------------------------------- validation
def test_validation_picks_best_mean_not_best_sample():
    env = HeteroEnv(num_envs=8, dim=2)
    # 0: mean 0.0, std 10 (lucky samples beat 0.5 easily); 1: mean 0.5, std 0; 2: mean 0.3.
    candidates = np.array([[0.0, 1.0], [0.5, -1.0], [0.3, -1.0]])
    result = validate(env, candidates, repeats=32, seed=3)
    rewards = np.stack(result.rewards)
    assert rewards.shape == (3, 32) and result.rounds == [(3, 32)]
    assert result.counts.tolist() == [32, 32, 32] and result.rollouts == 96
    assert result.rewards[0].max() > 0.5  # the best single sample is candidate 0's
    assert result.index == 1
    np.testing.assert_array_equal(result.action, candidates[1])
    assert result.best_mean == pytest.approx(0.5) and result.best_std == pytest.approx(0.0)
    np.testing.assert_array_equal(result.best_rewards, result.rewards[1])
    np.testing.assert_allclose(result.means, rewards.mean(1))
    np.testing.assert_allclose(result.stds, rewards.std(1))
    assert result.stds[0] > 5
    again = validate(env, candidates, repeats=32, seed=3)
    np.testing.assert_array_equal(np.stack(again.rewards), rewards)  # reproducible


class ArmsEnv(QuadraticEnv):
    """reward = a0 + N(0, 1): every candidate equally noisy, a0 its true mean."""

    def step(self, actions):
        self.steps += 1
        actions = np.asarray(actions, dtype=np.float64)
        self.seen.append(actions.copy())
        reward = actions[:, 0] + self.rng.standard_normal(self.num_envs)
        done = np.ones(self.num_envs, dtype=bool)
        return None, reward, done, ~done, {}


def test_validation_rounds_halve_the_pool_and_keep_the_budget():
    env = ArmsEnv(num_envs=16, dim=2)
    candidates = np.stack([np.linspace(-1, 1, 64), np.zeros(64)], axis=1)
    result = validate(env, candidates, repeats=16, seed=4, rounds=3)
    assert result.rounds == [(64, 5), (16, 21), (4, 85)]  # 1024 // 3 rollouts a round
    assert env.resets == [validation_seed(4, i) for i in range(3)]
    assert validation_seed(4, 0) == validation_seed(4)  # round 0: the one-round seed
    assert len(set(env.resets)) == 3
    counts = result.counts
    assert sorted(counts.tolist()).count(5 + 21 + 85) == 4  # the final four saw every round
    assert (counts == 5).sum() == 48 and (counts == 5 + 21).sum() == 12
    assert result.rollouts == 64 * 5 + 16 * 21 + 4 * 85 <= 64 * 16
    # Who went on: the best by mean so far, so every finalist beat every candidate dropped.
    first = np.array([r[:5].mean() for r in result.rewards])
    assert first[counts > 5].min() >= first[counts == 5].max()
    assert counts[result.index] == counts.max()
    assert result.best_mean == pytest.approx(result.best_rewards.mean())
    assert result.repeats == 5 + 21 + 85


class DriftEnv(QuadraticEnv):
    """reward = a0 - (resets - 1): every candidate scores one less after each reset."""

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.float64)
        reward = actions[:, 0] - (len(self.resets) - 1)
        done = np.ones(self.num_envs, dtype=bool)
        return None, reward, done, ~done, {}


def test_validation_chooses_among_the_last_round_only():
    # Round 0 keeps 0.9 and 0.8 (of 8); round 1 scores them 1 less, so the dropped 0.7 shows
    # a higher mean over its few rollouts, but only a finalist may be chosen.
    env = DriftEnv(num_envs=8, dim=2)
    candidates = np.stack([np.linspace(0.9, 0.2, 8), np.zeros(8)], axis=1)
    result = validate(env, candidates, repeats=4, seed=0, rounds=2)
    assert result.rounds == [(8, 2), (2, 8)]
    assert result.means[2] == pytest.approx(0.7) and result.means[2] > result.means[:2].max()
    assert result.index == 0 and result.counts[0] == 10
    assert result.best_mean == pytest.approx((2 * 0.9 + 8 * -0.1) / 10)
    # next best: the other finalist, then the dropped ones by their means (0.7 first)
    assert result.preference().tolist() == [0, 1, 2, 3, 4, 5, 6, 7]
    second = result.chosen(1)
    assert second.index == 1 and second.best_mean == pytest.approx(result.means[1])
    np.testing.assert_array_equal(second.action, candidates[1])
    np.testing.assert_array_equal(second.best_rewards, result.rewards[1])
    assert result.index == 0  # the original is unchanged


def test_validation_preference_of_one_round_is_by_mean():
    env = HeteroEnv(num_envs=8, dim=2)
    candidates = np.array([[0.0, 1.0], [0.5, -1.0], [0.3, -1.0]])
    result = validate(env, candidates, repeats=8, seed=3)
    order = result.preference()
    assert order[0] == result.index == 1
    assert np.all(np.diff(result.means[order]) <= 0)


def test_validation_rounds_choose_better_than_one_round_at_the_same_budget():
    # A search's pool: 60 mediocre candidates (mean 0.5) and 4 good ones (mean 1.0), unit
    # noise, 1024 rollouts. One round gives each 16 (std error 0.25): a lucky mediocre one
    # often wins. Successive halving spends most of the budget on the last few.
    means = np.full(64, 0.5)
    means[[5, 20, 40, 60]] = 1.0
    candidates = np.stack([means, np.zeros(64)], axis=1)
    one, halving = [], []
    for seed in range(30):
        one.append(means[validate(ArmsEnv(16, 2), candidates, 16, seed).index] == 1.0)
        halving.append(means[validate(ArmsEnv(16, 2), candidates, 16, seed, rounds=4).index] == 1.0)
    assert np.mean(halving) >= 0.95
    assert np.mean(halving) > np.mean(one) + 0.1


def test_round_sizes():
    assert round_sizes(128, 32, 4) == [(128, 8), (32, 32), (8, 128), (2, 512)]
    assert round_sizes(32, 128, 1) == [(32, 128)]
    assert round_sizes(16, 8, 4) == [(16, 2), (4, 10), (1, 42)]  # a round of one is the last
    assert round_sizes(2, 2, 4) == [(2, 1), (1, 2)]  # at least one rollout each
    for bad in ({"candidates": 0}, {"repeats": -1}, {"rounds": 0}, {"rounds": 1.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            round_sizes(**{"candidates": 4, "repeats": 4, "rounds": 2, **bad})


def test_validation_nan_counts_as_worst():
    env = QuadraticEnv(num_envs=4, noise=0.0, nan_every=4)  # the first row of every step
    # Candidate 0 is the best when finite but sits in row 0 of every step: always NaN.
    candidates = np.array([env.target, env.target + 0.1, env.target + 0.5, env.target + 0.6])
    result = validate(env, candidates, repeats=3, seed=0)
    assert result.nan_counts.tolist() == [3, 0, 0, 0]
    assert np.isnan(result.rewards[0]).all()
    assert result.index == 1
    assert result.means[0] == pytest.approx(np.stack(result.rewards[1:]).min())  # the worst


@pytest.mark.parametrize("repeats", [0, -1])
def test_validation_rejects_bad_repeats(repeats):
    with pytest.raises(ValueError, match="repeats"):
        validate(QuadraticEnv(), np.zeros((2, 3)), repeats=repeats, seed=0)


@pytest.mark.parametrize("rounds", [0, 2.5])
def test_validation_rejects_bad_rounds(rounds, tmp_path):
    with pytest.raises(ValueError, match="rounds"):
        validate(QuadraticEnv(), np.zeros((2, 3)), repeats=2, seed=0, rounds=rounds)
    env = QuadraticEnv()
    with pytest.raises(ValueError, match="validation_rounds"):  # before any generation runs
        make_run(tmp_path, "a", 2, env=env, validation_rounds=rounds)
    assert env.steps == 0


# --------------------------------------------------------------------------- checkpoint
def test_checkpoint_round_trip_and_errors(tmp_path):
    path = tmp_path / "c.pkl"
    save_checkpoint(path, {"a": np.arange(3), "b": "x"})
    state = load_checkpoint(path)
    np.testing.assert_array_equal(state["a"], np.arange(3))
    assert list(tmp_path.iterdir()) == [path]  # no temp file left behind
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pkl")
    path.write_bytes(pickle.dumps({"format": "other/9", "state": {}}))
    with pytest.raises(CheckpointError, match="other/9"):
        load_checkpoint(path)
    path.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(CheckpointError, match="not a simify checkpoint"):
        load_checkpoint(path)


def test_failed_save_keeps_old_checkpoint(tmp_path):
    path = tmp_path / "c.pkl"
    save_checkpoint(path, {"good": 1})
    with pytest.raises(Exception):  # noqa: B017 - a lambda cannot be pickled
        save_checkpoint(path, {"bad": lambda: 0})
    assert load_checkpoint(path) == {"good": 1}
    assert list(tmp_path.iterdir()) == [path]


# --------------------------------------------------------------------------- run
def test_run_writes_files(tmp_path):
    env = QuadraticEnv()
    result = make_run(tmp_path, "a", 3, env=env)
    out = tmp_path / "a"
    assert isinstance(result, RunResult)
    for name in ("history.csv", "rewards.png", "run.json", "checkpoint.pkl"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "rewards.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(out / "history.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["generation"]) for r in rows] == [1, 2, 3]
    assert tuple(rows[0]) == HISTORY_FIELDS
    summary = json.loads((out / "run.json").read_text())
    assert summary["optimizer"] == {
        "name": "test-hill",
        "settings": {"popsize": 8, "seed": 11, "sigma": 0.3},
    }
    assert summary["generations"] == 3 and summary["seed"] == 5
    assert summary["best_action"] == result.best_action.tolist()
    assert summary["expected_reward"]["mean"] == pytest.approx(result.best_reward)
    assert summary["expected_reward"]["std"] == pytest.approx(result.reward_std)
    assert summary["expected_reward"]["repeats"] == 8
    assert set(summary["timings"]) >= {"optimization_seconds", "validation_seconds"}
    # The result: validated over the pool of 4, 8 repeats each.
    assert result.validation is not None and np.stack(result.validation.rewards).shape == (4, 8)
    assert result.best_reward == result.validation.best_mean
    assert result.rollouts == 3 * 8 + 4 * 8
    best = [r["best_reward"] for r in result.history]
    assert best == sorted(best) and best[-1] == max(r["gen_best"] for r in result.history)
    # Every generation was reset with its own derived seed, then the validation once.
    assert env.resets == [generation_seed(5, g) for g in range(3)] + [validation_seed(5)]
    state = load_checkpoint(out / "checkpoint.pkl")
    assert state["generation"] == 3 and state["optimizer"]["generation"] == 3
    assert state["pool_x"].shape == (4, 3) and np.all(np.diff(state["pool_r"]) <= 0)
    assert len({row.tobytes() for row in state["pool_x"]}) == 4  # distinct


def test_run_improves_on_synthetic_task(tmp_path):
    env = QuadraticEnv(noise=0.01)
    result = make_run(tmp_path, "a", 15, env=env)
    assert result.history[-1]["best_reward"] > result.history[0]["gen_mean"]
    assert -np.sum((result.best_action - env.target) ** 2) > -0.2


def test_noval_picks_best_single_rollout(tmp_path):
    result = make_run(tmp_path, "a", 3, validate_results=False)
    assert result.validation is None and np.isnan(result.reward_std)
    assert result.best_reward == result.history[-1]["gen_best"]  # of the final population
    summary = json.loads((tmp_path / "a" / "run.json").read_text())
    assert summary["expected_reward"]["validated"] is False
    assert summary["expected_reward"]["std"] is None  # strict JSON, no NaN


def test_resume_equals_uninterrupted(tmp_path):
    full = make_run(tmp_path, "full", 6)
    first = make_run(tmp_path, "split", 3)
    assert len(first.history) == 3
    resumed = make_run(tmp_path, "split", 6, resume=True)
    assert strip_timing(resumed.history) == strip_timing(full.history)
    np.testing.assert_array_equal(resumed.best_action, full.best_action)
    assert resumed.best_reward == full.best_reward
    for a, b in zip(resumed.validation.rewards, full.validation.rewards, strict=True):
        np.testing.assert_array_equal(a, b)
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pkl")
    b = load_checkpoint(tmp_path / "split" / "checkpoint.pkl")
    np.testing.assert_array_equal(a["pool_x"], b["pool_x"])
    np.testing.assert_array_equal(a["optimizer"]["center"], b["optimizer"]["center"])


def test_resume_finished_run_only_revalidates(tmp_path):
    full = make_run(tmp_path, "a", 3)
    env = QuadraticEnv()
    again = make_run(tmp_path, "a", 3, env=env, resume=True)
    assert env.resets == [validation_seed(5)]  # no generation ran
    assert env.steps == 4 * 8 // 4  # just the validation rollouts
    assert strip_timing(again.history) == strip_timing(full.history)
    np.testing.assert_array_equal(again.best_action, full.best_action)


def test_killed_mid_generation_resumes(tmp_path):
    # popsize 8 on 4 envs: two steps per generation; step 8 is the 2nd half of generation 4.
    crashing = QuadraticEnv(fail_on_step=8)
    with pytest.raises(RuntimeError, match="simulated crash"):
        make_run(tmp_path, "a", 6, env=crashing)
    out = tmp_path / "a"
    state = load_checkpoint(out / "checkpoint.pkl")
    assert state["generation"] == 3 and len(state["history"]) == 3
    with open(out / "history.csv") as f:
        assert len(list(csv.DictReader(f))) == 3
    resumed = make_run(tmp_path, "a", 6, resume=True)
    full = make_run(tmp_path, "full", 6)
    assert strip_timing(resumed.history) == strip_timing(full.history)
    np.testing.assert_array_equal(resumed.best_action, full.best_action)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_corrupt_checkpoint_is_reported_and_kept(tmp_path, damage):
    make_run(tmp_path, "a", 2)
    path = tmp_path / "a" / "checkpoint.pkl"
    data = path.read_bytes()
    bad = {"truncate": data[: len(data) // 2], "garbage": b"not a pickle at all", "empty": b""}
    path.write_bytes(bad[damage])
    env = QuadraticEnv()
    with pytest.raises(CheckpointError, match="checkpoint.pkl") as info:
        make_run(tmp_path, "a", 4, env=env, resume=True)
    assert str(path) in str(info.value)
    assert path.read_bytes() == bad[damage]  # the failed attempt wrote nothing
    assert env.steps == 0


def test_resume_without_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        make_run(tmp_path, "nothing", 2, resume=True)


def test_resume_with_other_seed_is_refused(tmp_path):
    make_run(tmp_path, "a", 2)
    env = QuadraticEnv()
    with pytest.raises(ValueError, match="seed"):
        run(env, HillClimber(3, 8, seed=11), 4, tmp_path / "a", seed=6, resume=True, progress=False)


def test_resume_with_another_action_encoding_is_refused(tmp_path):
    encoding = {"height_mode": "drop", "drop_gap": [0.002, 0.005]}
    make_run(tmp_path, "a", 2, action_encoding=encoding)
    checkpoint = (tmp_path / "a" / "checkpoint.pkl").read_bytes()
    other = {**encoding, "drop_gap": [0.002, 0.05]}
    with pytest.raises(ValueError, match="action_encoding"):
        make_run(tmp_path, "a", 4, resume=True, action_encoding=other)
    assert (tmp_path / "a" / "checkpoint.pkl").read_bytes() == checkpoint  # left as it was
    resumed = make_run(tmp_path, "a", 4, resume=True, action_encoding=dict(encoding))
    assert len(resumed.history) == 4


def test_nan_rewards_are_reported(tmp_path):
    env = QuadraticEnv(nan_every=5)
    result = make_run(tmp_path, "a", 4, env=env, validate_results=False)
    steps_per_gen = 2
    expected = [sum(env.nans[i : i + steps_per_gen]) for i in range(0, 8, steps_per_gen)]
    assert [r["nan_count"] for r in result.history] == expected
    assert sum(expected) > 0
    assert all(np.isfinite(r["gen_mean"]) for r in result.history)
    assert np.isfinite(result.best_reward)
    with open(tmp_path / "a" / "history.csv") as f:
        assert [int(r["nan_count"]) for r in csv.DictReader(f)] == expected
    # With validation too (NaN rollouts scored as the worst): still finite.
    validated = make_run(tmp_path, "b", 2, env=QuadraticEnv(nan_every=5))
    assert np.isfinite(validated.best_reward)


def test_all_nan_does_not_crash(tmp_path):
    result = make_run(tmp_path, "a", 2, env=QuadraticEnv(nan_every=1))
    assert [r["nan_count"] for r in result.history] == [8, 8]
    assert result.best_reward == -np.inf
    assert json.loads((tmp_path / "a" / "run.json").read_text())["expected_reward"]["mean"] is None


@pytest.mark.parametrize("generations", [0, -3])
def test_bad_generations(tmp_path, generations):
    with pytest.raises(ValueError, match="generations"):
        make_run(tmp_path, "a", generations)
    assert not (tmp_path / "a").exists()


def test_dim_mismatch(tmp_path):
    with pytest.raises(ValueError, match="dim"):
        run(QuadraticEnv(dim=3), HillClimber(4, 8), 2, tmp_path / "a", progress=False)


def test_progress_bar(tmp_path, capsys):
    make_run(tmp_path, "a", 2, progress=True)
    err = capsys.readouterr().err
    assert "test-hill" in err and "2/2" in err and "best=" in err


# --------------------------------------------------------------------------- real env
def test_real_simify_env(tmp_path):
    import simify_gym  # noqa: F401 - registers the envs

    env = gym.make("Simify-Cantilever", num_envs=8)
    try:
        opt = HillClimber(action_dim(env), popsize=8, seed=0)
        result = run(
            env,
            opt,
            2,
            tmp_path / "real",
            seed=1,
            validation_candidates=2,
            validation_repeats=4,
            progress=False,
        )
    finally:
        env.close()
    assert result.best_action.shape == (action_dim(env),)
    assert np.stack(result.validation.rewards).shape == (2, 4)
    assert np.isfinite(result.best_reward)
    assert len(result.history) == 2 and result.rollouts == 2 * 8 + 2 * 4
    for name in ("history.csv", "rewards.png", "run.json", "checkpoint.pkl"):
        assert (tmp_path / "real" / name).stat().st_size > 0
