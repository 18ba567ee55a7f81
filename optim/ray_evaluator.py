"""Evaluate populations on a pool of Ray actors, each owning one env, on one machine or many.

:class:`RayEvaluator` starts ``num_workers`` actors; each builds its own env by calling the
same picklable ``env_factory`` (e.g. :class:`GymMake`: one ``gym.make`` id and kwargs, with
``num_envs`` copies per worker), on a GPU of its own where the cluster has them.

**Chunks.** A batch of ``n`` actions is cut into chunks of the workers' ``num_envs`` rows at
fixed boundaries; whichever worker is free takes the next chunk, so a faster worker takes more
chunks (the split follows the workers' throughput) and the results are gathered in order.
A chunk starting at row ``lo`` runs after ``env.reset(seed, options={"rollout_offset": base +
lo})``: an env that keys its noise by rollout index (as ``ArrangementEnv`` does) draws the
noise that one env with all the rollouts would draw, whatever worker runs the chunk.

**Determinism.** A chunk's rewards depend only on its actions, the seed and its offset (the
arrangement env starts every batch in a fresh physics system), not on which worker ran it or
what it ran before; so the same seed and the same per-worker ``num_envs`` give the same
rewards bit for bit, whatever the timing, the number of workers or the faults (on one kind of
CPU; GPU and CPU physics differ). Compared with one env of all the copies in one process the
rewards are equal statistically (a copy's float32 world coordinates depend on its slot).

**Faults.** A worker that dies (its process killed, its node lost) fails the chunk it was
running; the chunk goes back to the queue and the other workers take it, so the batch
completes with nothing lost. Ray restarts the dead actor (``max_restarts``), which rebuilds
its env and rejoins the pool. A worker whose env raises an exception fails the batch with
that worker's traceback; a worker whose env cannot be built fails the start, naming it.

``optim`` imports nothing of ``simify_gym``: the env factory is passed in.
"""

from __future__ import annotations

import importlib
import logging
import math
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from optim.evaluate import action_dim, batch_size, evaluate, reset
from optim.evaluators import Evaluator
from optim.ray_session import import_ray, init_ray

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GymMake:
    """A picklable env factory: ``gym.make(env_id, **kwargs)`` after importing ``modules``.

    The env is built in the worker's process, so what the kwargs leave to the env is decided
    on the worker's node: an arrangement env's ``sim_backend="auto"`` takes the GPU where the
    worker was given one, and ``num_workers=None`` means one process on a GPU worker but every
    core of the node on a CPU one (so pass 1 where workers share a node, as ``simify`` does).

    Attributes:
        env_id: A registered Gymnasium id.
        kwargs: Keyword arguments of ``gym.make`` (e.g. ``num_envs``).
        modules: Modules to import first, so that they register ``env_id``.
        unwrapped: Return ``env.unwrapped`` instead of the wrapped env.
    """

    env_id: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    modules: tuple[str, ...] = ()
    unwrapped: bool = False

    def __call__(self) -> Any:
        """Build the env."""
        for name in self.modules:
            importlib.import_module(name)
        import gymnasium as gym

        env = gym.make(self.env_id, **self.kwargs)
        return env.unwrapped if self.unwrapped else env


class EnvWorker:
    """One Ray actor's state: an env built by the factory (the class Ray makes remote).

    Args:
        env_factory: Zero-argument callable returning a batched env.
        index: The worker's number in its pool.
    """

    def __init__(self, env_factory: Callable[[], Any], index: int):
        self.index = int(index)
        self.env = env_factory()
        self.num_envs = batch_size(self.env)
        self.dim = action_dim(self.env)

    def info(self) -> dict[str, Any]:
        """Index, ``num_envs``, action size, process id and node address."""
        try:
            import ray

            node = ray.util.get_node_ip_address()
        except Exception:  # outside Ray (tests)
            node = "local"
        return {
            "index": self.index,
            "num_envs": self.num_envs,
            "dim": self.dim,
            "pid": os.getpid(),
            "node": node,
        }

    def run(self, seed: int, offset: int, actions: np.ndarray) -> tuple[np.ndarray, float]:
        """Rewards of one chunk and the seconds it took (reset included)."""
        start = time.perf_counter()
        reset(self.env, seed, rollout_offset=offset)
        rewards = evaluate(self.env, actions)
        return rewards, time.perf_counter() - start

    def close(self) -> None:
        """Close the env."""
        self.env.close()


class WorkerStartError(RuntimeError):
    """A Ray worker could not build its env (or did not start in time)."""


@dataclass
class _Batch:
    """One :meth:`RayEvaluator.evaluate` call in flight: its chunks and the workers on them.

    Attributes:
        actions: ``(n, dim)`` the batch.
        bounds: ``(lo, hi)`` rows of each chunk.
        base: Rollout index of row 0 in the seed's noise stream.
        rewards: ``(n,)`` filled in as chunks finish.
        queue: Chunks waiting for a worker, next first.
        tries: Per chunk, the workers it has lost.
        idle: Workers alive without a chunk, first to be given one first.
        done_rollouts: Per worker, rollouts finished in this batch.
        busy_seconds: Per worker, seconds spent on its finished chunks.
        running: Ray reference of each running chunk -> ``(worker, chunk)``.
    """

    actions: np.ndarray
    bounds: list[tuple[int, int]]
    base: int
    rewards: np.ndarray
    queue: deque[int]
    tries: list[int]
    idle: list[int]
    done_rollouts: list[int]
    busy_seconds: list[float]
    running: dict[Any, tuple[int, int]] = field(default_factory=dict)


class RayEvaluator(Evaluator):
    """Evaluate batches of actions on ``num_workers`` Ray actors (see the module docstring).

    Ray must be initialised (:func:`optim.ray_session.init_ray`); if it is not, a local
    instance is started here and shut down by :meth:`close`.

    Args:
        env_factory: Picklable zero-argument callable that builds one worker's env; every
            worker must get the same ``num_envs`` and action size.
        num_workers: Number of actors.
        num_cpus_per_worker: CPUs Ray reserves for each actor.
        num_gpus_per_worker: GPUs per actor; ``None``: one GPU for each of the first
            ``min(num_workers, GPUs of the cluster)`` workers, none for the others.
        max_restarts: How often Ray restarts a dead actor (``-1``: forever).
        max_chunk_retries: How often one chunk may lose its worker before the batch fails
            (a chunk that crashes every worker it meets is not retried forever).
        start_timeout: Seconds to wait for all workers' envs to be built.

    Raises:
        RayUnavailableError: Ray is not installed.
        WorkerStartError: A worker's env could not be built (the message names the worker
            and holds its error), workers disagree on ``num_envs`` or action size, or they
            did not start within ``start_timeout`` (e.g. the cluster lacks the resources).
    """

    def __init__(
        self,
        env_factory: Callable[[], Any],
        num_workers: int,
        *,
        num_cpus_per_worker: float = 1.0,
        num_gpus_per_worker: float | None = None,
        max_restarts: int = 3,
        max_chunk_retries: int = 3,
        start_timeout: float = 600.0,
    ):
        if int(num_workers) != num_workers or num_workers < 1:
            raise ValueError(f"num_workers must be a positive integer, got {num_workers!r}")
        ray = import_ray()
        self._ray = ray
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            init_ray()
        self.num_workers = int(num_workers)
        self.max_chunk_retries = int(max_chunk_retries)
        if num_gpus_per_worker is None:
            gpus = int(ray.cluster_resources().get("GPU", 0))
            self.gpus = [1.0 if i < gpus else 0.0 for i in range(self.num_workers)]
        else:
            self.gpus = [float(num_gpus_per_worker)] * self.num_workers
        remote = ray.remote(EnvWorker)
        self._actors = [
            remote.options(
                num_cpus=num_cpus_per_worker,
                num_gpus=self.gpus[i],
                max_restarts=max_restarts,
                max_task_retries=0,  # a lost chunk is re-queued on the others instead
            ).remote(env_factory, i)
            for i in range(self.num_workers)
        ]
        self.alive = [True] * self.num_workers
        self.rollouts_per_s = [math.nan] * self.num_workers
        self.last_busy_seconds = [0.0] * self.num_workers  # per worker, in the last evaluate
        self.failures = 0  # chunks that lost their worker
        self.rejoins = 0  # workers back in the pool after losing a chunk
        self._pings: dict[Any, int] = {}  # info() calls of restarting workers
        self._restart_deadline = [math.inf] * self.num_workers  # monotonic s, while restarting
        self.start_timeout = float(start_timeout)
        self._seed: int | None = None
        self._next = 0
        try:
            self.infos = self._wait_started(float(start_timeout), num_cpus_per_worker)
        except BaseException:
            self.close()
            raise
        self.num_envs = self.infos[0]["num_envs"]
        self.dim = self.infos[0]["dim"]

    # ------------------------------------------------------------------ start
    def _wait_started(self, timeout: float, cpus: float) -> list[dict[str, Any]]:
        ray = self._ray
        refs = [actor.info.remote() for actor in self._actors]
        ready, pending = ray.wait(refs, num_returns=len(refs), timeout=timeout)
        infos: list[dict[str, Any] | None] = [None] * len(refs)
        for i, ref in enumerate(refs):
            if ref not in ready:
                continue
            try:
                infos[i] = ray.get(ref)
            except ray.exceptions.RayError as exc:
                raise WorkerStartError(f"Ray worker {i} failed to start its env:\n{exc}") from exc
        if pending:
            late = [i for i, ref in enumerate(refs) if ref in pending]
            raise WorkerStartError(
                f"Ray workers {late} did not start within {timeout:g} s; each needs {cpus:g}"
                f" CPU and {max(self.gpus):g} GPU, the cluster has {ray.cluster_resources()}"
            )
        first = infos[0]
        for info in infos[1:]:
            if (info["num_envs"], info["dim"]) != (first["num_envs"], first["dim"]):
                raise WorkerStartError(
                    f"Ray workers disagree: worker 0 has num_envs={first['num_envs']},"
                    f" dim={first['dim']}; worker {info['index']} has"
                    f" num_envs={info['num_envs']}, dim={info['dim']}"
                )
        return infos  # type: ignore[return-value]

    # ------------------------------------------------------------------ evaluator API
    def reset(self, seed: int) -> None:
        """Seed the rollouts that follow: the next one is rollout 0 of ``seed``'s stream."""
        self._seed = int(seed)
        self._next = 0

    def evaluate(self, actions: np.ndarray) -> np.ndarray:
        """Rewards of ``(n, dim)`` actions, in order (see the module docstring).

        Raises:
            RuntimeError: Before any :meth:`reset`; when a worker's env raises (with its
                traceback); when every worker is dead; when a chunk lost its worker more
                than ``max_chunk_retries`` times.
            ValueError: If ``actions`` is not ``(n, dim)``.
        """
        if self._seed is None:
            raise RuntimeError("RayEvaluator.evaluate needs a reset(seed) first")
        actions = np.asarray(actions, dtype=np.float64)
        if actions.ndim != 2 or actions.shape[1] != self.dim:
            raise ValueError(f"actions must have shape (n, {self.dim}), got {actions.shape}")
        n, size = actions.shape[0], self.num_envs
        bounds = [(lo, min(lo + size, n)) for lo in range(0, n, size)]
        batch = _Batch(
            actions=actions,
            bounds=bounds,
            base=self._next,
            rewards=np.empty(n, dtype=np.float64),
            queue=deque(range(len(bounds))),
            tries=[0] * len(bounds),
            idle=[w for w in range(self.num_workers) if self.alive[w]],
            done_rollouts=[0] * self.num_workers,
            busy_seconds=[0.0] * self.num_workers,
        )
        self._next += len(bounds) * size  # as one env of num_envs copies, padding included
        while batch.queue or batch.running:
            self._dispatch(batch)
            if not batch.running and not self._pings:
                raise RuntimeError(
                    f"every Ray worker has died ({self.failures} chunks lost their worker);"
                    " the batch cannot complete"
                )
            ready, _ = self._ray.wait([*batch.running, *self._pings], num_returns=1)
            ref = ready[0]
            if ref in self._pings:
                batch.idle.extend(self._rejoin(ref))
            else:
                self._collect(batch, ref)
        for w in range(self.num_workers):
            if batch.busy_seconds[w] > 0:
                self.rollouts_per_s[w] = batch.done_rollouts[w] / batch.busy_seconds[w]
        self.last_busy_seconds = batch.busy_seconds
        return batch.rewards

    def _dispatch(self, batch: _Batch) -> None:
        """Hand the next queued chunks to the idle workers, first idle worker first."""
        while batch.queue and batch.idle:
            w, c = batch.idle.pop(0), batch.queue.popleft()
            lo, hi = batch.bounds[c]
            ref = self._actors[w].run.remote(self._seed, batch.base + lo, batch.actions[lo:hi])
            batch.running[ref] = (w, c)

    def _collect(self, batch: _Batch, ref: Any) -> None:
        """Take the result of a finished chunk: its rewards, or (its worker died) back into
        the queue, at its front.

        Raises:
            RuntimeError: The worker's env raised, or the chunk lost too many workers.
        """
        ray = self._ray
        w, c = batch.running.pop(ref)
        lo, hi = batch.bounds[c]
        try:
            part, seconds = ray.get(ref)
        except ray.exceptions.RayActorError as exc:
            self._lost(w, c, batch.tries, exc)
            batch.queue.appendleft(c)
            return
        except ray.exceptions.RayError as exc:
            raise RuntimeError(
                f"Ray worker {w} failed on rows {lo}:{hi} of the batch:\n{exc}"
            ) from exc
        batch.rewards[lo:hi] = part
        batch.done_rollouts[w] += hi - lo
        batch.busy_seconds[w] += seconds
        batch.idle.append(w)

    def _lost(self, worker: int, chunk: int, tries: list[int], exc: Exception) -> None:
        """A chunk's worker died: count it, watch the worker come back, or give up."""
        self.failures += 1
        tries[chunk] += 1
        self.alive[worker] = False
        log.warning("Ray worker %d died; its chunk goes to the others (%s)", worker, exc)
        if tries[chunk] > self.max_chunk_retries:
            raise RuntimeError(
                f"chunk {chunk} of the batch lost its worker {tries[chunk]} times; last:"
                f" worker {worker}: {exc}"
            ) from exc
        # Queued until Ray has restarted the actor; fails if it will not be restarted.
        self._restart_deadline[worker] = time.monotonic() + self.start_timeout
        self._pings[self._actors[worker].info.remote()] = worker

    def _rejoin(self, ref: Any) -> list[int]:
        """A restarting worker answered (or is gone for good); the workers now idle."""
        worker = self._pings.pop(ref)
        try:
            self.infos[worker] = self._ray.get(ref)
        except self._ray.exceptions.ActorUnavailableError as exc:
            # With max_task_retries=0 Ray fails a call that reaches an actor while it restarts
            # ("temporarily unavailable") instead of queueing it: ask again, after a pause so
            # that a restart of a few seconds costs a few calls, until the start timeout.
            if time.monotonic() < self._restart_deadline[worker]:
                time.sleep(0.2)
                self._pings[self._actors[worker].info.remote()] = worker
                return []
            log.warning("Ray worker %d did not restart in time (%s)", worker, exc)
            return []
        except self._ray.exceptions.RayError as exc:
            log.warning("Ray worker %d is gone for good (%s)", worker, exc)
            return []
        self.alive[worker] = True
        self.rejoins += 1
        return [worker]

    def wait_for_workers(self, timeout: float | None = None) -> int:
        """Wait until every restarting worker is back (or gone for good), at most ``timeout``
        seconds; return the number of workers alive.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while self._pings:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            ready, _ = self._ray.wait(list(self._pings), num_returns=1, timeout=left)
            if not ready:
                break
            self._rejoin(ready[0])
        return sum(self.alive)

    # ------------------------------------------------------------------ reporting
    def progress(self) -> dict[str, str]:
        """``workers`` alive of all, and the last rollouts/s of each worker."""
        rates = ",".join("-" if math.isnan(r) else f"{r:.0f}" for r in self.rollouts_per_s)
        return {"workers": f"{sum(self.alive)}/{self.num_workers}", "rps_per_worker": rates}

    def describe(self) -> dict[str, Any]:
        """Workers, their ``num_envs``, nodes and GPUs, the faults so far."""
        return {
            "kind": "ray",
            "workers": self.num_workers,
            "num_envs_per_worker": self.num_envs,
            "nodes": sorted({str(i["node"]) for i in self.infos if i}),
            "gpus_per_worker": self.gpus,
            "rollouts_per_s_per_worker": [
                None if math.isnan(r) else round(r, 1) for r in self.rollouts_per_s
            ],
            "lost_chunks": self.failures,
            "rejoins": self.rejoins,
        }

    def worker_pids(self) -> list[int]:
        """Process id of each worker (as of its start or last restart)."""
        return [int(i["pid"]) for i in self.infos]

    # ------------------------------------------------------------------ teardown
    def close(self, timeout: float = 10.0) -> None:
        """Close the workers' envs, end the actors, and shut Ray down if it was started here."""
        ray, actors = getattr(self, "_ray", None), getattr(self, "_actors", [])
        self._actors = []
        if ray is None:
            return
        if actors:
            refs = [a.close.remote() for a in actors]
            ray.wait(refs, num_returns=len(refs), timeout=timeout)
            for actor in actors:
                ray.kill(actor, no_restart=True)
        if self._owns_ray and ray.is_initialized():
            ray.shutdown()
        self._owns_ray = False
