"""The paper's evolutionary search (Algorithm 1): elites, softmax selection, mutation.

Each generation the top ``elite_frac`` of the told population is carried over unchanged;
the rest is bred from parents drawn with a softmax over the (standardised) rewards and
mutated: Gaussian noise on every continuous gene, and, with probability
``order_mutation_prob``, a swap or a move in the placement order encoded by the random-key
genes (``key_indices``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from optim.base import Optimizer

#: Per-generation decay of the mutation std when the number of generations is unknown.
UNKNOWN_HORIZON_DECAY = 0.9


class EvolutionarySearch(Optimizer):
    """Elitist evolutionary search over ``[-1, 1]^dim`` with order-aware mutation.

    The first population is uniform in ``[-1, 1]``. ``ask()`` is idempotent until the next
    ``tell()``. The next population is computed in ``tell()`` from the *told* population and
    its rewards: rows ``0 .. n_elite-1`` are the elites (best first, unchanged), the others
    are mutated children (``last_parents`` holds the told-population index of each child's
    parent, ``-1`` for elites).

    Genes at ``key_indices`` are random keys whose argsort is a placement order; they are
    never perturbed by Gaussian noise, only permuted by order mutation (so the order changes
    in discrete steps). All other genes are continuous. With ``key_indices=None`` every gene
    is continuous.

    Args:
        dim: Number of genes.
        popsize: Candidates per generation.
        seed: Seed of the optimizer's random generator.
        key_indices: Optional positions of the random-key genes (distinct, in ``[0, dim)``).
        elite_frac: Fraction of the population kept unchanged (at least one candidate).
        temperature: Softmax temperature on rewards standardised by their std; lower is
            greedier.
        sigma_init: Std of the Gaussian mutation in the first generation.
        sigma_final: Std reached at the last generation (and the floor of the decay).
        generations: Planned number of generations; the std decays geometrically from
            ``sigma_init`` to ``sigma_final`` over them. ``None``: decay by
            ``UNKNOWN_HORIZON_DECAY`` per generation, floored at ``sigma_final``.
        order_mutation_prob: Per-child probability of an order mutation (swap the values
            of two keys, or move one key to a random rank, 50/50).
        crossover: If true, each child is a uniform crossover of two softmax-drawn parents
            (continuous genes mixed gene by gene, the keys taken whole from one parent)
            before mutation.

    Raises:
        ValueError: On invalid sizes or hyper-parameters.
    """

    def __init__(
        self,
        dim: int,
        popsize: int,
        seed: int = 0,
        key_indices=None,
        *,
        elite_frac: float = 0.05,
        temperature: float = 1.0,
        sigma_init: float = 0.3,
        sigma_final: float = 0.02,
        generations: int | None = None,
        order_mutation_prob: float = 0.3,
        crossover: bool = False,
    ):
        super().__init__(dim, popsize, seed=seed, key_indices=key_indices)
        if not 0.0 <= elite_frac <= 1.0:
            raise ValueError(f"elite_frac must be in [0, 1], got {elite_frac!r}")
        if not temperature > 0.0:
            raise ValueError(f"temperature must be > 0, got {temperature!r}")
        if not (sigma_init > 0.0 and sigma_final > 0.0):
            raise ValueError(
                f"sigma_init and sigma_final must be > 0, got {sigma_init!r}, {sigma_final!r}"
            )
        if generations is not None and (int(generations) != generations or generations < 1):
            raise ValueError(f"generations must be a positive integer or None, got {generations!r}")
        if not 0.0 <= order_mutation_prob <= 1.0:
            raise ValueError(f"order_mutation_prob must be in [0, 1], got {order_mutation_prob!r}")
        if self.key_indices is not None:
            keys = self.key_indices.reshape(-1)
            if keys.size and (keys.min() < 0 or keys.max() >= self.dim):
                raise ValueError(f"key_indices must lie in [0, {self.dim}), got {keys.tolist()}")
            if np.unique(keys).size != keys.size:
                raise ValueError(f"key_indices must be distinct, got {keys.tolist()}")
            self.key_indices = keys
        self.elite_frac = float(elite_frac)
        self.temperature = float(temperature)
        self.sigma_init = float(sigma_init)
        self.sigma_final = float(sigma_final)
        self.generations = None if generations is None else int(generations)
        self.order_mutation_prob = float(order_mutation_prob)
        self.crossover = bool(crossover)
        self.n_elite = min(self.popsize, max(1, int(self.elite_frac * self.popsize)))

        keys = np.zeros(self.dim, dtype=bool)
        if self.key_indices is not None:
            keys[self.key_indices] = True
        self._continuous = np.flatnonzero(~keys)

        self._population: np.ndarray | None = None  # the next population to ask
        self._told_population: np.ndarray | None = None
        self._told_rewards: np.ndarray | None = None
        self.last_parents: np.ndarray | None = None

    # ------------------------------------------------------------------ schedule
    def sigma_at(self, generation: int) -> float:
        """Mutation std used when breeding from the told population of ``generation``.

        Args:
            generation: Index of the told generation (0 for the first).

        Returns:
            ``sigma_init`` at generation 0, decaying geometrically to ``sigma_final`` at
            generation ``generations - 1`` (and staying there); with unknown ``generations``
            ``sigma_init * 0.9**generation`` floored at ``sigma_final``.
        """
        g = max(0, int(generation))
        if self.generations is None:
            return max(self.sigma_final, self.sigma_init * UNKNOWN_HORIZON_DECAY**g)
        if self.generations == 1:
            return self.sigma_final
        frac = min(1.0, g / (self.generations - 1))
        return float(self.sigma_init * (self.sigma_final / self.sigma_init) ** frac)

    @property
    def sigma(self) -> float:
        """The mutation std the next ``tell()`` will use."""
        return self.sigma_at(self.generation)

    # ------------------------------------------------------------------ selection
    def selection_probabilities(self, rewards: np.ndarray) -> np.ndarray:
        """Softmax parent-selection probabilities of a told population.

        Rewards are divided by the std of the finite ones and by ``temperature``. ``-inf``
        rewards (NaN is told as ``-inf``) get probability 0 unless every reward is ``-inf``,
        in which case selection is uniform. If some rewards are ``+inf`` they share all the
        probability. Equal finite rewards give uniform probabilities.

        Args:
            rewards: ``(n,)`` rewards, NaN allowed (treated as ``-inf``).

        Returns:
            ``(n,)`` probabilities summing to 1.
        """
        r = np.asarray(rewards, dtype=np.float64).reshape(-1)
        r = np.where(np.isnan(r), -np.inf, r)
        n = r.size
        pos_inf = np.isposinf(r)
        if pos_inf.any():
            return pos_inf / pos_inf.sum()
        finite = np.isfinite(r)
        if not finite.any():
            return np.full(n, 1.0 / n)
        rf = r[finite]
        std = float(rf.std())
        p = np.zeros(n)
        if std > 0.0 and np.isfinite(std):
            z = (rf - rf.max()) / (std * self.temperature)
            w = np.exp(z)
            p[finite] = w / w.sum()
        else:
            p[finite] = 1.0 / rf.size
        return p

    # ------------------------------------------------------------------ mutation
    def _mutate_order(self, child: np.ndarray) -> None:
        """Swap two key values or move one key to a random rank (in place)."""
        keys = self.key_indices
        m = keys.size
        if self.rng.random() < 0.5:
            a, b = self.rng.choice(m, size=2, replace=False)
            child[keys[a]], child[keys[b]] = child[keys[b]], child[keys[a]]
        else:
            values = child[keys]
            order = list(np.argsort(values, kind="stable"))  # order[rank] = key number
            i = int(self.rng.integers(m))
            rank = order.index(i)
            new_rank = int(self.rng.integers(m - 1))
            new_rank += new_rank >= rank  # any rank but the current one
            order.pop(rank)
            order.insert(new_rank, i)
            child[keys[np.asarray(order)]] = np.sort(values)

    def _breed(self, population: np.ndarray, probs: np.ndarray, n: int) -> np.ndarray:
        parents = self.rng.choice(population.shape[0], size=n, p=probs)
        children = population[parents].copy()
        if self.crossover:
            others = self.rng.choice(population.shape[0], size=n, p=probs)
            mask = self.rng.random((n, self._continuous.size)) < 0.5
            cont = self._continuous
            children[:, cont] = np.where(
                mask, population[others][:, cont], population[parents][:, cont]
            )
            if self.key_indices is not None and self.key_indices.size:
                take = self.rng.random(n) < 0.5
                children[np.ix_(take, self.key_indices)] = population[others[take]][
                    :, self.key_indices
                ]
        sigma = self.sigma
        noise = self.rng.normal(0.0, sigma, size=(n, self._continuous.size))
        children[:, self._continuous] = np.clip(children[:, self._continuous] + noise, -1.0, 1.0)
        if self.key_indices is not None and self.key_indices.size >= 2:
            flips = self.rng.random(n) < self.order_mutation_prob
            for k in np.flatnonzero(flips):
                self._mutate_order(children[k])
        self.last_parents = np.concatenate([np.full(self.n_elite, -1), parents])
        return children

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> np.ndarray:
        """The next population ``(popsize, dim)``; uniform for the first generation."""
        if self._population is None:
            self._population = self.rng.uniform(-1.0, 1.0, size=(self.popsize, self.dim))
        return self._population.copy()

    def _tell(self, population: np.ndarray, rewards: np.ndarray) -> None:
        ranked = np.argsort(-rewards, kind="stable")  # best first; -inf last
        elites = population[ranked[: self.n_elite]].copy()
        probs = self.selection_probabilities(rewards)
        children = self._breed(population, probs, self.popsize - self.n_elite)
        self._told_population = population.copy()
        self._told_rewards = rewards.copy()
        self._population = np.concatenate([elites, children], axis=0)

    # ------------------------------------------------------------------ state
    def _state(self) -> dict[str, Any]:
        def copy(a):
            return None if a is None else np.array(a, copy=True)

        return {
            "population": copy(self._population),
            "told_population": copy(self._told_population),
            "told_rewards": copy(self._told_rewards),
            "last_parents": copy(self.last_parents),
        }

    def _load_state(self, state: dict[str, Any]) -> None:
        def arr(a, dtype=np.float64):
            return None if a is None else np.array(a, dtype=dtype)

        self._population = arr(state["population"])
        self._told_population = arr(state["told_population"])
        self._told_rewards = arr(state["told_rewards"])
        self.last_parents = arr(state["last_parents"], dtype=int)

    def settings(self) -> dict[str, Any]:
        """The hyper-parameters, for plan files and logs."""
        return {
            **super().settings(),
            "elite_frac": self.elite_frac,
            "temperature": self.temperature,
            "sigma_init": self.sigma_init,
            "sigma_final": self.sigma_final,
            "generations": self.generations,
            "order_mutation_prob": self.order_mutation_prob,
            "crossover": self.crossover,
        }
