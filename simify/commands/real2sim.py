"""``simify real2sim INPUT --out DIR``: an RGB-D folder to a scene directory."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from real2sim.roles import TASK_NAMES
from simify.commands.recording import (
    add_record_flags,
    check_record_flags,
    finish_recording,
    live_recording,
)


def add_parser(sub) -> None:
    """Register ``real2sim`` on the ``simify`` sub-parser collection."""
    cmd = sub.add_parser(
        "real2sim",
        help="turn an RGB-D view (a folder) into a simulation-ready scene directory",
        description=(
            "INPUT holds rgb.png|jpg, depth.png (16-bit) or depth.npy (metres), intrinsics.json"
            " and optionally camera_pose.json, or view_*/ folders of those. Objects are numbered"
            " on report/masks.png; write roles.json with those numbers and rerun to set roles."
        ),
    )
    cmd.add_argument("input", help="input folder")
    cmd.add_argument("--out", required=True, help="scene folder to write")
    cmd.add_argument("--task", default="stacking", choices=TASK_NAMES)
    cmd.add_argument("--roles", default=None, help="roles.json: roles, names, task overrides")
    cmd.add_argument("--segmenter", default="geometric", help="geometric, masks or sam2")
    cmd.add_argument(
        "--masks",
        nargs="+",
        default=None,
        help="mask folder, one per view (with --segmenter masks); a scene's stages/masks reruns"
        " the later stages on its segmentation",
    )
    cmd.add_argument("--completer", default="geometric", help="geometric, tsdf or image_to_3d")
    cmd.add_argument("--physics", default=None, help="physics.json: density, friction, overrides")
    cmd.add_argument("--no-refine", action="store_true", help="skip the ICP pose refinement")
    cmd.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    cmd.add_argument("--quiet", action="store_true")
    add_record_flags(cmd)
    cmd.set_defaults(func=cmd_real2sim)


def cmd_real2sim(args) -> int:
    """Run the pipeline; bad input exits with status 2 and one line naming what is wrong."""
    from real2sim.completion import BackendUnavailableError
    from real2sim.frames import Real2SimError
    from real2sim.physics import PhysicsConfig
    from real2sim.pipeline import Real2SimConfig, run_real2sim
    from real2sim.roles import Roles, load_roles

    problem = check_record_flags(args)
    if problem is not None:
        print(f"simify real2sim: error: {problem}", file=sys.stderr)
        return 2
    try:
        segmenter_config = {}
        if args.masks is not None:
            if args.segmenter != "masks":
                raise Real2SimError("--masks", "-", "needs --segmenter masks")
            segmenter_config["path"] = args.masks[0] if len(args.masks) == 1 else args.masks
        physics = PhysicsConfig()
        if args.physics is not None:
            path = Path(args.physics)
            try:
                physics = PhysicsConfig.from_dict(json.loads(path.read_text()), source=str(path))
            except (OSError, json.JSONDecodeError) as exc:
                raise Real2SimError(path, "-", f"not readable JSON: {exc}") from None
        config = Real2SimConfig(
            task=args.task,
            segmenter=args.segmenter,
            segmenter_config=segmenter_config,
            completer=args.completer,
            refine=not args.no_refine,
            physics=physics,
            roles=load_roles(args.roles) if args.roles else Roles(),
        )
        with live_recording(args, "scene") as live:
            result = run_real2sim(
                args.input, args.out, config, overwrite=args.overwrite, log=_log(args, live)
            )
    except (Real2SimError, BackendUnavailableError, FileExistsError, ValueError) as exc:
        print(f"simify real2sim: error: {exc}", file=sys.stderr)
        return 2
    print(f"scene: {result.scene_dir} ({len(result.objects)} objects, task {config.task})")
    print(f"report: {result.scene_dir / 'report'}")
    print(f"next: simify optimize Simify-Scene --scene {result.scene_dir}")
    finish_recording(live, result.scene_dir)
    return 0


def _log(args, live):
    """real2sim's progress lines: printed (but with --quiet) and in the live recording."""
    if live is None:
        return None if args.quiet else print

    def log(line: str) -> None:
        if not args.quiet:
            print(line)
        live.line(line)

    return log
