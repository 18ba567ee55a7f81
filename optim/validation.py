"""Re-evaluate the best candidates of a search many times and keep the best on average.

A search ranks candidates by one noisy rollout each, so its single best reward is biased
upwards (the winner's curse). :func:`validate` rolls every candidate out ``repeats`` more times
(the env adds fresh placement noise to each rollout) and picks the highest *mean*.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from optim.evaluators import Evaluator, as_evaluator

#: Mixed into the validation seed so its noise never repeats a search generation's noise.
_VALIDATION_TAG = 0x56414C49  # "VALI"


def validation_seed(seed: int) -> int:
    """Env seed of a validation with run seed ``seed`` (deterministic, uint32)."""
    entropy = [int(seed) % 2**64, _VALIDATION_TAG]
    return int(np.random.SeedSequence(entropy).generate_state(1, np.uint32)[0])


@dataclass
class ValidationResult:
    """Outcome of :func:`validate`.

    Attributes:
        index: Row of the chosen candidate (highest mean reward; first on ties).
        action: ``(dim,)`` the chosen candidate.
        means: ``(K,)`` mean reward per candidate, NaN rollouts scored as the worst (see
            :func:`validate`).
        stds: ``(K,)`` standard deviation (``ddof=0``) per candidate, same scoring.
        rewards: ``(K, repeats)`` the raw rewards, NaN kept.
        best_mean: ``means[index]``.
        best_std: ``stds[index]``.
        nan_counts: ``(K,)`` NaN rollouts per candidate.
        seed: The seed ``validate`` was called with.
    """

    index: int
    action: np.ndarray
    means: np.ndarray
    stds: np.ndarray
    rewards: np.ndarray
    best_mean: float
    best_std: float
    nan_counts: np.ndarray
    seed: int

    @property
    def repeats(self) -> int:
        """Rollouts per candidate."""
        return int(self.rewards.shape[1])

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly summary (no raw rewards; non-finite numbers become ``None``)."""

        def num(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {
            "index": self.index,
            "action": [float(v) for v in self.action],
            "best_mean": num(self.best_mean),
            "best_std": num(self.best_std),
            "means": [num(v) for v in self.means],
            "stds": [num(v) for v in self.stds],
            "nan_counts": [int(v) for v in self.nan_counts],
            "candidates": int(self.means.shape[0]),
            "repeats": self.repeats,
            "seed": self.seed,
        }


def validate(
    env: Any | Evaluator, candidates: np.ndarray, repeats: int, seed: int
) -> ValidationResult:
    """Roll every candidate out ``repeats`` times and choose the highest mean reward.

    The env is first reset with :func:`validation_seed` ``(seed)``, so a validation is
    reproducible and its noise differs from that of the search generations. The
    ``K * repeats`` rollouts go through the evaluator in one population (repeat ``r`` of all
    candidates, then repeat ``r + 1``, ...).

    A NaN rollout (the simulation blew up) counts as the worst: it is scored as the lowest
    finite reward of the whole validation (``-inf`` if no rollout is finite), so a candidate
    that sometimes fails is penalised but still compared on its other rollouts.

    Args:
        env: A batched env or an :class:`~optim.evaluators.Evaluator`.
        candidates: ``(K, dim)`` actions.
        repeats: Rollouts per candidate, ``>= 1``.
        seed: Seed the validation's env seed is derived from.

    Returns:
        The :class:`ValidationResult`.

    Raises:
        ValueError: If ``repeats <= 0`` or ``candidates`` is not a non-empty 2-D array.
    """
    if int(repeats) != repeats or repeats <= 0:
        raise ValueError(f"repeats must be a positive integer, got {repeats!r}")
    repeats = int(repeats)
    candidates = np.asarray(candidates, dtype=np.float64)
    if candidates.ndim != 2 or candidates.shape[0] == 0:
        raise ValueError(f"candidates must have shape (K >= 1, dim), got {candidates.shape}")
    k = candidates.shape[0]
    evaluator = as_evaluator(env)
    evaluator.reset(validation_seed(seed))
    flat = evaluator.evaluate(np.tile(candidates, (repeats, 1)))
    rewards = flat.reshape(repeats, k).T.copy()
    nan = np.isnan(rewards)
    finite = rewards[np.isfinite(rewards)]
    worst = float(finite.min()) if finite.size else -np.inf
    scored = np.where(nan, worst, rewards)
    means = scored.mean(axis=1)
    with np.errstate(invalid="ignore"):
        stds = scored.std(axis=1)
    stds = np.where(np.isfinite(means), stds, np.nan)
    index = int(np.argmax(means))
    return ValidationResult(
        index=index,
        action=candidates[index].copy(),
        means=means,
        stds=stds,
        rewards=rewards,
        best_mean=float(means[index]),
        best_std=float(stds[index]),
        nan_counts=nan.sum(axis=1),
        seed=int(seed),
    )
