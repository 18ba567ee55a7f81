"""The paper's ablation on the built-in scenes: random search, evolution, evolution + validation.

Run: ``python examples/ablation.py [--seeds 5] [--eval-repeats 2048] [--workers N]``.

Each task is searched with its config (:mod:`simify.search_configs`: population,
generations, height mode and drop gaps; ``--num-envs`` / ``--generations`` override them).
Methods (all with the same search budget per task, ``num_envs`` x ``generations`` rollouts, in
the same env):

* ``random``: uniform random arrangements (poses and orders; the paper's MeshGen-Rand), the
  best single rollout is chosen;
* ``noval``: the evolutionary search (the paper's Algorithm 1), best single rollout ("NoVal");
* ``full``: the evolutionary search, then the validation of its final candidates (the task's
  config: the best 128 by single rollout, 4 rounds of successive halving over 4096 noisy
  rollouts; ``--validation-candidates``, ``--validation-repeats``, ``--validation-rounds``
  override it), the best mean is chosen.

Every chosen action is then scored the paper's way: ``--eval-repeats`` fresh noisy rollouts
(env seed ``10_000 + seed``), task score in % averaged over them. The table gives mean ± std
(``ddof=1``) over the seeds; the Mean column averages the tasks per seed first. Results go to
``--out`` (JSON, rewritten atomically after every run).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import optim
import simify_gym  # noqa: F401  (registers the Simify-* ids)
from simify.search_configs import search_config
from simify_scene.files import atomic_write_text

TASKS = {
    "stacking": "Simify-Stacking",
    "cantilever": "Simify-Cantilever",
    "dominoes": "Simify-Dominoes",
}
TITLES = {"stacking": "Stacking", "cantilever": "Cantilever", "dominoes": "Dominoes"}
#: method -> (optimizer name, validate)
METHODS = {"random": ("random", False), "noval": ("evo", False), "full": ("evo", True)}
#: Task scores (%) of the paper's ablation table.
PAPER = {
    "random": {"stacking": 29.8, "cantilever": 0.0, "dominoes": 1.1, "mean": 10.3},
    "noval": {"stacking": 62.6, "cantilever": 45.6, "dominoes": 83.8, "mean": 64.0},
    "full": {"stacking": 82.2, "cantilever": 85.9, "dominoes": 94.3, "mean": 87.5},
}
EVAL_SEED_OFFSET = 10_000
RESULTS = Path(__file__).resolve().parent / "results"


def make_env(task: str, num_envs: int, workers: int):
    """The unwrapped batched env of a task, with its search config's height mode, gaps and
    penetration tolerance.
    """
    config = search_config(TASKS[task])
    return gym.make(
        TASKS[task],
        num_envs=num_envs,
        num_workers=workers,
        height_mode=config.height_mode,
        drop_gap=config.drop_gap,
        max_penetration=config.max_penetration,
    ).unwrapped


def score_action(env, action: np.ndarray, repeats: int, seed: int) -> dict[str, float]:
    """Score one action over ``repeats`` noisy rollouts (env seed ``10_000 + seed``)."""
    start = time.perf_counter()
    optim.reset(env, EVAL_SEED_OFFSET + seed)
    rewards = optim.evaluate(env, np.tile(np.asarray(action, dtype=np.float64), (repeats, 1)))
    scores = env.task.rollout_scores(rewards)
    return {
        "score_mean": float(scores.mean()),
        "score_std": float(scores.std()),
        "nan_rollouts": int(np.isnan(rewards).sum()),
        "eval_seconds": time.perf_counter() - start,
    }


def search_and_score(
    env,
    optimizer_name: str,
    validate: bool,
    *,
    generations: int,
    seed: int,
    validation_candidates: int,
    validation_repeats: int,
    validation_rounds: int,
    eval_repeats: int,
) -> dict[str, Any]:
    """One ``optim.run`` (outputs in a temp dir) plus the paper-style score of its winner."""
    params = {"generations": generations} if optimizer_name == "evo" else {}
    optimizer = optim.make_optimizer(
        optimizer_name,
        dim=env.codec.dim,
        popsize=env.num_envs,
        seed=seed,
        key_indices=env.order_key_indices,
        **params,
    )
    with tempfile.TemporaryDirectory(prefix="simify-ablation-") as out:
        result = optim.run(
            env,
            optimizer,
            generations,
            out,
            seed=seed,
            validation_candidates=validation_candidates,
            validation_repeats=validation_repeats,
            validation_rounds=validation_rounds,
            validate_results=validate,
            progress=False,
        )
    if result.validation is not None:
        v = result.validation
        expected = float(env.task.rollout_scores(v.best_rewards).mean())
    else:
        expected = float(env.task.rollout_scores(np.array([result.best_reward]))[0])
    row = {
        "optimizer": optimizer_name,
        "validated": validate,
        "generations": generations,
        "popsize": int(env.num_envs),
        "seed": seed,
        "expected_score": expected,  # what the search itself believes (biased without validation)
        "run_seconds": result.seconds,
        "rollouts": int(result.rollouts),
        "best_action": [float(x) for x in result.best_action],
    }
    row.update(score_action(env, result.best_action, eval_repeats, seed))
    return row


def mean_std(values) -> tuple[float, float]:
    """Mean and sample std (``ddof=1``; 0 for a single value)."""
    a = np.asarray(list(values), dtype=np.float64)
    if a.size == 0:
        return float("nan"), float("nan")
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def summarize(runs: list[dict], tasks: list[str], methods: list[str]) -> dict[str, dict]:
    """``{method: {task or "mean": {"mean", "std", "n"}}}`` over seeds."""
    summary: dict[str, dict] = {}
    for m in methods:
        cells: dict[str, dict] = {}
        per_seed: dict[int, dict[str, float]] = {}
        for t in tasks:
            rows = [r for r in runs if r["method"] == m and r["task"] == t]
            mu, sd = mean_std(r["score_mean"] for r in rows)
            cells[t] = {"mean": mu, "std": sd, "n": len(rows)}
            for r in rows:
                per_seed.setdefault(r["seed"], {})[t] = r["score_mean"]
        complete = [np.mean(list(s.values())) for s in per_seed.values() if len(s) == len(tasks)]
        mu, sd = mean_std(complete)
        cells["mean"] = {"mean": mu, "std": sd, "n": len(complete)}
        summary[m] = cells
    return summary


def markdown_table(summary: dict, tasks: list[str]) -> str:
    """Measured and paper tables, rows methods, columns the tasks and their mean."""
    cols = [TITLES[t] for t in tasks] + ["Mean"]
    keys = tasks + ["mean"]
    head = "| method | " + " | ".join(cols) + " |\n|---|" + "---:|" * len(cols) + "\n"
    measured = head + "".join(
        f"| {m} | "
        + " | ".join(
            "–" if not c[k]["n"] else f"{c[k]['mean']:.1f} ± {c[k]['std']:.1f}" for k in keys
        )
        + " |\n"
        for m, c in summary.items()
    )
    paper = head + "".join(
        f"| {m} | " + " | ".join(f"{PAPER[m][k]:.1f}" for k in keys) + " |\n"
        for m in summary
        if m in PAPER
    )
    note = "" if len(tasks) == 3 else "\n(the paper's Mean is over all three tasks)\n"
    return f"Measured (task score %, mean ± std over seeds):\n\n{measured}\nPaper:\n\n{paper}{note}"


def write_json(path: Path, data: Any) -> None:
    """Write JSON atomically (see :func:`simify_scene.files.atomic_write_text`)."""
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


#: The ``--validation-*`` flags' keys, also fields of
#: :class:`simify.search_configs.SearchConfig`.
VALIDATION_KEYS = ("validation_candidates", "validation_repeats", "validation_rounds")


def validation_settings(args: argparse.Namespace, config) -> dict[str, int]:
    """The validation flags, each taken from the task's search config where not given."""
    given = {key: getattr(args, key) for key in VALIDATION_KEYS}
    return {key: getattr(config, key) if v is None else v for key, v in given.items()}


def validation_flags(args: argparse.Namespace) -> tuple[int | None, ...]:
    """The ``--validation-*`` values as given (None: the task's config)."""
    return tuple(getattr(args, key) for key in VALIDATION_KEYS)


def common_args(parser: argparse.ArgumentParser, seeds: int, out: Path) -> None:
    """Flags shared by the ablation and the scaling study."""
    parser.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    parser.add_argument("--seeds", type=int, default=seeds, help="seeds 0..N-1")
    parser.add_argument("--validation-candidates", type=int, default=None, help="(task config)")
    parser.add_argument("--validation-repeats", type=int, default=None, help="(task config)")
    parser.add_argument("--validation-rounds", type=int, default=None, help="(task config)")
    parser.add_argument("--eval-repeats", type=int, default=2048)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, default=out, help="JSON results file")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    common_args(parser, seeds=5, out=RESULTS / "ablation.json")
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), default=list(METHODS))
    parser.add_argument("--num-envs", type=int, default=None, help="default: each task's config")
    parser.add_argument("--generations", type=int, default=None, help="default: task config")
    args = parser.parse_args()
    numbers = [args.seeds, args.eval_repeats, args.workers]
    optional = (args.num_envs, args.generations, *validation_flags(args))
    numbers += [v for v in optional if v is not None]
    if min(numbers) < 1:
        parser.error(
            "--seeds, --num-envs, --generations, --eval-repeats, --workers and the"
            " --validation-* flags must be >= 1"
        )

    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    settings["eval_seed"] = f"{EVAL_SEED_OFFSET} + seed"
    settings["search_configs"] = {t: search_config(TASKS[t]).to_dict() for t in args.tasks}
    runs: list[dict] = []
    total = len(args.tasks) * len(args.methods) * args.seeds
    start = time.perf_counter()
    for task in args.tasks:
        built = time.perf_counter()
        config = search_config(TASKS[task])
        num_envs = args.num_envs or config.num_envs
        generations = args.generations or config.generations
        env = make_env(task, num_envs, args.workers)
        print(f"{TASKS[task]}: env built in {time.perf_counter() - built:.1f} s", flush=True)
        try:
            for method in args.methods:
                name, validate = METHODS[method]
                for seed in range(args.seeds):
                    row = search_and_score(
                        env,
                        name,
                        validate,
                        generations=generations,
                        seed=seed,
                        **validation_settings(args, config),
                        eval_repeats=args.eval_repeats,
                    )
                    runs.append({"task": task, "method": method, **row})
                    print(
                        f"[{len(runs)}/{total}] {task:10s} {method:6s} seed {seed}:"
                        f" score {row['score_mean']:5.1f} ± {row['score_std']:4.1f} %"
                        f" (search expected {row['expected_score']:5.1f} %),"
                        f" run {row['run_seconds']:.1f} s + eval {row['eval_seconds']:.1f} s",
                        flush=True,
                    )
                    summary = summarize(runs, args.tasks, args.methods)
                    write_json(
                        args.out,
                        {
                            "settings": settings,
                            "summary": summary,
                            "paper": PAPER,
                            "runs": runs,
                            "seconds": time.perf_counter() - start,
                        },
                    )
        finally:
            env.close()
    print()
    print(markdown_table(summarize(runs, args.tasks, args.methods), args.tasks))
    print(f"{len(runs)} runs in {time.perf_counter() - start:.0f} s; wrote {args.out}")


if __name__ == "__main__":  # the CPU workers start with spawn
    main()
