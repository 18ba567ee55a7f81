"""Joint commands a Franka accepts: quintic resampling, a moving-average jerk limit, braking.

A Franka takes the finite differences of the joint positions it receives at 1 kHz and rejects
a stream whose velocity, acceleration or jerk passes its limits. A timed trajectory's samples
(every 10 ms) are interpolated by quintic Hermite polynomials through their positions,
velocities and accelerations (continuous in acceleration at the samples, where the cubic of
:func:`robot.drivers.base.resample` jumps), then averaged over a window of ``W`` commands (a
moving-average filter, as CNC jerk limiters use).

The filter is what makes the jerk bound hold whatever the input: each output acceleration is
the mean of ``W`` input accelerations, so the output's jerk is ``(a[k] - a[k - W]) / (W dt)``,
at most ``2 A / (W dt)`` for an input whose accelerations stay within ``±A``; velocities,
accelerations and positions never leave the input's range (the joint limits are a box: an
average of points inside stays inside). :func:`smoothing_window` picks the smallest ``W`` that
keeps ``2 A / (W dt)`` under a fraction of the jerk limit, 5 commands (5 ms) for the Panda's
limits; the output lags the input by ``(W - 1) / 2`` commands and lasts ``W - 1`` more.

Toppra holds the velocity and acceleration limits at its grid points only: at full speed the
interpolated commands may pass them by some percent. :meth:`CommandStream.plan` then slows the
trajectory down uniformly, by at most :data:`MAX_STRETCH`; more than that is the driver's to
refuse.

A braking stop (:meth:`CommandStream.brake`) replaces the rest of the raw input with a
synchronised linear deceleration along the current velocity, within a fraction of each joint's
acceleration limit; filtered like the rest, it keeps every limit from the command it starts at.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.drivers.base import control_intervals
from robot.trajectory import TimedTrajectory

#: The filter keeps the worst-case jerk at this fraction of the jerk limit.
JERK_MARGIN = 0.9
#: Largest slow-down of a trajectory whose interpolated commands pass its velocity or
#: acceleration limits by an artefact of its timing: toppra switches from full acceleration
#: to full deceleration between two 10 ms samples, and any interpolation of the samples
#: overshoots there (at full speed a quintic reached 1.09 times the limit, a 4.4 % slow-down).
#: Anything more is the driver's to refuse.
MAX_STRETCH = 1.1


def resample_quintic(traj: TimedTrajectory, dt: float) -> np.ndarray:
    """Joint targets of a trajectory at a control period, by quintic Hermite interpolation.

    Target ``k`` is where the arm should be at ``(k + 1) * dt``, the last one the trajectory's
    last sample (as :func:`robot.drivers.base.resample`). Each interval between samples is the
    quintic matching positions, velocities and accelerations at both ends, so the
    acceleration is continuous at the samples.

    Args:
        traj: The timed trajectory.
        dt: The control period (s).

    Returns:
        ``(K, 7)`` joint targets, ``K = ceil(duration / dt)`` (1 for a single sample).
    """
    q, v, a = (np.asarray(x, dtype=float) for x in (traj.qpos, traj.qvel, traj.qacc))
    steps, intervals = control_intervals(traj.times, dt)
    if intervals is None:
        return np.repeat(q[:1], steps, axis=0)
    i, h, s = intervals
    s3, s4, s5 = s**3, s**4, s**5
    out = (
        (1 - 10 * s3 + 15 * s4 - 6 * s5) * q[i]
        + (s - 6 * s3 + 8 * s4 - 3 * s5) * h * v[i]
        + 0.5 * (s**2 - 3 * s3 + 3 * s4 - s5) * h**2 * a[i]
        + (10 * s3 - 15 * s4 + 6 * s5) * q[i + 1]
        + (-4 * s3 + 7 * s4 - 3 * s5) * h * v[i + 1]
        + 0.5 * (s3 - 2 * s4 + s5) * h**2 * a[i + 1]
    )
    out[-1] = q[-1]
    return out


def _blended(
    traj: TimedTrajectory, start: np.ndarray, period: float, blend_time: float
) -> np.ndarray:
    """:func:`resample_quintic`, the gap from ``start`` to its first sample blended out."""
    raw = resample_quintic(traj, period)
    gap = start - np.asarray(traj.qpos[0], dtype=float)
    t = period * np.arange(1, len(raw) + 1)
    s = np.clip(t / max(blend_time, period), 0.0, 1.0)
    return raw + (1 - (3 * s**2 - 2 * s**3))[:, None] * gap


def _excess(
    raw: np.ndarray, start: np.ndarray, period: float, velocity: np.ndarray, acceleration
) -> float:
    """The time stretch that brings ``raw``'s finite differences within the limits."""
    path = np.vstack([start, start, raw, raw[-1:], raw[-1:]])
    vel = np.diff(path, axis=0) / period
    acc = np.diff(vel, axis=0) / period
    ratio_v = float(np.max(np.abs(vel) / np.asarray(velocity, dtype=float)))
    ratio_a = float(np.max(np.abs(acc) / np.asarray(acceleration, dtype=float)))
    return max(1.0, ratio_v, float(np.sqrt(ratio_a)))


def _stretched(traj: TimedTrajectory, k: float) -> TimedTrajectory:
    """``traj`` run ``k`` times slower (velocities / k, accelerations / k^2)."""
    return TimedTrajectory(
        np.asarray(traj.times) * k,
        traj.qpos,
        np.asarray(traj.qvel) / k,
        np.asarray(traj.qacc) / k**2,
    )


def smoothing_window(
    acceleration: np.ndarray, jerk: np.ndarray, dt: float, margin: float = JERK_MARGIN
) -> int:
    """The moving-average length (commands) that holds the jerk limits (see the module).

    Args:
        acceleration: ``(7,)`` acceleration limits the input keeps (rad/s^2).
        jerk: ``(7,)`` jerk limits (rad/s^3).
        dt: The control period (s).
        margin: Worst-case jerk as a fraction of the limit.

    Returns:
        The smallest ``W`` with ``2 A / (W dt) <= margin * J`` for every joint.
    """
    ratio = np.asarray(acceleration, dtype=float) / (margin * np.asarray(jerk, dtype=float))
    return max(1, math.ceil(2.0 * float(ratio.max()) / dt - 1e-9))


def moving_average(padded: np.ndarray, window: int) -> np.ndarray:
    """The means of every ``window`` consecutive rows of ``padded``."""
    if window == 1:
        return padded.copy()
    views = np.lib.stride_tricks.sliding_window_view(padded, window, axis=0)
    return views.mean(axis=-1)


@dataclass
class CommandStream:
    """A segment's joint commands: a raw input stream and its moving average.

    The raw stream is preceded by the pose the arm rests at (``start``) and followed by its
    own last command, so the commands start and end at rest; :attr:`commands` is what is sent.

    Attributes:
        start: ``(7,)`` the commanded pose the motion starts from (rad).
        raw: ``(K, 7)`` the unfiltered commands.
        window: The moving average's length (commands).
        period: Seconds per command.
        stretch: How much slower than timed the trajectory runs (1: as timed).
    """

    start: np.ndarray
    raw: np.ndarray
    window: int
    period: float
    stretch: float = 1.0

    @classmethod
    def plan(
        cls,
        traj: TimedTrajectory,
        start: np.ndarray,
        period: float,
        window: int,
        blend_time: float = 0.2,
        limits: tuple[np.ndarray, np.ndarray] | None = None,
        max_stretch: float = MAX_STRETCH,
    ) -> CommandStream:
        """The stream of a trajectory from ``start``, a gap to its first sample blended out.

        Args:
            traj: The timed trajectory.
            start: ``(7,)`` the pose the arm holds (may differ a little from ``traj``'s start).
            period: Seconds per command.
            window: Moving-average length.
            blend_time: Seconds over which the gap is blended out (smoothstep).
            limits: ``(velocity, acceleration)`` limits, ``(7,)`` each: where the commands
                pass them by a timing round-off (at most ``max_stretch``), the trajectory is
                slowed down uniformly until they hold; None: as timed.
            max_stretch: Largest slow-down factor (time stretch).
        """
        start = np.asarray(start, dtype=float)
        stretch = 1.0
        raw = _blended(traj, start, period, blend_time)
        if limits is not None:
            need = _excess(raw, start, period, *limits)
            if 1.0 < need <= max_stretch:
                stretch = need * (1.0 + 1e-4)
                raw = _blended(_stretched(traj, stretch), start, period, blend_time)
        return cls(start, raw, int(window), float(period), stretch)

    def _padded(self, raw: np.ndarray) -> np.ndarray:
        """``W + 1`` copies of the start, ``raw``, ``W - 1`` copies of its end."""
        w = self.window
        before, after = np.repeat(self.start[None], w + 1, 0), np.repeat(raw[-1:], w - 1, 0)
        return np.vstack([before, raw, after])

    @property
    def commands(self) -> np.ndarray:
        """``(K + W - 1, 7)`` the filtered commands, the last one the raw stream's last."""
        return moving_average(self._padded(self.raw), self.window)[2:]

    def history(self, commands: np.ndarray, sent: int) -> np.ndarray:
        """``(3, 7)`` the three commands before command ``sent`` (the start before the first)."""
        before = np.vstack([np.repeat(self.start[None], 3, 0), commands[:sent]])
        return before[-3:]

    def brake(
        self,
        sent: int,
        acceleration: np.ndarray,
        fraction: float = 0.9,
        min_time: float = 0.1,
    ) -> np.ndarray:
        """The commands that stop the arm once ``sent`` commands have gone out.

        The raw input the sent commands averaged is kept; the rest is replaced by a linear
        deceleration from the raw stream's velocity there to rest, all joints together (the arm
        keeps to its direction of motion), at most ``fraction`` of each joint's acceleration
        limit and no shorter than ``min_time``; the moving average then brings the commands to
        rest with every limit held (see the module).

        Args:
            sent: Commands sent so far (``0 <= sent <= len(commands)``).
            acceleration: ``(7,)`` acceleration limits (rad/s^2).
            fraction: Fraction of the limits the deceleration uses.
            min_time: Shortest deceleration (s).

        Returns:
            ``(M, 7)`` the commands to send instead of ``commands[sent:]``.
        """
        w, dt = self.window, self.period
        padded = self._padded(self.raw)[: sent + w + 1]
        p, velocity = padded[-1], (padded[-1] - padded[-2]) / dt
        need = np.abs(velocity) / (fraction * np.asarray(acceleration, dtype=float))
        steps = max(1, math.ceil(min_time / dt - 1e-9), math.ceil(float(need.max()) / dt - 1e-9))
        slow = velocity[None] * (1.0 - np.arange(1, steps + 1) / steps)[:, None]
        ramp = p + dt * np.cumsum(slow, axis=0)
        tail = np.vstack([padded, ramp, np.repeat(ramp[-1:], w - 1, 0)])
        return moving_average(tail, w)[2 + sent :]
