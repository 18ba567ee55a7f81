"""Execute a plan on a real Franka Panda, looking at the objects before every pick.

Run (real arm, live camera):
    python examples/execute_real.py PLAN --scene SCENE_DIR --host 172.16.0.2 \
        --base-pose -0.6 0 0 --realsense --camera-pose camera_pose.json
Replay saved captures (a folder of capture folders, one per look, in sorted order), and
rehearse without an arm (every command checked, trajectories written, nothing moves):
    python examples/execute_real.py PLAN --scene SCENE_DIR --frame captures/ --dry-run

This is ``simify execute PLAN --driver franka --camera realsense|DIR`` with a real arm's
defaults (a slow speed, no pictures): the executor takes a fresh look before every pick, after
every lift and after every release (segment the frame, register each object's mesh on its
points), plans each pick from the look before it, and judges the grasp and the placement by
the looks after them; nothing reuses an earlier look. The camera pose (camera_pose.json, from
``simify calibrate``) is in the scene's world frame, so that poses are where the arm expects
them. A capture folder is a real2sim input folder (rgb.png, depth.png, intrinsics.json,
camera_pose.json); a --frame folder that is itself one capture is a single look (enough for a
dry run, which looks only before each pick).

Needs ``pip install 'simify[franka]'`` for the arm and ``'simify[realsense]'`` for --realsense.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from simify.cli import main as simify_main


def simify_args(argv: Sequence[str] | None = None) -> list[str]:
    """The ``simify execute`` command line this example's arguments stand for."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plan")
    parser.add_argument("--scene", required=True)
    looks = parser.add_mutually_exclusive_group(required=True)
    looks.add_argument("--frame", default=None, help="a folder of captures, one per look")
    looks.add_argument("--realsense", action="store_true", help="look with a live RealSense")
    parser.add_argument("--camera-pose", default=None, help="camera_pose.json for --realsense")
    parser.add_argument("--host", default=None, help="the arm's FCI address")
    parser.add_argument(
        "--base-pose", type=float, nargs=3, required=True, metavar=("X", "Y", "YAW")
    )
    parser.add_argument("--speed", type=float, default=0.2)
    parser.add_argument("--dry-run", action="store_true", help="check and write, move nothing")
    parser.add_argument("--out", default="execution_real")
    args = parser.parse_args(argv)
    command = ["execute", args.plan, "--scene", args.scene, "--out", args.out, "--no-pictures"]
    command += ["--driver", "dry-run" if args.dry_run else "franka", "--speed", str(args.speed)]
    command += ["--base-pose", *(str(v) for v in args.base_pose)]
    command += ["--camera", "realsense" if args.realsense else args.frame]
    if args.camera_pose is not None:
        command += ["--camera-pose", args.camera_pose]
    if args.host is not None:
        command += ["--host", args.host]
    return command


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``simify execute``; its exit status (0: every object placed)."""
    return simify_main(simify_args(argv))


if __name__ == "__main__":
    status = main()
    if status:
        raise SystemExit(status)
