"""Rehearse a real-arm run: each task's default plan executed by the Franka driver's code over the
fake arm (``--driver fake-franka``), seeing only by looks at a rendered camera (``--camera sim``).

Run: ``python benchmarks/rehearsal.py [--runs 10] [--tasks stacking dominoes]`` — per task,
``simify optimize`` with the task's search config (or ``--plans DIR`` with a ``plan.json`` per
task in ``DIR/TASK/``), then ``--runs`` executions with seeds 0, 1, ...; a table per task (runs
with every object placed, the failure stages, looks per object and their ICP fitness) and
``docs/results/rehearsal.json``. The issue's target: every object placed in >= 8 of 10 runs.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import Counter
from pathlib import Path

from simify.cli import main as simify
from simify_scene.files import atomic_write_text

RESULTS = Path(__file__).resolve().parent.parent / "docs" / "results"
TASKS = {
    "stacking": "Simify-Stacking",
    "cantilever": "Simify-Cantilever",
    "dominoes": "Simify-Dominoes",
}


def plan_of(task: str, root: Path, plans: Path | None) -> Path:
    """The task's plan: given in ``plans/TASK/plan.json``, else found by ``simify optimize``."""
    if plans is not None:
        return plans / task / "plan.json"
    out = root / task / "search"
    if not (out / "plan.json").exists():
        code = simify(["optimize", TASKS[task], "--out", str(out), "--quiet"])
        if code != 0:
            raise SystemExit(f"simify optimize {TASKS[task]} exited {code}")
    return out / "plan.json"


def rehearse(plan: Path, out: Path, seed: int) -> dict:
    """One execution on the fake arm through the rendered camera; its report's summary."""
    start = time.perf_counter()
    argv = ["execute", str(plan), "--driver", "fake-franka", "--camera", "sim", "--no-pictures"]
    code = simify([*argv, "--seed", str(seed), "--out", str(out)])  # 1: not all placed
    written = out / "execution.json"
    report = json.loads(written.read_text()) if code in (0, 1) and written.exists() else None
    if report is None:
        return {"seed": seed, "exit": code, "placed": 0, "objects": []}
    objects = [
        {"name": o["name"], "ok": o["ok"], "stage": o["stage"], "reason": o["reason"],
         "looks": o["look_count"], "fitness": [k["fitness"] for k in o["looks"]]}
        for o in report["objects"]
    ]  # fmt: skip
    return {
        "seed": seed, "exit": code, "placed": sum(o["ok"] for o in objects),
        "total": len(objects), "executed_score": report["executed_score"],
        "expected_score": report["expected_score"], "objects": objects,
        "seconds": round(time.perf_counter() - start, 1),
    }  # fmt: skip


def summary(task: str, runs: list[dict]) -> dict:
    """Per task: runs with every object placed, failure stages, looks and fitness."""
    complete = sum(r["placed"] == r.get("total", -1) for r in runs)
    stages = Counter(o["stage"] for r in runs for o in r["objects"] if not o["ok"])
    looks = [o["looks"] for r in runs for o in r["objects"]]
    fitness = [f for r in runs for o in r["objects"] for f in o["fitness"] if f is not None]
    return {
        "task": task, "runs": len(runs), "all_placed": complete, "failures": dict(stages),
        "looks_per_object": sum(looks) / max(len(looks), 1),
        "min_fitness": min(fitness, default=None),
        "mean_executed": sum(r.get("executed_score") or 0.0 for r in runs) / max(len(runs), 1),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--plans", type=Path, default=None, help="DIR/TASK/plan.json per task")
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs' folders here")
    parser.add_argument("--out", type=Path, default=RESULTS / "rehearsal.json")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="simify-rehearsal-"))
    result: dict = {"runs_per_task": args.runs, "tasks": []}
    print("| task | all placed | failures | looks per object | min fitness | mean executed |")
    print("|---|---:|---|---:|---:|---:|")
    for task in args.tasks:
        plan = plan_of(task, root, args.plans)
        runs = [rehearse(plan, root / task / f"run_{k}", k) for k in range(args.runs)]
        row = summary(task, runs)
        result["tasks"].append({**row, "plan": str(plan.name), "rehearsals": runs})
        atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")  # kept per task
        fit = "-" if row["min_fitness"] is None else f"{row['min_fitness']:.2f}"
        cells = [
            f"{row['all_placed']} / {row['runs']}",
            str(row["failures"] or "none"),
            f"{row['looks_per_object']:.1f}",
            fit,
            f"{row['mean_executed']:.1f} %",
        ]
        print(f"| {task} | " + " | ".join(cells) + " |")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
