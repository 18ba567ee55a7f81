"""Score random arrangements of the built-in Simify-Dominoes scene (the MeshGen-Rand baseline).

Run: ``python examples/random_dominoes.py [--rollouts 512]``. This is the README's main job
until ``simify optimize`` exists; it also shows the whole env API in a few lines.
"""

import argparse
import os

import gymnasium as gym
import numpy as np

import simify_gym  # noqa: F401  (registers the Simify-* ids)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rollouts", type=int, default=512)
    parser.add_argument("--num-envs", type=int, default=128)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    workers = max(1, min(os.cpu_count() or 1, args.num_envs))
    env = gym.make("Simify-Dominoes", num_envs=args.num_envs, num_workers=workers).unwrapped
    env.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)
    scores, best = [], (-1.0, None)
    for _ in range(-(-args.rollouts // args.num_envs)):
        actions = rng.uniform(-1, 1, (args.num_envs, env.codec.dim))
        _, reward, _, _, info = env.step(actions)
        score = info["task_score"].numpy()
        scores.append(score)
        if score.max() > best[0]:
            best = (float(score.max()), actions[int(score.argmax())])
    env.close()
    scores = np.concatenate(scores)
    share = np.mean(scores > 50) * 100
    print(
        f"Simify-Dominoes, {len(scores)} random arrangements: task score"
        f" {scores.mean():.1f} ± {scores.std():.1f} %, {share:.1f} % of them > 50"
    )
    arrangement = env.decode(best[1])
    names = [o.name for o in env.scene_spec.movable]
    print(
        f"best single rollout: {best[0]:.1f} %, placing "
        + ", then ".join(
            f"{names[i]} at {np.round(arrangement.poses[0, i, :3], 3).tolist()}"
            for i in arrangement.order[0]
        )
    )


if __name__ == "__main__":
    main()
