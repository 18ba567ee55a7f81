"""Spread a CPU env's copies over worker processes, one per core.

The parent decodes the actions and draws the placement noise, so the noise of a rollout does
not depend on how the batch was split; each worker owns an ``ArrangementEnv`` with its share of
the copies and runs :meth:`ArrangementEnv.run_local` on it. The physics itself is equal across
splits statistically, not bit for bit: a copy's float32 world coordinates depend on its slot.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback

import numpy as np

from simify_gym.rollout import EpisodeResult


def split_sizes(total: int, parts: int) -> list[int]:
    """Split ``total`` copies into ``parts`` near-equal positive shares."""
    parts = max(1, min(parts, total))
    base, extra = divmod(total, parts)
    return [base + (1 if i < extra else 0) for i in range(parts)]


def _worker_main(conn, scene_root: str, num_envs: int, kwargs: dict) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
        from simify_gym.env import ArrangementEnv

        env = ArrangementEnv(scene_root, num_envs=num_envs, sim_backend="cpu", **kwargs)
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
        env: The parent env (its scene, settle config and batch size are copied).
        num_workers: Number of processes.

    """

    def __init__(self, env, num_workers: int):
        ctx = mp.get_context("spawn")
        self.sizes = split_sizes(env.batch_size, num_workers)
        self.conns = []
        self.procs = []
        for size in self.sizes:
            parent, child = ctx.Pipe()
            proc = ctx.Process(
                target=_worker_main,
                args=(child, str(env.scene_spec.root), size, env.worker_kwargs()),
                daemon=True,
            )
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
        return EpisodeResult(
            reward=np.concatenate([p.reward for p in parts]),
            settled=np.concatenate([p.settled for p in parts]),
            failed=np.concatenate([p.failed for p in parts]),
            final_poses=np.concatenate([p.final_poses for p in parts]),
            fell=np.concatenate([p.fell for p in parts]),
            goals=np.concatenate([p.goals for p in parts]),
            sim_steps=max(p.sim_steps for p in parts),
            rejected=np.concatenate([p.rejected for p in parts]),
        )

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
