"""``simify run CAPTURE --out DIR``: the whole job, capture to execution (simify.pipeline)."""

from __future__ import annotations

import sys

from real2sim.roles import TASK_NAMES
from simify.commands.execute import add_arm_arguments, add_camera_arguments
from simify.pipeline import STAGES


def add_parser(sub) -> None:
    """Register ``run`` on the ``simify`` sub-parsers."""
    cmd = sub.add_parser(
        "run",
        help="the whole job: real2sim -> optimize -> evaluate -> execute, each in DIR/<stage>",
        description=(
            "Turn an RGB-D capture into a scene, search its best arrangement, score the plan and"
            " execute it. Each stage writes its own folder under --out; a rerun reuses the"
            " stages that finished (with the same settings) and goes on from there."
        ),
    )
    cmd.add_argument("capture", help="RGB-D folder (see simify real2sim --help)")
    cmd.add_argument("--out", required=True, help="the job's folder")
    cmd.add_argument("--task", default="stacking", choices=TASK_NAMES)
    cmd.add_argument("--roles", default=None, help="roles.json for real2sim")
    cmd.add_argument(
        "--completer", default=None, help="real2sim's completion: geometric (default) or tsdf"
    )
    cmd.add_argument("--num-envs", type=int, default=None, help="default: the search config's")
    cmd.add_argument("--generations", type=int, default=None, help="default: the search config's")
    cmd.add_argument(
        "--validation-candidates", type=int, default=None, help="default: the search config's"
    )
    cmd.add_argument("--repeats", type=int, default=2048, help="noisy rollouts of the evaluation")
    cmd.add_argument("--seed", type=int, default=0)
    cmd.add_argument(
        "--until",
        default="execution",
        choices=STAGES,
        help="the last stage to run (default: execution); a rerun with a later one goes on",
    )
    cmd.add_argument("--no-pictures", action="store_true", help="no pictures of the execution")
    cmd.add_argument(
        "--no-executable-check",
        action="store_true",
        help="keep the validation's best candidate even where the executor cannot plan it"
        " (default: the best one it can plan, simify optimize --executable)",
    )
    cmd.add_argument(
        "--record",
        action="store_true",
        help="real2sim, the search and the execution write rerun recordings as they work,"
        " to OUT/recordings/ (simify optimize --record); needs the view extra",
    )
    add_arm_arguments(cmd)
    add_camera_arguments(cmd)  # the execution stage's eyes (simify execute --camera)
    cmd.set_defaults(func=cmd_run)


def cmd_run(args) -> int:
    """Run the pipeline; a failed stage exits 2 and names itself, keeping what came before; an
    execution that placed fewer objects than planned exits 1.
    """
    from simify.pipeline import PipelineConfig, PipelineError, run_pipeline

    extra: list[str] = []
    for flag, value in (("--host", args.host), ("--camera", args.camera),
                        ("--camera-pose", args.camera_pose)):  # fmt: skip
        if value is not None:
            extra += [flag, str(value)]
    config = PipelineConfig(
        task=args.task,
        roles=args.roles,
        completer=args.completer,
        driver=args.driver,
        num_envs=args.num_envs,
        generations=args.generations,
        validation_candidates=args.validation_candidates,
        repeats=args.repeats,
        seed=args.seed,
        pictures=not args.no_pictures,
        executable=not args.no_executable_check,
        base_pose=None if args.base_pose is None else tuple(args.base_pose),
        execute_args=tuple(extra),
        record=args.record,
        until=args.until,
    )
    if args.record:
        from simify.commands.recording import rerun_missing

        missing = rerun_missing()
        if missing is not None:  # before any stage runs
            print(f"simify run: error: --record: {missing}", file=sys.stderr)
            return 2
    try:
        summary = run_pipeline(args.capture, args.out, config)
    except PipelineError as exc:
        print(f"simify run: error: {exc}", file=sys.stderr)
        return 2
    if "failed" in summary["stages"].values():
        return 2  # the execution stage refused its input (the stage printed why)
    return 0 if not (summary.get("failures") or summary.get("not_tried")) else 1
