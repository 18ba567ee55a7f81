"""Envs for the commands: an env id and a scene argument to an unwrapped env, checked."""

from __future__ import annotations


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


def processes(requested: int | None, backend: str, default: int | None = None) -> int | None:
    """The ``num_workers`` of an env for ``--processes``: the request, else ``default``.

    None (neither given) leaves the choice to the env, where it is built: on the CPU one per
    128 rollouts of a step up to every core, one process on the GPU
    (:func:`simify_gym.env.resolve_workers`). So with
    ``--processes`` left out on a CUDA machine, where ``--sim-backend auto`` picks the GPU, the
    job runs in one process, and a Ray worker decides on its own node.

    Args:
        requested: ``--processes`` (None where left out).
        backend: ``--sim-backend``: ``"auto"``, ``"cpu"`` or ``"gpu"``.
        default: The number where ``requested`` is None (1 for each Ray worker's env).

    Returns:
        The processes, or None for the env's default.

    Raises:
        SystemExit: More than one process on the GPU (asked for, or what ``auto`` picks here).
    """
    count = requested if requested is not None else default
    if count is None:
        return None
    count = max(1, int(count))
    if count > 1 and _runs_on_gpu(backend):
        picked = " (auto picks it: CUDA is visible)" if backend == "auto" else ""
        raise SystemExit(
            f"simify: --processes {count} is for the CPU backend; the GPU backend{picked} runs"
            " every copy in one process: drop --processes or pass --sim-backend cpu"
        )
    return count


def _runs_on_gpu(backend: str) -> bool:
    """Whether ``backend`` is, or resolves in this process to, the GPU."""
    if backend != "auto":
        return backend == "gpu"
    from simify_gym.env import resolve_backend

    return resolve_backend(backend) == "gpu"
