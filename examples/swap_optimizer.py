"""Swap the paper's evolutionary search for CMA-ES: the same env, the same run loop.

Run: ``python examples/swap_optimizer.py`` (about 15 s on one core). Any registered
optimizer name works in place of ``"cma"`` (``optim.OPTIMIZERS``: ``evo``, ``random``, ``cma``).
"""

import tempfile

import gymnasium as gym

import optim
import simify_gym  # noqa: F401  (registers the Simify-* ids)

ENV_ID, NUM_ENVS, GENERATIONS, SEED = "Simify-Dominoes", 256, 12, 0

if __name__ == "__main__":  # the CPU workers start with spawn
    env = gym.make(ENV_ID, num_envs=NUM_ENVS, num_workers=1).unwrapped
    optimizer = optim.make_optimizer(
        "cma", dim=env.codec.dim, popsize=NUM_ENVS, seed=SEED, key_indices=env.order_key_indices
    )
    with tempfile.TemporaryDirectory() as out:
        # 12 generations, then the 16 best candidates over 64 noisy rollouts each
        result = optim.run(env, optimizer, GENERATIONS, out, seed=SEED, progress=False)
    v = result.validation
    # task score % of the winner's validation rollouts (a NaN rollout counts as the task minimum)
    scores = env.task.rollout_scores(v.best_rewards)
    print(
        f"{ENV_ID}, CMA-ES {NUM_ENVS} x {GENERATIONS}: validated task score"
        f" {scores.mean():.1f} ± {scores.std():.1f} % ({result.rollouts} rollouts,"
        f" {result.seconds:.1f} s)"
    )
    env.close()
