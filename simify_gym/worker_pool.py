"""Spread a batch of episodes over worker processes, one per core.

The pool knows nothing of the env: it takes a factory that builds, in each worker, an object
with ``run_local(order, goals) -> EpisodeResult`` for a number of copies. The parent decodes the
actions and draws the placement noise, so the noise of a rollout does not depend on how the
batch was split. The physics itself is equal across splits statistically, not bit for bit: a
copy's float32 world coordinates depend on its slot.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

from simify_gym.rollout import EpisodeResult


def split_sizes(total: int, parts: int) -> list[int]:
    """Split ``total`` copies into ``parts`` near-equal positive shares."""
    parts = max(1, min(parts, total))
    base, extra = divmod(total, parts)
    return [base + (1 if i < extra else 0) for i in range(parts)]


def _worker_main(conn, factory: bytes, num_envs: int) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
        # Unpickled only now, after the thread settings: unpickling imports the env's modules.
        env = pickle.loads(factory)(num_envs=num_envs)
        conn.send(("ready", None))
    except Exception:
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the parent exited without close(): nothing to report
            env.close()
            return
        if message[0] == "close":
            env.close()
            return
        try:
            _, order, goals = message
            conn.send(("ok", env.run_local(order, goals)))
        except Exception:
            conn.send(("error", traceback.format_exc()))


class WorkerPool:
    """Worker processes that each simulate a slice of the batch.

    Args:
        factory: Picklable; ``factory(num_envs=n)`` builds, in a worker, an object with
            ``run_local(order, goals)`` and ``close()`` for ``n`` copies.
        sizes: Copies per worker, one process each (see :func:`split_sizes`).

    """

    def __init__(self, factory: Callable[..., Any], sizes: list[int]):
        ctx = mp.get_context("spawn")
        self.sizes = list(sizes)
        self.conns = []
        self.procs = []
        payload = pickle.dumps(factory)
        for size in self.sizes:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker_main, args=(child, payload, size), daemon=True)
            proc.start()
            self.conns.append(parent)
            self.procs.append(proc)
        for i, conn in enumerate(self.conns):
            try:
                status, payload = conn.recv()
            except EOFError:
                self.procs[i].join(timeout=5)
                code = self.procs[i].exitcode
                self.close()
                raise RuntimeError(
                    f"simify worker {i} exited before it was ready (exit code {code}). Worker "
                    "processes start with 'spawn' and import the main script again: a script "
                    "that builds an env with num_workers > 1 must do so under "
                    '`if __name__ == "__main__":`'
                ) from None
            if status != "ready":
                self.close()
                raise RuntimeError(f"simify worker {i} failed to start:\n{payload}")

    def run(self, order: np.ndarray, goals: np.ndarray) -> EpisodeResult:
        """Scatter the batch over the workers, gather the results in order."""
        bounds = np.cumsum([0, *self.sizes])
        for conn, lo, hi in zip(self.conns, bounds[:-1], bounds[1:]):
            conn.send(("run", order[lo:hi], goals[lo:hi]))
        parts = []
        for i, conn in enumerate(self.conns):
            try:
                status, payload = conn.recv()
            except EOFError:
                raise RuntimeError(
                    f"simify worker {i} died during a step (exit code {self.procs[i].exitcode})"
                ) from None
            if status != "ok":
                raise RuntimeError(f"simify worker {i} failed:\n{payload}")
            parts.append(payload)
        return EpisodeResult.concat(parts)

    def close(self) -> None:
        """Ask every worker to stop, then make sure it has."""
        for conn in self.conns:
            try:
                conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
        for proc in self.procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        self.conns, self.procs = [], []
