"""Evaluate a population of actions on a batched environment.

Two kinds of env are supported, both *one step = one whole rollout* (an action is a complete
arrangement and its reward is the reward of that step):

* a ManiSkill-style batched env (``num_envs`` on the env or on ``env.unwrapped``;
  ``step(actions)`` takes ``(num_envs, dim)`` and returns ``obs, reward, terminated, truncated,
  info`` with ``reward`` a torch tensor or numpy array of shape ``(num_envs,)``);
* a Gymnasium ``VectorEnv`` (``num_envs``, ``single_action_space``). Its sub-envs are reset
  after every step whose episodes ended unless the env auto-resets in the same step, so that
  Gymnasium's default next-step auto-reset never swallows a batch of actions.

Populations larger than ``num_envs`` are evaluated in chunks; a last partial chunk is padded by
repeating its last row and the padding's rewards are dropped.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _attr(env: Any, name: str) -> Any:
    """``env.<name>``, else ``env.unwrapped.<name>``, else ``None``.

    Gymnasium >= 1.0 wrappers do not forward attributes, so ``num_envs`` of a ManiSkill env
    made through ``gym.make`` lives on ``env.unwrapped`` only.
    """
    value = getattr(env, name, None)
    if value is None:
        unwrapped = getattr(env, "unwrapped", None)
        if unwrapped is not None and unwrapped is not env:
            value = getattr(unwrapped, name, None)
    return value


def batch_size(env: Any) -> int:
    """Number of rollouts one ``env.step`` runs (``num_envs``).

    Args:
        env: A batched env or Gymnasium ``VectorEnv``.

    Returns:
        ``num_envs`` as a positive int.

    Raises:
        ValueError: If the env has no positive integer ``num_envs``.
    """
    n = _attr(env, "num_envs")
    if n is None or int(n) != n or int(n) < 1:
        raise ValueError(
            f"env {type(env).__name__} has no positive integer num_envs (got {n!r}); "
            "evaluate needs a batched env or a gymnasium VectorEnv"
        )
    return int(n)


def action_dim(env: Any) -> int:
    """Length of one action (the optimizer's ``dim``).

    Uses ``single_action_space`` when there is one, else the last axis of ``action_space``.

    Args:
        env: A batched env or Gymnasium ``VectorEnv``.

    Returns:
        The number of action entries per rollout.

    Raises:
        ValueError: If neither space gives a flat action shape.
    """
    single = _attr(env, "single_action_space")
    shape = getattr(single, "shape", None)
    if shape is not None and len(shape) == 1:
        return int(shape[0])
    space = _attr(env, "action_space")
    shape = getattr(space, "shape", None)
    if shape:
        return int(shape[-1])
    raise ValueError(f"cannot tell the action size of env {type(env).__name__}")


def reset(env: Any, seed: int, rollout_offset: int | None = None) -> Any:
    """Reset the env with ``seed`` (``env.reset(seed=seed)``) and return what it returns.

    For the arrangement envs this seeds the placement-noise stream: the same seed and the same
    actions give the same rewards.

    Args:
        env: The env.
        seed: Non-negative integer seed.
        rollout_offset: If given, passed as ``options={"rollout_offset": rollout_offset}``:
            an env that honours it draws, for its ``i``-th rollout after the reset, the noise
            of rollout ``rollout_offset + i`` of the seed's stream (envs that do not know the
            option ignore it).
    """
    if rollout_offset is None:
        return env.reset(seed=int(seed))
    return env.reset(seed=int(seed), options={"rollout_offset": int(rollout_offset)})


def _to_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):  # torch tensor, possibly on the GPU
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _is_vector_env(env: Any) -> bool:
    try:
        from gymnasium.vector import VectorEnv
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return False
    return isinstance(env, VectorEnv)


def _resets_in_same_step(env: Any) -> bool:
    mode = (getattr(env, "metadata", None) or {}).get("autoreset_mode")
    return getattr(mode, "value", mode) == "SameStep"


def evaluate(env: Any, actions: np.ndarray) -> np.ndarray:
    """Rewards of a population of actions, one rollout each.

    Args:
        env: A batched env (see the module docstring). It is not reset here: call
            :func:`reset` first to fix the noise stream.
        actions: ``(n, dim)`` actions in ``[-1, 1]``.

    Returns:
        ``(n,)`` float64 rewards in the order of ``actions``; NaN rewards stay NaN.

    Raises:
        ValueError: If ``actions`` is not ``(n, action_dim(env))`` or the env returns rewards
            of the wrong shape.
    """
    actions = np.asarray(actions, dtype=np.float64)
    dim = action_dim(env)
    if actions.ndim != 2 or actions.shape[1] != dim:
        raise ValueError(f"actions must have shape (n, {dim}), got {actions.shape}")
    n = batch_size(env)
    total = actions.shape[0]
    rewards = np.empty(total, dtype=np.float64)
    vector = _is_vector_env(env) and not _resets_in_same_step(env)
    for start in range(0, total, n):
        chunk = actions[start : start + n]
        used = chunk.shape[0]
        if used < n:
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], n - used, axis=0)])
        _, reward, terminated, truncated, _ = env.step(chunk)
        reward = _to_numpy(reward).astype(np.float64)
        if reward.shape not in ((n,), (n, 1)):
            raise ValueError(f"env returned rewards of shape {reward.shape}, expected ({n},)")
        rewards[start : start + used] = reward.reshape(-1)[:used]
        if vector and np.any(_to_numpy(terminated) | _to_numpy(truncated)):
            env.reset()
    return rewards
