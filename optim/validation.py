"""Re-evaluate the best candidates of a search many times and keep the best on average.

A search ranks candidates by one noisy rollout each, so its single best reward is biased
upwards (the winner's curse). :func:`validate` rolls every candidate out more times (the env
adds fresh placement noise to each rollout) and picks the highest *mean*.

With one round (the paper's validation) every candidate gets ``repeats`` rollouts. With
``rounds=R > 1`` the same budget, ``K * repeats`` rollouts, is spent by successive halving
(Karnin et al., 2013): each round spends ``1/R`` of it on the candidates still in, and only the
best ``1/KEEP_DIVISOR`` of them by mean so far go on to the next round. A wide pool is
screened cheaply and the last few candidates are compared on hundreds of rollouts each, so
the choice is both wider and less lucky than ``K`` candidates with ``repeats`` rollouts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from optim.evaluators import Evaluator, as_evaluator

#: Mixed into the validation seed so its noise never repeats a search generation's noise.
_VALIDATION_TAG = 0x56414C49  # "VALI"
#: Each round of a multi-round validation keeps the best ``1 / KEEP_DIVISOR`` candidates.
KEEP_DIVISOR = 4


def validation_seed(seed: int, round_index: int = 0) -> int:
    """Env seed of round ``round_index`` of a validation with run seed ``seed`` (uint32).

    Round 0 has the seed a one-round validation always had; later rounds mix in their index.
    """
    entropy = [int(seed) % 2**64, _VALIDATION_TAG] + ([int(round_index)] if round_index else [])
    return int(np.random.SeedSequence(entropy).generate_state(1, np.uint32)[0])


def round_sizes(candidates: int, repeats: int, rounds: int) -> list[tuple[int, int]]:
    """``(candidates, repeats)`` of each round of a validation.

    Round ``i`` evaluates ``ceil(candidates / KEEP_DIVISOR**i)`` candidates (at least 1), each
    ``budget // R // n_i`` times (at least once), where the budget is ``candidates * repeats``
    and ``R`` the rounds run, so every round spends about the same share of it. A round of one
    candidate (its rollouts sharpen the chosen one's expectation) is the last one run.

    Args:
        candidates: Candidates of the first round, ``>= 1``.
        repeats: Rollouts per candidate of a one-round validation of the same budget, ``>= 1``.
        rounds: Rounds asked for, ``>= 1``.

    Raises:
        ValueError: If any argument is not a positive integer.
    """
    for name, value in (("candidates", candidates), ("repeats", repeats), ("rounds", rounds)):
        if int(value) != value or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    budget = int(candidates) * int(repeats)
    counts: list[int] = []
    for i in range(int(rounds)):
        counts.append(max(1, math.ceil(candidates / KEEP_DIVISOR**i)))
        if counts[-1] == 1:
            break  # the choice is made; more rounds would only roll the same candidate out
    return [(n, max(1, budget // len(counts) // n)) for n in counts]


@dataclass
class ValidationResult:
    """Outcome of :func:`validate`.

    Attributes:
        index: Row of the chosen candidate: of the last round's candidates, the highest mean
            reward over all its rollouts (first on ties).
        action: ``(dim,)`` the chosen candidate.
        means: ``(K,)`` mean reward per candidate over all its rollouts, NaN rollouts scored as
            the worst (see :func:`validate`).
        stds: ``(K,)`` standard deviation (``ddof=0``) per candidate, same scoring.
        rewards: Per candidate, its raw rewards (NaN kept) in the order they were rolled out;
            with several rounds the candidates dropped early have fewer.
        best_mean: ``means[index]``.
        best_std: ``stds[index]``.
        nan_counts: ``(K,)`` NaN rollouts per candidate.
        seed: The seed ``validate`` was called with.
        rounds: ``(candidates, repeats)`` of each round run.
        candidates: ``(K, dim)`` the candidates validated, in the order given.
    """

    index: int
    action: np.ndarray
    means: np.ndarray
    stds: np.ndarray
    rewards: list[np.ndarray]
    best_mean: float
    best_std: float
    nan_counts: np.ndarray
    seed: int
    rounds: list[tuple[int, int]] = field(default_factory=list)
    candidates: np.ndarray | None = None

    def preference(self) -> np.ndarray:
        """Candidate rows best first: the rounds they reached, then their mean reward.

        Row 0 is :attr:`index`, the validation's choice; then the other finalists by mean, then
        the candidates dropped after the round before, and so on (for a next-best candidate
        where the best one cannot be used, e.g. where no arm can carry it out).
        """
        return np.lexsort((np.arange(self.means.size), -self.means, -self.counts))

    def chosen(self, row: int) -> ValidationResult:
        """A copy with candidate ``row`` chosen in place of :attr:`index`."""
        if self.candidates is None:
            raise ValueError("the validation kept no candidates to choose from")
        return replace(
            self,
            index=int(row),
            action=self.candidates[row].copy(),
            best_mean=float(self.means[row]),
            best_std=float(self.stds[row]),
        )

    @property
    def counts(self) -> np.ndarray:
        """``(K,)`` rollouts per candidate."""
        return np.array([r.size for r in self.rewards], dtype=int)

    @property
    def best_rewards(self) -> np.ndarray:
        """The chosen candidate's raw rewards (NaN kept)."""
        return self.rewards[self.index]

    @property
    def repeats(self) -> int:
        """Rollouts behind the chosen candidate's mean."""
        return int(self.best_rewards.size)

    @property
    def rollouts(self) -> int:
        """Rollouts of the whole validation."""
        return int(self.counts.sum())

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
            "counts": [int(v) for v in self.counts],
            "nan_counts": [int(v) for v in self.nan_counts],
            "candidates": int(self.means.shape[0]),
            "repeats": self.repeats,
            "rounds": [list(r) for r in self.rounds],
            "seed": self.seed,
        }


def validate(
    env: Any | Evaluator,
    candidates: np.ndarray,
    repeats: int,
    seed: int,
    *,
    rounds: int = 1,
) -> ValidationResult:
    """Roll the candidates out many times and choose the highest mean reward.

    Round ``i`` resets the env with :func:`validation_seed` ``(seed, i)``, so a validation is
    reproducible and its noise differs from that of the search generations. A round's
    rollouts go through the evaluator in one population (repeat ``r`` of all its candidates,
    then repeat ``r + 1``, ...). The sizes of the rounds are :func:`round_sizes`; after each
    round but the last, the best candidates by mean so far go on; the winner is the last
    round's candidate with the highest mean over all its rollouts.

    A NaN rollout (the simulation blew up) counts as the worst: it is scored as the lowest
    finite reward of the whole validation (``-inf`` if no rollout is finite), so a candidate
    that sometimes fails is penalised but still compared on its other rollouts.

    Args:
        env: A batched env or an :class:`~optim.evaluators.Evaluator`.
        candidates: ``(K, dim)`` actions, the most promising first (ties in a round's ranking
            keep this order).
        repeats: Rollouts per candidate of the one-round validation whose budget,
            ``K * repeats``, the rounds share; ``>= 1``.
        seed: Seed the validation's env seeds are derived from.
        rounds: Rounds of successive halving; 1 is the paper's validation.

    Returns:
        The :class:`ValidationResult`.

    Raises:
        ValueError: If ``repeats`` or ``rounds`` is not a positive integer, or ``candidates``
            is not a non-empty 2-D array.
    """
    candidates = np.asarray(candidates, dtype=np.float64)
    if candidates.ndim != 2 or candidates.shape[0] == 0:
        raise ValueError(f"candidates must have shape (K >= 1, dim), got {candidates.shape}")
    k = candidates.shape[0]
    sizes = round_sizes(k, repeats, rounds)  # checks repeats and rounds
    rewards, alive = _rounds(as_evaluator(env), candidates, sizes, seed)
    means, stds = _scored_stats(rewards)
    # Among the last round's candidates only: one dropped after a lucky few rollouts may still
    # show a higher mean than the finalists' means over hundreds.
    index = int(alive[np.argmax(means[alive])])
    return ValidationResult(
        index=index,
        action=candidates[index].copy(),
        means=means,
        stds=stds,
        rewards=rewards,
        best_mean=float(means[index]),
        best_std=float(stds[index]),
        nan_counts=np.array([int(np.isnan(r).sum()) for r in rewards], dtype=int),
        seed=int(seed),
        rounds=[(int(n), int(r)) for n, r in sizes],
        candidates=candidates.copy(),
    )


def _rounds(
    evaluator: Evaluator, candidates: np.ndarray, sizes: list[tuple[int, int]], seed: int
) -> tuple[list[np.ndarray], np.ndarray]:
    """Run the rounds of :func:`validate`: each candidate's rewards in rollout order, and the
    rows of the last round's candidates.
    """
    rewards = [np.empty(0) for _ in range(candidates.shape[0])]
    alive = np.arange(candidates.shape[0])
    for i, (n, reps) in enumerate(sizes):
        if i:
            means, _ = _scored_stats(rewards)
            ranked = np.argsort(-means[alive], kind="stable")
            alive = alive[ranked[:n]]
        evaluator.reset(validation_seed(seed, i))
        flat = evaluator.evaluate(np.tile(candidates[alive], (reps, 1)))
        block = flat.reshape(reps, alive.size).T
        for row, j in zip(block, alive):
            rewards[j] = np.concatenate([rewards[j], row])
    return rewards, alive


def _scored_stats(rewards: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std per candidate with NaN scored as the lowest finite reward so far.

    A candidate without rollouts has mean ``-inf`` and std NaN.
    """
    every = np.concatenate(rewards)
    finite = every[np.isfinite(every)]
    worst = float(finite.min()) if finite.size else -np.inf
    means = np.full(len(rewards), -np.inf)
    stds = np.full(len(rewards), np.nan)
    for j, r in enumerate(rewards):
        if r.size:
            scored = np.where(np.isnan(r), worst, r)
            means[j] = scored.mean()
            if np.isfinite(means[j]):
                with np.errstate(invalid="ignore"):
                    stds[j] = scored.std()
    return means, stds
