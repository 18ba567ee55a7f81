"""Execute a plan on a real Franka Panda, with object poses from a fresh RGB-D frame.

Run (real arm):
    python examples/execute_real.py PLAN --scene SCENE_DIR --host 172.16.0.2 \
        --base-pose -0.6 0 0 --frame capture/          # or --realsense for a live D435 frame
Rehearse without an arm (every command checked, trajectories written, nothing moves):
    python examples/execute_real.py PLAN --scene SCENE_DIR --frame capture/ --dry-run

Object poses: the frame (an input folder as ``simify real2sim`` reads it, or one RealSense
capture) is segmented, each scene object is matched to the observed object nearest to where
the scene says it stands, and its complete mesh is registered onto the observed points by ICP
(``real2sim.registration.register``). The camera pose must be given (camera_pose.json) in the
scene's world frame, so that poses are where the arm expects them.

Needs ``pip install 'simify[franka]'`` for the arm and ``'simify[realsense]'`` for --realsense.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from real2sim.frames import Intrinsics, RGBDFrame
from real2sim.inputs import load_input
from real2sim.registration import register
from real2sim.segmentation import make_segmenter
from robot.drivers import make_driver
from robot.executor import ExecuteConfig, Executor, base_pose
from simify_scene.geometry import matrix_to_pose
from simify_scene.plan_format import check_plan_scene, load_plan
from simify_scene.scene_format import load_scene


def realsense_frame(camera_pose: np.ndarray) -> RGBDFrame:
    """One aligned colour + depth frame from a RealSense camera."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise SystemExit("--realsense needs pip install 'simify[realsense]'") from exc
    pipeline, config = rs.pipeline(), rs.config()
    config.enable_stream(rs.stream.depth, 640, 480, rs.format.z16, 30)
    config.enable_stream(rs.stream.color, 640, 480, rs.format.rgb8, 30)
    profile = pipeline.start(config)
    try:
        scale = profile.get_device().first_depth_sensor().get_depth_scale()
        align = rs.align(rs.stream.color)
        for _ in range(15):  # let auto-exposure settle
            frames = align.process(pipeline.wait_for_frames())
        depth, color = frames.get_depth_frame(), frames.get_color_frame()
        k = color.profile.as_video_stream_profile().intrinsics
        intr = Intrinsics(k.fx, k.fy, k.ppx, k.ppy, k.width, k.height, scale)
        metres = np.asanyarray(depth.get_data()).astype(np.float32) * scale
        metres[metres <= 0] = np.nan
        return RGBDFrame(np.asanyarray(color.get_data()).copy(), metres, intr, camera_pose, "d435")
    finally:
        pipeline.stop()


def pose_estimator(scene, frames: list[RGBDFrame]):
    """``name -> pose`` from the frames: segment, match by position, register the mesh."""
    segmentation = make_segmenter("geometric").segment(frames)
    observed = {o.number: o.points for o in segmentation.objects}
    centres = {n: p.mean(axis=0) for n, p in observed.items()}
    cache: dict[str, np.ndarray] = {}

    def estimate(name: str) -> np.ndarray:
        obj = scene.object(name)
        if obj.role == "static":
            return obj.initial_pose.as_array()
        if name not in cache:
            expected = obj.initial_pose.as_array()[:3]
            number = min(centres, key=lambda n: np.linalg.norm(centres[n] - expected))
            fit = register(obj.visual, observed[number])
            cache[name] = matrix_to_pose(fit.transform)
            print(f"{name}: observed object {number}, ICP fitness {fit.fitness:.2f}")
        return cache[name]

    return estimate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plan")
    parser.add_argument("--scene", required=True)
    parser.add_argument("--frame", default=None, help="an RGB-D input folder with camera_pose")
    parser.add_argument("--realsense", action="store_true", help="capture a live frame")
    parser.add_argument("--camera-pose", default=None, help="camera_pose.json for --realsense")
    parser.add_argument("--host", default=None, help="the arm's FCI address")
    parser.add_argument(
        "--base-pose", type=float, nargs=3, required=True, metavar=("X", "Y", "YAW")
    )
    parser.add_argument("--speed", type=float, default=0.2)
    parser.add_argument("--dry-run", action="store_true", help="check and write, move nothing")
    parser.add_argument("--out", type=Path, default=Path("execution_real"))
    args = parser.parse_args()

    scene = load_scene(args.scene)
    plan = load_plan(args.plan)
    check_plan_scene(plan, scene, args.plan)
    if args.realsense:
        pose = np.array(json.loads(Path(args.camera_pose).read_text())["world_from_camera"])
        frames = [realsense_frame(pose)]
    elif args.frame:
        frames = load_input(args.frame)
    else:
        raise SystemExit("give --frame DIR or --realsense: the arm needs the objects' poses")
    estimate = pose_estimator(scene, frames)
    base = base_pose(*args.base_pose, z=scene.table.top_z)
    if args.dry_run:
        driver = make_driver("dry-run", path=args.out / "trajectories.json", pose_source=estimate)
    else:
        # The executor hands the driver its planner, whose world holds the table and the
        # other objects: every command is checked against it before it is sent.
        driver = make_driver("franka", host=args.host, pose_estimator=estimate)
    report = Executor(scene, driver, base, ExecuteConfig(speed=args.speed)).run(plan)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "execution.json").write_text(json.dumps(report.to_dict(), indent=2) + "\n")
    for o in report.objects:
        print(f"{o.name}: {'placed' if o.ok else 'failed at ' + o.stage} {o.reason}")


if __name__ == "__main__":
    main()
