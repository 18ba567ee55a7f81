"""Executing optimised plans with the simulated Panda: stage reached, score, planning time.

Run: ``python benchmarks/execution.py [--seeds 10] [--num-envs 512 --generations 12]
[--plans DIR]`` (with ``--plans``, a plan found in ``DIR/<task>/plan.json`` is reused and a new
one is written there, so the executor can be re-measured on the same plans).

For each built-in task, ``simify optimize`` makes one plan (seed 0); the plan is then executed
``--seeds`` times by the ``sim`` driver (the seed drives the grasp sampling; mplib's planners
are not seeded). Reported: the paper-style failure-stage table (the stage each object reached),
the executed task score against the plan's expected score, and planning time per object.
Targets: every object placed in at least 8 of 10 seeds; executed score within 15 points of the
expected one; planning under 2 s per object on one core. The plans are made first (on every
core); the executions then run pinned to one core (``--cores``), one thread each.
``--perception-noise plan`` (or ``POS_STD,ROT_STD``) perturbs the object poses the executor
plans from, as a pose estimate would (:class:`robot.perception.NoisyPoses`, seeded by the
run's seed); ``plan``: the plan's own placement noise, the noise its expected score assumes.
``--perception registered`` estimates the poses as the real pipeline does instead: a depth
frame with sensor noise before each object, each mesh registered by ICP
(:class:`robot.perception.RegisteredPoses`); the perceived pick poses' errors are reported.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from robot.drivers import make_driver
from robot.executor import ExecuteConfig, Executor
from robot.perception import parse_perception_noise
from simify.cli import main as simify
from simify.commands.execute import add_perception_arguments
from simify_gym.builtin import builtin_scene_dir
from simify_scene.plan_format import load_plan
from simify_scene.scene_format import load_scene

RESULTS = Path(__file__).resolve().parent / "results"
TASKS = {
    "stacking": "Simify-Stacking",
    "cantilever": "Simify-Cantilever",
    "dominoes": "Simify-Dominoes",
}
STAGE_ORDER = ("planning", "grasp", "transfer", "placement", "done")


def make_plan(task: str, folder: Path, num_envs: int, generations: int) -> dict:
    """``simify optimize``'s plan for a task, written to (or, if there, read from) ``folder``."""
    if not (folder / "plan.json").exists():
        args = ["optimize", TASKS[task], "--num-envs", str(num_envs)]
        args += ["--generations", str(generations), "--out", str(folder), "--quiet"]
        assert simify(args) == 0
    return load_plan(folder / "plan.json")


def pin_to_cores(count: int, first: int = 0) -> None:
    """Run this process (and its threads) on ``count`` of the cores it may use, from ``first``."""
    import torch

    allowed = sorted(os.sched_getaffinity(0))
    first = min(max(0, first), len(allowed) - 1)
    os.sched_setaffinity(0, allowed[first : first + max(1, count)])
    torch.set_num_threads(max(1, count))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--num-envs", type=int, default=512)
    parser.add_argument("--generations", type=int, default=12)
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="results JSON (default: results/execution.json, execution_perception.json with"
        " --perception-noise)",
    )
    parser.add_argument("--plans", type=Path, default=None, help="reuse / keep plans here")
    parser.add_argument("--cores", type=int, default=1, help="cores the executions run on")
    parser.add_argument(
        "--first-core", type=int, default=0, help="the first of them (two runs side by side)"
    )
    add_perception_arguments(parser)
    args = parser.parse_args()
    if args.out is None:
        name = "execution.json"
        if args.perception_noise:
            name = "execution_perception.json"
        elif args.perception != "exact":
            name = f"execution_{args.perception}.json"
        args.out = RESULTS / name

    plans = {}
    for task in args.tasks:
        if args.plans is not None:
            plans[task] = make_plan(task, args.plans / task, args.num_envs, args.generations)
        else:
            with tempfile.TemporaryDirectory() as tmp:
                plans[task] = make_plan(task, Path(tmp), args.num_envs, args.generations)
    pin_to_cores(args.cores, args.first_core)

    runs, summary = [], {}
    for task in args.tasks:
        scene = load_scene(builtin_scene_dir(task))
        plan = plans[task]
        stages: dict[str, Counter] = {name: Counter() for name in plan["order"]}
        noise = parse_perception_noise(args.perception_noise, plan)
        scores, planning, seen = [], [], []
        for seed in range(args.seeds):
            start = time.perf_counter()
            report = Executor(
                scene,
                make_driver("sim"),
                config=ExecuteConfig(seed=seed, perception=args.perception, perception_noise=noise),
                log=None,
            ).run(plan)
            seconds = time.perf_counter() - start
            reached = {o.name: o.stage for o in report.objects}
            for name in plan["order"]:
                stages[name][reached.get(name, "not tried")] += 1
            planning += [o.planning_seconds for o in report.objects]
            seen += [o.perception_error for o in report.objects if o.perception_error]
            scores.append(report.executed_score)
            runs.append({"task": task, "seed": seed, "seconds": seconds, **report.to_dict()})
            print(
                f"{task:10s} seed {seed}: "
                + ", ".join(f"{n} {s}" for n, s in reached.items())
                + f"; score {report.executed_score:.1f} % (expected {report.expected_score:.1f} %)"
                f" in {seconds:.1f} s",
                flush=True,
            )
        expected = float(plan["expected"]["task_score_mean"])
        summary[task] = {
            "expected_score": expected,
            "perception_noise": report.perception_noise,
            "executed_score_mean": float(np.mean(scores)),
            "executed_score_std": float(np.std(scores)),
            "placed_per_object": {n: c["done"] for n, c in stages.items()},
            "stages": {n: dict(c) for n, c in stages.items()},
            "planning_s_median": float(np.median(planning)),
            "planning_s_mean": float(np.mean(planning)),
            "planning_s_max": float(np.max(planning)),
            "perception": args.perception,
        }
        if seen:  # how far each picked object's perceived pose was from the truth
            for key in ("position_m", "surface_m"):
                values = [e[key] for e in seen]
                summary[task][f"perception_{key}_median"] = float(np.median(values))
                summary[task][f"perception_{key}_max"] = float(np.max(values))

    print("\n| task | object | " + " | ".join(STAGE_ORDER) + " | not tried |")
    print("|---|---|" + "---:|" * (len(STAGE_ORDER) + 1))
    for task, s in summary.items():
        for name, counts in s["stages"].items():
            cells = [str(counts.get(k, 0)) for k in (*STAGE_ORDER, "not tried")]
            print(f"| {task} | {name} | " + " | ".join(cells) + " |")
    print("\n| task | expected score | executed score | planning s/object, median / mean / max |")
    print("|---|---:|---:|---:|")
    for task, s in summary.items():
        print(
            f"| {task} | {s['expected_score']:.1f} | {s['executed_score_mean']:.1f}"
            f" ± {s['executed_score_std']:.1f} | {s['planning_s_median']:.2f} /"
            f" {s['planning_s_mean']:.2f} / {s['planning_s_max']:.2f} s |"
        )
    if any("perception_position_m_median" in s for s in summary.values()):
        print("\n| task | perceived pick pose error: position median / max | ADD-S median / max |")
        print("|---|---:|---:|")
        for task, s in summary.items():
            if "perception_position_m_median" in s:
                print(
                    f"| {task} | {s['perception_position_m_median'] * 1000:.1f} /"
                    f" {s['perception_position_m_max'] * 1000:.1f} mm |"
                    f" {s['perception_surface_m_median'] * 1000:.1f} /"
                    f" {s['perception_surface_m_max'] * 1000:.1f} mm |"
                )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    data = {
        "perception": args.perception,
        "perception_noise": args.perception_noise,
        "summary": summary,
        "runs": runs,
    }
    args.out.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
