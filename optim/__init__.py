"""Black-box ask/tell optimizers over ``[-1, 1]^dim``, their registry, the run loop and the
evaluators it runs rollouts on (this process, or a pool of Ray actors: Ray is optional and
imported only when used).
"""

from __future__ import annotations

from optim.base import OPTIMIZERS, Optimizer
from optim.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from optim.cmaes import CMAES
from optim.evaluate import evaluate, reset
from optim.evaluators import Evaluator, LocalEvaluator, as_evaluator
from optim.evolution import EvolutionarySearch
from optim.random_search import RandomSearch
from optim.ray_evaluator import GymMake, RayEvaluator, WorkerStartError
from optim.ray_session import RayConnectionError, RayUnavailableError, init_ray, ray_session
from optim.run import RunResult, run
from optim.validation import ValidationResult, validate

# Registered here rather than by a decorator in each module so that the order is this one (the
# CLI lists the names in registry order; the imports above run in alphabetical order).
OPTIMIZERS.register("evo", EvolutionarySearch)
OPTIMIZERS.register("random", RandomSearch)
OPTIMIZERS.register("cma", CMAES)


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
    # Not OPTIMIZERS.get: its message says "valid:", and the CLI and tests read "valid names:".
    if name not in OPTIMIZERS:
        raise ValueError(
            f"unknown optimizer {name!r}; valid names: {', '.join(sorted(OPTIMIZERS))}"
        )
    return OPTIMIZERS.make(name, dim, popsize, seed=seed, key_indices=key_indices, **params)


__all__ = [
    "CMAES",
    "OPTIMIZERS",
    "CheckpointError",
    "Evaluator",
    "EvolutionarySearch",
    "GymMake",
    "LocalEvaluator",
    "Optimizer",
    "RandomSearch",
    "RayConnectionError",
    "RayEvaluator",
    "RayUnavailableError",
    "RunResult",
    "ValidationResult",
    "WorkerStartError",
    "as_evaluator",
    "evaluate",
    "init_ray",
    "load_checkpoint",
    "make_optimizer",
    "ray_session",
    "reset",
    "run",
    "save_checkpoint",
    "validate",
]
