"""Run an ask/tell optimizer on a batched env, with checkpoints, resume and validation.

:func:`run` writes into ``out_dir``:

* ``checkpoint.pkl`` after every generation (atomic; see :mod:`optim.checkpoint`): the
  optimizer's state, the history, the pool of best candidates and the run settings;
* ``history.csv`` after every generation (atomic), one row per generation with the columns
  :data:`HISTORY_FIELDS`;
* ``rewards.png`` at the end: best-so-far and mean reward per generation;
* ``run.json`` at the end: the summary (optimizer and settings, best action, expected reward).

Every generation ``g`` (0-based) starts with ``env.reset(seed=seed * 1_000_003 + g)``, so the
noise a generation sees does not depend on what ran before it, and resuming from a checkpoint
gives exactly the run that was not interrupted (for an optimizer whose ``state_dict`` is
complete, as :class:`optim.base.Optimizer` requires).

The rollouts go through an :class:`~optim.evaluators.Evaluator`: a plain env is wrapped in a
:class:`~optim.evaluators.LocalEvaluator`; a :class:`~optim.ray_evaluator.RayEvaluator` runs
them on a pool of Ray actors. The checkpoint holds no evaluator state, so a run may resume on
another evaluator (another machine, another number of workers).
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from optim.base import Optimizer
from optim.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from optim.evaluators import Evaluator, as_evaluator
from optim.validation import ValidationResult, validate
from simify_scene.files import atomic_write_bytes, atomic_write_text, to_jsonable

CHECKPOINT_NAME = "checkpoint.pkl"
HISTORY_NAME = "history.csv"
PLOT_NAME = "rewards.png"
SUMMARY_NAME = "run.json"

#: Columns of ``history.csv`` and keys of each ``RunResult.history`` row.
#: ``generation`` counts from 1 (generations done); ``best_reward`` is the best single rollout
#: so far; ``gen_*`` are over the generation's finite rewards; ``nan_count`` its NaN rewards;
#: ``rollouts`` its rollouts; ``seconds`` its wall time (ask, evaluate, tell).
HISTORY_FIELDS = (
    "generation",
    "best_reward",
    "gen_best",
    "gen_mean",
    "gen_std",
    "nan_count",
    "rollouts",
    "seconds",
    "rollouts_per_s",
)

_REQUIRED_KEYS = ("optimizer", "history", "pool_x", "pool_r", "settings")


@dataclass
class RunResult:
    """Outcome of :func:`run`.

    Attributes:
        best_action: ``(dim,)`` the chosen action.
        best_reward: Its validated mean reward, or its single-rollout reward without validation.
        reward_std: Standard deviation of its validation rewards (NaN without validation).
        validation: The :class:`~optim.validation.ValidationResult`, or ``None``.
        history: One dict per generation, keys :data:`HISTORY_FIELDS`.
        seconds: Wall time of all generations (including those of earlier, resumed sessions)
            plus this call's validation.
        rollouts: Rollouts of all generations plus this call's validation.
    """

    best_action: np.ndarray
    best_reward: float
    reward_std: float
    validation: ValidationResult | None
    history: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    rollouts: int = 0


@dataclass(frozen=True)
class _Settings:
    """What a run was asked for, checked: its fixed inputs (evosax's "params"), and the
    ``settings`` of its checkpoint (:meth:`to_dict`, in field order).
    """

    optimizer: str
    optimizer_settings: dict[str, Any]
    dim: int
    popsize: int
    seed: int
    generations: int
    validation_candidates: int
    validation_repeats: int
    validation_rounds: int
    validate_results: bool
    action_encoding: dict[str, Any] | None

    def to_dict(self) -> dict[str, Any]:
        """The settings as the checkpoint holds them (a plain dict, no copies)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class _State:
    """The run between generations, kept explicit (evosax style): what the checkpoint holds
    next to the optimizer's own state.

    Attributes:
        history: One row per generation done (keys :data:`HISTORY_FIELDS`).
        pool_x: ``(<= validation_candidates, dim)`` the final candidates so far, best first.
        pool_r: Their single-rollout rewards (NaN as ``-inf``).
        best_so_far: Best single rollout of all generations done (``-inf`` before the first).
        resumed_from: Generations done when this call resumed; ``None`` for a fresh run.
    """

    history: list[dict[str, Any]]
    pool_x: np.ndarray
    pool_r: np.ndarray
    best_so_far: float = -math.inf
    resumed_from: int | None = None

    @property
    def seconds(self) -> float:
        """Wall time of all generations done, earlier sessions' included."""
        return float(sum(r["seconds"] for r in self.history))

    @property
    def rollouts(self) -> int:
        """Rollouts of all generations done."""
        return int(sum(r["rollouts"] for r in self.history))


@dataclass
class _Choice:
    """Outcome of the validation stage (:func:`_choose`).

    Attributes:
        action: ``(dim,)`` the chosen action.
        reward: Its validated mean, or its single-rollout reward without validation.
        std: Standard deviation of its validation rewards (NaN without validation).
        validation: The :class:`~optim.validation.ValidationResult`, or ``None``.
        seconds: Wall time of the stage.
    """

    action: np.ndarray
    reward: float
    std: float
    validation: ValidationResult | None
    seconds: float

    @property
    def rollouts(self) -> int:
        """Rollouts of the validation (0 without)."""
        return 0 if self.validation is None else self.validation.rollouts


def generation_seed(seed: int, generation: int) -> int:
    """Env seed of 0-based ``generation`` of a run with ``seed``."""
    return int(seed) * 1_000_003 + int(generation)


def run(
    env: Any | Evaluator,
    optimizer: Optimizer,
    generations: int,
    out_dir: str | Path,
    *,
    seed: int = 0,
    validation_candidates: int = 16,
    validation_repeats: int = 64,
    validation_rounds: int = 1,
    validate_results: bool = True,
    resume: bool = False,
    progress: bool = True,
    action_encoding: dict[str, Any] | None = None,
    on_generation: Callable[[dict[str, Any]], None] | None = None,
) -> RunResult:
    """Optimise the env's reward for ``generations`` generations, then validate.

    Each generation resets the env with :func:`generation_seed`, asks the optimizer for a
    population, evaluates it (one rollout per candidate), tells the rewards, appends a history
    row and saves ``checkpoint.pkl`` and ``history.csv``. The final candidates — the
    ``validation_candidates`` best distinct candidates of the last generation, by single-rollout
    reward — are kept; at the end each is re-evaluated ``validation_repeats`` times and the best
    mean wins (with ``validation_rounds > 1`` the same budget goes by successive halving to
    fewer and fewer of them). With ``validate_results=False`` the best single-rollout candidate
    of the last generation is returned as is.

    Args:
        env: A batched env (see :mod:`optim.evaluate`) or an
            :class:`~optim.evaluators.Evaluator`, whose action size is ``optimizer.dim``. The
            caller keeps owning it (``run`` closes neither).
        optimizer: A fresh optimizer, or (with ``resume``) one built with the same arguments
            as the one of the checkpoint.
        generations: Total number of generations of the run (counting resumed ones), ``>= 1``.
        out_dir: Output folder, created if missing. A fresh run overwrites its files.
        seed: Run seed: env noise of the generations and of the validation derive from it.
        validation_candidates: Size of the pool of best candidates that is validated.
        validation_repeats: Rollouts per candidate in a one-round validation; with several
            rounds the rounds share the same budget (see :func:`~optim.validation.validate`).
        validation_rounds: Rounds of successive halving in the validation (1: the paper's).
        validate_results: Validate the pool (else "NoVal": best single rollout).
        resume: Continue from ``out_dir/checkpoint.pkl``: restore the optimizer, history and
            pool and run the generations still missing; a finished run only re-validates.
        progress: Show a tqdm progress bar (with the evaluator's fields: on Ray, the workers
            alive and the rollouts/s of each).
        action_encoding: What the env's actions mean beyond their size (plain JSON values,
            e.g. a height encoding and its range), kept in the checkpoint: a resume refuses
            a checkpoint written with another, whose population would decode differently.
        on_generation: Called with each new history row once its generation is saved (e.g.
            a live recording of the search).

    Returns:
        The :class:`RunResult`.

    Raises:
        ValueError: Bad arguments, an optimizer whose ``dim`` is not the env's action size, or
            (on resume) a checkpoint of another seed, optimizer, action size or action
            encoding.
        CheckpointError: On resume, if the checkpoint is missing, corrupt or incomplete; the
            file is left as it is.
    """
    generations, validation_candidates = _checked_counts(
        generations, validation_candidates, validation_repeats, validation_rounds, validate_results
    )
    seed = int(seed)
    evaluator = as_evaluator(env)
    dim = evaluator.dim
    if optimizer.dim != dim:
        raise ValueError(f"optimizer has dim {optimizer.dim} but the env's actions have {dim}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    settings = _Settings(
        optimizer=optimizer.name or type(optimizer).__name__,
        optimizer_settings=optimizer.settings(),
        dim=dim,
        popsize=optimizer.popsize,
        seed=seed,
        generations=generations,
        validation_candidates=validation_candidates,
        validation_repeats=int(validation_repeats),
        validation_rounds=int(validation_rounds),
        validate_results=bool(validate_results),
        action_encoding=action_encoding,
    )
    state = _start(out / CHECKPOINT_NAME, optimizer, settings, resume)
    _search(evaluator, optimizer, settings, state, out, progress, on_generation)
    choice = _choose(evaluator, settings, state)
    return _finish(out, evaluator, optimizer, settings, state, choice)


# --------------------------------------------------------------------------- stages of run
def _checked_counts(
    generations: Any,
    validation_candidates: Any,
    validation_repeats: Any,
    validation_rounds: Any,
    validate_results: bool,
) -> tuple[int, int]:
    """``generations`` and ``validation_candidates`` as ints, after checking the counts (the
    validation's only when it runs), before anything is created or rolled out.

    Raises:
        ValueError: A count that is not a positive integer.
    """
    if int(generations) != generations or generations <= 0:
        raise ValueError(f"generations must be a positive integer, got {generations!r}")
    if int(validation_candidates) != validation_candidates or validation_candidates < 1:
        raise ValueError(
            f"validation_candidates must be a positive integer, got {validation_candidates!r}"
        )
    if validate_results and (
        int(validation_repeats) != validation_repeats or validation_repeats < 1
    ):
        raise ValueError(
            f"validation_repeats must be a positive integer, got {validation_repeats!r}"
        )
    if validate_results and (int(validation_rounds) != validation_rounds or validation_rounds < 1):
        raise ValueError(f"validation_rounds must be a positive integer, got {validation_rounds!r}")
    return int(generations), int(validation_candidates)


def _start(path: Path, optimizer: Optimizer, settings: _Settings, resume: bool) -> _State:
    """A fresh run's empty state, or (``resume``) the checkpoint's, with the optimizer restored
    and the pool cut to ``validation_candidates`` (a resume may ask for fewer).

    Raises:
        CheckpointError, ValueError: See :func:`_restore`.
    """
    history: list[dict[str, Any]] = []
    pool_x = np.empty((0, settings.dim))
    pool_r = np.empty(0)
    resumed_from = None
    if resume:
        history, pool_x, pool_r = _restore(path, optimizer, settings.to_dict())
        k = settings.validation_candidates
        pool_x, pool_r = pool_x[:k], pool_r[:k]
        resumed_from = len(history)
    best_so_far = max((r["best_reward"] for r in history), default=-math.inf)
    return _State(history, pool_x, pool_r, best_so_far, resumed_from)


def _search(
    evaluator: Evaluator,
    optimizer: Optimizer,
    settings: _Settings,
    state: _State,
    out: Path,
    progress: bool,
    on_generation: Callable[[dict[str, Any]], None] | None = None,
) -> None:
    """Run the generations still missing, each checkpointed, under a tqdm progress bar."""
    done = len(state.history)
    bar = tqdm(
        total=max(settings.generations, done),
        initial=done,
        desc=str(settings.optimizer),
        unit="gen",
        disable=not progress,
        dynamic_ncols=True,
    )
    try:
        for g in range(done, settings.generations):
            row = _generation(evaluator, optimizer, settings, state, g)
            _save(out, optimizer, settings, state)
            if on_generation is not None:
                on_generation(dict(row))
            bar.update(1)
            bar.set_postfix(
                best=f"{row['best_reward']:.4g}",
                mean=f"{row['gen_mean']:.4g}",
                rps=f"{row['rollouts_per_s']:.3g}",
                **evaluator.progress(),
                refresh=False,
            )
    finally:
        bar.close()


def _generation(
    evaluator: Evaluator, optimizer: Optimizer, settings: _Settings, state: _State, g: int
) -> dict[str, Any]:
    """One generation, 0-based ``g``: reset the env with :func:`generation_seed`, ask,
    evaluate (one rollout per candidate), tell; then update ``state`` (pool, best so far,
    history) and return the new history row.
    """
    start = time.perf_counter()
    evaluator.reset(generation_seed(settings.seed, g))
    population = np.asarray(optimizer.ask(), dtype=np.float64)
    rewards = evaluator.evaluate(population)
    optimizer.tell(population, rewards)
    seconds = time.perf_counter() - start

    state.pool_x, state.pool_r = _update_pool(
        state.pool_x, state.pool_r, population, rewards, settings.validation_candidates
    )
    row = _history_row(g + 1, rewards, state.best_so_far, seconds)
    state.best_so_far = row["best_reward"]
    state.history.append(row)
    return row


def _save(out: Path, optimizer: Optimizer, settings: _Settings, state: _State) -> None:
    """Write ``checkpoint.pkl`` and ``history.csv`` (both atomic) after a generation."""
    checkpoint = {
        "optimizer": optimizer.state_dict(),
        "history": state.history,
        "pool_x": state.pool_x,
        "pool_r": state.pool_r,
        "settings": settings.to_dict(),
        "generation": len(state.history),
    }
    save_checkpoint(out / CHECKPOINT_NAME, checkpoint)
    _write_history(out / HISTORY_NAME, state.history)


def _choose(evaluator: Evaluator, settings: _Settings, state: _State) -> _Choice:
    """The validation stage: re-evaluate the pool and keep the best mean (see
    :func:`~optim.validation.validate`); without validation, the pool's best single rollout.
    """
    start = time.perf_counter()
    validation = None
    if settings.validate_results:
        validation = validate(
            evaluator,
            state.pool_x,
            settings.validation_repeats,
            settings.seed,
            rounds=settings.validation_rounds,
        )
        action = validation.action
        reward, std = validation.best_mean, validation.best_std
    else:
        action = state.pool_x[0].copy()
        reward, std = float(state.pool_r[0]), math.nan
    return _Choice(action, reward, std, validation, time.perf_counter() - start)


def _finish(
    out: Path,
    evaluator: Evaluator,
    optimizer: Optimizer,
    settings: _Settings,
    state: _State,
    choice: _Choice,
) -> RunResult:
    """Write ``rewards.png`` and ``run.json``; the :class:`RunResult`."""
    _plot(out / PLOT_NAME, state.history, choice.reward if choice.validation is not None else None)
    summary = _summary(evaluator, optimizer, settings, state, choice)
    atomic_write_text(
        out / SUMMARY_NAME,
        json.dumps(to_jsonable(summary, nonfinite_as_none=True), indent=2) + "\n",
    )
    return RunResult(
        best_action=np.asarray(choice.action, dtype=np.float64).copy(),
        best_reward=float(choice.reward),
        reward_std=float(choice.std),
        validation=choice.validation,
        history=[dict(r) for r in state.history],
        seconds=state.seconds + choice.seconds,
        rollouts=state.rollouts + choice.rollouts,
    )


def _summary(
    evaluator: Evaluator,
    optimizer: Optimizer,
    settings: _Settings,
    state: _State,
    choice: _Choice,
) -> dict[str, Any]:
    """The content of ``run.json`` (non-finite numbers still in; the writer makes them null)."""
    validation = choice.validation
    seconds, rollouts = state.seconds, state.rollouts
    return {
        "optimizer": {"name": settings.optimizer, "settings": optimizer.settings()},
        "dim": settings.dim,
        "generations": len(state.history),
        "seed": settings.seed,
        "resumed_from_generation": state.resumed_from,
        "evaluator": evaluator.describe(),
        "best_action": [float(v) for v in choice.action],
        "expected_reward": {
            "mean": choice.reward,
            "std": choice.std,
            "validated": validation is not None,
            "candidates": 0 if validation is None else int(validation.means.shape[0]),
            "repeats": 0 if validation is None else validation.repeats,
            "rounds": [] if validation is None else [list(r) for r in validation.rounds],
        },
        "best_single_reward": float(state.pool_r[0]),
        "validation": None if validation is None else validation.to_dict(),
        "timings": {
            "optimization_seconds": seconds,
            "validation_seconds": choice.seconds,
            "total_seconds": seconds + choice.seconds,
            "optimization_rollouts": rollouts,
            "validation_rollouts": choice.rollouts,
            "optimization_rollouts_per_s": rollouts / seconds if seconds > 0 else None,
        },
        "history_final": state.history[-1],
    }


# --------------------------------------------------------------------------- helpers
def _restore(
    path: Path, optimizer: Optimizer, settings: dict[str, Any]
) -> tuple[list[dict[str, Any]], np.ndarray, np.ndarray]:
    """Load the checkpoint, check it fits this run, restore the optimizer."""
    state = load_checkpoint(path)
    missing = [k for k in _REQUIRED_KEYS if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {path}: incomplete, missing {', '.join(missing)}")
    old = state["settings"]
    for key in ("optimizer", "dim", "popsize", "seed", "action_encoding"):
        if old.get(key) != settings[key]:
            raise ValueError(
                f"checkpoint {path} was written by a run with {key}={old.get(key)!r}; "
                f"this run has {key}={settings[key]!r}"
            )
    try:
        optimizer.load_state_dict(state["optimizer"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: cannot restore the optimizer ({e})") from e
    history = [dict(r) for r in state["history"]]
    pool_x = np.asarray(state["pool_x"], dtype=np.float64).reshape(-1, settings["dim"])
    pool_r = np.asarray(state["pool_r"], dtype=np.float64).reshape(-1)
    if not history or pool_x.shape[0] != pool_r.shape[0] or pool_x.shape[0] == 0:
        raise CheckpointError(f"checkpoint {path}: has no generations or candidates")
    return history, pool_x, pool_r


def _update_pool(
    pool_x: np.ndarray,
    pool_r: np.ndarray,
    population: np.ndarray,
    rewards: np.ndarray,
    size: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The ``size`` best distinct candidates of the newest population (the paper's "final
    candidates"); the previous pool is replaced.

    A pool that kept the best single rollouts of *all* generations would be filled by the first
    generation's luck: a saturating reward (Dominoes) gives many candidates the maximum once,
    and later, robust candidates could never displace them. The search itself re-evaluates its
    elites every generation, so the last population holds what survived repeated noisy trials.
    NaN rewards rank as ``-inf``; ties keep population order (the elites come first).
    """
    del pool_x, pool_r  # replaced, not merged
    rs = np.where(np.isnan(rewards), -np.inf, rewards)
    _, first = np.unique(np.ascontiguousarray(population), axis=0, return_index=True)
    keep = np.sort(first)
    order = keep[np.argsort(-rs[keep], kind="stable")][:size]
    return population[order].copy(), rs[order].copy()


def _history_row(
    generation: int, rewards: np.ndarray, best_so_far: float, seconds: float
) -> dict[str, Any]:
    finite = rewards[np.isfinite(rewards)]
    not_nan = rewards[~np.isnan(rewards)]
    gen_best = float(not_nan.max()) if not_nan.size else math.nan
    best = best_so_far if not gen_best > best_so_far else gen_best
    return {
        "generation": int(generation),
        "best_reward": float(best),
        "gen_best": gen_best,
        "gen_mean": float(finite.mean()) if finite.size else math.nan,
        "gen_std": float(finite.std()) if finite.size else math.nan,
        "nan_count": int(np.isnan(rewards).sum()),
        "rollouts": int(rewards.size),
        "seconds": float(seconds),
        "rollouts_per_s": float(rewards.size / seconds) if seconds > 0 else math.inf,
    }


def _write_history(path: Path, history: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=HISTORY_FIELDS, lineterminator="\n")
    writer.writeheader()
    for row in history:
        writer.writerow({k: row[k] for k in HISTORY_FIELDS})
    atomic_write_text(path, buf.getvalue())


def _plot(path: Path, history: list[dict[str, Any]], validated: float | None) -> None:
    """Best-so-far and mean (with its std band) reward per generation, as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    def col(key: str) -> np.ndarray:
        v = np.array([r[key] for r in history], dtype=np.float64)
        return np.where(np.isfinite(v), v, np.nan)

    gens = col("generation")
    best, mean, std = col("best_reward"), col("gen_mean"), col("gen_std")
    fig = Figure(figsize=(7, 4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot(gens, best, marker=".", label="best so far (single rollout)")
    ax.plot(gens, mean, marker=".", label="generation mean")
    ax.fill_between(gens, mean - std, mean + std, alpha=0.2, color="C1", linewidth=0)
    if validated is not None and np.isfinite(validated):
        ax.axhline(validated, color="k", linestyle="--", linewidth=1, label="validated mean")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("generation")
    ax.set_ylabel("reward")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())
