"""``ArrangementEnv``: one step is one whole place-then-settle episode per sub-env.

The action is a whole arrangement (see :mod:`simify_gym.codec`); ``step`` resets every copy to
the initial scene, places the movable objects one by one in the decoded order at the decoded
poses plus seeded Gaussian placement noise, lets the scene settle after each placement and
returns the task reward. Outputs follow ManiSkill: batched torch tensors on ``env.device``
(wrap with ``mani_skill.utils.wrappers.CPUGymWrapper`` for unbatched numpy at ``num_envs=1``).

Placement noise is drawn per *rollout*, not per batch: rollout ``k`` after ``reset(seed)``
(counted over all steps since the reset, starting at the ``rollout_offset`` reset option, 0
by default) gets the noise at position ``k`` of a counter-based stream keyed by the seed (see
:func:`rollout_normals`). So the noise of a rollout depends on the seed and its index only,
never on ``num_envs`` or on how a population was split: one env with 1024 copies, or two
envs reset with offsets 0 and 512 (two Ray workers, say), draw the same noise for the same
rollouts.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.utils import seeding
from mani_skill.envs.sapien_env import BaseEnv
from scipy.special import ndtri

from simify_gym.codec import Arrangement, ArrangementCodec
from simify_gym.env_config import EnvConfig
from simify_gym.heights import DropHeights
from simify_gym.penetration import PenetrationCheck
from simify_gym.rollout import EpisodeResult, EpisodeSetup, run_episodes
from simify_gym.sim.bodies import CopiesFactory, CpuBodies, GpuBodies
from simify_gym.sim.build import CopyLayout, SceneBuilder
from simify_gym.tasks import make_task
from simify_gym.worker_pool import WorkerPool, split_sizes
from simify_scene.geometry import perturb_poses
from simify_scene.scene_format import SceneSpec, load_scene

BACKENDS = ("auto", "cpu", "gpu")
DEFAULT_SEED = 2022  # ManiSkill seeds a new env with 2022 too
CPU_MAX_COPIES = 128  # copies per CPU process where max_copies is left out (see EnvConfig)
#: Rollouts per step that a CPU worker process is started for where ``num_workers`` is left
#: out: a worker takes seconds to start (it imports ManiSkill and builds its copies) and one
#: process runs 128 rollouts of a step in well under one (docs/results.md, Throughput).
ENVS_PER_WORKER = 128
_NOISE_TAG = 0x4E4F4953  # "NOIS": mixed into the key of the noise stream


def rollout_normals(seed: int, first: int, count: int, size: int) -> np.ndarray:
    """Standard normals of rollouts ``first .. first + count - 1`` of the stream of ``seed``.

    Rollout ``k`` owns the uniforms at counter positions ``k * ceil(size / 4)`` onwards of a
    Philox generator keyed by ``seed`` (one 64-bit output per uniform, four per counter
    step), turned into normals by the inverse normal CDF (one uniform per normal). Any
    rollout's normals can thus be drawn without the others, in one vectorised call.

    Args:
        seed: Non-negative seed of the stream.
        first: Index of the first rollout.
        count: Number of rollouts.
        size: Normals per rollout.

    Returns:
        ``(count, size)`` float64 standard normals.
    """
    key = np.random.SeedSequence([int(seed), _NOISE_TAG]).generate_state(2, np.uint64)
    blocks = -(-int(size) // 4)  # counter steps per rollout
    bits = np.random.Philox(key=key)
    bits.advance(int(first) * blocks)
    raw = bits.random_raw(int(count) * blocks * 4).reshape(int(count), blocks * 4)[:, :size]
    return ndtri(((raw >> np.uint64(11)).astype(np.float64) + 0.5) * 2.0**-53)


def resolve_backend(sim_backend: str) -> str:
    """``"cpu"`` or ``"gpu"`` for a requested backend (``"auto"`` takes the GPU when CUDA works)."""
    aliases = {"physx_cpu": "cpu", "physx_cuda": "gpu", "cuda": "gpu"}
    backend = aliases.get(sim_backend, sim_backend)
    if backend not in BACKENDS:
        raise ValueError(f"unknown sim_backend {sim_backend!r}; choose one of {list(BACKENDS)}")
    if backend == "auto":
        backend = "gpu" if torch.cuda.is_available() else "cpu"
    if backend == "gpu" and not torch.cuda.is_available():
        raise RuntimeError("sim_backend='gpu' needs a CUDA device; none is visible (use 'cpu')")
    return backend


def resolve_workers(backend: str, num_workers: int | None, batch_size: int | None = None) -> int:
    """Processes of an env on a resolved backend (``"cpu"`` or ``"gpu"``).

    Args:
        backend: What :func:`resolve_backend` gave, in the process that builds the env (a Ray
            worker resolves ``"auto"`` on its own node, not the driver's).
        num_workers: The request; None: one process on the GPU; on the CPU one per
            :data:`ENVS_PER_WORKER` rollouts of a step (``batch_size``), up to every core.
        batch_size: Rollouts per step (None: as many as the cores take).

    Returns:
        The number of processes.

    Raises:
        ValueError: More than one process asked for on the GPU, which runs every copy in one.
    """
    if num_workers is None:
        if backend == "gpu":
            return 1
        cores = max(1, os.cpu_count() or 1)
        if batch_size is None:
            return cores
        return max(1, min(cores, batch_size // ENVS_PER_WORKER))
    if backend == "gpu" and num_workers > 1:
        raise ValueError(
            f"num_workers > 1 is for the CPU backend only (got {num_workers} with the GPU"
            " backend, which runs every copy in one process); use sim_backend='cpu' for more"
            " processes"
        )
    return int(num_workers)


def resolve_max_copies(backend: str, num_envs: int, max_copies: int | None) -> int:
    """Most copies simulated at once per process (more rollouts refill finished copies).

    Args:
        backend: ``"cpu"`` or ``"gpu"``.
        num_envs: Rollouts per step.
        max_copies: The request, kept where given; None: :data:`CPU_MAX_COPIES` on the CPU
            (where a scene is fastest per rollout with 64-256 copies), and on the GPU one
            sub-scene per rollout, so that a population runs in one pass, not in refills.

    Returns:
        The cap.
    """
    if max_copies is not None:
        return int(max_copies)
    return int(num_envs) if backend == "gpu" else CPU_MAX_COPIES


def gpu_memory_config(num_copies: int) -> dict[str, int]:
    """PhysX GPU contact buffers for ``num_copies`` sub-scenes, never below ManiSkill's.

    ManiSkill's defaults (2**19 contacts, 2**18 patches) hold 128 contacts and 64 patches per
    sub-scene at 4096 sub-scenes; a population of one sub-scene per rollout can have more, and
    an overflowing buffer makes PhysX drop contacts ("Contact buffer overflow detected"), so
    bodies sink through what holds them. The same budget per sub-scene is kept for any N
    (sized from ManiSkill's defaults, not measured on these scenes).
    """
    contacts = 1 << max(19, (int(num_copies) * 128 - 1).bit_length())
    patches = 1 << max(18, (int(num_copies) * 64 - 1).bit_length())
    return {"max_rigid_contact_count": contacts, "max_rigid_patch_count": patches}


class ArrangementEnv(BaseEnv):
    """Arrangement search over one scene, batched over ``num_envs`` copies.

    Args:
        scene: A scene directory (``simify-scene/1``) or an already loaded :class:`SceneSpec`.
        num_envs: Number of arrangements evaluated per ``step``; rewards have shape ``(num_envs,)``.
        config: The env's settings (:class:`~simify_gym.env_config.EnvConfig`); default: its
            defaults.
        bodies_factory: CPU backend, one process: builds the body-state backend over the copies
            built side by side in this process's CPU scene (a
            :data:`~simify_gym.sim.bodies.CopiesFactory`); default
            :meth:`~simify_gym.sim.bodies.CpuBodies.from_actors`. Another
            :class:`~simify_gym.sim.bodies.BodyStates` runs the same rollout over the same
            copies: the test suite passes ``GpuBodies`` over a fake GPU scene this way.
        **kwargs: Fields of :class:`~simify_gym.env_config.EnvConfig` (``sim_backend``,
            ``placement_noise``, ``settle``, ``height_mode``, ...), overriding ``config``'s;
            the rest goes to ManiSkill's ``BaseEnv``.

    """

    SUPPORTED_ROBOTS = ["none"]
    SUPPORTED_OBS_MODES = ("state",)
    SUPPORTED_REWARD_MODES = ("sparse",)
    metadata = {"render_modes": []}

    def __init__(
        self,
        scene: str | Path | SceneSpec,
        num_envs: int = 1,
        config: EnvConfig | None = None,
        bodies_factory: CopiesFactory | None = None,
        **kwargs: Any,
    ):
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        config, kwargs = EnvConfig.from_kwargs(config, kwargs)
        self.config = config
        self.scene_spec = scene if isinstance(scene, SceneSpec) else load_scene(scene)
        self.task = make_task(self.scene_spec)
        self.codec = ArrangementCodec(self.scene_spec, config.height_mode, config.drop_gap)
        self.height_mode = config.height_mode
        self.drop_gap = config.drop_gap
        self.max_penetration = config.max_penetration
        self.layout = CopyLayout.for_scene(self.scene_spec)
        self._episodes = self._episode_setup()
        noise = self.scene_spec.placement_noise
        pos, rot = config.placement_noise, config.rotation_noise
        self.placement_noise = float(noise.position_std if pos is None else pos)
        self.rotation_noise = float(noise.rotation_std if rot is None else rot)
        self.settle = config.settle
        self._resolve_compute(config, int(num_envs), bodies_factory)
        self._num_dynamic = len(self.scene_spec.dynamic)
        self._num_movable = len(self.scene_spec.movable)
        self._noise_seed = DEFAULT_SEED
        self._rollout = 0  # index, in the noise stream, of the next step's first rollout
        self._bodies = None
        self._pool = None
        self._ready = False
        gpu = self.backend_name == "gpu"
        # On the CPU ManiSkill has one sub-scene: the copies live inside it (or in workers).
        self._local_copies = self.num_copies if self.num_workers == 1 else 1
        super().__init__(
            num_envs=self.num_copies if gpu else 1,
            robot_uids="none",
            sim_backend="physx_cuda" if gpu else "physx_cpu",
            render_backend="none",
            obs_mode="state",
            sim_config=self._sim_config(),
            **kwargs,
        )
        # BaseEnv's frequency is the one simulated (a user's sim_config may name another).
        self._episodes = dataclasses.replace(self._episodes, sim_freq=self.sim_freq)
        self.num_envs = self.batch_size
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (self.codec.dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.batch_size, self.codec.dim), np.float32)
        if self.num_workers > 1:
            factory = functools.partial(
                ArrangementEnv, str(self.scene_spec.root), config=config.for_worker()
            )
            self._pool = WorkerPool(factory, split_sizes(self.batch_size, self.num_workers))
        self._ready = True

    def _resolve_compute(
        self, config: EnvConfig, num_envs: int, bodies_factory: CopiesFactory | None
    ) -> None:
        """Where the rollouts run: the backend, processes, copies and body-state backend."""
        self.backend_name = resolve_backend(config.sim_backend)
        self.batch_size = num_envs
        self.num_workers = resolve_workers(self.backend_name, config.num_workers, num_envs)
        # Simulated copies: more rollouts than copies are run by refilling finished copies.
        self.max_copies = resolve_max_copies(self.backend_name, num_envs, config.max_copies)
        self.num_copies = min(num_envs, self.max_copies)
        if bodies_factory is not None and (self.backend_name != "cpu" or self.num_workers > 1):
            raise ValueError("bodies_factory needs sim_backend='cpu' and one process")
        self._bodies_factory = bodies_factory or CpuBodies.from_actors

    def _episode_setup(self) -> EpisodeSetup:
        """The start poses, reward and rules every episode of this env shares."""
        initial = self.layout.parking.copy()
        for i, obj in enumerate(self.scene_spec.dynamic):
            if obj.role != "movable":
                initial[i] = obj.initial_pose.as_array()
        config = self.config
        return EpisodeSetup(
            layout=self.layout,
            initial=initial,
            movable=len(self.scene_spec.movable),
            task=self.task,
            settle=config.settle,
            sim_freq=config.sim_freq,
            heights=DropHeights(self.scene_spec) if config.height_mode == "drop" else None,
            penetration=None
            if config.max_penetration is None
            else PenetrationCheck(self.scene_spec, config.max_penetration),
        )

    def _sim_config(self) -> dict:
        """ManiSkill's sim config: the env's frequency, spacing and contacts, then the user's."""
        sim_freq = self.config.sim_freq
        sim_config = {
            "sim_freq": sim_freq,
            "control_freq": sim_freq,
            "spacing": self.layout.spacing,
            # 5 mm contact offset instead of ManiSkill's 2 cm: objects here are a few cm small,
            # and the wider margin made every step generate contacts far from any touch.
            "scene_config": {"gravity": list(self.scene_spec.gravity), "contact_offset": 0.005},
        }
        if self.backend_name == "gpu":
            sim_config["gpu_memory_config"] = gpu_memory_config(self.num_copies)
        for key, value in self.config.sim_config.items():
            if isinstance(value, dict) and isinstance(sim_config.get(key), dict):
                sim_config[key] = {**sim_config[key], **value}
            else:
                sim_config[key] = value
        return sim_config

    # ------------------------------------------------------------------ spaces
    @property
    def single_observation_space(self) -> gym.Space:
        """Initial pose of every dynamic body, flattened: ``(B * 7,)``."""
        return gym.spaces.Box(-np.inf, np.inf, (self._num_dynamic * 7,), np.float32)

    @property
    def observation_space(self) -> gym.Space:
        """Batched observation space ``(num_envs, B * 7)``."""
        return gym.spaces.Box(-np.inf, np.inf, (self.num_envs, self._num_dynamic * 7), np.float32)

    # ------------------------------------------------------------------ building
    def _load_scene(self, options: dict):
        builder = SceneBuilder(self.scene, self.scene_spec, self.layout)
        if self.backend_name == "gpu":
            builder.build_support("", np.zeros(3))
            self._actors = builder.build_dynamic("", np.zeros(3))
            return
        self._offsets = self.layout.offsets(self._local_copies)
        self._actors = []
        for i, offset in enumerate(self._offsets):
            builder.build_support(f"-{i}", offset)
            self._actors.append(builder.build_dynamic(f"-{i}", offset))

    def _after_reconfigure(self, options: dict):
        if self.backend_name == "gpu":
            self._bodies = GpuBodies(self.scene, self._actors)
            return
        self._bodies = self._bodies_factory(self.scene, self._actors, self._offsets)

    # ManiSkill hooks that assume a robot or loop over every actor.
    def _get_obs_agent(self):
        return dict()

    def get_state_dict(self):
        """No robot and no persistent state: every step starts from the initial scene."""
        return dict()

    def _clear_sim_state(self):
        # Every step teleports all bodies to rest itself; BaseEnv's loop is slow at many copies.
        pass

    def get_obs(self, info: dict | None = None, unflattened: bool = False):
        """Initial poses of the dynamic bodies, ``(num_envs, B * 7)`` float32."""
        flat = torch.as_tensor(
            self._episodes.initial.reshape(-1), dtype=torch.float32, device=self.device
        )
        return flat.repeat(self.num_envs, 1)

    # ------------------------------------------------------------------ episode API
    def reset(self, seed: int | list[int] | None = None, options: dict | None = None):
        """Reset the noise stream (``seed``) and return the initial observation.

        Every ``step`` restarts from the initial scene anyway; reset only seeds the placement
        noise: the same seed gives the same rewards for the same actions on one CPU process.
        ``options={"rollout_offset": k}`` starts the stream at rollout ``k`` instead of 0 (see
        the module docstring), so that an env evaluating the part of a population that starts
        at row ``k`` draws the noise the whole population's env would draw for those rows.
        """
        if not self._ready:  # BaseEnv.__init__ builds the scene through its own reset
            return super().reset(seed=seed, options=options)
        if options and options.get("reconfigure"):
            raise ValueError("ArrangementEnv does not reconfigure: make a new env for a new scene")
        if isinstance(seed, (list, tuple, np.ndarray)):
            seed = int(seed[0])
        offset = (options or {}).get("rollout_offset", 0)
        if int(offset) != offset or offset < 0:
            raise ValueError(f"rollout_offset must be a non-negative integer, got {offset!r}")
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
            self._noise_seed = int(seed)
        self._rollout = int(offset)
        return self.get_obs(), {"reconfigure": False}

    def step(self, action):
        """Run one episode per sub-env.

        Args:
            action: ``(num_envs, dim)`` (or ``(dim,)`` when ``num_envs == 1``) in ``[-1, 1]``;
                values outside are clipped. numpy or torch.

        Returns:
            ``obs, reward, terminated, truncated, info``: reward ``(num_envs,)``; terminated is
            all True (every episode is one step); info holds ``task_score`` (%), ``settled``,
            ``failed``, ``rejected`` (failed because a placement started inside a body),
            ``fell``, ``final_poses``, ``order`` and ``goal_poses`` (with noise, heights
            resolved: what a robot would execute).

        Raises:
            ValueError: Wrong shape, or NaN / infinite entries.

        """
        if isinstance(action, torch.Tensor):
            action = action.detach().cpu().numpy()
        checked = self.codec.check(action, self.num_envs)
        return self.step_arrangement(self.codec.decode(checked))

    def step_arrangement(self, arrangement: Arrangement):
        """:meth:`step` from an arrangement rather than an action: the same episodes and noise.

        The goal poses need not be what any action of this env decodes to (a plan made in
        another scene, moved into this one's frames, is scored this way). With
        ``height_mode="drop"`` their z entries are gaps, as :meth:`decode` gives them.

        Args:
            arrangement: ``order (num_envs, M)`` over this env's movable objects and goal poses
                ``(num_envs, M, 7)``.

        Returns:
            As :meth:`step`.

        Raises:
            ValueError: Wrong shapes, an order that is not a permutation, non-finite poses.
        """
        order, poses = np.asarray(arrangement.order), np.asarray(arrangement.poses)
        n, m = self.num_envs, self._num_movable
        if order.shape != (n, m) or poses.shape != (n, m, 7):
            raise ValueError(
                f"arrangement must have order ({n}, {m}) and poses ({n}, {m}, 7), got"
                f" {order.shape} and {poses.shape}"
            )
        if not (np.sort(order, axis=1) == np.arange(m)).all():
            raise ValueError("every order must be a permutation of the movable objects")
        if not np.isfinite(poses).all():
            raise ValueError("goal poses must be finite")
        goals = self.noisy_goals(arrangement, self._draw_noise())
        self._rollout += self.num_envs
        result = self.run_arrangements(arrangement.order, goals)
        device = self.device

        def tensor(x, dtype=torch.float32):
            return torch.as_tensor(np.asarray(x), dtype=dtype, device=device)

        info = {
            "task_score": tensor(self.task.score(result.reward)),
            "settled": tensor(result.settled, torch.bool),
            "failed": tensor(result.failed, torch.bool),
            "rejected": tensor(result.rejected, torch.bool),
            "fell": tensor(result.fell, torch.bool),
            "final_poses": tensor(result.final_poses),
            "order": tensor(arrangement.order, torch.int64),
            "goal_poses": tensor(result.goals),
        }
        reward = tensor(result.reward)
        terminated = torch.ones(self.num_envs, dtype=torch.bool, device=device)
        truncated = torch.zeros(self.num_envs, dtype=torch.bool, device=device)
        return self.get_obs(), reward, terminated, truncated, info

    @property
    def order_key_indices(self) -> np.ndarray:
        """Positions of the order keys in an action, one per movable object.

        Optimizers that mutate orders use them; the other genes are the objects' free dofs.
        """
        return np.arange(self.codec.num_objects) * self.codec.width

    def decode(self, action) -> Arrangement:
        """Flat actions to an :class:`Arrangement` (order and goal poses, no noise)."""
        if isinstance(action, torch.Tensor):
            action = action.detach().cpu().numpy()
        return self.codec.decode(action)

    def encode(self, arrangement: Arrangement) -> np.ndarray:
        """An :class:`Arrangement` to flat actions in ``[-1, 1]``."""
        return self.codec.encode(arrangement)

    def noisy_goals(self, arrangement: Arrangement, noise: np.ndarray) -> np.ndarray:
        """Goal poses plus noise ``(N, M, 6)``: position offsets (m) and rotation vectors (rad)."""
        return perturb_poses(arrangement.poses, noise)

    def _draw_noise(self) -> np.ndarray:
        # Per rollout, keyed by (seed, rollout index): the same seed replays the same noise,
        # whatever num_envs or split (see the module docstring).
        m = self._num_movable
        z = rollout_normals(self._noise_seed, self._rollout, self.num_envs, m * 6)
        z = z.reshape(self.num_envs, m, 6)
        z[..., :3] *= self.placement_noise
        z[..., 3:] *= self.rotation_noise
        return z

    def run_arrangements(self, order: np.ndarray, goals: np.ndarray) -> EpisodeResult:
        """Place-then-settle given orders ``(N, M)`` and final goal poses ``(N, M, 7)``."""
        if self._pool is not None:
            return self._pool.run(order, goals)
        return self.run_local(order, goals)

    def run_local(self, order: np.ndarray, goals: np.ndarray) -> EpisodeResult:
        """Run the episodes in this process's own copies."""
        return run_episodes(self._bodies, self._episodes, order, goals)

    def action_encoding(self) -> dict:
        """What an action means beyond its size: the height mode and drop-gap range (or None).

        ``optim.run`` keeps it in the checkpoint and refuses to resume with another.
        """
        drop = self.height_mode == "drop"
        return {"height_mode": self.height_mode, "drop_gap": list(self.drop_gap) if drop else None}

    def close(self):
        """Stop worker processes, then close the ManiSkill env."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None
        super().close()
