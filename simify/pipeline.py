"""The whole job in one call: a capture -> a scene -> a plan -> its score -> its execution.

:func:`run_pipeline` runs the four stages as the ``simify`` sub-commands run them, each writing
into its own folder under the output folder::

    OUT/scene/        simify real2sim CAPTURE --out OUT/scene --task TASK [--roles ...]
    OUT/search/       simify optimize Simify-Scene --scene OUT/scene --out OUT/search --executable
    OUT/evaluation/   simify evaluate OUT/search/plan.json --out OUT/evaluation/evaluate.json
    OUT/execution/    simify execute OUT/search/plan.json --driver DRIVER --out OUT/execution
    OUT/pipeline.json what ran with which arguments, and the summary

A stage whose output exists is not run again on a rerun, so a run stopped in the middle (or
one whose execution failed) goes on where it stopped. A finished stage is only reused with the
arguments it was run with: a rerun into the same folder with other settings is refused, since
its later stages would mix two runs. ``until`` stops after a stage (``simify run --until
search``: a plan to look at before an arm moves). ``simify run`` is this function on the
command line.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from simify_scene.files import atomic_write_text

STAGES = ("real2sim", "search", "evaluation", "execution")
#: Drivers whose planner keeps the TCP inside the Franka driver's workspace box.
FRANKA_DRIVERS = ("franka", "fake-franka")
#: Each stage's folder under the output folder, and the file that says it finished.
OUTPUTS = {
    "real2sim": ("scene", "scene.json"),
    "search": ("search", "plan.json"),
    "evaluation": ("evaluation", "evaluate.json"),
    "execution": ("execution", "execution.json"),
}
RECORD = "pipeline.json"
#: The folder of the stages' recordings (``simify run --record``).
RECORDINGS = "recordings"


class PipelineError(RuntimeError):
    """A stage failed, or the output folder holds another run; names the stage and why."""


@dataclass(frozen=True)
class PipelineConfig:
    """What the job does; anything left None comes from the stage's own defaults.

    Attributes:
        task: ``stacking``, ``cantilever`` or ``dominoes`` (real2sim's task block).
        roles: A ``roles.json`` for real2sim (which object is static or the target).
        completer: real2sim's completion backend (default: real2sim's, ``geometric``).
        driver: ``sim``, ``dry-run``, ``franka`` or ``fake-franka`` for the execution (with
            a Franka driver the search's checks plan inside its workspace box).
        num_envs: Population of the search (default: the search config's 1024).
        generations: Generations of the search (default: the search config's).
        validation_candidates: Candidates of the validation (default: the search config's).
        repeats: Noisy rollouts of the evaluation.
        seed: Seed of the search, the evaluation's noise and the grasp sampling.
        pictures: Pictures of a simulated execution.
        executable: The search keeps the best validated candidate the executor can plan
            (``simify optimize --executable``).
        executable_seconds: Seconds of those checks at most (``--executable-seconds``; None:
            the command's default, 0: no limit).
        base_pose: ``(x, y, yaw)`` where the arm stands (m, m, rad), for the search's check and
            the execution; None: the executor chooses, beside the objects.
        execute_args: More ``simify execute`` flags (``--host``, ...).
        record: real2sim, the search and the execution write their rerun recordings as they
            work (``--record``), to ``OUT/recordings/scene.rrd``, ``search.rrd`` and
            ``execution.rrd``.
        until: The last stage to run (one of :data:`STAGES`): ``"search"`` stops at the plan,
            ``"evaluation"`` at its score; a later run with a later ``until`` goes on from there.
    """

    task: str = "stacking"
    roles: str | None = None
    completer: str | None = None
    driver: str = "sim"
    num_envs: int | None = None
    generations: int | None = None
    validation_candidates: int | None = None
    repeats: int = 2048
    seed: int = 0
    pictures: bool = True
    executable: bool = True
    executable_seconds: float | None = None
    base_pose: tuple[float, float, float] | None = None
    execute_args: tuple[str, ...] = field(default_factory=tuple)
    record: bool = False
    until: str = "execution"

    def __post_init__(self) -> None:
        if self.until not in STAGES:
            raise ValueError(f"until: {self.until!r} is no stage (one of {', '.join(STAGES)})")


def stage_arguments(capture: Path, out: Path, config: PipelineConfig) -> dict[str, list[str]]:
    """The ``simify`` command line of every stage."""
    scene, plan = out / "scene", out / "search" / "plan.json"
    real2sim = ["real2sim", str(capture), "--out", str(scene), "--task", config.task, "--quiet"]
    if config.roles is not None:
        real2sim += ["--roles", str(config.roles)]
    if config.completer is not None:
        real2sim += ["--completer", config.completer]
    search = ["optimize", "Simify-Scene", "--scene", str(scene), "--out", str(out / "search")]
    search += ["--seed", str(config.seed)]
    for flag, value in (
        ("--num-envs", config.num_envs),
        ("--generations", config.generations),
        ("--validation-candidates", config.validation_candidates),
    ):
        if value is not None:
            search += [flag, str(value)]
    base = [] if config.base_pose is None else ["--base-pose", *map(str, config.base_pose)]
    if config.executable:
        search += ["--executable", *base]
        if config.executable_seconds is not None:
            search += ["--executable-seconds", str(config.executable_seconds)]
        if config.driver in FRANKA_DRIVERS:  # their planner keeps the TCP in a box: the checks too
            search += ["--executable-for", "franka"]
    evaluation = ["evaluate", str(plan), "--repeats", str(config.repeats)]
    evaluation += ["--seed", str(12345 + config.seed), "--out"]
    evaluation += [str(out / "evaluation" / "evaluate.json")]
    execution = ["execute", str(plan), "--driver", config.driver, "--out", str(out / "execution")]
    execution += ["--seed", str(config.seed), *base, *config.execute_args]
    if not config.pictures:
        execution.append("--no-pictures")
    if config.record:
        real2sim += ["--record", str(out / RECORDINGS / "scene.rrd")]
        search += ["--record", str(out / RECORDINGS / "search.rrd")]
        execution += ["--record", str(out / RECORDINGS / "execution.rrd")]
    return dict(real2sim=real2sim, search=search, evaluation=evaluation, execution=execution)


def _settings(argv: list[str]) -> list[str]:
    """A stage's arguments but ``--record FILE``: a recording changes nothing a stage makes."""
    out = list(argv)
    while "--record" in out:
        i = out.index("--record")
        del out[i : i + 2]
    return out


def run_pipeline(
    capture: str | Path,
    out: str | Path,
    config: PipelineConfig = PipelineConfig(),
    *,
    log: Callable[[str], None] | None = print,
) -> dict[str, Any]:
    """Run every stage up to ``config.until`` not yet finished in ``out``; return the summary
    (also in pipeline.json).

    Args:
        capture: The RGB-D folder (``simify real2sim``'s input).
        out: The job's folder; created if missing.
        config: What to do.
        log: Progress lines (None: quiet); the stages print their own results.

    Returns:
        The summary: per stage whether it ran, was reused or failed, and what it found.

    Raises:
        PipelineError: The folder holds a run with other settings, or a stage failed before the
            execution (an execution that places fewer objects than planned is reported in the
            summary, not raised).
    """
    capture, out = Path(capture), Path(out)
    if not capture.is_dir():
        raise PipelineError(f"capture {capture}: not a folder")
    arguments = stage_arguments(capture, out, config)
    record = _load_record(out)
    _check_same_run(record, arguments, out)
    out.mkdir(parents=True, exist_ok=True)
    status: dict[str, str] = {}
    stages = STAGES[: STAGES.index(config.until) + 1]
    for index, stage in enumerate(stages, start=1):
        status[stage] = _run_stage(stage, arguments[stage], out, f"[{index}/{len(stages)}]", log)
        record["stages"][stage] = {"argv": arguments[stage], "status": status[stage]}
        record["summary"] = summarise(out, status)
        _write_record(out, record)
        if status[stage] == "failed" and stage != "execution":
            raise PipelineError(
                f"stage {stage} failed (`simify {' '.join(arguments[stage])}`); the stages"
                f" before it are kept in {out}"
            )
    if log is not None:
        log(summary_text(record["summary"]))
    return record["summary"]


def _run_stage(
    stage: str, argv: list[str], out: Path, counter: str, log: Callable[[str], None] | None
) -> str:
    """``"reused"`` where the stage's output exists, else run it: ``"done"`` or ``"failed"``."""
    folder, marker = OUTPUTS[stage]
    if (out / folder / marker).exists():
        if log is not None:
            log(f"{counter} {stage}: reused {out / folder}")
        return "reused"
    if log is not None:
        log(f"{counter} {stage}: simify {' '.join(argv)}")
    start = time.perf_counter()
    try:
        code = _simify(argv)
    except SystemExit as exc:  # the commands exit on bad arguments
        code = exc.code if isinstance(exc.code, int) else 2
        if not isinstance(exc.code, int) and exc.code is not None:
            print(exc.code, file=sys.stderr)  # as Python prints a SystemExit's message
    if log is not None:
        log(f"{counter} {stage}: exit {code} after {time.perf_counter() - start:.0f} s")
    # An execution that placed fewer objects than planned exits 1 but wrote its report.
    finished = code == 0 or (stage == "execution" and (out / folder / marker).exists())
    return "done" if finished else "failed"


def _simify(argv: list[str]) -> int:
    """One ``simify`` sub-command of a stage, run in this process as the console script runs it."""
    from simify.commands import build_parser, evaluate, execute, optimize, real2sim

    args = build_parser((real2sim, optimize, evaluate, execute)).parse_args(argv)
    return args.func(args)


def summarise(out: Path, status: dict[str, str]) -> dict[str, Any]:
    """What each finished stage found, read from its output files."""
    summary: dict[str, Any] = {"stages": dict(status)}
    scene = _read_json(out / "scene" / "scene.json")
    if scene is not None:
        summary["objects"] = {o["name"]: o["role"] for o in scene["objects"]}
    plan = _read_json(out / "search" / "plan.json")
    if plan is not None:
        summary["order"] = plan["order"]
        summary["expected_score"] = plan["expected"]["task_score_mean"]
        if "feasibility" in plan:
            summary["feasibility"] = plan["feasibility"]
    evaluation = _read_json(out / "evaluation" / "evaluate.json")
    if evaluation is not None:
        summary["evaluated_score"] = evaluation["task_score_mean"]
        summary["evaluated_score_std"] = evaluation["task_score_std"]
    execution = _read_json(out / "execution" / "execution.json")
    if execution is not None:
        summary["executed_score"] = execution["executed_score"]
        summary["placed"] = [o["name"] for o in execution["objects"] if o["ok"]]
        summary["failures"] = {
            o["name"]: {"stage": o["stage"], "reason": o["reason"]}
            for o in execution["objects"]
            if not o["ok"]
        }
        tried = {o["name"] for o in execution["objects"]}
        # The executor stops at the first object it cannot place: the rest were not tried.
        summary["not_tried"] = [n for n in summary.get("order", []) if n not in tried]
    return summary


def summary_text(summary: dict[str, Any]) -> str:
    """The summary as a few lines for a terminal."""
    lines = ["summary:"]
    lines.append("  stages: " + ", ".join(f"{s} {v}" for s, v in summary["stages"].items()))
    if "objects" in summary:
        found = ", ".join(f"{name} ({role})" for name, role in summary["objects"].items())
        lines.append(f"  found {len(summary['objects'])} objects: {found}")
    if "expected_score" in summary:
        lines.append(
            f"  plan: {' -> '.join(summary['order'])}, expected {summary['expected_score']:.1f} %"
        )
    if "feasibility" in summary:
        lines.append("  " + _feasibility_text(summary["feasibility"]))
    if "evaluated_score" in summary:
        lines.append(
            f"  evaluated {summary['evaluated_score']:.1f} ± {summary['evaluated_score_std']:.1f} %"
        )
    if "placed" in summary:
        total = len(summary["placed"]) + len(summary["failures"]) + len(summary["not_tried"])
        score = summary["executed_score"]
        lines.append(
            f"  executed: placed {len(summary['placed'])} of {total}"
            + ("" if score is None else f", task score {score:.1f} %")
        )
        for name, failure in summary["failures"].items():
            lines.append(f"    {name}: failed at {failure['stage']}: {failure['reason']}")
        if summary["not_tried"]:
            lines.append(f"    not tried: {', '.join(summary['not_tried'])}")
    return "\n".join(lines)


def _feasibility_text(record: dict[str, Any]) -> str:
    """The search's executability check in one line."""
    checked = record["checked"]
    if not record["ok"]:
        return (
            f"executable: none of the {len(checked)} best candidates"
            f" (the best: {checked[0]['failure']})"
        )
    if record["chosen"] == 0:
        return "executable: the best candidate"
    return (
        f"executable: candidate {record['chosen'] + 1} of {len(checked)} checked"
        f" (the best: {checked[0]['failure']})"
    )


def _load_record(out: Path) -> dict[str, Any]:
    record = _read_json(out / RECORD)
    return record if record is not None else {"format": "simify-pipeline/1", "stages": {}}


def _check_same_run(record: dict[str, Any], arguments: dict[str, list[str]], out: Path) -> None:
    """Refuse to reuse a finished stage that was run with other arguments."""
    for stage, entry in record["stages"].items():
        folder, marker = OUTPUTS[stage]
        if (out / folder / marker).exists() and _settings(entry["argv"]) != _settings(
            arguments[stage]
        ):
            raise PipelineError(
                f"{out} holds a run whose {stage} stage had other settings"
                f" (`simify {' '.join(entry['argv'])}`); use another --out, or delete"
                f" {out / folder} and the stages after it to redo them"
            )


def _write_record(out: Path, record: dict[str, Any]) -> None:
    atomic_write_text(out / RECORD, json.dumps(record, indent=2) + "\n")


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
