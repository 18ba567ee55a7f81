"""``simify evaluate PLAN``: score a plan over noisy rollouts, the paper's way."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from simify.envs import make_env, processes
from simify_scene.files import atomic_write_text


def add_parser(sub) -> None:
    """Register ``evaluate`` on the ``simify`` sub-parsers."""
    ev = sub.add_parser("evaluate", help="score a plan over noisy rollouts (the paper's way)")
    ev.add_argument("plan")
    ev.add_argument("--repeats", type=int, default=2048)
    ev.add_argument("--scene", default=None, help="scene directory, if not the plan's own")
    ev.add_argument("--num-envs", type=int, default=512)
    ev.add_argument(
        "--processes",
        type=int,
        default=None,
        help="CPU processes (default: 1 per 128 envs up to the cores on the CPU, 1 on the GPU)",
    )
    ev.add_argument("--seed", type=int, default=12345)
    ev.add_argument("--sim-backend", default="auto", choices=["auto", "cpu", "gpu"])
    ev.add_argument("--out", default=None, help="write the scores as JSON here")
    ev.add_argument(
        "--placement-noise",
        default=None,
        metavar="POS_STD,ROT_STD",
        help="score under this placement noise (m, rad per axis) instead of the plan's, e.g. an"
        " arm's measured precision",
    )
    ev.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args) -> int:
    """Score a plan over noisy rollouts, rescaled to a task score in %."""
    import optim
    from simify_gym.plans import plan_to_action
    from simify_scene.plan_format import (
        PlanError,
        check_plan_scene,
        load_plan,
        plan_drop_gap,
        plan_max_penetration,
    )

    if args.repeats <= 0 or args.num_envs <= 0:
        raise SystemExit("simify: --repeats and --num-envs must be positive")
    noise = {}
    if args.placement_noise is not None:
        from simify_scene.geometry import parse_noise_stds

        try:
            pos, rot = parse_noise_stds(args.placement_noise, "--placement-noise")
        except ValueError as exc:
            raise SystemExit(f"simify: {exc}") from None
        noise = {"placement_noise": pos, "rotation_noise": rot}
    try:
        plan = load_plan(args.plan)
    except PlanError as exc:
        print(f"simify: {exc}", file=sys.stderr)
        return 2
    env_id = plan["scene"]["env_id"] or "Simify-Scene"
    scene = args.scene or plan["scene"]["path"]
    if env_id != "Simify-Scene":
        scene = args.scene
    env = make_env(
        env_id,
        scene,
        num_envs=min(args.num_envs, args.repeats),
        sim_backend=args.sim_backend,
        num_workers=processes(args.processes, args.sim_backend),
        # A drop plan replays its own action, its heights resolved under noise as in the
        # search (a robot's force-guarded descent does the same); any other plan replays its
        # absolute goal poses.
        height_mode="drop" if plan["height_mode"] == "drop" and "action" in plan else "absolute",
        drop_gap=plan_drop_gap(plan),
        max_penetration=plan_max_penetration(plan),  # the validation's, for a like score
        **noise,
    )
    try:
        check_plan_scene(plan, env.scene_spec, args.plan)
        action = plan_to_action(plan, env, plan_file=args.plan)[0]
        optim.reset(env, args.seed)
        start = time.perf_counter()
        rewards = optim.evaluate(env, np.repeat(action[None], args.repeats, axis=0))
        seconds = time.perf_counter() - start
        scores = env.task.rollout_scores(rewards)
    except PlanError as exc:
        print(f"simify: {exc}", file=sys.stderr)
        return 2
    finally:
        env.close()
    summary = {
        "plan": str(args.plan),
        "repeats": int(args.repeats),
        "task_score_mean": float(scores.mean()),
        "task_score_std": float(scores.std()),
        "reward_mean": float(np.nanmean(rewards)),
        "reward_std": float(np.nanstd(rewards)),
        "expected_task_score": plan["expected"]["task_score_mean"],
        "height_mode": env.height_mode,
        "max_penetration": env.max_penetration,
        "placement_noise": {
            "position_std": env.placement_noise,
            "rotation_std": env.rotation_noise,
        },
        "seconds": round(seconds, 2),
    }
    print(
        f"{env_id}: task score {summary['task_score_mean']:.1f} ± {summary['task_score_std']:.1f} %"
        f" over {args.repeats} noisy rollouts (plan expected"
        f" {summary['expected_task_score']:.1f} %)"
    )
    if args.out:
        path = Path(args.out)
        atomic_write_text(path, json.dumps(summary, indent=2) + "\n")
    return 0
