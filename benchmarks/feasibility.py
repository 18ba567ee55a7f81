"""Search <-> executor: what share of the validated candidates an arm can carry out, and what
the optional feasibility stage (``simify optimize --executable``) changes in execution.

Run: ``python benchmarks/feasibility.py [--tasks stacking cantilever dominoes] [--seeds 3]
[--checks 8] [--generations G]``.

Per built-in task and seed: ``simify optimize`` at the task's search config with
``--executable --executable-checks N``, the chooser asked to check all ``N`` best validated
candidates (``check_all``) so the share that plans is measured; the validation's own choice
(rank 0, the plan without the stage) and the stage's choice (the first that plans) are then
each executed once by the ``sim`` driver. Reported: the share of checked candidates the executor
can plan, why the others cannot (the first object and the planner's reason), and per plan
(off / on) the expected score, objects placed and the executed score. Writes
``docs/results/feasibility.json``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from robot.drivers import make_driver
from robot.executor import Executor, base_pose
from simify import executable_choice
from simify.cli import main as simify
from simify_gym.builtin import builtin_scene_dir
from simify_scene.scene_format import load_scene

OUT = Path(__file__).resolve().parent.parent / "docs" / "results" / "feasibility.json"
TASKS = {
    "stacking": "Simify-Stacking",
    "cantilever": "Simify-Cantilever",
    "dominoes": "Simify-Dominoes",
}


def search(task: str, seed: int, checks: int, generations: int | None, out: Path) -> dict:
    """One search with every one of the ``checks`` best candidates checked; its plans."""
    kept: dict = {}
    choose = executable_choice.choose_executable

    def chooser(scene, validation, plans, scores, **kwargs):
        def keep(candidates):
            kept["plans"] = plans(candidates)
            return kept["plans"]

        kwargs["check_all"] = True
        return choose(scene, validation, keep, scores, **kwargs)

    args = ["optimize", TASKS[task], "--seed", str(seed), "--out", str(out), "--quiet"]
    args += ["--executable", "--executable-checks", str(checks)]
    if generations is not None:
        args += ["--generations", str(generations)]
    executable_choice.choose_executable = chooser
    try:
        start = time.perf_counter()
        assert simify(args) == 0
        seconds = time.perf_counter() - start
    finally:
        executable_choice.choose_executable = choose
    plan = json.loads((out / "plan.json").read_text())
    return {"off": kept["plans"][0], "on": plan, "seconds": seconds}


def execute(task: str, plan: dict) -> dict:
    """One execution of ``plan`` by the sim driver: placed objects, executed score."""
    scene = load_scene(builtin_scene_dir(task))
    base = plan.get("feasibility", {}).get("base_pose")  # as simify execute stands the arm
    if base is not None:
        base = base_pose(*base, z=scene.table.top_z)
    report = Executor(scene, make_driver("sim"), base, log=None).run(plan)
    return {
        "expected": float(plan["expected"]["task_score_mean"]),
        "placed": sum(o.ok for o in report.objects),
        "objects": len(plan["order"]),
        "executed": float(report.executed_score),
        "stopped": [f"{o.name}: {o.stage}: {o.reason}" for o in report.objects if not o.ok],
    }


def one(task: str, seed: int, checks: int, generations: int | None) -> dict:
    """Search, check, and execute with the stage off and on."""
    with tempfile.TemporaryDirectory() as tmp:
        found = search(task, seed, checks, generations, Path(tmp))
    record = found["on"]["feasibility"]
    off = execute(task, found["off"])
    on = off if record["chosen"] == 0 else execute(task, found["on"])
    checked = record["checked"]
    row = {
        "task": task, "seed": seed, "search_s": round(found["seconds"], 1),
        "checked": len(checked), "executable": sum(c["ok"] for c in checked),
        "check_s_mean": float(np.mean([c["seconds"] for c in checked])),
        "chosen_rank": record["chosen"], "any_executable": record["ok"],
        "failures": [c["failure"] for c in checked if not c["ok"]], "off": off, "on": on,
    }  # fmt: skip
    print(
        f"{task:10s} seed {seed}: {row['executable']}/{row['checked']} executable; off"
        f" {off['placed']}/{off['objects']} placed, {off['executed']:.1f} % (expected"
        f" {off['expected']:.1f}); on (rank {record['chosen']}) {on['placed']}/{on['objects']},"
        f" {on['executed']:.1f} % (expected {on['expected']:.1f})",
        flush=True,
    )
    return row


def summarise(rows: list[dict]) -> dict:
    """Per task: the share that plans, and off vs on means."""
    out = {}
    for task in dict.fromkeys(r["task"] for r in rows):
        mine = [r for r in rows if r["task"] == task]
        reasons = Counter(f.split(":")[0] + ": " + f.split(": ", 2)[-1][:60] for r in mine
                          for f in r["failures"])  # fmt: skip
        out[task] = {
            "runs": len(mine),
            "executable_share": sum(r["executable"] for r in mine)
            / sum(r["checked"] for r in mine),
            "rank0_executable": sum(r["chosen_rank"] == 0 and r["any_executable"] for r in mine),
            **{f"{side}_{key}": float(np.mean([r[side][key] for r in mine]))
               for side in ("off", "on") for key in ("expected", "executed", "placed")},
            "objects": mine[0]["off"]["objects"],
            "failure_reasons": dict(reasons.most_common(5)),
        }  # fmt: skip
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--checks", type=int, default=8, help="candidates checked per search")
    parser.add_argument("--generations", type=int, default=None, help="default: the config's")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    rows = [one(t, s, args.checks, args.generations) for t in args.tasks for s in range(args.seeds)]
    summary = summarise(rows)
    print("\n| task | executable share | off: expected / executed / placed | on: same |")
    print("|---|---:|---:|---:|")
    for task, s in summary.items():
        print(
            f"| {task} | {s['executable_share']:.0%} | {s['off_expected']:.1f} /"
            f" {s['off_executed']:.1f} / {s['off_placed']:.1f} of {s['objects']} |"
            f" {s['on_expected']:.1f} / {s['on_executed']:.1f} / {s['on_placed']:.1f} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    data = {"checks": args.checks, "generations": args.generations, "summary": summary,
            "runs": rows}  # fmt: skip
    args.out.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
