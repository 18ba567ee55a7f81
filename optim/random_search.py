"""Uniform random search over ``[-1, 1]^dim`` (the paper's MeshGen-Rand baseline)."""

from __future__ import annotations

from typing import Any

import numpy as np

from optim.base import Optimizer


class RandomSearch(Optimizer):
    """Every generation is drawn uniformly at random from ``[-1, 1]^dim``.

    Rewards are only used to track ``best_x`` / ``best_reward`` (done by the base class).
    ``ask()`` is idempotent until the next ``tell()``: asking twice returns the same
    population, so a checkpoint taken between ask and tell resumes identically.

    Args:
        dim: Number of genes.
        popsize: Candidates per generation.
        seed: Seed of the optimizer's random generator.
        key_indices: Accepted for a uniform interface; ignored (random keys are uniform too).
    """

    def __init__(self, dim: int, popsize: int, seed: int = 0, key_indices=None):
        super().__init__(dim, popsize, seed=seed, key_indices=key_indices)
        self._population: np.ndarray | None = None

    def ask(self) -> np.ndarray:
        """A fresh uniform population ``(popsize, dim)``, the same one until told."""
        if self._population is None:
            self._population = self.rng.uniform(-1.0, 1.0, size=(self.popsize, self.dim))
        return self._population.copy()

    def _tell(self, population: np.ndarray, rewards: np.ndarray) -> None:
        self._population = None

    def _state(self) -> dict[str, Any]:
        return {"population": None if self._population is None else self._population.copy()}

    def _load_state(self, state: dict[str, Any]) -> None:
        pop = state["population"]
        self._population = None if pop is None else np.array(pop, dtype=np.float64)
