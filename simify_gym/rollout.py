"""Place-then-settle episodes over arrays of shape ``(num_envs, ...)``, shared by both backends.

One episode: every dynamic body back to its start (movable ones parked), then each movable
object in the given order is teleported to its (noisy) goal pose and the copy is simulated until
every placed body rests (velocity thresholds after a minimum number of steps) or a step cap is
hit. Bodies that leave the table are frozen where they fell; a copy whose bodies move
impossibly fast or become non-finite has blown up: it is cleared and flagged, the others go on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simify_gym.sim.bodies import BodyStates
from simify_gym.sim.build import CopyLayout
from simify_gym.tasks import SettledScene, Task


@dataclass(frozen=True)
class SettleConfig:
    """When a copy counts as settled, and when it has blown up.

    Attributes:
        lin_vel: A body moving slower than this (m/s) rests...
        ang_vel: ...if it also turns slower than this (rad/s).
        min_steps: Simulate at least this many steps after each placement.
        max_steps: Give up waiting after this many steps (the copy is then "not settled").
        check_every: Steps between two velocity checks.
        blowup_lin_vel: Faster than this (m/s) is a blow-up, not physics.
        blowup_ang_vel: Turning faster than this (rad/s) is a blow-up.

    """

    lin_vel: float = 0.01
    ang_vel: float = 0.2
    min_steps: int = 10
    max_steps: int = 300
    check_every: int = 5
    blowup_lin_vel: float = 20.0
    blowup_ang_vel: float = 300.0

    def __post_init__(self):
        if not (self.lin_vel > 0 and self.ang_vel > 0):
            raise ValueError("settle velocity thresholds must be positive")
        if not (
            0 < self.check_every and 0 <= self.min_steps <= self.max_steps and self.max_steps > 0
        ):
            raise ValueError(
                "settle steps need 0 < check_every and 0 <= min_steps <= max_steps, got "
                f"check_every={self.check_every}, min_steps={self.min_steps},"
                f" max_steps={self.max_steps}"
            )


@dataclass
class EpisodeResult:
    """Per-copy outcome of one batch of episodes (all arrays have leading dim N)."""

    reward: np.ndarray
    settled: np.ndarray
    failed: np.ndarray
    final_poses: np.ndarray
    fell: np.ndarray
    sim_steps: int


def run_episodes(
    bodies: BodyStates,
    layout: CopyLayout,
    initial: np.ndarray,
    movable: int,
    task: Task,
    order: np.ndarray,
    goals: np.ndarray,
    config: SettleConfig,
) -> EpisodeResult:
    """Run one place-then-settle episode in every copy.

    Args:
        bodies: Batched body states of N copies of B bodies (movable ones first).
        layout: Parking poses and table limits of a copy.
        initial: ``(B, 7)`` start pose of every dynamic body (parking pose for movable ones).
        movable: Number M of movable bodies (the first M of B).
        task: The reward.
        order: ``(N, M)`` placement order.
        goals: ``(N, M, 7)`` goal pose of each movable body, noise already added.
        config: Settle thresholds.

    Returns:
        Rewards, flags and final poses per copy.

    """
    n, b = bodies.num_envs, bodies.num_bodies
    bodies.begin_episodes()
    env_all = np.repeat(np.arange(n), b)
    body_all = np.tile(np.arange(b), n)
    bodies.teleport(env_all, body_all, np.tile(initial, (n, 1)))

    active = np.zeros((n, b), dtype=bool)
    active[:, movable:] = True  # targets stand from the start
    fell = np.zeros((n, b), dtype=bool)
    fell_pose = np.zeros((n, b, 7))
    failed = np.zeros(n, dtype=bool)
    settled = np.ones(n, dtype=bool)
    rows = np.arange(n)
    total_steps = 0

    for k in range(movable):
        which = order[:, k]
        live = ~failed
        bodies.teleport(rows[live], which[live], goals[rows, which][live])
        active[rows[live], which[live]] = True
        steps = 0
        rest = np.zeros(n, dtype=bool)
        while steps < config.max_steps:
            bodies.step(config.check_every)
            steps += config.check_every
            poses, lin, ang = bodies.read()
            lin_speed = np.linalg.norm(lin, axis=-1)
            ang_speed = np.linalg.norm(ang, axis=-1)
            finite = np.isfinite(poses).all(-1) & np.isfinite(lin_speed) & np.isfinite(ang_speed)
            blown = active & (
                ~finite | (lin_speed > config.blowup_lin_vel) | (ang_speed > config.blowup_ang_vel)
            )
            newly_failed = blown.any(-1) & ~failed
            if newly_failed.any():
                failed |= newly_failed
                _clear(bodies, np.flatnonzero(newly_failed), initial, b)
                active[newly_failed] = False
            radius = np.linalg.norm(poses[..., :2], axis=-1)
            gone = active & ((poses[..., 2] < layout.fall_z) | (radius > layout.radius))
            if gone.any():
                # Freeze fallen bodies: remember where they fell, park them out of the way.
                env_g, body_g = np.nonzero(gone)
                fell[env_g, body_g] = True
                fell_pose[env_g, body_g] = poses[env_g, body_g]
                active[env_g, body_g] = False
                bodies.teleport(env_g, body_g, layout.parking[body_g])
            moving = active & ((lin_speed > config.lin_vel) | (ang_speed > config.ang_vel))
            rest = ~moving.any(-1) | failed
            if steps >= config.min_steps and rest.all():
                break
        total_steps += steps
        settled &= rest

    poses, _, _ = bodies.read()
    final = np.where(fell[..., None], fell_pose, poses)
    reward = np.asarray(task.reward(SettledScene(poses=final, fell=fell)), dtype=np.float64)
    failed |= ~np.isfinite(reward)
    reward = np.where(failed, task.min_reward, reward)
    return EpisodeResult(reward, settled & ~failed, failed, final, fell, total_steps)


def _clear(bodies: BodyStates, envs: np.ndarray, initial: np.ndarray, b: int) -> None:
    """Put every body of the given copies back at its start pose, at rest."""
    bodies.teleport(
        np.repeat(envs, b), np.tile(np.arange(b), len(envs)), np.tile(initial, (len(envs), 1))
    )
