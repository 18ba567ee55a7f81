"""The ask/tell optimizers of ``optim``: convergence, selection, elitism, NaN, checkpoints."""

import pickle

import numpy as np
import pytest

from optim import CMAES, OPTIMIZERS, EvolutionarySearch, Optimizer, RandomSearch, make_optimizer

NAMES = sorted(OPTIMIZERS)
OPTIMUM = 0.3 * np.ones(6)


def bowl(x: np.ndarray) -> np.ndarray:
    """Concave quadratic, maximum 0 at OPTIMUM."""
    return -np.sum((x - OPTIMUM) ** 2, axis=1)


def run(opt: Optimizer, reward, generations: int) -> list[np.ndarray]:
    """Run ask/tell; return the per-generation rewards."""
    history = []
    for _ in range(generations):
        x = opt.ask()
        r = reward(x)
        opt.tell(x, r)
        history.append(r)
    return history


def rank_reward(keys: np.ndarray, target_rank: np.ndarray):
    """Reward of an order alone: how many keys sit at their target rank."""

    def reward(x: np.ndarray) -> np.ndarray:
        ranks = np.argsort(np.argsort(x[:, keys], axis=1), axis=1)
        return (ranks == target_rank).sum(axis=1).astype(float)

    return reward


def kendall_reward(keys: np.ndarray, target_rank: np.ndarray):
    """Reward of an order alone: number of key pairs ordered as in the target."""

    def reward(x: np.ndarray) -> np.ndarray:
        ranks = np.argsort(np.argsort(x[:, keys], axis=1), axis=1)
        i, j = np.triu_indices(keys.size, k=1)
        agree = (ranks[:, i] < ranks[:, j]) == (target_rank[i] < target_rank[j])
        return agree.sum(axis=1).astype(float)

    return reward


# ---------------------------------------------------------------- registry / construction
def test_registry_names_and_classes():
    assert dict(OPTIMIZERS.items()) == {
        "evo": EvolutionarySearch,
        "random": RandomSearch,
        "cma": CMAES,
    }
    for name, cls in OPTIMIZERS.items():
        assert cls.name == name
        assert issubclass(cls, Optimizer)


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as err:
        make_optimizer("nelder-mead", dim=3, popsize=4)
    for name in NAMES:
        assert name in str(err.value)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dim, popsize", [(0, 8), (-1, 8), (3, 0), (3, -2), (2.5, 8)])
def test_bad_sizes_raise(name, dim, popsize):
    with pytest.raises(ValueError):
        make_optimizer(name, dim=dim, popsize=popsize)


@pytest.mark.parametrize(
    "params",
    [
        {"temperature": 0.0},
        {"elite_frac": 1.5},
        {"sigma_init": -0.1},
        {"sigma_final": 0.0},
        {"generations": 0},
        {"order_mutation_prob": 2.0},
    ],
)
def test_evo_bad_params_raise(params):
    with pytest.raises(ValueError):
        EvolutionarySearch(4, 8, **params)


def test_evo_bad_key_indices_raise():
    with pytest.raises(ValueError):
        EvolutionarySearch(4, 8, key_indices=[0, 4])
    with pytest.raises(ValueError):
        EvolutionarySearch(4, 8, key_indices=[1, 1])


def test_cma_bad_sigma_raises():
    with pytest.raises(ValueError):
        CMAES(4, 8, sigma0=0.0)


def test_make_optimizer_passes_params():
    opt = make_optimizer("evo", dim=5, popsize=10, seed=3, key_indices=[0, 2], sigma_init=0.5)
    assert isinstance(opt, EvolutionarySearch)
    assert opt.seed == 3 and opt.sigma_init == 0.5
    assert opt.key_indices.tolist() == [0, 2]
    assert opt.settings()["sigma_init"] == 0.5
    assert make_optimizer("cma", dim=3, popsize=6, sigma0=0.1).settings()["sigma0"] == 0.1


# ---------------------------------------------------------------- ask / tell contract
@pytest.mark.parametrize("name", NAMES)
def test_ask_shape_bounds_and_idempotent(name):
    opt = make_optimizer(name, dim=5, popsize=12, seed=1)
    for _ in range(3):
        x = opt.ask()
        assert x.shape == (12, 5)
        assert np.all(x >= -1.0) and np.all(x <= 1.0)
        np.testing.assert_array_equal(x, opt.ask())  # same until told
        opt.tell(x, -np.sum(x**2, axis=1))
    assert opt.generation == 3


@pytest.mark.parametrize("name", NAMES)
def test_bad_tell_shapes_raise(name):
    opt = make_optimizer(name, dim=4, popsize=8)
    x = opt.ask()
    with pytest.raises(ValueError):
        opt.tell(x, np.zeros(7))
    with pytest.raises(ValueError):
        opt.tell(x[:-1], np.zeros(8))
    with pytest.raises(ValueError):
        opt.tell(x[:, :3], np.zeros(8))
    assert opt.generation == 0
    opt.tell(x, np.zeros(8))  # still usable
    assert opt.generation == 1


@pytest.mark.parametrize("name", NAMES)
def test_nan_rewards_are_worst_and_never_crash(name):
    opt = make_optimizer(name, dim=6, popsize=16, seed=2)
    for g in range(8):
        x = opt.ask()
        r = bowl(x)
        r[::3] = np.nan
        if g == 2:
            r[:] = np.nan  # a generation where everything failed
        if g == 3:
            r[1:] = -np.inf
        opt.tell(x, r)
        assert np.all(np.isfinite(opt.ask()))
    assert np.isfinite(opt.best_reward)
    best = opt.best_reward
    x = opt.ask()
    opt.tell(x, np.full(16, np.nan))
    assert opt.best_reward == best  # NaN never counts as better


# ---------------------------------------------------------------- convergence
@pytest.mark.parametrize("name", NAMES)
def test_quadratic_bowl(name):
    params = {"generations": 40} if name == "evo" else {}
    for seed in range(3):
        opt = make_optimizer(name, dim=6, popsize=32, seed=seed, **params)
        history = run(opt, bowl, 40)
        if name == "random":
            # uniform search in 6-D cannot get close; it must at least keep its best
            assert opt.best_reward >= history[0].max()
            assert opt.best_reward == max(h.max() for h in history)
            assert opt.best_reward > -0.6
        else:
            assert np.max(np.abs(opt.best_x - OPTIMUM)) < 0.05, (name, seed, opt.best_x)
            assert opt.best_reward > -1e-3
            assert opt.best_reward > history[0].max() + 0.1


@pytest.mark.parametrize("name", NAMES)
def test_bowl_best_matches_reward(name):
    opt = make_optimizer(name, dim=6, popsize=16, seed=4)
    run(opt, bowl, 5)
    assert bowl(opt.best_x[None])[0] == pytest.approx(opt.best_reward)


def test_evo_solves_order_of_four_keys():
    keys = np.array([1, 3, 4, 6])  # mixed with continuous genes 0, 2, 5
    target = np.array([2, 0, 3, 1])
    reward = rank_reward(keys, target)
    for seed in range(3):
        opt = EvolutionarySearch(7, 64, seed=seed, key_indices=keys, generations=40)
        history = run(opt, reward, 40)
        assert opt.best_reward == 4.0
        ranks = np.argsort(np.argsort(opt.best_x[keys]))
        np.testing.assert_array_equal(ranks, target)
        # selection + elitism concentrate the population on the optimum
        assert np.mean(history[-1] == 4.0) > 0.5
        assert np.all(history[-1][: opt.n_elite] == 4.0)


def test_evo_solves_order_of_eight_keys_only_with_order_mutation():
    """8! orders: the first generation never holds the optimum, so mutation must find it."""
    keys = np.array([0, 2, 3, 5, 6, 7, 9, 10])
    target = np.array([5, 1, 7, 0, 3, 6, 2, 4])
    reward = kendall_reward(keys, target)
    best = keys.size * (keys.size - 1) // 2
    for seed in range(3):
        opt = EvolutionarySearch(11, 64, seed=seed, key_indices=keys, generations=40)
        history = run(opt, reward, 40)
        assert history[0].max() < best
        assert opt.best_reward == best, seed
        # control: without order mutation the key values are never changed, no progress
        frozen = EvolutionarySearch(
            11, 64, seed=seed, key_indices=keys, generations=40, order_mutation_prob=0.0
        )
        history = run(frozen, reward, 40)
        assert frozen.best_reward == history[0].max() < best


def test_evo_keys_only_move_by_permutation():
    keys = np.array([0, 2, 4])
    opt = EvolutionarySearch(6, 32, seed=0, key_indices=keys, order_mutation_prob=1.0)
    x0 = opt.ask()
    opt.tell(x0, np.arange(32.0))
    x1 = opt.ask()
    children = x1[opt.n_elite :]
    parents = x0[opt.last_parents[opt.n_elite :]]
    # key values are a permutation of the parent's, and the order changed for every child
    np.testing.assert_array_equal(np.sort(children[:, keys]), np.sort(parents[:, keys]))
    assert np.all(np.any(children[:, keys] != parents[:, keys], axis=1))
    # continuous genes got Gaussian noise
    cont = [1, 3, 5]
    assert np.all(children[:, cont] != parents[:, cont])


def test_evo_without_keys_mutates_every_gene():
    opt = EvolutionarySearch(5, 20, seed=0)
    x0 = opt.ask()
    opt.tell(x0, -np.arange(20.0))
    children = opt.ask()[opt.n_elite :]
    parents = x0[opt.last_parents[opt.n_elite :]]
    assert np.all(children != parents)


# ---------------------------------------------------------------- evo mechanics
def test_evo_elites_survive_unchanged():
    opt = EvolutionarySearch(4, 60, seed=0, elite_frac=0.05)
    assert opt.n_elite == 3
    x = opt.ask()
    rewards = np.random.default_rng(0).normal(size=60)
    opt.tell(x, rewards)
    nxt = opt.ask()
    top = np.argsort(-rewards)[:3]
    np.testing.assert_array_equal(nxt[:3], x[top])
    # nothing else is an unchanged copy of a told candidate
    others = nxt[3:]
    assert not any(np.any(np.all(others == row, axis=1)) for row in x)


def test_evo_at_least_one_elite():
    opt = EvolutionarySearch(3, 8, seed=0, elite_frac=0.0)
    assert opt.n_elite == 1
    x = opt.ask()
    r = np.array([0.0, 1.0, 5.0, 2.0, np.nan, 3.0, -1.0, 4.0])
    opt.tell(x, r)
    np.testing.assert_array_equal(opt.ask()[0], x[2])


def test_softmax_prefers_better_candidates():
    opt = EvolutionarySearch(3, 400, seed=0, elite_frac=0.0)
    rewards = np.repeat(np.arange(4.0), 100)  # four clear reward levels
    counts = np.zeros(4)
    for _ in range(10):
        x = opt.ask()
        opt.tell(x, rewards)
        parents = opt.last_parents[opt.last_parents >= 0]
        counts += np.bincount(rewards[parents].astype(int), minlength=4)
    assert counts[0] < counts[1] < counts[2] < counts[3]
    p = opt.selection_probabilities(rewards)
    expected = np.array([p[rewards == k].sum() for k in range(4)])
    np.testing.assert_allclose(counts / counts.sum(), expected, atol=0.02)


def test_selection_probabilities():
    opt = EvolutionarySearch(2, 4, temperature=1.0)
    p = opt.selection_probabilities(np.array([0.0, 1.0, 2.0, -np.inf]))
    assert p.sum() == pytest.approx(1.0)
    assert p[3] == 0.0 and p[0] < p[1] < p[2]
    # standardised: scaling the rewards does not change the probabilities
    np.testing.assert_allclose(p, opt.selection_probabilities(np.array([0, 100, 200, np.nan])))
    np.testing.assert_allclose(opt.selection_probabilities(np.full(4, -np.inf)), 0.25)
    np.testing.assert_allclose(opt.selection_probabilities(np.full(4, 7.0)), 0.25)
    # lower temperature is greedier
    cold = EvolutionarySearch(2, 4, temperature=0.1).selection_probabilities([0.0, 1.0, 2.0, 3.0])
    warm = opt.selection_probabilities([0.0, 1.0, 2.0, 3.0])
    assert cold[3] > warm[3]


def test_evo_all_nan_generation_selects_uniformly():
    opt = EvolutionarySearch(3, 200, seed=0, elite_frac=0.0)
    x = opt.ask()
    opt.tell(x, np.full(200, np.nan))
    parents = opt.last_parents[1:]
    assert np.unique(parents).size > 100  # uniform: many distinct parents
    x = opt.ask()
    r = np.full(200, np.nan)
    r[:5] = 1.0
    opt.tell(x, r)
    assert set(opt.last_parents[1:].tolist()) <= set(range(5))  # NaN never a parent


def test_sigma_schedule():
    opt = EvolutionarySearch(2, 4, sigma_init=0.3, sigma_final=0.02, generations=11)
    assert opt.sigma_at(0) == pytest.approx(0.3)
    assert opt.sigma_at(10) == pytest.approx(0.02)
    assert opt.sigma_at(50) == pytest.approx(0.02)
    s = [opt.sigma_at(g) for g in range(11)]
    ratios = np.array(s[1:]) / np.array(s[:-1])
    np.testing.assert_allclose(ratios, ratios[0])  # geometric
    free = EvolutionarySearch(2, 4, sigma_init=0.3, sigma_final=0.02)
    assert free.sigma_at(1) == pytest.approx(0.27)
    assert free.sigma_at(100) == pytest.approx(0.02)
    assert opt.sigma == opt.sigma_at(0)


def test_evo_mutation_std_follows_schedule():
    opt = EvolutionarySearch(4, 2000, seed=0, elite_frac=0.0, generations=3)
    x = np.zeros((2000, 4))
    opt.tell(x, np.zeros(2000))
    assert np.std(opt.ask()[1:]) == pytest.approx(0.3, rel=0.05)
    opt.tell(x, np.zeros(2000))
    assert np.std(opt.ask()[1:]) == pytest.approx(np.sqrt(0.3 * 0.02), rel=0.05)


def test_evo_crossover_mixes_parents():
    opt = EvolutionarySearch(
        6, 40, seed=0, crossover=True, sigma_init=1e-9, sigma_final=1e-9, elite_frac=0.0
    )
    x = np.repeat(np.linspace(-0.9, 0.9, 40)[:, None], 6, axis=1)  # each row one value
    opt.tell(x, np.zeros(40))
    children = opt.ask()[1:]
    mixed = np.ptp(children, axis=1) > 1e-6
    assert mixed.mean() > 0.5
    assert EvolutionarySearch(2, 4).settings()["crossover"] is False


# ---------------------------------------------------------------- checkpoints
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("between", [False, True])
def test_state_dict_round_trip(name, between):
    keys = [0, 3] if name == "evo" else None
    opt = make_optimizer(name, dim=6, popsize=10, seed=5, key_indices=keys)
    run(opt, bowl, 4)
    if between:
        opt.ask()  # checkpoint with a pending, not yet told population
    state = pickle.loads(pickle.dumps(opt.state_dict()))

    # the global numpy generator must not matter (pycma uses it)
    np.random.seed(123)
    expected = [a.copy() for a in run_and_collect(opt, 4)]
    resumed = make_optimizer(name, dim=6, popsize=10, seed=5, key_indices=keys)
    resumed.load_state_dict(state)
    assert resumed.generation == 4
    np.random.seed(999)
    got = run_and_collect(resumed, 4)
    for a, b in zip(expected, got, strict=True):
        np.testing.assert_array_equal(a, b)
    assert resumed.best_reward == opt.best_reward
    np.testing.assert_array_equal(resumed.best_x, opt.best_x)


def run_and_collect(opt: Optimizer, generations: int) -> list[np.ndarray]:
    asked = []
    for _ in range(generations):
        x = opt.ask()
        asked.append(x)
        opt.tell(x, bowl(x))
    return asked


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_run_different_seed_differs(name):
    a = run_and_collect(make_optimizer(name, dim=6, popsize=8, seed=1), 3)
    b = run_and_collect(make_optimizer(name, dim=6, popsize=8, seed=1), 3)
    c = run_and_collect(make_optimizer(name, dim=6, popsize=8, seed=2), 3)
    for u, v in zip(a, b, strict=True):
        np.testing.assert_array_equal(u, v)
    assert not np.array_equal(a[-1], c[-1])


@pytest.mark.parametrize("name", NAMES)
def test_load_state_of_other_optimizer_raises(name):
    other = next(n for n in NAMES if n != name)
    state = make_optimizer(other, dim=3, popsize=4).state_dict()
    with pytest.raises(ValueError):
        make_optimizer(name, dim=3, popsize=4).load_state_dict(state)


def test_cma_leaves_global_rng_alone():
    np.random.seed(7)
    expected = np.random.rand(3)
    np.random.seed(7)
    opt = CMAES(4, 8, seed=0)
    run(opt, lambda x: -np.sum(x**2, axis=1), 3)
    np.testing.assert_array_equal(np.random.rand(3), expected)
