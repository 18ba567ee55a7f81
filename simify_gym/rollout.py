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

from simify_gym.heights import DropHeights
from simify_gym.sim.bodies import BodyStates
from simify_gym.sim.build import CopyLayout
from simify_gym.tasks import SettledScene, Task


@dataclass(frozen=True)
class SettleConfig:
    """When a copy counts as settled, and when it has blown up. Times are simulated seconds.

    Attributes:
        lin_vel: A body moving slower than this (m/s) rests...
        ang_vel: ...if it also turns slower than this (rad/s).
        min_time: Simulate at least this long after each placement.
        max_time: Give up waiting after this long (the copy is then "not settled").
        check_interval: Time between two velocity checks.
        blowup_lin_vel: Faster than this (m/s) is a blow-up, not physics.
        blowup_ang_vel: Turning faster than this (rad/s) is a blow-up.
    """

    lin_vel: float = 0.01
    ang_vel: float = 0.2
    min_time: float = 0.1
    max_time: float = 3.0
    check_interval: float = 0.05
    blowup_lin_vel: float = 20.0
    blowup_ang_vel: float = 300.0

    def __post_init__(self):
        if not (self.lin_vel > 0 and self.ang_vel > 0):
            raise ValueError("settle velocity thresholds must be positive")
        if not (
            0 < self.check_interval and 0 <= self.min_time <= self.max_time and self.max_time > 0
        ):
            raise ValueError(
                "settle times need 0 < check_interval and 0 <= min_time <= max_time, got "
                f"check_interval={self.check_interval}, min_time={self.min_time},"
                f" max_time={self.max_time}"
            )

    def steps(self, sim_freq: float) -> tuple[int, int, int]:
        """``(check_every, min_steps, max_steps)`` in physics steps at ``sim_freq`` Hz."""
        check = max(1, round(self.check_interval * sim_freq))
        return check, round(self.min_time * sim_freq), max(check, round(self.max_time * sim_freq))


@dataclass
class EpisodeResult:
    """Per-copy outcome of one batch of episodes (all arrays have leading dim N)."""

    reward: np.ndarray
    settled: np.ndarray
    failed: np.ndarray
    final_poses: np.ndarray
    fell: np.ndarray
    goals: np.ndarray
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
    sim_freq: float,
    heights: DropHeights | None = None,
) -> EpisodeResult:
    """Run one place-then-settle episode in every copy.

    Each copy keeps its own schedule, as a single env would: it places its next object as soon
    as the previous placement has settled (or timed out), and its final poses are taken the
    moment its last placement settles. Copies never wait for each other, so a batch costs about
    its slowest episode, not the sum of the slowest settle of every placement.

    Args:
        bodies: Batched body states of N copies of B bodies (movable ones first).
        layout: Parking poses and table limits of a copy.
        initial: ``(B, 7)`` start pose of every dynamic body (parking pose for movable ones).
        movable: Number M of movable bodies (the first M of B).
        task: The reward.
        order: ``(N, M)`` placement order.
        goals: ``(N, M, 7)`` goal pose of each movable body, noise already added.
        config: Settle thresholds.
        sim_freq: Physics steps per simulated second.
        heights: With drop heights, each goal's z is a gap above the surface under it, turned
            into an absolute height when the object is placed.

    Returns:
        Rewards, flags and final poses per copy.
    """
    n, b = bodies.num_envs, bodies.num_bodies
    check_every, min_steps, max_steps = config.steps(sim_freq)
    bodies.begin_episodes()
    bodies.teleport(np.repeat(np.arange(n), b), np.tile(np.arange(b), n), np.tile(initial, (n, 1)))
    # Parked bodies rest where they are put; asleep they cost nothing until placed.
    bodies.sleep_bodies(np.repeat(np.arange(n), movable), np.tile(np.arange(movable), n))

    active = np.zeros((n, b), dtype=bool)
    active[:, movable:] = True  # targets stand from the start
    fell = np.zeros((n, b), dtype=bool)
    final = np.zeros((n, b, 7))
    failed = np.zeros(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    settled = np.ones(n, dtype=bool)
    placed = np.zeros(n, dtype=np.int64)  # objects placed so far
    since = np.zeros(n, dtype=np.int64)  # step of the latest placement
    steps = 0
    goals = np.array(goals, dtype=np.float64)
    poses = np.broadcast_to(initial, (n, b, 7))

    def place(envs: np.ndarray) -> None:
        which = order[envs, placed[envs]]
        if heights is not None:
            goals[envs, which, 2] = heights.resolve(
                which, goals[envs, which], poses[envs], active[envs] & ~fell[envs]
            )
        bodies.teleport(envs, which, goals[envs, which])
        active[envs, which] = True
        placed[envs] += 1
        since[envs] = steps

    place(np.arange(n))
    while not done.all():
        bodies.step(check_every)
        steps += check_every
        poses, lin, ang = bodies.read()
        lin_speed = np.linalg.norm(lin, axis=-1)
        ang_speed = np.linalg.norm(ang, axis=-1)
        finite = np.isfinite(poses).all(-1) & np.isfinite(lin_speed) & np.isfinite(ang_speed)
        blown = active & (
            ~finite | (lin_speed > config.blowup_lin_vel) | (ang_speed > config.blowup_ang_vel)
        )
        newly_failed = blown.any(-1) & ~done
        if newly_failed.any():
            envs = np.flatnonzero(newly_failed)
            failed[envs] = done[envs] = True
            active[envs] = False
            final[envs] = initial
            _clear(bodies, envs, initial, b)
            bodies.sleep(envs)
        radius = np.linalg.norm(poses[..., :2], axis=-1)
        gone = active & ((poses[..., 2] < layout.fall_z) | (radius > layout.radius))
        if gone.any():
            # Freeze fallen bodies: remember where they fell, park them out of the way.
            env_g, body_g = np.nonzero(gone)
            fell[env_g, body_g] = True
            final[env_g, body_g] = poses[env_g, body_g]
            active[env_g, body_g] = False
            bodies.teleport(env_g, body_g, layout.parking[body_g])
            bodies.sleep_bodies(env_g, body_g)
        moving = (active & ((lin_speed > config.lin_vel) | (ang_speed > config.ang_vel))).any(-1)
        waited = steps - since
        ready = ~done & (waited >= min_steps) & (~moving | (waited >= max_steps))
        if not ready.any():
            continue
        settled[ready & moving] = False  # timed out before coming to rest
        more = ready & (placed < movable)
        if more.any():
            place(np.flatnonzero(more))
        finished = np.flatnonzero(ready & (placed >= movable) & ~more)
        if finished.size:
            # The episode ends here for these copies: take their poses now and freeze them.
            keep = active[finished]
            final[finished] = np.where(keep[..., None], poses[finished], final[finished])
            done[finished] = True
            bodies.sleep(finished)

    reward = np.asarray(task.reward(SettledScene(poses=final, fell=fell)), dtype=np.float64)
    failed |= ~np.isfinite(reward)
    reward = np.where(failed, task.min_reward, reward)
    return EpisodeResult(reward, settled & ~failed, failed, final, fell, goals, steps)


def _clear(bodies: BodyStates, envs: np.ndarray, initial: np.ndarray, b: int) -> None:
    """Put every body of the given copies back at its start pose, at rest."""
    bodies.teleport(
        np.repeat(envs, b), np.tile(np.arange(b), len(envs)), np.tile(initial, (len(envs), 1))
    )
