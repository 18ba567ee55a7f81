"""``simify execute PLAN``: carry a plan out on a simulated, imagined or real Panda.

With ``--camera`` (``realsense``, ``sim`` or a folder of captures) the executor sees the objects
only through the camera: a look before every pick, after every lift and after every release
(:class:`robot.executor.Executor`). A real arm (``--driver franka``) needs one: nothing else
knows where the objects are. ``--driver fake-franka --camera sim`` rehearses that with the real
driver's code over a simulated Panda that answers as libfranka does
(:mod:`robot.drivers.fake_franka`).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from simify.commands.recording import (
    add_record_flags,
    check_record_flags,
    finish_recording,
    live_recording,
)

DRIVER_NAMES = ("sim", "dry-run", "franka", "fake-franka")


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
    add_camera_arguments(cmd)
    cmd.add_argument(
        "--no-pictures",
        action="store_true",
        help="skip the pictures of a simulated execution (PNG frames, a grid, a GIF)",
    )
    add_record_flags(cmd)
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
        help="where the executor's object poses come from: the driver's ('exact', the default"
        " without --camera), or a depth frame of the simulated scene before each object, each"
        " object's mesh registered by ICP onto its pixels: the renderer's ('registered'), or"
        " those the project's segmenter finds, as with a real camera ('segmented', the default"
        " with --camera); the error is measured",
    )


def add_camera_arguments(parser) -> None:
    """``--camera`` and ``--camera-pose`` (``simify execute``)."""
    parser.add_argument(
        "--camera",
        default=None,
        metavar="realsense|sim|DIR",
        help="look at the objects with a camera before every pick, after every lift and after"
        " every release, and judge the grasp and the placement by those looks: 'realsense' (a"
        " live RealSense, pip install 'simify[realsense]'; needs --camera-pose), 'sim' (a noisy"
        " depth frame ray-cast from the simulation, the default of --perception"
        " registered|segmented) or DIR (saved captures, one real2sim input folder per look, in"
        " sorted order); needed by --driver franka",
    )
    parser.add_argument(
        "--camera-pose",
        default=None,
        metavar="camera_pose.json",
        help="the camera's world_from_camera in the scene's frame (simify calibrate): needed"
        " by --camera realsense; for 'sim' default across the table from the arm",
    )
    # without --camera, 'exact'; with one, 'segmented' (see camera_choice)
    parser.set_defaults(perception=None)


def camera_choice(args) -> tuple[str, str | None]:
    """The perception and the camera that ``--perception``, ``--camera`` and ``--driver`` ask for.

    Returns:
        ``(perception, camera)``: camera None for the driver's poses.

    Raises:
        ValueError: A combination that cannot work, saying what to pass instead.
    """
    perception, camera = args.perception, args.camera
    if camera is None and perception in ("registered", "segmented"):
        camera = "sim"  # a depth frame of the simulated scene, as before there were cameras
    if args.driver == "franka" and camera in (None, "sim"):
        given = "--camera sim draws a simulation" if camera == "sim" else "none was given"
        raise ValueError(
            f"the franka driver sees the objects only through a camera ({given}): pass"
            " --camera realsense --camera-pose camera_pose.json, or --camera DIR (saved"
            " captures, one per look)"
        )
    if args.driver == "fake-franka" and camera is None:
        raise ValueError(
            "the fake-franka driver rehearses a real arm, which sees the objects only through a"
            " camera: pass --camera sim (or a folder of captures)"
        )
    if camera is None:
        if args.camera_pose is not None:
            raise ValueError("--camera-pose is the pose of a --camera: pass one")
        return perception or "exact", None
    if perception == "exact":
        raise ValueError(
            "--perception exact takes the driver's poses, --camera the camera's looks: drop one"
        )
    if perception == "registered" and camera != "sim":
        raise ValueError(
            "--perception registered takes the renderer's masks, which only --camera sim has:"
            " use --perception segmented"
        )
    return perception or "segmented", camera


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
    from robot.camera_sources import CameraError
    from robot.drivers.base import DriverError
    from simify_scene.errors import FileFieldError

    out = Path(args.out) if args.out else Path(args.plan).resolve().parent / "execution"
    problem = check_record_flags(args)
    if problem is not None:
        print(f"simify execute: error: {problem}", file=sys.stderr)
        return 2
    camera = None
    try:
        plan, scene, executor = _executor(args, out)
        camera = executor.camera
        with live_recording(args, "execution") as live:
            if live is not None:
                live.execution_scene(_scene_view(scene.root))
                executor.watch = live
            report = executor.run(plan)
    except (FileFieldError, DriverError, CameraError, ValueError, ImportError) as exc:
        print(f"simify execute: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if camera is not None:
            camera.close()
    if executor.driver.name != "dry-run":  # a dry run writes its own, as it goes
        _write_motion(out / "trajectories.json", scene, executor.sent)
    code = _write_report(args, out, plan, scene, executor.driver, report)
    finish_recording(live, out, scene.root)
    return code


def _scene_view(folder: Path):
    """The scene as the viewer draws it, None where it cannot (the objects go undrawn)."""
    from simify.view.errors import ViewError
    from simify.view.scene_reader import read_scene

    try:
        return read_scene(folder)
    except ViewError:
        return None


def _write_motion(path: Path, scene, sent: list) -> None:
    """``trajectories.json``: every segment as far as the arm ran it (``simify view`` plays it)."""
    from robot.drivers.dry_run import as_ran, trajectories_doc
    from robot.pick_planning import READY
    from simify_scene.files import atomic_write_text

    segments = [cut for cut in (as_ran(seg, result) for seg, result in sent) if cut is not None]
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(trajectories_doc(scene, READY, segments)) + "\n")


def _executor(args, out: Path):
    """The plan, its scene and an executor with its driver (and camera), all checked."""
    from robot.camera_sources import make_camera
    from robot.executor import ExecuteConfig, Executor, planned_base_pose
    from robot.perception import parse_perception_noise
    from simify_scene.plan_format import check_plan_scene, load_plan
    from simify_scene.scene_format import load_scene

    perception, spec = camera_choice(args)  # before anything is loaded, connected or moved
    if not 0 < args.speed <= 1:
        raise ValueError(f"--speed must be in (0, 1], got {args.speed}")
    plan = load_plan(args.plan)
    scene = load_scene(_scene_dir(plan, args.scene))
    check_plan_scene(plan, scene, args.plan)
    base = planned_base_pose(plan, scene.table.top_z, args.base_pose)
    noise = parse_perception_noise(args.perception_noise, plan)
    config = ExecuteConfig(
        speed=args.speed, seed=args.seed, perception=perception, perception_noise=noise
    )
    # a real camera starts before the arm is connected to: a missing one fails first
    camera = None if spec in (None, "sim") else make_camera(spec, camera_pose=args.camera_pose)
    try:
        driver = _driver(args, out)
        if spec == "sim":
            camera = _sim_camera(args, driver, scene, plan, base)
        # with a camera, only a simulation's poses are the truth to report errors against
        simulated = args.driver in ("sim", "fake-franka")
        executor = Executor(scene, driver, base, config, camera=camera, oracle=simulated)
    except BaseException:
        if camera is not None:
            camera.close()
        raise
    if camera is not None and getattr(driver, "pose_estimator", False) is None:
        # the franka driver finds the object in the hand after a grasp at its object poses:
        # those are the looks' (the executor itself never asks the driver)
        driver.pose_estimator = executor.perceive
    return plan, scene, executor


def _driver(args, out: Path):
    from robot.drivers import make_driver

    kwargs = {}
    if args.driver == "dry-run":
        kwargs["path"] = out / "trajectories.json"
    if args.driver == "franka":
        if args.base_pose is None or args.host is None:
            raise ValueError("the franka driver needs --host and --base-pose (the arm's place)")
        # the executor hands the driver its planner, whose world holds the obstacles: every
        # command is checked against it before it is sent
        kwargs["host"] = args.host
    return make_driver(args.driver, **kwargs)


def _sim_camera(args, driver, scene, plan: dict, base):
    """``--camera sim``: a rendered camera of the driver's world.

    By default it stands across the table from where the arm will (the executor's own choice,
    made here first).
    """
    from robot.camera_sources import make_camera
    from robot.cameras import default_camera_pose
    from robot.executor import choose_base_pose, goal_poses

    pose = args.camera_pose
    if pose is None:
        goals = goal_poses(plan)
        stand = base if base is not None else choose_base_pose(scene, goals)
        pose = default_camera_pose(scene, goals, stand)
    return make_camera("sim", camera_pose=pose, driver=driver, scene=scene, seed=args.seed)


def _write_report(args, out: Path, plan: dict, scene, driver, report) -> int:
    """``execution.json`` (and a simulation's pictures), a summary; 0 when all were placed."""
    from simify_scene.files import atomic_write_text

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
        looks = ""
        if o.looks:
            fits = " ".join("-" if k["fitness"] is None else f"{k['fitness']:.2f}" for k in o.looks)
            looks = f" [{len(o.looks)} looks, fitness {fits}]"
        print(
            f"  {o.name}: {'placed' if o.ok else 'failed at ' + o.stage} {o.reason}".rstrip()
            + looks
        )
    if report.executed_score is not None:
        source = " from the last look" if report.score_from == "looks" else ""
        print(
            f"executed task score {report.executed_score:.1f} %{source}"
            f" (plan expected {report.expected_score:.1f} %)"
        )
    print(f"wrote {out / 'execution.json'}")
    if pictures:
        print(f"wrote {len(pictures)} pictures to {out / 'pictures'} (execution.png: all of them)")
    return 0 if placed == len(plan["order"]) else 1
