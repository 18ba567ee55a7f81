"""Black-box ask/tell optimizers over ``[-1, 1]^dim`` and their registry."""

from __future__ import annotations

from optim.base import Optimizer
from optim.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from optim.cmaes import CMAES
from optim.evaluate import evaluate, reset
from optim.evolution import EvolutionarySearch
from optim.random_search import RandomSearch
from optim.run import RunResult, run
from optim.validation import ValidationResult, validate

#: Optimizer classes by their ``name``.
OPTIMIZERS: dict[str, type[Optimizer]] = {
    EvolutionarySearch.name: EvolutionarySearch,
    RandomSearch.name: RandomSearch,
    CMAES.name: CMAES,
}


def make_optimizer(
    name: str, dim: int, popsize: int, seed: int = 0, key_indices=None, **params
) -> Optimizer:
    """Build a registered optimizer by name.

    Args:
        name: One of ``OPTIMIZERS`` (``"evo"``, ``"random"``, ``"cma"``).
        dim: Number of genes.
        popsize: Candidates per generation.
        seed: Seed of the optimizer.
        key_indices: Optional positions of the random-key (order) genes.
        **params: The optimizer's own hyper-parameters (e.g. ``sigma_init`` for ``"evo"``).

    Returns:
        The optimizer.

    Raises:
        ValueError: For an unknown name (the message lists the valid ones) or bad arguments.
    """
    try:
        cls = OPTIMIZERS[name]
    except KeyError:
        raise ValueError(
            f"unknown optimizer {name!r}; valid names: {', '.join(sorted(OPTIMIZERS))}"
        ) from None
    return cls(dim, popsize, seed=seed, key_indices=key_indices, **params)


__all__ = [
    "CMAES",
    "OPTIMIZERS",
    "CheckpointError",
    "EvolutionarySearch",
    "Optimizer",
    "RandomSearch",
    "RunResult",
    "ValidationResult",
    "evaluate",
    "load_checkpoint",
    "make_optimizer",
    "reset",
    "run",
    "save_checkpoint",
    "validate",
]
