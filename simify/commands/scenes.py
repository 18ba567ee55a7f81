"""``simify envs``, ``simify check-scene DIR`` and ``simify random ENV_ID``: the env ids, a
scene directory checked and built once, and random arrangements scored (the paper's
MeshGen-Rand baseline).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from simify.envs import make_env, processes
from simify_scene.files import atomic_write_text


def add_parser(sub) -> None:
    """Register ``envs``, ``check-scene`` and ``random`` on the ``simify`` sub-parsers."""
    sub.add_parser("envs", help="list the registered env ids").set_defaults(func=cmd_envs)
    check = sub.add_parser("check-scene", help="validate a scene directory")
    check.add_argument("scene")
    check.set_defaults(func=cmd_check_scene)
    rand = sub.add_parser("random", help="score random arrangements (MeshGen-Rand baseline)")
    rand.add_argument("env_id")
    rand.add_argument("--scene", default=None, help="scene directory (Simify-Scene only)")
    rand.add_argument("--rollouts", type=int, default=256)
    rand.add_argument("--num-envs", type=int, default=64)
    rand.add_argument("--processes", type=int, default=1, help="CPU processes (one per core)")
    rand.add_argument("--sim-backend", default="auto", choices=["auto", "cpu", "gpu"])
    rand.add_argument("--seed", type=int, default=0)
    rand.add_argument("--out", default=None, help="write a JSON summary here")
    rand.set_defaults(func=cmd_random)


def cmd_envs(args) -> int:
    """Print the registered env ids."""
    import simify_gym

    for env_id in simify_gym.ENV_IDS:
        print(env_id)
    return 0


def cmd_check_scene(args) -> int:
    """Validate a scene directory and build it once in the simulator."""
    from simify_gym.tasks import make_task
    from simify_scene import SceneError, SimulationBuildError, load_scene

    try:
        spec = load_scene(args.scene)
        make_task(spec)  # the task's own parameters
        env = make_env("Simify-Scene", args.scene, num_envs=1, sim_backend="cpu")
        env.close()
    except (SceneError, SimulationBuildError) as exc:
        print(f"simify: invalid scene: {exc}", file=sys.stderr)
        return 2
    roles = {r: len(spec.by_role(r)) for r in ("movable", "static", "target")}
    print(
        f"{spec.scene_file}: ok — task {spec.task.name}, objects {roles}, sha256 {spec.sha256[:12]}"
    )
    return 0


def cmd_random(args) -> int:
    """Score random arrangements (uniform actions) and print their task scores."""
    import numpy as np
    from tqdm import tqdm

    if args.rollouts <= 0 or args.num_envs <= 0:
        raise SystemExit("simify: --rollouts and --num-envs must be positive")
    env = make_env(
        args.env_id,
        args.scene,
        num_envs=args.num_envs,
        sim_backend=args.sim_backend,
        num_workers=processes(args.processes, args.sim_backend),
    )
    env.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)
    scores, rewards = [], []
    start = time.perf_counter()
    batches = -(-args.rollouts // args.num_envs)
    for _ in tqdm(range(batches), desc=f"{args.env_id} random", unit="batch"):
        actions = rng.uniform(-1.0, 1.0, (args.num_envs, env.codec.dim))
        _, reward, _, _, info = env.step(actions)
        rewards.append(reward.numpy())
        scores.append(info["task_score"].numpy())
    elapsed = time.perf_counter() - start
    env.close()
    scores = np.concatenate(scores)[: args.rollouts]
    rewards = np.concatenate(rewards)[: args.rollouts]
    summary = {
        "env_id": args.env_id,
        "rollouts": int(len(scores)),
        "task_score_mean": float(scores.mean()),
        "task_score_std": float(scores.std()),
        "task_score_best": float(scores.max()),
        "reward_mean": float(rewards.mean()),
        "seconds": round(elapsed, 2),
        "rollouts_per_s": round(len(scores) / elapsed, 1),
    }
    print(
        f"random arrangements of {args.env_id}: task score {summary['task_score_mean']:.1f}"
        f" ± {summary['task_score_std']:.1f} % (best {summary['task_score_best']:.1f} %) over"
        f" {summary['rollouts']} rollouts, {summary['rollouts_per_s']} rollouts/s"
    )
    if args.out:
        out = Path(args.out)
        atomic_write_text(out, json.dumps(summary, indent=2) + "\n")
        print(f"wrote {out}")
    return 0
