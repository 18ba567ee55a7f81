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

    @staticmethod
    def concat(parts: list[EpisodeResult]) -> EpisodeResult:
        """One result from the results of consecutive slices of a batch (in order)."""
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


@dataclass(frozen=True)
class EpisodeSetup:
    """What every episode of an env shares: the scene's start, the reward and the rules.

    Attributes:
        layout: Parking poses and table limits of a copy.
        initial: ``(B, 7)`` start pose of every dynamic body (parking pose for movable ones).
        movable: Number M of movable bodies (the first M of B).
        task: The reward.
        settle: Settle thresholds.
        sim_freq: Physics steps per simulated second.
        heights: With drop heights, each goal's z is a gap above the surface under it, turned
            into an absolute height when the object is placed.
        penetration: Where given, a placement starting deeper inside a body than its tolerance
            fails the episode (``rejected`` and ``failed``).
    """

    layout: CopyLayout
    initial: np.ndarray
    movable: int
    task: Task
    settle: SettleConfig
    sim_freq: float
    heights: DropHeights | None = None
    penetration: PenetrationCheck | None = None


def run_episodes(
    bodies: BodyStates, setup: EpisodeSetup, order: np.ndarray, goals: np.ndarray
) -> EpisodeResult:
    """Run E place-then-settle episodes on C simulated copies (E may exceed C).

    Each copy keeps its own schedule, as a single env would: it places its next object as soon
    as the previous placement has settled (or timed out), and an episode's final poses are taken
    the moment its last placement settles. A copy whose episode is over starts the next waiting
    episode at once ("refilling"); idle copies sleep. Copies never wait for each other, so the
    cost is the sum of the episodes' own lengths, plus one episode's tail at the very end.

    Args:
        bodies: Batched body states of C copies of B bodies (movable ones first).
        setup: The scene's start, the reward and the rules.
        order: ``(E, M)`` placement order of each episode.
        goals: ``(E, M, 7)`` goal pose of each movable body, noise already added.

    Returns:
        Rewards, flags and final poses per episode.
    """
    batch = _EpisodeBatch(bodies, setup, order, goals)
    batch.start(np.arange(bodies.num_envs))
    while batch.running():
        batch.advance()
    return batch.result()


class _EpisodeBatch:
    """The state of one :func:`run_episodes` call: per episode its results, per copy the
    episode it runs and where that episode stands.
    """

    def __init__(
        self, bodies: BodyStates, setup: EpisodeSetup, order: np.ndarray, goals: np.ndarray
    ):
        self.bodies, self.setup, self.order = bodies, setup, order
        c, b = bodies.num_envs, bodies.num_bodies
        e = len(order)
        self.num_bodies, self.num_episodes = b, e
        self.check_every, self.min_steps, self.max_steps = setup.settle.steps(setup.sim_freq)
        self.goals = np.array(goals, dtype=np.float64)
        bodies.begin_episodes()
        # Per episode: results.
        self.final = np.zeros((e, b, 7))
        self.fell = np.zeros((e, b), dtype=bool)
        self.failed = np.zeros(e, dtype=bool)
        self.rejected = np.zeros(e, dtype=bool)
        self.settled = np.ones(e, dtype=bool)
        # Per copy: the running episode (-1: idle) and where it stands.
        self.episode = np.full(c, -1, dtype=np.int64)
        self.active = np.zeros((c, b), dtype=bool)  # placed or standing, not fallen
        self.placed = np.zeros(c, dtype=np.int64)
        self.since = np.zeros(c, dtype=np.int64)
        self.poses = np.tile(setup.initial, (c, 1, 1))
        self.refused = np.zeros(c, dtype=bool)  # the copy's last placement was rejected
        self.steps = 0
        self.waiting = 0  # next episode to start

    def running(self) -> bool:
        """Whether any copy still runs an episode."""
        return bool((self.episode >= 0).any())

    def place(self, copies: np.ndarray) -> None:
        """Teleport each copy's next object to its goal (refused if it starts inside a body)."""
        setup, goals = self.setup, self.goals
        eps = self.episode[copies]
        which = self.order[eps, self.placed[copies]]
        if setup.heights is not None:
            goals[eps, which, 2] = setup.heights.resolve(
                which, goals[eps, which], self.poses[copies], self.active[copies]
            )
        target = goals[eps, which]
        if setup.penetration is not None:
            bad = setup.penetration.rejects(which, target, self.poses[copies], self.active[copies])
            self.rejected[eps[bad]] = True
            self.refused[copies[bad]] = True  # ends the episode at the next check
            copies, which, target = copies[~bad], which[~bad], target[~bad]
        self.bodies.teleport(copies, which, target)
        self.active[copies, which] = True
        self.placed[copies] += 1
        self.since[copies] = self.steps

    def start(self, copies: np.ndarray) -> None:
        """Start the next waiting episodes on idle copies and place their first object."""
        initial, b, movable = self.setup.initial, self.num_bodies, self.setup.movable
        copies = copies[: max(0, self.num_episodes - self.waiting)]
        if copies.size == 0:
            return
        self.episode[copies] = np.arange(self.waiting, self.waiting + copies.size)
        self.waiting += copies.size
        reset = np.repeat(copies, b), np.tile(np.arange(b), copies.size)
        self.bodies.teleport(*reset, np.tile(initial, (copies.size, 1)))
        # Parked bodies rest where they are put; asleep they cost nothing until placed.
        self.bodies.sleep_bodies(
            np.repeat(copies, movable), np.tile(np.arange(movable), copies.size)
        )
        self.active[copies] = False
        self.active[copies, movable:] = True  # targets stand from the start
        self.placed[copies] = 0
        self.poses[copies] = initial  # drop heights of the first placement see the fresh copy
        self.place(copies)

    def finish(self, copies: np.ndarray) -> None:
        """End the copies' episodes; they sleep, then take the next waiting ones."""
        self.episode[copies] = -1
        self.active[copies] = False
        self.bodies.sleep(copies)
        self.start(copies)

    def advance(self) -> None:
        """Simulate one check interval, then stop, freeze, place and finish where due."""
        self.bodies.step(self.check_every)
        self.steps += self.check_every
        self.poses, lin, ang = self.bodies.read()
        busy = self.episode >= 0
        lin_speed = np.linalg.norm(lin, axis=-1)
        ang_speed = np.linalg.norm(ang, axis=-1)
        broken = self._stop_broken(busy, lin_speed, ang_speed)
        self._freeze_fallen()
        settle = self.setup.settle
        moving = (self.active & ((lin_speed > settle.lin_vel) | (ang_speed > settle.ang_vel))).any(
            -1
        )
        waited = self.steps - self.since
        ready = busy & ~broken & (waited >= self.min_steps) & (~moving | (waited >= self.max_steps))
        if not ready.any():
            if broken.any():
                self.finish(np.flatnonzero(broken))
            return
        self.settled[self.episode[ready & moving]] = False  # timed out before coming to rest
        last = ready & (self.placed >= self.setup.movable)
        done = np.flatnonzero(last)
        if done.size:
            # The episode ends here: take its poses now (fallen bodies keep where they fell).
            eps = self.episode[done]
            keep = self.active[done]
            self.final[eps] = np.where(keep[..., None], self.poses[done], self.final[eps])
        more = np.flatnonzero(ready & ~last)
        if more.size:
            self.place(more)
        over = np.flatnonzero(last | broken)
        if over.size:
            self.finish(over)

    def _stop_broken(
        self, busy: np.ndarray, lin_speed: np.ndarray, ang_speed: np.ndarray
    ) -> np.ndarray:
        """Copies that blew up or had a placement refused: failed, their bodies cleared."""
        settle, initial = self.setup.settle, self.setup.initial
        finite = np.isfinite(self.poses).all(-1) & np.isfinite(lin_speed) & np.isfinite(ang_speed)
        blown = self.active & (
            ~finite | (lin_speed > settle.blowup_lin_vel) | (ang_speed > settle.blowup_ang_vel)
        )
        broken = (blown.any(-1) | self.refused) & busy
        self.refused[broken] = False
        if broken.any():
            # Stop the wild bodies now; the copy takes its next episode at the end of this round.
            self.failed[self.episode[broken]] = True
            self.final[self.episode[broken]] = initial
            self.active[broken] = False
            _clear(self.bodies, np.flatnonzero(broken), initial, self.num_bodies)
        return broken

    def _freeze_fallen(self) -> None:
        """Bodies that left the table: remember where they fell, park them out of the way."""
        layout, poses = self.setup.layout, self.poses
        radius = np.linalg.norm(poses[..., :2], axis=-1)
        gone = self.active & ((poses[..., 2] < layout.fall_z) | (radius > layout.radius))
        if gone.any():
            copy_g, body_g = np.nonzero(gone)
            self.fell[self.episode[copy_g], body_g] = True
            self.final[self.episode[copy_g], body_g] = poses[copy_g, body_g]
            self.active[copy_g, body_g] = False
            self.bodies.teleport(copy_g, body_g, layout.parking[body_g])
            self.bodies.sleep_bodies(copy_g, body_g)

    def result(self) -> EpisodeResult:
        """Rewards of the finished episodes; a non-finite reward fails its episode."""
        task = self.setup.task
        settled = SettledScene(poses=self.final, fell=self.fell)
        reward = np.asarray(task.reward(settled), dtype=np.float64)
        failed = self.failed | ~np.isfinite(reward)
        reward = np.where(failed, task.min_reward, reward)
        return EpisodeResult(
            reward,
            self.settled & ~failed,
            failed,
            self.final,
            self.fell,
            self.goals,
            self.steps,
            self.rejected,
        )


def _clear(bodies: BodyStates, envs: np.ndarray, initial: np.ndarray, b: int) -> None:
    """Put every body of the given copies back at its start pose, at rest."""
    bodies.teleport(
        np.repeat(envs, b), np.tile(np.arange(b), len(envs)), np.tile(initial, (len(envs), 1))
    )
