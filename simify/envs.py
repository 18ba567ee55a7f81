"""Envs for the commands: an env id and a scene argument to an unwrapped env, checked."""

from __future__ import annotations

import os


def make_env(env_id: str, scene: str | None, **kwargs):
    """An unwrapped env for a CLI command, with clear errors for a bad id or scene argument."""
    import gymnasium as gym

    import simify_gym

    if env_id not in simify_gym.ENV_IDS:
        raise SystemExit(
            f"simify: unknown env id {env_id!r}; valid ids: {', '.join(simify_gym.ENV_IDS)}"
        )
    if env_id == "Simify-Scene":
        if scene is None:
            raise SystemExit("simify: Simify-Scene needs --scene DIR")
        kwargs["scene"] = scene
    elif scene is not None:
        raise SystemExit(
            f"simify: {env_id} has a built-in scene; use Simify-Scene with --scene DIR"
        )
    return gym.make(env_id, **kwargs).unwrapped


def processes(requested: int | None, backend: str, default: int | None = None) -> int:
    """The CPU processes of an env: the request, else ``default``, else every core (1 on a GPU)."""
    if backend == "gpu":
        return 1
    if requested is None:
        requested = default if default is not None else (os.cpu_count() or 1)
    return max(1, requested)
