"""A fake ManiSkill GPU scene: the ``physx_cuda`` buffer contract over real CPU PhysX copies.

:class:`GpuBodies` cannot run here (no GPU). This fake lets it run unchanged, through the whole
rollout, with everything of ManiSkill that runs without CUDA being ManiSkill's own code:

* :class:`FakeGpuScene` *is* a ``ManiSkillScene``: ``_gpu_apply_all`` and ``_gpu_fetch_all`` are
  ManiSkill's, with their ``_needs_fetch`` assertion ("Once _gpu_apply_all is called, you must
  call _gpu_fetch_all before calling _gpu_apply_all again ..."), and so is ``_reset_mask``.
* Its actors are ManiSkill ``Actor`` views, one per dynamic body spanning all N sub-scenes:
  ``actor.pose``, ``set_linear_velocity`` and the rest index the buffer through
  ``_body_data_index`` under ``scene._reset_mask`` exactly as on a GPU.
* :class:`FakeGpuSystem` stands in for ``sapien.physx.PhysxGpuSystem``: ``cuda_rigid_body_data``
  is an ``(R, 13)`` float32 torch buffer (SAPIEN's layout: p, q wxyz, v, w, each sub-scene in
  its own frame), its rows in a shuffled order as PhysX assigns them. Behind it the N copies
  are the real bodies of one PhysX CPU scene (the copies ``CpuBodies`` uses), so steps move
  bodies for real. Buffer and bodies meet only on apply (every row whose value differs from
  the body's state is written to the body, as the GPU writes every row) and fetch.

Like the GPU, the buffer is stale after ``px.step()`` until a fetch. By default (``strict``) the
fake raises where a GPU would go wrong silently: touching the buffer while it is stale, applying
a stale buffer (which would undo the steps since the fetch), and stepping with writes no apply
has sent. With ``strict=False`` it just behaves as the GPU: stale reads give old data.

What it cannot tell: anything of PhysX GPU's own numbers (its solver, contacts, determinism)
or speed; the physics here is PhysX CPU's.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.envs.scene import ManiSkillScene
from mani_skill.utils.structs.actor import Actor

from simify_gym.sim.bodies import GpuBodies

STRIDE = 13  # floats per body in cuda_rigid_body_data and in PhysxCpuSystem.pack()

STALE_ACCESS = (
    "cuda_rigid_body_data is stale: px.step() ran after the last _gpu_fetch_all; call"
    " _gpu_fetch_all before reading or writing it"
)
STALE_APPLY = (
    "gpu_apply_rigid_dynamic_data on a stale buffer: px.step() ran after the last"
    " _gpu_fetch_all, so applying would write the old state back over every body"
)
UNAPPLIED_STEP = (
    "px.step() with writes to cuda_rigid_body_data that no _gpu_apply_all has applied: the"
    " step ignores them and the next _gpu_fetch_all discards them"
)


class FakeCudaArray:
    """``sapien.CudaArray`` of the fake: ``torch()`` hands out the buffer itself (a view)."""

    def __init__(self, system: FakeGpuSystem):
        self._system = system

    def torch(self) -> torch.Tensor:
        """The buffer; raises (strict) while it is stale."""
        if self._system.strict and self._system.stale:
            raise AssertionError(STALE_ACCESS)
        return self._system.buffer


class FakeGpuSystem:
    """``PhysxGpuSystem``'s rigid-body buffer and calls, over bodies of a real CPU system.

    Args:
        cpu_system: The ``PhysxCpuSystem`` holding every copy.
        bodies: The ``PhysxRigidDynamicComponent`` of each buffer row, in row order.
        offsets: ``(R, 3)`` origin of each row's copy in the CPU scene (its sub-scene offset).
        strict: Raise on stale access, stale apply and unapplied steps (see the module).

    """

    def __init__(self, cpu_system, bodies: list, offsets: np.ndarray, strict: bool = True):
        self.cpu = cpu_system
        self.bodies = bodies
        self.offsets = np.asarray(offsets, dtype=np.float32)
        self.strict = strict
        index = {id(c): i for i, c in enumerate(cpu_system.rigid_dynamic_components)}
        self._packed_rows = np.array([index[id(b)] for b in bodies])
        self.buffer = torch.zeros((len(bodies), STRIDE), dtype=torch.float32)
        self._synced = self.buffer.clone()  # the buffer as of the last apply or fetch
        self.stale = True  # nothing fetched yet
        self.calls: list[str] = []  # "apply", "fetch" and "step", in order

    @property
    def cuda_rigid_body_data(self) -> FakeCudaArray:
        """The ``(R, 13)`` float32 buffer of all rigid bodies."""
        return FakeCudaArray(self)

    @property
    def timestep(self) -> float:
        """The CPU system's time step."""
        return self.cpu.timestep

    def _cpu_state(self) -> np.ndarray:
        """``(R, 13)`` the bodies' state in buffer layout and sub-scene frames (float32)."""
        packed = np.frombuffer(self.cpu.pack(), dtype=np.float32).reshape(-1, STRIDE)
        packed = packed[self._packed_rows]
        local = np.empty_like(packed)
        local[:, 0:3] = packed[:, 4:7] - self.offsets
        local[:, 3:7] = packed[:, 0:4]
        local[:, 7:13] = packed[:, 7:13]
        return local

    def gpu_fetch_rigid_dynamic_data(self) -> None:
        """Copy the bodies' state into the buffer."""
        self.buffer[:] = torch.from_numpy(self._cpu_state())
        self._synced = self.buffer.clone()
        self.stale = False
        self.calls.append("fetch")

    def gpu_apply_rigid_dynamic_data(self) -> None:
        """Write every row that differs from its body's state into the body."""
        if self.strict and self.stale:
            raise AssertionError(STALE_APPLY)
        rows = self.buffer.numpy()
        # Bit for bit, so that NaNs count as written and an unchanged row is never rewritten.
        changed = (rows.view(np.int32) != self._cpu_state().view(np.int32)).any(axis=1)
        for r in np.flatnonzero(changed).tolist():
            body, row = self.bodies[r], rows[r]
            body.entity.set_pose(sapien.Pose(row[0:3] + self.offsets[r], row[3:7]))
            body.set_linear_velocity(row[7:10])
            body.set_angular_velocity(row[10:13])
        self._synced = self.buffer.clone()
        self.calls.append("apply")

    def step(self) -> None:
        """One physics step of every copy; the buffer is stale afterwards."""
        if self.strict and not torch.equal(
            self.buffer.view(torch.int32), self._synced.view(torch.int32)
        ):
            raise AssertionError(UNAPPLIED_STEP)
        self.cpu.step()
        self.stale = True
        self.calls.append("step")

    # ManiSkill's _gpu_apply_all / _gpu_fetch_all also call these; there are no articulations.
    def _no_articulations(self) -> None:
        pass

    gpu_apply_articulation_qpos = gpu_apply_articulation_qvel = _no_articulations
    gpu_apply_articulation_qf = gpu_apply_articulation_root_pose = _no_articulations
    gpu_apply_articulation_root_velocity = _no_articulations
    gpu_apply_articulation_target_position = _no_articulations
    gpu_apply_articulation_target_velocity = _no_articulations
    gpu_update_articulation_kinematics = _no_articulations


class FakeGpuScene(ManiSkillScene):
    """A ``ManiSkillScene`` in GPU mode whose sub-scenes are copies in one CPU scene.

    Args:
        cpu_scene: The CPU ``ManiSkillScene`` holding every copy (one sub-scene).
        copies: ``(N, B)`` nested list of single-copy ``Actor`` objects.
        offsets: ``(N, 3)`` origin of each copy in the CPU scene.
        strict: See :class:`FakeGpuSystem`.
        seed: Seed of the shuffled row order of the buffer.

    """

    def __init__(
        self,
        cpu_scene: ManiSkillScene,
        copies: list[list[Actor]],
        offsets: np.ndarray,
        strict: bool = True,
        seed: int = 0,
    ):
        super().__init__(
            sub_scenes=cpu_scene.sub_scenes,
            sim_config=cpu_scene.sim_config,
            device=torch.device("cpu"),
            backend=cpu_scene.backend,
        )
        n, b = len(copies), len(copies[0])
        self._num_envs = n
        row_of = np.random.default_rng(seed).permutation(n * b).reshape(n, b)
        bodies = [None] * (n * b)
        row_offsets = np.zeros((n * b, 3))
        for e, copy in enumerate(copies):
            for i, actor in enumerate(copy):
                bodies[row_of[e, i]] = actor._bodies[0]
                row_offsets[row_of[e, i]] = offsets[e]
        self.px = FakeGpuSystem(cpu_scene.px, bodies, row_offsets, strict)
        self.gpu_sim_enabled = True
        self._gpu_sim_initialized = True
        self._reset_mask = torch.ones(n, dtype=torch.bool)
        self.batched_actors = [self._batched_actor(copies, i, row_of[:, i]) for i in range(b)]
        self.actors = {a.name: a for a in self.batched_actors}
        self.non_static_actors = list(self.batched_actors)
        self._gpu_fetch_all()  # ManiSkill's _setup ends with a fetch too

    @property
    def num_envs(self) -> int:
        """The number of sub-scenes (copies)."""
        return self._num_envs

    def _batched_actor(self, copies: list[list[Actor]], i: int, rows: np.ndarray) -> Actor:
        """One ManiSkill ``Actor`` view of body ``i`` in every copy."""
        return Actor(
            _objs=[copy[i]._objs[0] for copy in copies],
            _scene_idxs=torch.arange(len(copies)),
            scene=self,
            _bodies=[copy[i]._bodies[0] for copy in copies],
            _body_data_name="cuda_rigid_body_data",
            _body_data_index_internal=torch.as_tensor(rows, dtype=torch.long),
            px_body_type="dynamic",
            name=copies[0][i].name.rsplit("-", 1)[0],
        )


def fake_gpu_bodies(ms_scene, actors: list[list], offsets: np.ndarray) -> GpuBodies:
    """A ``CopiesFactory``: :class:`GpuBodies` over a strict :class:`FakeGpuScene`.

    ``ArrangementEnv(..., sim_backend="cpu", bodies_factory=fake_gpu_bodies)`` runs its rollout
    through ``GpuBodies``.
    """
    scene = FakeGpuScene(ms_scene, actors, offsets)
    return GpuBodies(scene, scene.batched_actors)
