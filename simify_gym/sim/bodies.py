"""The one place where the CPU and GPU backends differ: writing and reading all body states.

Both classes see ``N`` copies of ``B`` dynamic bodies and speak numpy arrays in each copy's own
frame: poses ``(N, B, 7)`` as ``[x, y, z, qw, qx, qy, qz]``, velocities ``(N, B, 3)``.

* :class:`CpuBodies` — N copies built side by side in one PhysX CPU scene; every read or write
  is one ``pack()`` / ``unpack()`` call over all bodies (13 float32 per body: q wxyz, p, v, w).
* :class:`GpuBodies` — N ManiSkill sub-scenes on ``physx_cuda``: one gather from and indexed
  writes into ``px.cuda_rigid_body_data``, applied once before a step and fetched once after.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

_STRIDE = 13  # floats per dynamic body in PhysxCpuSystem.pack() and in cuda_rigid_body_data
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
        """Stop every body of the given copies where it is (see :meth:`sleep_bodies`)."""
        env_idx = np.asarray(env_idx, dtype=np.int64)
        self.sleep_bodies(
            np.repeat(env_idx, self.num_bodies), np.tile(np.arange(self.num_bodies), env_idx.size)
        )

    def sleep_bodies(self, env_idx: np.ndarray, body_idx: np.ndarray) -> None:
        """Stop single bodies ``(env_idx[i], body_idx[i])`` where they are (a no-op by default).

        :class:`CpuBodies` puts them to PhysX sleep; :class:`GpuBodies` freezes them, as the
        GPU's batched API has no per-body sleep. They stay put until teleported (or, on the
        CPU, touched).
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

    @classmethod
    def from_actors(cls, ms_scene, actors: list[list], offsets: np.ndarray) -> CpuBodies:
        """The copies' bodies from their ManiSkill actors (a :data:`CopiesFactory`).

        Args:
            ms_scene: The ``ManiSkillScene`` holding every copy.
            actors: ``(N, B)`` nested list of single-copy ``Actor`` objects.
            offsets: ``(N, 3)`` world position of each copy's origin.

        Returns:
            The body states of the N copies.
        """
        return cls(ms_scene, [[a._bodies[0] for a in copy] for copy in actors], offsets)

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


#: Builds the body states of copies built side by side in one CPU scene:
#: ``factory(ms_scene, actors, offsets)`` with the ``ManiSkillScene``, the ``(N, B)`` nested list
#: of single-copy ``Actor`` objects and the ``(N, 3)`` origins of the copies. The env's default
#: is :meth:`CpuBodies.from_actors`; ``ArrangementEnv(bodies_factory=...)`` takes another.
CopiesFactory = Callable[[Any, list[list[Any]], np.ndarray], BodyStates]


class GpuBodies(BodyStates):
    """ManiSkill sub-scenes on the GPU (``physx_cuda``), one copy per sub-scene.

    All body states live in one device buffer, ``px.cuda_rigid_body_data`` (13 float32 per body:
    p, q wxyz, v, w, each in its sub-scene's frame). PhysX reads it only in ``_gpu_apply_all``,
    and then every row of it, not only the rows written; it refreshes it only in
    ``_gpu_fetch_all``. So that every write reaches the physics and no stale row is written
    back, this class keeps one order:

    1. **Fetch once after a step, before touching the buffer.** After ``px.step()`` the buffer
       is stale; the next read or write fetches first (:meth:`_current`), once.
    2. **Writes are staged.** :meth:`teleport` and :meth:`sleep_bodies` write into the current
       buffer only; any number of them between two steps cost no apply.
    3. **One apply per batch of writes, right before the step** (:meth:`step`). ManiSkill
       asserts one ``_gpu_apply_all`` at most between two fetches: as every apply is followed
       by a step, rule 1 puts a fetch between any two applies.

    The GPU has no per-body sleep, so a body put to sleep is frozen instead: its pose and zero
    velocities are written back after every fetch and applied before every physics step, so it
    moves one step's worth at most before it is put back, and reads where it was frozen. A
    frozen body stays frozen until it is teleported (a touch does not wake it, unlike on the
    CPU; the rollout only freezes bodies nothing can reach).

    Verified without a GPU: the test suite runs this class through the whole rollout against a
    fake GPU scene (``tests/simify_gym/fake_gpu_scene.py``): ManiSkill's own ``_gpu_apply_all``
    and ``_gpu_fetch_all`` and ``Actor`` views over a torch buffer with shuffled rows, synced
    with real CPU PhysX copies on apply and fetch only, and raising on a second apply without a
    fetch, a read or write of a stale buffer, or a step with writes not applied. That checks the
    order above, the indexing, the freezing, and that rewards agree with :class:`CpuBodies`.
    Not verified: anything of PhysX GPU itself (its contacts, solver and determinism), the real
    buffer beyond what SAPIEN's source shows (``(bodies, 13)`` f4 rows, sub-scene frames),
    speed and memory at large N. Only a GPU run (``benchmarks/gpu_check.py``) tells those.

    Args:
        scene: The ``ManiSkillScene``, its GPU simulation initialised.
        actors: One batched ``Actor`` per dynamic body, each spanning all N sub-scenes.

    """

    def __init__(self, scene, actors: list):
        import torch

        if getattr(scene, "parallel_in_single_scene", False):
            # There ManiSkill's Actor views shift poses by the scene offsets; raw rows do not.
            raise ValueError("GpuBodies does not support parallel_in_single_scene")
        self._torch = torch
        self.scene = scene
        self.actors = actors
        self.num_envs = scene.num_envs
        self.num_bodies = len(actors)
        self.device = scene.device
        self.rows = self._index_rows(actors)
        self._flat_rows = self.rows.reshape(-1)
        self._stale = True  # unknown until the first fetch
        self._staged = False  # the buffer holds writes that no apply has sent to PhysX
        shape = (self.num_envs, self.num_bodies)
        self._frozen = torch.zeros(shape, dtype=torch.bool, device=self.device)
        self._frozen_pose = torch.zeros((*shape, 7), dtype=torch.float32, device=self.device)
        self._frozen_rows: torch.Tensor | None = None  # rows and data of the frozen bodies,
        self._frozen_data: torch.Tensor | None = None  # rebuilt when the frozen set changes

    def _index_rows(self, actors: list) -> torch.Tensor:
        """``(N, B)`` row of each body in ``cuda_rigid_body_data`` (``Actor._body_data_index``)."""
        torch = self._torch
        shape = (self.num_envs, self.num_bodies)
        rows = torch.full(shape, -1, dtype=torch.long, device=self.device)
        for b, actor in enumerate(actors):
            index = actor._body_data_index.to(device=self.device, dtype=torch.long)
            rows[actor._scene_idxs.to(device=self.device, dtype=torch.long), b] = index
        if bool((rows < 0).any()):
            raise ValueError("every actor must have one body in every sub-scene")
        return rows

    def _current(self) -> torch.Tensor:
        """The buffer, fetched first (and the frozen bodies put back) if it is stale."""
        if self._stale:
            self.scene._gpu_fetch_all()
            self._stale = False
            buffer = self.scene.px.cuda_rigid_body_data.torch()
            rows, data = self._frozen_cache()
            if rows.numel():
                buffer[rows, :_STRIDE] = data
                self._staged = True
            return buffer
        return self.scene.px.cuda_rigid_body_data.torch()

    def _frozen_cache(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Rows of the frozen bodies and what to write there: the frozen pose, zero velocity."""
        if self._frozen_rows is None:
            torch = self._torch
            index = self._frozen.nonzero(as_tuple=True)
            pose = self._frozen_pose[index]
            zeros = torch.zeros((pose.shape[0], _STRIDE - 7), dtype=pose.dtype, device=self.device)
            self._frozen_rows = self.rows[index]
            self._frozen_data = torch.cat([pose, zeros], dim=1)
        return self._frozen_rows, self._frozen_data

    def _pairs(self, env_idx: np.ndarray, body_idx: np.ndarray) -> tuple:
        torch = self._torch
        envs = torch.as_tensor(np.asarray(env_idx, dtype=np.int64), device=self.device)
        bodies = torch.as_tensor(np.asarray(body_idx, dtype=np.int64), device=self.device)
        return envs, bodies

    def read(self):
        """Poses (sub-scene frame) and velocities of all bodies: one gather, one host copy."""
        rows = self._current()[self._flat_rows, :_STRIDE]
        data = rows.cpu().numpy().astype(np.float64).reshape(self.num_envs, self.num_bodies, -1)
        return data[..., 0:7], data[..., 7:10], data[..., 10:13]

    def teleport(self, env_idx, body_idx, poses):
        """Stage poses and zero velocities of distinct (env, body) pairs; they thaw if frozen."""
        if np.asarray(env_idx).size == 0:
            return
        buffer = self._current()
        envs, bodies = self._pairs(env_idx, body_idx)
        data = self._torch.zeros((envs.shape[0], _STRIDE), dtype=buffer.dtype, device=self.device)
        poses = np.asarray(poses, dtype=np.float32).reshape(-1, 7)
        data[:, :7] = self._torch.as_tensor(poses, device=self.device)
        buffer[self.rows[envs, bodies], :_STRIDE] = data  # one indexed write for all bodies
        self._frozen[envs, bodies] = False
        self._frozen_rows = None
        self._staged = True

    def sleep_bodies(self, env_idx, body_idx):
        """Freeze bodies where they are now (their staged pose, if just teleported)."""
        if np.asarray(env_idx).size == 0:
            return
        buffer = self._current()
        envs, bodies = self._pairs(env_idx, body_idx)
        rows = self.rows[envs, bodies]
        buffer[rows, 7:_STRIDE] = 0.0
        self._frozen_pose[envs, bodies] = buffer[rows, :7]
        self._frozen[envs, bodies] = True
        self._frozen_rows = None
        self._staged = True

    def begin_episodes(self) -> None:
        """Thaw every body, as the CPU backend wakes them all (the GPU system itself is kept)."""
        self._frozen.zero_()
        self._frozen_rows = None

    def step(self, num_steps):
        """Apply the staged writes once, then step every sub-scene at once.

        While bodies are frozen every physics step is fetched and applied, to put them back.
        """
        for _ in range(num_steps):
            if self._stale and self._frozen_cache()[0].numel():
                self._current()
            if self._staged:
                self.scene._gpu_apply_all()
                self._staged = False
            self.scene.px.step()
            self._stale = True
