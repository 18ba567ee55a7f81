"""Evaluators: what the run loop calls with a batch of actions to get their rewards back.

An :class:`Evaluator` hides *where* the rollouts run. :class:`LocalEvaluator` steps one env in
this process (the env may itself spread its copies over processes);
:class:`optim.ray_evaluator.RayEvaluator` spreads the batch over a pool of Ray actors, each
owning its own env. Both follow the same contract:

* ``reset(seed)`` fixes the noise stream: rollout ``k`` of the evaluations that follow (counted
  over all ``evaluate`` calls since the reset) sees the noise the env draws for rollout ``k``
  after ``env.reset(seed=seed)``;
* ``evaluate(actions)`` returns one reward per row of ``actions``, in order.

``optim`` imports nothing of ``simify_gym``: evaluators take envs (or env factories) made by
the caller.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from optim.evaluate import action_dim, batch_size, evaluate, reset


class Evaluator(ABC):
    """Rewards of batches of actions, one rollout per row.

    Attributes:
        dim: Length of one action.
    """

    dim: int

    @abstractmethod
    def reset(self, seed: int) -> None:
        """Seed the noise of the rollouts that follow (see the module docstring)."""

    @abstractmethod
    def evaluate(self, actions: np.ndarray) -> np.ndarray:
        """``(n,)`` float64 rewards of ``(n, dim)`` actions, in order; NaN stays NaN."""

    def progress(self) -> dict[str, str]:
        """Short fields for a progress bar (e.g. workers alive); none by default."""
        return {}

    def describe(self) -> dict[str, Any]:
        """A JSON-friendly description for run summaries."""
        return {"kind": type(self).__name__}

    def close(self) -> None:
        """Release what the evaluator owns (nothing by default)."""

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LocalEvaluator(Evaluator):
    """Evaluate on one batched env in this process (what :func:`optim.run` does with an env).

    Args:
        env: A batched env or Gymnasium ``VectorEnv`` (see :mod:`optim.evaluate`). The caller
            keeps owning it: :meth:`close` does not close it.
    """

    def __init__(self, env: Any):
        self.env = env
        self.dim = action_dim(env)

    def reset(self, seed: int) -> None:
        """``env.reset(seed=seed)``."""
        reset(self.env, seed)

    def evaluate(self, actions: np.ndarray) -> np.ndarray:
        """:func:`optim.evaluate.evaluate` on the env."""
        return evaluate(self.env, actions)

    def describe(self) -> dict[str, Any]:
        """Kind and ``num_envs`` of the env."""
        return {"kind": "local", "num_envs": batch_size(self.env)}


def as_evaluator(env_or_evaluator: Any) -> Evaluator:
    """The argument if it is an :class:`Evaluator`, else a :class:`LocalEvaluator` of it."""
    if isinstance(env_or_evaluator, Evaluator):
        return env_or_evaluator
    return LocalEvaluator(env_or_evaluator)
