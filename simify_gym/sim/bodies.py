"""The one place where the CPU and GPU backends differ: writing and reading all body states.

Both classes see ``N`` copies of ``B`` dynamic bodies and speak numpy arrays in each copy's own
frame: poses ``(N, B, 7)`` as ``[x, y, z, qw, qx, qy, qz]``, velocities ``(N, B, 3)``.

* :class:`CpuBodies` — N copies built side by side in one PhysX CPU scene; every read or write
  is one ``pack()`` / ``unpack()`` call over all bodies (13 float32 per body: q wxyz, p, v, w).
* :class:`GpuBodies` — N ManiSkill sub-scenes on ``physx_cuda``; the batched ``Actor`` views
  over the ``cuda_rigid_body_data`` tensors, applied and fetched once per call.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

_STRIDE = 13  # floats per dynamic body in PhysxCpuSystem.pack()
_ZERO3 = np.zeros(3, dtype=np.float32)


class BodyStates(ABC):
    """Batched body-state access for N copies of B dynamic bodies."""

    num_envs: int
    num_bodies: int

    @abstractmethod
    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current ``(poses (N, B, 7), linear (N, B, 3), angular (N, B, 3))`` velocities."""

    @abstractmethod
    def teleport(self, env_idx: np.ndarray, body_idx: np.ndarray, poses: np.ndarray) -> None:
        """Set the pose of bodies ``(env_idx[i], body_idx[i])`` to ``poses[i]``, at rest."""

    @abstractmethod
    def step(self, num_steps: int) -> None:
        """Advance the physics by ``num_steps`` time steps."""

    def begin_episodes(self) -> None:
        """Forget everything the engine remembers from earlier episodes (a no-op by default)."""

    def sleep(self, env_idx: np.ndarray) -> None:
        """Freeze every body of the given copies until something touches or moves them."""
        env_idx = np.asarray(env_idx, dtype=np.int64)
        self.sleep_bodies(
            np.repeat(env_idx, self.num_bodies), np.tile(np.arange(self.num_bodies), env_idx.size)
        )

    def sleep_bodies(self, env_idx: np.ndarray, body_idx: np.ndarray) -> None:
        """Put single bodies ``(env_idx[i], body_idx[i])`` to sleep where supported.

        A no-op by default: the GPU's batched API has no per-body sleep, so there finished
        copies keep simulating (their final poses are taken when they finish all the same).
        """


class CpuBodies(BodyStates):
    """Copies inside one PhysX CPU scene.

    Args:
        ms_scene: The ``ManiSkillScene`` (one CPU sub-scene holding every copy).
        components: ``(N, B)`` nested list of the bodies' ``PhysxRigidDynamicComponent``.
        offsets: ``(N, 3)`` world position of each copy's origin.

    """

    def __init__(self, ms_scene, components: list[list], offsets: np.ndarray):
        self.ms_scene = ms_scene
        self.components = components
        self.offsets = np.asarray(offsets, dtype=np.float64)
        self.num_envs, self.num_bodies = len(components), len(components[0])
        self._index_rows()

    def _index_rows(self) -> None:
        self.system = self.ms_scene.px
        index = {id(c): i for i, c in enumerate(self.system.rigid_dynamic_components)}
        self.rows = np.array([[index[id(c)] for c in copy] for copy in self.components])

    def begin_episodes(self) -> None:
        """Move every entity into a fresh PhysX system.

        PhysX keeps contact caches, pair and island orderings from earlier episodes, so the same
        arrangement and noise would give a different result after a different history. A new
        system (the cooked shapes are kept, so this costs milliseconds) makes every batch of
        episodes depend only on its own inputs.
        """
        import sapien

        old_scene = self.ms_scene.sub_scenes[0]
        system = type(self.system)()
        system.timestep = self.system.timestep
        scene = sapien.Scene([system])
        entities = list(old_scene.entities)
        # A body carries its sleep state into the new system: wake all so every batch starts alike.
        for copy in self.components:
            for body in copy:
                body.wake_up()
        for entity in entities:
            entity.remove_from_scene()
        for entity in entities:
            scene.add_entity(entity)
        self.ms_scene.sub_scenes[0] = scene
        self.ms_scene.px = system
        self._index_rows()

    def _packed(self) -> np.ndarray:
        return np.frombuffer(self.system.pack(), dtype=np.float32).reshape(-1, _STRIDE).copy()

    def read(self):
        """All poses and velocities, in each copy's frame."""
        data = self._packed()[self.rows].astype(np.float64)  # (N, B, 13)
        poses = np.concatenate([data[..., 4:7] - self.offsets[:, None], data[..., 0:4]], axis=-1)
        return poses, data[..., 7:10], data[..., 10:13]

    def teleport(self, env_idx, body_idx, poses):
        """Move bodies and zero their velocities; they are awake afterwards.

        Many bodies at once go through one ``unpack()`` of the whole system. A few go body by
        body: ``unpack()`` rewrites every body, which wakes the sleeping ones and throws away
        their contacts, so using it to place one object in a few copies slowed the whole batch.
        """
        env_idx = np.asarray(env_idx, dtype=np.int64)
        if env_idx.size == 0:
            return
        body_idx = np.asarray(body_idx, dtype=np.int64)
        poses = np.asarray(poses, dtype=np.float64)
        if env_idx.size < len(self.system.rigid_dynamic_components) // 2:
            import sapien

            world = poses[:, :3] + self.offsets[env_idx]
            for e, b, p, q in zip(env_idx.tolist(), body_idx.tolist(), world, poses[:, 3:7]):
                body = self.components[e][b]
                body.entity.set_pose(sapien.Pose(p, q))
                body.set_linear_velocity(_ZERO3)
                body.set_angular_velocity(_ZERO3)
                body.wake_up()
            return
        data = self._packed()
        rows = self.rows[env_idx, body_idx]
        data[rows, 0:4] = poses[:, 3:7]
        data[rows, 4:7] = poses[:, :3] + self.offsets[env_idx]
        data[rows, 7:13] = 0.0
        self.system.unpack(data.astype(np.float32).tobytes())
        for e, b in zip(env_idx.tolist(), body_idx.tolist()):
            self.components[e][b].wake_up()

    def sleep_bodies(self, env_idx, body_idx):
        """Put bodies to sleep: PhysX skips them until they are touched or teleported."""
        for e, b in zip(np.asarray(env_idx).tolist(), np.asarray(body_idx).tolist()):
            self.components[e][b].put_to_sleep()

    def step(self, num_steps):
        """Step the shared CPU scene."""
        for _ in range(num_steps):
            self.system.step()


class GpuBodies(BodyStates):
    """ManiSkill sub-scenes on the GPU (``physx_cuda``).

    Not exercised by the test suite (these machines have no GPU); it differs from the tested
    CPU path only inside this class.

    Args:
        scene: The ``ManiSkillScene``.
        actors: One batched ``Actor`` per dynamic body, each spanning all N sub-scenes.

    """

    def __init__(self, scene, actors: list):
        import torch

        self._torch = torch
        self.scene = scene
        self.actors = actors
        self.num_envs = scene.num_envs
        self.num_bodies = len(actors)

    def read(self):
        """Poses (sub-scene frame, as ManiSkill reports them) and velocities of all bodies."""
        torch = self._torch
        self.scene._gpu_fetch_all()
        poses = torch.stack([a.pose.raw_pose for a in self.actors], dim=1)
        lin = torch.stack([a.linear_velocity for a in self.actors], dim=1)
        ang = torch.stack([a.angular_velocity for a in self.actors], dim=1)
        poses, lin, ang = (t.double().cpu().numpy() for t in (poses, lin, ang))
        return poses, lin, ang

    def teleport(self, env_idx, body_idx, poses):
        """Write poses and zero velocities for the given (env, body) pairs, then apply."""
        torch = self._torch
        env_idx = np.asarray(env_idx, dtype=np.int64)
        if env_idx.size == 0:
            return
        body_idx = np.asarray(body_idx, dtype=np.int64)
        poses = np.asarray(poses, dtype=np.float64)
        device = self.scene.device
        for b in np.unique(body_idx):
            sel = body_idx == b
            actor = self.actors[b]
            envs = torch.as_tensor(env_idx[sel], device=device)
            raw = actor.pose.raw_pose.clone()
            raw[envs] = torch.as_tensor(poses[sel], dtype=raw.dtype, device=device)
            lin = actor.linear_velocity.clone()
            ang = actor.angular_velocity.clone()
            lin[envs] = 0.0
            ang[envs] = 0.0
            actor.pose = raw
            actor.set_linear_velocity(lin)
            actor.set_angular_velocity(ang)
        self.scene._gpu_apply_all()

    def step(self, num_steps):
        """Step every sub-scene at once."""
        for _ in range(num_steps):
            self.scene.px.step()
