"""``simify execute PLAN``: carry a plan out on a simulated, imagined or real Panda."""

from __future__ import annotations

import json
import sys
from pathlib import Path

DRIVER_NAMES = ("sim", "dry-run", "franka")


def add_parser(sub) -> None:
    """Register ``execute`` on the ``simify`` sub-parser collection."""
    cmd = sub.add_parser(
        "execute",
        help="execute a plan with the Panda: grasps, mplib plans, toppra timing, a driver",
    )
    cmd.add_argument("plan", help="plan.json from simify optimize")
    cmd.add_argument("--scene", default=None, help="scene directory (default: the plan's own)")
    cmd.add_argument("--speed", type=float, default=0.5, help="speed factor in (0, 1]")
    add_arm_arguments(cmd)
    cmd.add_argument("--out", default=None, help="folder for execution.json (and trajectories)")
    cmd.add_argument(
        "--seed", type=int, default=0, help="seed of the grasp sampling and perception noise"
    )
    add_perception_arguments(cmd)
    cmd.add_argument(
        "--no-pictures",
        action="store_true",
        help="skip the pictures of a simulated execution (PNG frames, a grid, a GIF)",
    )
    cmd.set_defaults(func=cmd_execute)


def add_arm_arguments(parser) -> None:
    """``--driver``, ``--base-pose`` and ``--host`` (``simify execute``, ``simify run``)."""
    parser.add_argument("--driver", default="sim", choices=DRIVER_NAMES)
    add_base_pose_argument(parser)
    parser.add_argument("--host", default=None, help="the arm's address (franka driver)")


def add_base_pose_argument(parser) -> None:
    """``--base-pose X Y YAW`` (execute, run, and optimize's ``--executable`` check)."""
    parser.add_argument(
        "--base-pose",
        type=float,
        nargs=3,
        metavar=("X", "Y", "YAW"),
        default=None,
        help="robot base on the table (m, m, rad); default: where the plan's --executable check"
        " stood it, or chosen beside the objects (a real arm's must be given)",
    )


def add_perception_arguments(parser) -> None:
    """``--perception`` and ``--perception-noise`` (``simify execute``, the execution benchmark)."""
    from robot.execute_config import PERCEPTIONS  # numpy only: the parser stays quick to build

    parser.add_argument(
        "--perception-noise",
        default=None,
        metavar="plan|POS_STD,ROT_STD",
        help="perturb the object poses the executor plans from by Gaussian noise, std per axis"
        " (m, rad), as a pose estimate would; 'plan': the plan's placement_noise (default off;"
        " the simulation keeps the true poses)",
    )
    parser.add_argument(
        "--perception",
        default="exact",
        choices=PERCEPTIONS,
        help="where the executor's object poses come from: the driver's ('exact', the default),"
        " or a depth frame of the simulated scene before each object, each object's mesh"
        " registered by ICP onto its pixels: the renderer's ('registered'), or those the"
        " project's segmenter finds, as with a real camera ('segmented'); the error is measured",
    )


def _scene_dir(plan: dict, scene: str | None) -> Path:
    from simify_gym.builtin import BUILTIN_SCENES, builtin_scene_dir

    if scene is not None:
        return Path(scene)
    if plan["scene"].get("path"):
        return Path(plan["scene"]["path"])
    name = plan["scene"]["name"]
    if name in BUILTIN_SCENES:
        return builtin_scene_dir(name)
    raise ValueError(f"the plan names no scene folder; pass --scene (scene {name!r})")


def cmd_execute(args) -> int:
    """Execute; bad input exits with status 2 and a line naming what is wrong."""
    from robot.drivers import make_driver
    from robot.drivers.base import DriverError
    from robot.executor import ExecuteConfig, Executor, planned_base_pose
    from robot.perception import parse_perception_noise
    from simify_scene.errors import FileFieldError
    from simify_scene.files import atomic_write_text
    from simify_scene.plan_format import check_plan_scene, load_plan
    from simify_scene.scene_format import load_scene

    out = Path(args.out) if args.out else Path(args.plan).resolve().parent / "execution"
    try:
        if not 0 < args.speed <= 1:
            raise ValueError(f"--speed must be in (0, 1], got {args.speed}")
        plan = load_plan(args.plan)
        scene = load_scene(_scene_dir(plan, args.scene))
        check_plan_scene(plan, scene, args.plan)
        kwargs = {}
        if args.driver == "dry-run":
            kwargs["path"] = out / "trajectories.json"
        base = planned_base_pose(plan, scene.table.top_z, args.base_pose)
        if args.driver == "franka":
            if args.base_pose is None or args.host is None:
                raise ValueError("the franka driver needs --host and --base-pose (the arm's place)")
            # the executor hands the driver its planner, whose world holds the obstacles: every
            # command is checked against it before it is sent
            kwargs["host"] = args.host
        driver = make_driver(args.driver, **kwargs)
        noise = parse_perception_noise(args.perception_noise, plan)
        config = ExecuteConfig(
            speed=args.speed, seed=args.seed, perception=args.perception, perception_noise=noise
        )
        report = Executor(scene, driver, base, config).run(plan)
    except (FileFieldError, DriverError, ValueError, ImportError) as exc:
        print(f"simify execute: error: {exc}", file=sys.stderr)
        return 2
    data = report.to_dict()
    pictures = []
    if not args.no_pictures and driver.snapshots():
        from robot.execution_pictures import write_pictures

        names = [o.name for o in report.objects]
        snaps = driver.snapshots()
        pictures = write_pictures(out / "pictures", scene, snaps, names, report.base_pose)
    data["pictures"] = [str(p.relative_to(out)) for p in pictures]
    atomic_write_text(out / "execution.json", json.dumps(data, indent=2) + "\n")
    placed = sum(o.ok for o in report.objects)
    print(f"placed {placed} of {len(plan['order'])} objects with the {report.driver} driver")
    for o in report.objects:
        print(f"  {o.name}: {'placed' if o.ok else 'failed at ' + o.stage} {o.reason}".rstrip())
    if report.executed_score is not None:
        print(
            f"executed task score {report.executed_score:.1f} %"
            f" (plan expected {report.expected_score:.1f} %)"
        )
    print(f"wrote {out / 'execution.json'}")
    if pictures:
        print(f"wrote {len(pictures)} pictures to {out / 'pictures'} (execution.png: all of them)")
    return 0 if placed == len(plan["order"]) else 1
