"""The settings of an :class:`~simify_gym.env.ArrangementEnv`, in one dataclass passed whole.

``gym.make("Simify-Dominoes", num_envs=256, placement_noise=0.005)`` and
``ArrangementEnv(scene, num_envs=256, config=EnvConfig(placement_noise=0.005))`` build the same
env: the env's keyword arguments are this dataclass's fields. Worker processes rebuild their
physics from the same object (:meth:`EnvConfig.for_worker`), so a setting added here reaches
them without being listed twice.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

from simify_gym.codec import HEIGHT_MODES
from simify_gym.rollout import SettleConfig
from simify_scene.plan_format import DEFAULT_DROP_GAP, DEFAULT_MAX_PENETRATION, check_drop_gap


@dataclass(frozen=True)
class EnvConfig:
    """Everything an arrangement env needs besides its scene and batch size.

    Attributes:
        sim_backend: ``"auto"``, ``"cpu"`` (copies side by side in one PhysX CPU scene) or
            ``"gpu"`` (ManiSkill sub-scenes on ``physx_cuda``).
        placement_noise: Std of the Gaussian position noise (m); None: the scene file's.
        rotation_noise: Std of the Gaussian rotation noise per axis (rad); None: the scene's.
        settle: When a placement counts as settled (a :class:`SettleConfig`, or a dict of its
            fields).
        num_workers: CPU only: spread the copies over this many processes (one per core).
            None: on the CPU one per 128 rollouts of a step, up to every core; one process
            on the GPU; resolved where the env is built
            (:func:`~simify_gym.env.resolve_workers`).
        max_copies: Simulate at most this many copies at once per process (per worker with
            ``num_workers``); a larger batch refills copies as their episodes finish. None:
            128 on the CPU (measured here, a CPU scene is fastest per rollout with 64-256
            copies) and on the GPU one sub-scene per rollout of the batch (see
            :func:`~simify_gym.env.resolve_max_copies`).
        height_mode: ``"absolute"`` (the paper's encoding: z is the object's height) or
            ``"drop"`` (z is a gap above the surface under the object's footprint).
        drop_gap: ``(low, high)`` range of that gap in drop mode (m).
        sim_freq: Physics steps per simulated second (60 Hz: measured here to settle the
            built-in scenes like 100 Hz, nearly twice as fast).
        max_penetration: A placement whose noisy pose starts deeper than this (m) inside the
            table or a body already in the copy fails the episode, as no robot could put it
            there (the paper's encoding lets objects be placed inside others, which PhysX then
            pushes apart). ``None`` turns the check off.
        sim_config: Merged into ManiSkill's sim config (the env sets a 5 mm contact offset).
    """

    sim_backend: str = "auto"
    placement_noise: float | None = None
    rotation_noise: float | None = None
    settle: SettleConfig = field(default_factory=SettleConfig)
    num_workers: int | None = 1
    max_copies: int | None = None
    height_mode: str = "absolute"
    drop_gap: tuple[float, float] = DEFAULT_DROP_GAP
    sim_freq: int = 60
    max_penetration: float | None = DEFAULT_MAX_PENETRATION
    sim_config: dict = field(default_factory=dict)

    def __post_init__(self):
        if isinstance(self.settle, dict):
            object.__setattr__(self, "settle", SettleConfig(**self.settle))
        elif self.settle is None:
            object.__setattr__(self, "settle", SettleConfig())
        for name in ("num_workers", "max_copies"):
            value = getattr(self, name)
            if value is not None and (int(value) != value or value < 1):
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in ("placement_noise", "rotation_noise"):
            value = getattr(self, name)
            if value is not None and not value >= 0:
                raise ValueError("placement_noise and rotation_noise must be >= 0")
        if self.height_mode not in HEIGHT_MODES:
            raise ValueError(
                f"unknown height_mode {self.height_mode!r}; choose one of {list(HEIGHT_MODES)}"
            )
        object.__setattr__(self, "drop_gap", check_drop_gap(self.drop_gap))
        if self.max_penetration is not None:
            object.__setattr__(self, "max_penetration", float(self.max_penetration))
        object.__setattr__(self, "sim_config", dict(self.sim_config or {}))

    @classmethod
    def from_kwargs(
        cls, config: EnvConfig | None, kwargs: dict[str, Any]
    ) -> tuple[EnvConfig, dict[str, Any]]:
        """Split an env's keyword arguments into its config and the rest (for ManiSkill).

        Args:
            config: A config to start from, or None for the defaults.
            kwargs: Keyword arguments; those named like a field override ``config``'s.

        Returns:
            The config and the keyword arguments that are not its fields.
        """
        names = {f.name for f in fields(cls)}
        own = {k: v for k, v in kwargs.items() if k in names}
        rest = {k: v for k, v in kwargs.items() if k not in names}
        return replace(config or cls(), **own), rest

    def for_worker(self) -> EnvConfig:
        """The config of a worker process's env: one process on the CPU, the same physics."""
        return replace(self, sim_backend="cpu", num_workers=1)
