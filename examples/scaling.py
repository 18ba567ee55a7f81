"""Task score against the population size (num_envs) at a fixed search budget.

Run: ``python examples/scaling.py [--tasks dominoes] [--seeds 2] [--budget 8192] [--workers N]``.

For every ``num_envs`` in ``--num-envs`` (default 64 128 256 512 1024) the evolutionary search
with validation runs ``max(1, budget // num_envs)`` generations of ``num_envs`` rollouts, then
validates its best candidates as the task's search config says (``--validation-candidates``,
``--validation-repeats``, ``--validation-rounds`` override it; on top of the budget). The winner
is scored as in ``examples/ablation.py``: ``--eval-repeats`` noisy rollouts (env seed
``10_000 + seed``), task score in %. Writes ``--out`` (JSON, rewritten atomically after every
run) and a plot beside it (``--plot``, default the same name as PNG): task score vs num_envs,
one line per task, error bars the std over seeds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # for ``ablation`` below

from ablation import (  # noqa: E402
    RESULTS,
    TASKS,
    TITLES,
    common_args,
    make_env,
    mean_std,
    search_and_score,
    validation_flags,
    validation_settings,
    write_json,
)

from simify.search_configs import search_config  # noqa: E402


def summarize(runs: list[dict], tasks: list[str], sizes: list[int]) -> dict[str, dict]:
    """``{task: {num_envs: {"mean", "std", "n", "generations"}}}`` over seeds."""
    out: dict[str, dict] = {}
    for t in tasks:
        out[t] = {}
        for n in sizes:
            rows = [r for r in runs if r["task"] == t and r["num_envs"] == n]
            if rows:
                mu, sd = mean_std(r["score_mean"] for r in rows)
                out[t][str(n)] = {
                    "mean": mu,
                    "std": sd,
                    "n": len(rows),
                    "generations": rows[0]["generations"],
                }
    return out


def plot(path: Path, summary: dict, budget: int) -> None:
    """Task score vs num_envs, one line per task, error bars over seeds (atomic write)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for task, cells in summary.items():
        if not cells:
            continue
        sizes = sorted(int(n) for n in cells)
        means = [cells[str(n)]["mean"] for n in sizes]
        stds = [cells[str(n)]["std"] for n in sizes]
        ax.errorbar(sizes, means, yerr=stds, marker="o", capsize=3, label=TITLES[task])
    ax.set_xscale("log", base=2)
    ax.set_xlabel("num_envs (population size)")
    ax.set_ylabel("task score (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"Evolution + validation, {budget} search rollouts per run")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    common_args(parser, seeds=2, out=RESULTS / "scaling.json")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[64, 128, 256, 512, 1024])
    parser.add_argument("--budget", type=int, default=8192, help="search rollouts per run")
    parser.add_argument("--plot", type=Path, default=None, help="PNG (default: --out as .png)")
    args = parser.parse_args()
    given = [v for v in validation_flags(args) if v is not None]
    if min(args.seeds, args.budget, args.eval_repeats, args.workers, *args.num_envs, *given) < 1:
        parser.error(
            "--seeds, --budget, --eval-repeats, --workers, --num-envs and the --validation-*"
            " flags must be >= 1"
        )
    plot_path = args.plot or args.out.with_suffix(".png")

    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    settings["plot"] = str(plot_path)
    runs: list[dict] = []
    total = len(args.tasks) * len(args.num_envs) * args.seeds
    start = time.perf_counter()
    for task in args.tasks:
        for n in args.num_envs:
            generations = max(1, args.budget // n)
            env = make_env(task, n, args.workers)
            try:
                for seed in range(args.seeds):
                    row = search_and_score(
                        env,
                        "evo",
                        True,
                        generations=generations,
                        seed=seed,
                        **validation_settings(args, search_config(TASKS[task])),
                        eval_repeats=args.eval_repeats,
                    )
                    runs.append({"task": task, "num_envs": n, **row})
                    print(
                        f"[{len(runs)}/{total}] {task:10s} num_envs {n:5d} x {generations:3d}"
                        f" gen, seed {seed}: score {row['score_mean']:5.1f}"
                        f" ± {row['score_std']:4.1f} % (search expected"
                        f" {row['expected_score']:5.1f} %), run {row['run_seconds']:.1f} s"
                        f" + eval {row['eval_seconds']:.1f} s",
                        flush=True,
                    )
                    summary = summarize(runs, args.tasks, args.num_envs)
                    write_json(
                        args.out,
                        {
                            "settings": settings,
                            "summary": summary,
                            "runs": runs,
                            "seconds": time.perf_counter() - start,
                        },
                    )
            finally:
                env.close()
    summary = summarize(runs, args.tasks, args.num_envs)
    plot(plot_path, summary, args.budget)
    print()
    print("| task | " + " | ".join(str(n) for n in args.num_envs) + " |")
    print("|---|" + "---:|" * len(args.num_envs))
    for task in args.tasks:
        cells = summary[task]
        print(
            f"| {TITLES[task]} | "
            + " | ".join(
                f"{cells[str(n)]['mean']:.1f} ± {cells[str(n)]['std']:.1f}" for n in args.num_envs
            )
            + " |"
        )
    print(
        f"(task score %, mean ± std over {args.seeds} seed(s); generations = "
        + ", ".join(f"{n}: {max(1, args.budget // n)}" for n in args.num_envs)
        + ")"
    )
    print(f"{len(runs)} runs in {time.perf_counter() - start:.0f} s; wrote {args.out}, {plot_path}")


if __name__ == "__main__":  # the CPU workers start with spawn
    main()
