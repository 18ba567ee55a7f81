"""The ask/tell interface every optimizer in ``optim`` implements, and the registry.

Optimizers *maximise* a reward over the box ``[-1, 1]^dim``. They are batch in, batch out:
``ask()`` returns a population ``(popsize, dim)``, ``tell(population, rewards)`` takes the
rewards ``(popsize,)`` of exactly that population. Their whole state (including the random
generator) round-trips through ``state_dict()`` / ``load_state_dict()`` so a run can be
checkpointed and resumed bit for bit.

Optimizers are registered by name in :data:`OPTIMIZERS` (``optim/__init__.py`` registers the
built-in ones); :func:`optim.make_optimizer` builds one by name.

``optim`` imports nothing of ``simify_gym``, ``real2sim`` or ``robot``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from simify_scene.registry import Registry


class Optimizer(ABC):
    """Ask/tell black-box maximiser over ``[-1, 1]^dim``.

    Args:
        dim: Number of genes.
        popsize: Candidates per generation.
        seed: Seed of the optimizer's own random generator.
        key_indices: Optional ``(M,)`` positions of the "random key" genes whose argsort is
            an order (one per object); optimizers that mutate orders swap or move them.
    """

    #: The registry name, set by ``OPTIMIZERS.register`` (also the checkpoint's tag of the state).
    name: str = ""

    def __init__(self, dim: int, popsize: int, seed: int = 0, key_indices=None):
        if int(dim) != dim or dim < 1:
            raise ValueError(f"dim must be a positive integer, got {dim!r}")
        if int(popsize) != popsize or popsize < 2:
            raise ValueError(f"popsize must be an integer >= 2, got {popsize!r}")
        self.dim = int(dim)
        self.popsize = int(popsize)
        self.seed = int(seed)
        self.key_indices = None if key_indices is None else np.asarray(key_indices, dtype=int)
        self.rng = np.random.default_rng(seed)
        self.generation = 0
        self.best_x: np.ndarray | None = None
        self.best_reward = -np.inf

    @abstractmethod
    def ask(self) -> np.ndarray:
        """The next population, ``(popsize, dim)`` in ``[-1, 1]``."""

    @abstractmethod
    def _tell(self, population: np.ndarray, rewards: np.ndarray) -> None:
        """Update the search state from a told population (rewards finite)."""

    def tell(self, population: np.ndarray, rewards: np.ndarray) -> None:
        """Report the rewards of the population ``ask()`` returned.

        NaN rewards count as the worst possible (``-inf``); they never crash the run.
        """
        population = np.asarray(population, dtype=np.float64)
        rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
        if population.shape != (self.popsize, self.dim) or rewards.shape != (self.popsize,):
            raise ValueError(
                f"tell expects population ({self.popsize}, {self.dim}) and rewards"
                f" ({self.popsize},), got {population.shape} and {rewards.shape}"
            )
        rewards = np.where(np.isnan(rewards), -np.inf, rewards)
        i = int(np.argmax(rewards))
        if rewards[i] > self.best_reward:
            self.best_reward = float(rewards[i])
            self.best_x = population[i].copy()
        self._tell(population, rewards)
        self.generation += 1

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: picklable, numpy arrays and plain values."""
        return {
            "name": self.name,
            "generation": self.generation,
            "rng": self.rng.bit_generator.state,
            "best_x": self.best_x,
            "best_reward": self.best_reward,
            **self._state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state written by :meth:`state_dict` of the same optimizer class."""
        if state.get("name") != self.name:
            raise ValueError(f"state of optimizer {state.get('name')!r} given to {self.name!r}")
        self.generation = int(state["generation"])
        self.rng.bit_generator.state = state["rng"]
        self.best_x = state["best_x"]
        self.best_reward = float(state["best_reward"])
        self._load_state(state)

    def _state(self) -> dict[str, Any]:
        return {}

    def _load_state(self, state: dict[str, Any]) -> None:
        pass

    def settings(self) -> dict[str, Any]:
        """The optimizer's hyper-parameters (for plan files and logs)."""
        return {"popsize": self.popsize, "seed": self.seed}


#: Optimizer name -> :class:`Optimizer` subclass.
OPTIMIZERS: Registry[type[Optimizer]] = Registry("optimizer")
