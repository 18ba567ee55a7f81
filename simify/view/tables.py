"""The viewer's tables and summaries, as Markdown."""

from __future__ import annotations

from typing import Any

from simify.view.execution_reader import ExecutionView
from simify.view.motion import Motion
from simify.view.scene_reader import SceneView
from simify.view.search_reader import SearchView


def _number(value: Any, scale: float = 1.0, digits: int = 1) -> str:
    return "–" if value is None else f"{float(value) * scale:.{digits}f}"


def scene_table(scene: SceneView) -> str:
    """One row per object: role, fit, residual, ICP fitness, points, size, mass."""
    lines = [
        f"**{scene.name}** — task {scene.task}, {len(scene.objects)} objects",
        "",
        "| object | role | fit | residual (mm) | ICP fitness | points | size (cm) | mass (kg) |",
        "|---|---|---|---:|---:|---:|---|---:|",
    ]
    for obj in scene.objects:
        n = obj.numbers
        size = " × ".join(f"{v * 100:.1f}" for v in n.get("size_m", [])) or "–"
        points = "–" if obj.points is None else str(len(obj.points))
        lines.append(
            f"| {obj.name} | {obj.role} | {n.get('fit', '–')} |"
            f" {_number(n.get('residual_m'), 1000)} | {_number(n.get('icp_fitness'), 1, 2)} |"
            f" {points} | {size} | {_number(n.get('mass_kg'), 1, 3)} |"
        )
    if not any(o.numbers for o in scene.objects):
        lines += ["", "(no real2sim stage outputs in this folder: no fit or residual)"]
    return "\n".join(lines)


def search_summary(search: SearchView) -> str:
    """The plan (order, expectation), the validated candidates and the executability check."""
    lines = [f"**{search.env_id or 'search'}**", ""]
    if search.order:
        lines.append("- placement order: " + " → ".join(search.order))
    e = search.expected
    if e:
        lines.append(
            f"- expected task score {e['task_score_mean']:.1f} ± {e['task_score_std']:.1f} %,"
            f" reward {e['reward_mean']:.4f} over {e['rollouts']} rollouts"
        )
    lines.append(f"- generations: {len(search.history)}")
    v = search.validation
    if v and v.get("means"):
        lines += ["", "| candidate | mean reward | std | rollouts |", "|---:|---:|---:|---:|"]
        for i, (m, s, n) in enumerate(zip(v["means"], v.get("stds", []), v.get("counts", []))):
            chosen = " (chosen)" if i == v.get("index") else ""
            lines.append(f"| {i}{chosen} | {_number(m, 1, 4)} | {_number(s, 1, 4)} | {n} |")
    f = search.feasibility
    if f:
        lines += ["", f"Executable check: {'ok' if f['ok'] else 'none executable'},"
                  f" chosen rank {f['chosen']}", "", "| rank | score (%) | ok | failure |",
                  "|---:|---:|---|---|"]  # fmt: skip
        for c in f["checked"]:
            lines.append(
                f"| {c['rank']} | {c['task_score_mean']:.1f} | {c['ok']} | {c['failure'] or ''} |"
            )
    lines += [f"\n_{note}_" for note in search.notes]
    return "\n".join(lines)


def execution_summary(view: ExecutionView, motion: Motion | None) -> str:
    """Per object where it stopped and why, its placement error and looks; how the arm is shown."""
    s = view.summary
    score = s.get("executed_score")
    lines = [
        f"**{view.driver} driver** — executed score {_number(score)} %"
        f" (expected {_number(s.get('expected_score'))} %), perception {s.get('perception')}",
        "",
        "| object | stage | placed | error (mm) | looks (fitness) | reason |",
        "|---|---|---|---:|---|---|",
    ]
    for o in view.outcomes:
        fits = " ".join(_number(k.get("fitness"), 1, 2) for k in o.looks) or "–"
        lines.append(
            f"| {o.name} | {o.stage} | {'yes' if o.ok else 'no'} |"
            f" {_number(o.position_error, 1000)} | {fits} | {o.reason} |"
        )
    if motion is None:
        lines.append("\n_The folder records no joint positions: the arm is not shown._")
    elif motion.dense:
        lines.append("\n_The arm follows its timed trajectory as it ran (trajectories.json)._")
    else:
        lines.append(
            "\n_The arm is shown at the end of each segment (execution.json records the joints"
            " there, not the whole trajectory). The objects' poses over time are derived: carried"
            " by the hand from grasp to release, then at the goal plus the measured release"
            " offset._"
        )
    lines += [f"\n_{note}_" for note in view.notes]
    return "\n".join(lines)


def pipeline_summary(record: dict[str, Any], evaluation: dict[str, Any] | None) -> str:
    """What ran (each stage's status) and what it found."""
    summary = record.get("summary", {}) if isinstance(record, dict) else {}
    stages = summary.get("stages", {})
    lines = ["**simify run**", "", "| stage | status |", "|---|---|"]
    lines += [f"| {stage} | {status} |" for stage, status in stages.items()]
    lines.append("")
    if "order" in summary:
        lines.append("- plan: " + " → ".join(summary["order"]))
    if "expected_score" in summary:
        lines.append(f"- expected score {summary['expected_score']:.1f} %")
    if evaluation is not None and "task_score_mean" in evaluation:
        std = evaluation.get("task_score_std", 0.0)
        lines.append(
            f"- evaluated {evaluation['task_score_mean']:.1f} ± {std:.1f} % over"
            f" {evaluation.get('repeats', '?')} noisy rollouts"
        )
    if summary.get("executed_score") is not None:
        lines.append(f"- executed score {summary['executed_score']:.1f} %")
    for name, failure in summary.get("failures", {}).items():
        lines.append(f"- {name}: failed at {failure['stage']}: {failure['reason']}")
    return "\n".join(lines)
