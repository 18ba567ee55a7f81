"""Place-then-settle episodes over arrays of shape ``(num_envs, ...)``, shared by both backends.

One episode: every dynamic body back to its start (movable ones parked), then each movable
object in the given order is teleported to its (noisy) goal pose and the copy is simulated until
every placed body rests (velocity thresholds after a minimum number of steps) or a step cap is
hit. Bodies that leave the table are frozen where they fell; a copy whose bodies move
impossibly fast or become non-finite has blown up, and a placement that starts inside another
body is rejected (see :mod:`simify_gym.penetration`): such a copy is cleared and flagged as
failed, the others go on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simify_gym.heights import DropHeights
from simify_gym.penetration import PenetrationCheck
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
    rejected: np.ndarray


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
    penetration: PenetrationCheck | None = None,
) -> EpisodeResult:
    """Run E place-then-settle episodes on C simulated copies (E may exceed C).

    Each copy keeps its own schedule, as a single env would: it places its next object as soon
    as the previous placement has settled (or timed out), and an episode's final poses are taken
    the moment its last placement settles. A copy whose episode is over starts the next waiting
    episode at once ("refilling"); idle copies sleep. Copies never wait for each other, so the
    cost is the sum of the episodes' own lengths, plus one episode's tail at the very end.

    Args:
        bodies: Batched body states of C copies of B bodies (movable ones first).
        layout: Parking poses and table limits of a copy.
        initial: ``(B, 7)`` start pose of every dynamic body (parking pose for movable ones).
        movable: Number M of movable bodies (the first M of B).
        task: The reward.
        order: ``(E, M)`` placement order of each episode.
        goals: ``(E, M, 7)`` goal pose of each movable body, noise already added.
        config: Settle thresholds.
        sim_freq: Physics steps per simulated second.
        heights: With drop heights, each goal's z is a gap above the surface under it, turned
            into an absolute height when the object is placed.
        penetration: Where given, a placement starting deeper inside a body than its tolerance
            fails the episode (``rejected`` and ``failed``).

    Returns:
        Rewards, flags and final poses per episode.
    """
    c, b = bodies.num_envs, bodies.num_bodies
    e = len(order)
    check_every, min_steps, max_steps = config.steps(sim_freq)
    goals = np.array(goals, dtype=np.float64)
    bodies.begin_episodes()

    # Per episode: results.
    final = np.zeros((e, b, 7))
    fell = np.zeros((e, b), dtype=bool)
    failed = np.zeros(e, dtype=bool)
    rejected = np.zeros(e, dtype=bool)
    settled = np.ones(e, dtype=bool)
    # Per copy: the running episode (-1: idle) and where it stands.
    episode = np.full(c, -1, dtype=np.int64)
    active = np.zeros((c, b), dtype=bool)  # placed or standing, not fallen
    placed = np.zeros(c, dtype=np.int64)
    since = np.zeros(c, dtype=np.int64)
    poses = np.tile(initial, (c, 1, 1))
    refused = np.zeros(c, dtype=bool)  # the copy's last placement was rejected
    steps = 0
    waiting = 0  # next episode to start

    def place(copies: np.ndarray) -> None:
        eps = episode[copies]
        which = order[eps, placed[copies]]
        if heights is not None:
            goals[eps, which, 2] = heights.resolve(
                which, goals[eps, which], poses[copies], active[copies]
            )
        target = goals[eps, which]
        if penetration is not None:
            bad = penetration.rejects(which, target, poses[copies], active[copies])
            rejected[eps[bad]] = True
            refused[copies[bad]] = True  # ends the episode at the next check
            copies, which, target = copies[~bad], which[~bad], target[~bad]
        bodies.teleport(copies, which, target)
        active[copies, which] = True
        placed[copies] += 1
        since[copies] = steps

    def start(copies: np.ndarray) -> None:
        nonlocal waiting
        copies = copies[: max(0, e - waiting)]
        if copies.size == 0:
            return
        episode[copies] = np.arange(waiting, waiting + copies.size)
        waiting += copies.size
        reset = np.repeat(copies, b), np.tile(np.arange(b), copies.size)
        bodies.teleport(*reset, np.tile(initial, (copies.size, 1)))
        # Parked bodies rest where they are put; asleep they cost nothing until placed.
        bodies.sleep_bodies(np.repeat(copies, movable), np.tile(np.arange(movable), copies.size))
        active[copies] = False
        active[copies, movable:] = True  # targets stand from the start
        placed[copies] = 0
        poses[copies] = initial  # drop heights of the first placement see the fresh copy
        place(copies)

    def finish(copies: np.ndarray) -> None:
        episode[copies] = -1
        active[copies] = False
        bodies.sleep(copies)
        start(copies)

    start(np.arange(c))
    while (episode >= 0).any():
        bodies.step(check_every)
        steps += check_every
        poses, lin, ang = bodies.read()
        busy = episode >= 0
        lin_speed = np.linalg.norm(lin, axis=-1)
        ang_speed = np.linalg.norm(ang, axis=-1)
        finite = np.isfinite(poses).all(-1) & np.isfinite(lin_speed) & np.isfinite(ang_speed)
        blown = active & (
            ~finite | (lin_speed > config.blowup_lin_vel) | (ang_speed > config.blowup_ang_vel)
        )
        broken = (blown.any(-1) | refused) & busy
        refused[broken] = False
        if broken.any():
            # Stop the wild bodies now; the copy takes its next episode at the end of this round.
            failed[episode[broken]] = True
            final[episode[broken]] = initial
            active[broken] = False
            _clear(bodies, np.flatnonzero(broken), initial, b)
        radius = np.linalg.norm(poses[..., :2], axis=-1)
        gone = active & ((poses[..., 2] < layout.fall_z) | (radius > layout.radius))
        if gone.any():
            # Freeze fallen bodies: remember where they fell, park them out of the way.
            copy_g, body_g = np.nonzero(gone)
            fell[episode[copy_g], body_g] = True
            final[episode[copy_g], body_g] = poses[copy_g, body_g]
            active[copy_g, body_g] = False
            bodies.teleport(copy_g, body_g, layout.parking[body_g])
            bodies.sleep_bodies(copy_g, body_g)
        moving = (active & ((lin_speed > config.lin_vel) | (ang_speed > config.ang_vel))).any(-1)
        waited = steps - since
        ready = busy & ~broken & (waited >= min_steps) & (~moving | (waited >= max_steps))
        if not ready.any():
            if broken.any():
                finish(np.flatnonzero(broken))
            continue
        settled[episode[ready & moving]] = False  # timed out before coming to rest
        last = ready & (placed >= movable)
        done = np.flatnonzero(last)
        if done.size:
            # The episode ends here: take its poses now (fallen bodies keep where they fell).
            eps = episode[done]
            keep = active[done]
            final[eps] = np.where(keep[..., None], poses[done], final[eps])
        more = np.flatnonzero(ready & ~last)
        if more.size:
            place(more)
        over = np.flatnonzero(last | broken)
        if over.size:
            finish(over)

    reward = np.asarray(task.reward(SettledScene(poses=final, fell=fell)), dtype=np.float64)
    failed |= ~np.isfinite(reward)
    reward = np.where(failed, task.min_reward, reward)
    return EpisodeResult(reward, settled & ~failed, failed, final, fell, goals, steps, rejected)


def _clear(bodies: BodyStates, envs: np.ndarray, initial: np.ndarray, b: int) -> None:
    """Put every body of the given copies back at its start pose, at rest."""
    bodies.teleport(
        np.repeat(envs, b), np.tile(np.arange(b), len(envs)), np.tile(initial, (len(envs), 1))
    )
