"""The whole chain, judged in the world the capture came from (issue 15; the paper's Fig. 5/6).

Per layout, a ground-truth world of real YCB scans stands on a table, some turned so that a box
shows two faces: three Stacking layouts of three graspable objects, three Cantilever layouts of
a static support and two graspable objects (its roles.json written as a user would, from the
segment nearest the support), and three Dominoes layouts of a tall target and two graspable
objects, on the flat table (YCB has no ramp: the objects are dropped onto the target). The
world is written as a scene of the true meshes and poses
(:func:`real2sim.ground_truth.write_true_scene`) and captured as one noisy RGB-D view by the
project's renderer and sensor model. Per completion method the chain runs as ``simify run``
does (:func:`simify.pipeline.run_pipeline`): the project's segmenter (not the renderer's
masks), the completion, the task's search config with its feasibility stage, the evaluation
in the reconstructed scene (``--until evaluation``; the quick mode stops at the plan). ``oracle``
skips real2sim: its scene is the true one (the upper bound).
Then, in the true world:

- the reconstructed objects are paired with the true ones (by position) and every pair's mesh
  is scored, where it stands, by F1 at 1 cm;
- the plan's goal poses are moved into the true objects' frames and scored over noisy
  rollouts in the true scene (:func:`simify.true_world.score_in_world`);
- the plan is executed several times by the simulated arm in the true world, the executor
  knowing only the reconstruction and perceiving poses by registering its meshes on fresh
  renders of the world, segmented by the project (:func:`simify.true_world.execute_in_world`).

An execution that does not place every object is put down to the first stage that lost it:
``segmentation`` (the objects found are not the true ones: nothing is executed), ``search`` (no
validated candidate the executor can plan), then the executor's ``planning``, ``grasp``,
``transfer`` or ``placement``. What the meshes cost a plan shows as its true score below its
expected one.

    python benchmarks/end_to_end.py [--quick] [--seed 0] [--tasks stacking cantilever dominoes]
        [--layouts 0 1 2]
        [--methods geometric tsdf oracle] [--executions 5] [--keep DIR]
        [--out docs/results/end_to_end.json]
    python benchmarks/end_to_end.py --table docs/results/end_to_end.json   # the table again
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from real2sim.depth_noise import DepthNoise
from real2sim.ground_truth import reconstruction_f1, write_true_scene
from real2sim.inputs import load_input, write_input
from real2sim.physics import PhysicsConfig
from real2sim.roles import Roles
from real2sim.segmentation import make_segmenter
from real2sim.ycb_scenes import build_scene, orbit_camera, render_scene
from simify.pipeline import PipelineConfig, PipelineError, run_pipeline
from simify.true_world import execute_in_world, score_in_world
from simify_scene.correspondence import match_scenes
from simify_scene.files import atomic_write_text
from simify_scene.plan_format import load_plan
from simify_scene.scene_format import load_scene

RESULTS = Path(__file__).resolve().parent.parent / "docs" / "results"
METHODS = ("geometric", "tsdf", "oracle")

#: Layouts per task: (YCB name, x, y, yaw in degrees). Graspable by the Panda's 8 cm hand;
#: boxes turned so that two faces show.
LAYOUTS = {
    "stacking": [
        [
            ("004_sugar_box", -0.14, 0.0, 40),
            ("005_tomato_soup_can", 0.0, 0.05, 0),
            ("010_potted_meat_can", 0.14, 0.0, 20),
        ],
        [
            ("061_foam_brick", -0.14, 0.0, 30),
            ("065-a_cups", 0.0, 0.06, 0),
            ("009_gelatin_box", 0.14, 0.0, 55),
        ],
        [
            ("006_mustard_bottle", -0.14, 0.0, 25),
            ("010_potted_meat_can", 0.0, 0.06, 70),
            ("005_tomato_soup_can", 0.14, 0.0, 0),
        ],
    ],
}
LAYOUTS["cantilever"] = [  # object 1 is the static support (ROLES); its edge is +y
    [
        ("036_wood_block", 0.0, 0.08, 20),
        ("061_foam_brick", -0.13, -0.08, 30),
        ("009_gelatin_box", 0.13, -0.08, 50),
    ],
    [
        ("002_master_chef_can", 0.0, 0.08, 0),
        ("077_rubiks_cube", -0.13, -0.08, 40),
        ("061_foam_brick", 0.13, -0.08, 65),
    ],
    [
        ("003_cracker_box", 0.0, 0.08, 25),
        ("009_gelatin_box", -0.13, -0.08, 20),
        ("065-a_cups", 0.13, -0.08, 0),
    ],
]
LAYOUTS["dominoes"] = [  # object 1 is the target (ROLES): tall, narrow, easy to knock over
    [
        ("006_mustard_bottle", 0.08, 0.0, 30),
        ("010_potted_meat_can", -0.12, 0.1, 20),
        ("005_tomato_soup_can", -0.12, -0.1, 0),
    ],
    [
        ("021_bleach_cleanser", 0.08, 0.0, 60),
        ("061_foam_brick", -0.12, 0.1, 30),
        ("009_gelatin_box", -0.12, -0.1, 45),
    ],
    [
        ("004_sugar_box", 0.08, 0.0, 20),
        ("005_tomato_soup_can", -0.12, 0.1, 0),
        ("061_foam_brick", -0.12, -0.1, 50),
    ],
]
#: Roles by object number per task (roles.json); every other object is movable.
ROLES = {"cantilever": {1: "static"}, "dominoes": {1: "target"}}
#: The quick mode's layout (two boxes: their true collision parts are quick to make).
QUICK_LAYOUT = [("004_sugar_box", -0.1, 0.0, 35), ("009_gelatin_box", 0.1, 0.02, 60)]


@dataclass(frozen=True)
class Budget:
    """How much of everything: the search (``config``), the rollouts and executions in the world."""

    config: PipelineConfig
    world_repeats: int = 2048
    executions: int = 5
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)


def capture(layout, folder: Path, seed: int):
    """The true world of a layout and one noisy view of it, written as a real2sim input folder."""
    world = build_scene([(name, x, y, math.radians(yaw)) for name, x, y, yaw in layout])
    camera = orbit_camera((0.0, 0.0, 0.06), distance=0.75, elevation_deg=45.0)
    shot = render_scene(world, camera, DepthNoise(), rng=seed)
    if not (folder / "capture").exists():
        write_input(folder / "capture", [shot.noisy])
    return world, folder / "capture"


def run_layout(task: str, layout, folder: Path, methods, budget: Budget, seed: int) -> list[dict]:
    """The chain of every method on one layout, judged in its true world."""
    world, capture_dir = capture(layout, folder, seed)
    roles = Roles(roles=dict(ROLES.get(task, {})))
    roles_file = None
    if roles.roles:
        roles_file = folder / "roles.json"
        seen = capture_roles(capture_dir, world, roles)
        atomic_write_text(roles_file, json.dumps({"roles": seen}) + "\n")
    budget = replace(budget, config=replace(budget.config, task=task, roles=roles_file))
    truth = folder / "truth"
    if not (truth / "scene.json").exists():
        start = time.perf_counter()
        write_true_scene(world, truth, task, roles, physics=budget.physics)
        print(f"true scene: {truth} ({time.perf_counter() - start:.0f} s)", flush=True)
    rows = []
    for method in methods:
        job = folder / method
        if method == "oracle" and not (job / "scene").exists():
            job.mkdir(parents=True, exist_ok=True)
            shutil.copytree(truth, job / "scene")  # the real2sim stage's output, reused
        rows.append(run_method(task, method, capture_dir, truth, job, budget, seed))
        print(row_text(rows[-1]), flush=True)
    return rows


def capture_roles(capture_dir: Path, world, roles: Roles) -> dict[str, str]:
    """roles.json for the capture, as a user writes it from real2sim's mask picture: the
    segmenter numbers the objects its own way, so each role goes to the segment nearest the
    true object's place.
    """
    found = make_segmenter("geometric").segment(load_input(capture_dir)).objects
    out = {}
    for number, role in roles.roles.items():
        xy = world.objects[number - 1].mesh.bounds.mean(axis=0)[:2]
        near = min(found, key=lambda o: float(np.linalg.norm(o.points[:, :2].mean(0) - xy)))
        out[str(near.number)] = role
    return out


def run_method(task, method, capture_dir, truth, job, budget: Budget, seed: int) -> dict:
    """One method's chain on one capture: what it found, planned, scored and executed."""
    row: dict[str, Any] = {"task": task, "method": method}
    config = replace(budget.config, completer=None if method == "oracle" else method)
    start = time.perf_counter()
    try:
        summary = run_pipeline(capture_dir, job, config, log=None)
    except PipelineError as exc:
        return {**row, "failure": "segmentation", "error": str(exc)}
    row["chain_seconds"] = round(time.perf_counter() - start, 1)
    found, true_scene = load_scene(job / "scene"), load_scene(truth)
    row["reconstruction"] = reconstruction_f1(found, true_scene)
    plan = load_plan(job / "search" / "plan.json")
    row["planned"] = len(plan["objects"])
    row["expected"] = plan["expected"]["task_score_mean"]
    row["evaluated"] = summary.get("evaluated_score")
    row["feasible"] = plan.get("feasibility", {}).get("ok")
    pairing = match_scenes(found, true_scene)
    if not pairing.complete:
        return {**row, "failure": "segmentation"}
    row["true"] = score_in_world(
        plan, pairing, truth, repeats=budget.world_repeats, seed=12345 + seed
    )
    row["executions"] = [_execution(plan, pairing, seed + k) for k in range(budget.executions)]
    row["failures"] = [failure_stage(row, e) for e in row["executions"]]
    return row


def _execution(plan, pairing, seed: int) -> dict:
    start = time.perf_counter()
    data = execute_in_world(plan, pairing, seed=seed)
    out = {k: data[k] for k in ("placed", "failure", "expected_score")}
    # A partial execution's final state is no arrangement (an object may still be in the hand,
    # or stand where it started): it scores 0; the state's own score is kept beside it.
    out["final_state_score"] = data["executed_score"]
    complete = data["placed"] == len(plan["objects"])
    out["executed_score"] = data["executed_score"] if complete else 0.0
    out["objects"] = [
        {"name": o["name"], "stage": o["stage"], "ok": o["ok"], "reason": o["reason"],
         "perception_error": o["perception_error"], "release_offset_m": o["release_offset_m"],
         "hold": o["hold"]}
        for o in data["objects"]
    ]  # fmt: skip
    out["seconds"] = round(time.perf_counter() - start, 1)
    return out


def failure_stage(row: dict, execution: dict) -> str | None:
    """The first stage that lost an execution (None: every object placed)."""
    if execution["placed"] == planned(row):
        return None
    if row.get("feasible") is False:
        return "search"
    return execution["failure"] or "placement"


def row_text(row: dict) -> str:
    """One line per method and layout."""
    if "true" not in row:
        return f"{row['task']} {row['method']}: failed at {row['failure']}"
    runs = row["executions"]
    placed = sum(e["placed"] == row["planned"] for e in runs)
    scores = [e["executed_score"] or 0.0 for e in runs]
    return (
        f"{row['task']} {row['method']}: found {row['reconstruction']['found']}/"
        f"{row['reconstruction']['objects']}, F1 {row['reconstruction']['mean_f1']:.3f},"
        f" expected {row['expected']:.1f} %, true {row['true']['task_score_mean']:.1f} %,"
        f" executed {sum(scores) / max(len(scores), 1):.1f} % (all placed {placed}/{len(runs)})"
    )


def planned(row: dict) -> int:
    """Objects the row's plan places (every object but the task's static ones)."""
    if "planned" in row:
        return row["planned"]
    return row["reconstruction"]["objects"] - len(ROLES.get(row["task"], {}))


def markdown_table(rows: list[dict]) -> str:
    """Per task and method over the layouts: the issue's table, in markdown."""
    lines = ["| task | method | found / true | F1@1cm | expected | true | executed | all placed"
             " | failures |", "|---|---|---:|---:|---:|---:|---:|---:|---|"]  # fmt: skip
    for task in dict.fromkeys(r["task"] for r in rows):
        for method in dict.fromkeys(r["method"] for r in rows if r["task"] == task):
            group = [r for r in rows if (r["task"], r["method"]) == (task, method)]
            lines.append(_table_row(task, method, group))
    return "\n".join(lines)


def _table_row(task: str, method: str, group: list[dict]) -> str:
    done = [r for r in group if "true" in r]
    runs = [(e, r) for r in done for e in r["executions"]]
    placed = sum(e["placed"] == planned(r) for e, r in runs)
    stages = [failure_stage(r, e) for e, r in runs if e["placed"] != planned(r)]
    stages += ["segmentation"] * (len(group) - len(done))
    failures = ", ".join(f"{s} {stages.count(s)}" for s in dict.fromkeys(stages)) or "none"
    found = sum(r["reconstruction"]["found"] for r in done)
    true = sum(r["reconstruction"]["objects"] for r in done)

    def mean(values) -> float:
        values = list(values)
        return sum(values) / max(len(values), 1)

    executed = mean(e["executed_score"] if e["placed"] == planned(r) else 0.0 for e, r in runs)
    return (
        f"| {task} | {method} | {found} / {true} |"
        f" {mean(r['reconstruction']['mean_f1'] for r in done):.3f} |"
        f" {mean(r['expected'] for r in done):.1f} % |"
        f" {mean(r['true']['task_score_mean'] for r in done):.1f} % | {executed:.1f} % |"
        f" {placed} / {len(runs)} | {failures} |"
    )


def budget_of(args) -> Budget:
    """The default budget, or the quick one (a smoke test)."""
    # The checks run to the end: a time limit would make the chosen plan depend on the load.
    # The chain stops at the evaluation: the plan is executed in the true world, not here.
    # The execution's arguments stay those of the jobs kept before (a dry run), which a rerun
    # into a kept folder compares with its record.
    config = PipelineConfig(
        task="stacking",
        driver="dry-run",
        seed=args.seed,
        pictures=False,
        executable_seconds=0,
        until="evaluation",
    )
    if not args.quick:
        return Budget(config, executions=args.executions)
    # the quick mode's plan is scored in the true world only (its own scene's score: the tests)
    config = replace(config, num_envs=32, generations=2, validation_candidates=8, until="search")
    return Budget(config, world_repeats=64, executions=1,
                  physics=PhysicsConfig(decomposition="convex_hull"))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one small layout, a short search")
    parser.add_argument(
        "--seed", type=int, default=0, help="the capture's noise, the search's and the executions'"
    )
    parser.add_argument("--keep", default=None, help="keep the jobs' folders here (and reuse)")
    parser.add_argument("--tasks", nargs="+", default=list(LAYOUTS), choices=list(LAYOUTS))
    parser.add_argument("--layouts", type=int, nargs="+", default=None, help="default: all")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--executions", type=int, default=5, help="executions per plan")
    parser.add_argument("--out", default=str(RESULTS / "end_to_end.json"))
    parser.add_argument("--table", default=None, help="print a result JSON's table; run nothing")
    args = parser.parse_args()
    if args.table:
        print(markdown_table(json.loads(Path(args.table).read_text())["rows"]))
        return
    budget = budget_of(args)
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="simify-e2e-"))
    layouts = {"stacking": [QUICK_LAYOUT]} if args.quick else {t: LAYOUTS[t] for t in args.tasks}
    rows = []
    for task, task_layouts in layouts.items():
        for i, layout in enumerate(task_layouts):
            if args.layouts is None or i in args.layouts:
                for row in run_layout(task, layout, root / f"{task}_{i}", args.methods, budget,
                                      args.seed):  # fmt: skip
                    rows.append({**row, "layout": i, "seed": args.seed})
                # written after every layout: a long run's finished layouts are kept
                result = {"quick": args.quick, "executions": budget.executions, "rows": rows}
                atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
    print(markdown_table(rows))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
