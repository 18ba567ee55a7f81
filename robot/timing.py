"""Time parametrisation of joint paths with toppra, and the limit check drivers run before sending.

A geometric path (waypoints in joint space, e.g. from RRT or a Cartesian line) becomes a
:class:`~robot.trajectory.TimedTrajectory`: the waypoints are densified along straight joint-space
segments, parametrised by arc length, fitted with a cubic spline, timed by toppra (time-optimal
under joint velocity and acceleration limits, at rest at both ends) and resampled at a fixed ``dt``.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from robot.trajectory import GRIPPER_OPEN, PANDA_DOF, TimedTrajectory

#: Franka's published joint acceleration limits (rad/s^2), panda_joint1..7.
PANDA_ACC_LIMITS = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, PANDA_DOF + 1))
#: toppra enforces the limits at its grid points only; between them a sample may exceed them a
#: little, so timing uses this fraction of the limits and checking uses the full limits.
TIMING_MARGIN = 0.95
MAX_STEP = 0.02  # rad, largest joint step between densified waypoints (time_path's default)
_STRETCH_ROUNDS = 4  # re-stretches of a timed path on its own output samples


def panda_asset(name: str) -> Path:
    """Path of a file among mani-skill's Panda assets (``assets/robots/panda/NAME``).

    Args:
        name: File name, e.g. ``"panda_v2.urdf"``.

    Returns:
        The path inside the installed ``mani_skill`` package.
    """
    path = Path(str(resources.files("mani_skill") / "assets" / "robots" / "panda" / name))
    if not path.exists():
        raise FileNotFoundError(f"{name} not found among mani-skill's Panda assets ({path.parent})")
    return path


@dataclass(frozen=True)
class JointLimits:
    """Limits of the 7 arm joints, in joint order, and of the gripper.

    Attributes:
        lower: ``(7,)`` lower position limits (rad).
        upper: ``(7,)`` upper position limits (rad).
        velocity: ``(7,)`` velocity limits (rad/s).
        acceleration: ``(7,)`` acceleration limits (rad/s^2).
        names: Joint names, ``panda_joint1..7`` (named in error messages).
        gripper_max: Widest gripper opening (m).
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    names: tuple[str, ...] = PANDA_JOINTS
    gripper_max: float = GRIPPER_OPEN

    @classmethod
    def panda(cls, urdf: str | Path | None = None) -> JointLimits:
        """The Panda's limits: positions, velocities and the fingers' travel from the URDF,
        accelerations Franka's.

        Args:
            urdf: URDF to read; default mani-skill's ``panda_v2.urdf``.

        Returns:
            The full (unscaled) limits.
        """
        root = ET.parse(str(urdf or panda_asset("panda_v2.urdf"))).getroot()
        joints = {j.get("name"): j.find("limit") for j in root.iter("joint")}
        rows = []
        for name in PANDA_JOINTS:
            lim = joints.get(name)
            if lim is None:
                raise ValueError(f"{urdf}: joint {name} has no <limit>")
            rows.append([float(lim.get(k)) for k in ("lower", "upper", "velocity")])
        fingers = sum(
            float(lim.get("upper"))
            for name, lim in joints.items()
            if lim is not None and name.startswith("panda_finger_joint")
        )
        arr = np.asarray(rows)
        return cls(
            arr[:, 0],
            arr[:, 1],
            arr[:, 2],
            np.asarray(PANDA_ACC_LIMITS, dtype=float),
            gripper_max=fingers or GRIPPER_OPEN,
        )

    def scaled(self, speed: float) -> JointLimits:
        """Velocity and acceleration limits both multiplied by ``speed`` (positions unchanged).

        Args:
            speed: Speed factor, ``0 < speed <= 1``.

        Returns:
            The scaled limits.
        """
        if not 0.0 < speed <= 1.0:
            raise ValueError(f"speed must be in (0, 1], got {speed}")
        return replace(self, velocity=self.velocity * speed, acceleration=self.acceleration * speed)


def hold(qpos: np.ndarray, duration: float = 0.0, dt: float = 0.01) -> TimedTrajectory:
    """A trajectory that stays at ``qpos`` (for gripper-only segments).

    Args:
        qpos: ``(7,)`` configuration to hold.
        duration: How long (s); 0 gives a single sample.
        dt: Sample period (s).

    Returns:
        The stationary trajectory.
    """
    times = _sample_times(duration, dt)
    q = np.tile(np.asarray(qpos, dtype=float), (len(times), 1))
    return TimedTrajectory(times, q, np.zeros_like(q), np.zeros_like(q))


def _sample_times(duration: float, dt: float) -> np.ndarray:
    if duration <= 0:
        return np.zeros(1)
    times = np.arange(0.0, duration, dt)
    if duration - times[-1] < 0.5 * dt and len(times) > 1:
        times = times[:-1]
    return np.append(times, duration)


def _densify(path: np.ndarray, max_step: float) -> np.ndarray:
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:]):
        n = int(np.ceil(np.max(np.abs(b - a)) / max_step))
        for k in range(1, n + 1):
            out.append(a + (b - a) * k / n)
    return np.asarray(out)


def time_path(
    path: np.ndarray,
    limits: JointLimits,
    *,
    speed: float = 1.0,
    dt: float = 0.01,
    margin: float = TIMING_MARGIN,
    max_step: float = MAX_STEP,
) -> TimedTrajectory:
    """Time-parametrise a joint path with toppra and resample it at a fixed period.

    Args:
        path: ``(N, 7)`` waypoints; consecutive waypoints are joined by straight joint-space lines.
        limits: Full joint limits; their velocity and acceleration are scaled by ``speed``.
        speed: Speed factor, ``0 < speed <= 1``.
        dt: Sample period of the result (s).
        margin: Fraction of the scaled limits that toppra times against.
        max_step: The path is densified to waypoints at most this far apart (rad) before the
            spline is fitted through them: the timed path strays from the straight edges by
            about the square of this (a corner of an RRT path is cut the less, the smaller).

    Returns:
        A trajectory at rest at both ends, starting at ``path[0]`` and ending at ``path[-1]``.

    Raises:
        RuntimeError: toppra found no parametrisation.
    """
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    path = np.asarray(path, dtype=float).reshape(-1, PANDA_DOF)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])
    path = path[keep]
    if len(path) < 2:
        return hold(path[0], 0.0, dt)
    dense = _densify(path, max_step)
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    lim = limits.scaled(speed)
    logging.getLogger("toppra").setLevel(logging.WARNING)
    spline = ta.SplineInterpolator(ss, dense)
    # q'' of a cubic spline is linear between knots: grid points on the knots and midway
    gridpoints = np.sort(np.concatenate([ss, 0.5 * (ss[1:] + ss[:-1])]))
    instance = algo.TOPPRA(
        [
            constraint.JointVelocityConstraint(np.stack([-lim.velocity, lim.velocity], 1) * margin),
            constraint.JointAccelerationConstraint(
                np.stack([-lim.acceleration, lim.acceleration], 1) * margin
            ),
        ],
        spline,
        gridpoints=gridpoints,
        parametrizer="ParametrizeConstAccel",
    )
    jnt = instance.compute_trajectory(0.0, 0.0)
    if jnt is None:
        raise RuntimeError("toppra found no time parametrisation of the path")
    # toppra holds the limits at its grid points only; stretch time uniformly (velocity scales
    # by 1/k, acceleration by 1/k^2) until a fine sampling holds them everywhere.
    fine = _sample_times(float(jnt.duration), dt / 4)
    ratio_v = np.max(np.abs(jnt(fine, 1)) / lim.velocity)
    ratio_a = np.max(np.abs(jnt(fine, 2)) / lim.acceleration)
    k = max(1.0, float(ratio_v), float(np.sqrt(ratio_a)))
    # The output samples fall between the fine ones, where a spike of q'' may still pass the
    # limits a little: stretch again on the samples themselves (a few rounds at most).
    for _ in range(_STRETCH_ROUNDS):
        times = _sample_times(float(jnt.duration) * k, dt)
        q, qd, qdd = jnt(times / k), jnt(times / k, 1) / k, jnt(times / k, 2) / k**2
        worst = max(
            float(np.max(np.abs(qd) / lim.velocity)),
            float(np.sqrt(np.max(np.abs(qdd) / lim.acceleration))),
        )
        if worst <= 1.0:
            break
        k *= worst * (1.0 + 1e-9)
    q[0], q[-1] = path[0], path[-1]
    qd[0], qd[-1] = 0.0, 0.0
    return TimedTrajectory(times, q, qd, qdd)


@dataclass(frozen=True)
class Violation:
    """One failed check of a trajectory.

    Attributes:
        kind: ``"shape"``, ``"time"``, ``"finite"``, ``"position"``, ``"velocity"``,
            ``"acceleration"`` or ``"rest"``.
        joint: Joint index (0-6), or -1 when not about one joint.
        index: Sample index of the worst offence, or -1.
        value: The offending value.
        limit: The limit it broke.
    """

    kind: str
    joint: int = -1
    index: int = -1
    value: float = float("nan")
    limit: float = float("nan")

    def __str__(self) -> str:
        where = f" joint {self.joint + 1}" if self.joint >= 0 else ""
        at = f" at sample {self.index}" if self.index >= 0 else ""
        return f"{self.kind}{where}{at}: {self.value:.6g} beyond {self.limit:.6g}"


def check_trajectory(
    traj: TimedTrajectory,
    limits: JointLimits,
    *,
    rtol: float = 1e-3,
    at_rest: bool = True,
) -> list[Violation]:
    """Everything wrong with a trajectory, worst sample per joint and kind; empty when it is fine.

    Checks shapes, increasing finite times, joint position limits, the given velocity and
    acceleration limits (pass ``limits.scaled(speed)`` to check a speed factor) on the reported
    velocities and on finite differences of positions (so a jump hidden behind zero velocities is
    caught), and, with ``at_rest``, zero velocity at both ends.

    Args:
        traj: The trajectory.
        limits: Limits to hold.
        rtol: Relative tolerance on velocity and acceleration; positions get ``1e-6`` rad.
        at_rest: Require zero velocity at the first and last sample.

    Returns:
        The violations.
    """
    t, q = np.asarray(traj.times, float), np.asarray(traj.qpos, float)
    qd, qdd = np.asarray(traj.qvel, float), np.asarray(traj.qacc, float)
    n = len(t)
    if t.ndim != 1 or any(a.shape != (n, PANDA_DOF) for a in (q, qd, qdd)) or n == 0:
        return [Violation("shape", value=float(n), limit=float(PANDA_DOF))]
    if not all(np.isfinite(a).all() for a in (t, q, qd, qdd)):
        return [Violation("finite")]
    out: list[Violation] = []
    if n > 1 and np.any(np.diff(t) <= 0):
        i = int(np.argmin(np.diff(t)))
        out.append(Violation("time", index=i + 1, value=float(t[i + 1] - t[i]), limit=0.0))

    def worst(kind: str, values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        excess = np.maximum(values - hi, lo - values)
        for j in range(PANDA_DOF):
            if len(values) and excess[:, j].max() > 0:
                i = int(np.argmax(excess[:, j]))
                v = values[i, j]
                out.append(Violation(kind, j, i, float(v), float(hi[j] if v > hi[j] else lo[j])))

    eps = 1e-6
    worst("position", q, limits.lower - eps, limits.upper + eps)
    vmax, amax = limits.velocity * (1 + rtol), limits.acceleration * (1 + rtol)
    worst("velocity", qd, -vmax, vmax)
    worst("acceleration", qdd, -amax, amax)
    if n > 1 and not out:
        h = np.diff(t)[:, None]
        fd = np.diff(q, axis=0) / h
        # a mean over one step never exceeds the peak; allow the discretisation slack of dt * a
        slack = vmax + 0.5 * amax * h.max()
        worst("velocity", fd, -slack, slack)
    if at_rest:
        for i in (0, n - 1):
            j = int(np.argmax(np.abs(qd[i])))
            if abs(qd[i, j]) > 1e-6:
                out.append(Violation("rest", j, i, float(qd[i, j]), 0.0))
    return out
