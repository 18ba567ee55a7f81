"""The driver interface: one API for the simulated arm, the dry run and the real Franka.

A driver is started on a scene with the arm's start joint positions, then executes the segments
of a plan one by one (:meth:`Driver.execute`); each returns a :class:`SegmentResult` that says
whether the segment ran to its end, was stopped by its force guard, or failed and why. This
module also holds what the drivers share: the Panda's joint limits (read from the URDF that
ships inside mani-skill), a segment checker and the resampling of a timed trajectory to a
driver's control period.
"""

from __future__ import annotations

import abc
import functools
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from robot.timing import JointLimits
from robot.trajectory import PANDA_DOF, SEGMENTS, Segment, TimedTrajectory

#: The plan stage each motion segment belongs to (a failure is reported as this stage).
SEGMENT_STAGE = {
    "approach": "grasp",
    "grasp": "grasp",
    "lift": "transfer",
    "transfer": "transfer",
    "pre_place": "placement",
    "descent": "placement",
    "release": "placement",
    "retreat": "placement",
}
#: Outcomes of a segment.
STATUSES = ("reached", "stopped", "error")
#: Franka's published joint jerk limits (rad/s^3), panda_joint1..7 ("Robot and interface
#: specifications"): the robot rejects a command stream whose finite-difference jerk passes them.
PANDA_JERK_LIMITS = (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)


class DriverError(RuntimeError):
    """A driver cannot do what was asked (bad state, bad arguments)."""


class DriverUnavailable(DriverError):
    """A driver's optional dependency is missing; the message names the extra to install."""


@dataclass
class SegmentResult:
    """What happened when a segment was executed.

    Attributes:
        segment: The segment's name.
        status: ``"reached"`` (ran to its end), ``"stopped"`` (its force guard fired: contact
            reached; the arm holds where it stopped) or ``"error"`` (see ``reason``).
        qpos: ``(7,)`` measured joint positions at the end (rad).
        max_force: Largest measured contact force on the hand and fingers during the segment
            (N), with the force at the segment's start subtracted, as a wrist sensor is zeroed
            before a guarded move; 0 where nothing is measured (dry run).
        gripper: Measured gripper opening at the end (m), None where unknown.
        reason: Why it stopped or failed (empty when it simply reached its end).
        time: Seconds of motion executed (simulated or real).
        progress: Fraction of the trajectory's duration executed (1 when it ran to its end).
    """

    segment: str
    status: str
    qpos: np.ndarray
    max_force: float = 0.0
    gripper: float | None = None
    reason: str = ""
    time: float = 0.0
    progress: float = 1.0

    @property
    def ok(self) -> bool:
        """True unless the segment failed."""
        return self.status != "error"

    @property
    def stage(self) -> str:
        """The plan stage the segment belongs to (see :data:`SEGMENT_STAGE`)."""
        return SEGMENT_STAGE.get(self.segment, "planning")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {
            "segment": self.segment,
            "stage": self.stage,
            "status": self.status,
            "qpos": np.asarray(self.qpos, dtype=float).tolist(),
            "max_force": float(self.max_force),
            "gripper": None if self.gripper is None else float(self.gripper),
            "reason": self.reason,
            "time": float(self.time),
            "progress": float(self.progress),
        }


@dataclass
class Snapshot:
    """Where everything was at one instant of an execution (for pictures).

    Attributes:
        label: The segment that just ended (``"approach"``, ...), ``"start"``, or ``""`` for a
            periodic snapshot during a segment.
        time: Seconds of motion since the start.
        links: Pose ``(7,)`` of every robot link, world frame.
        objects: Pose ``(7,)`` of every object, world frame.
    """

    label: str
    time: float
    links: dict[str, np.ndarray]
    objects: dict[str, np.ndarray]


class Driver(abc.ABC):
    """Executes motion segments on an arm, simulated, real or imagined.

    Subclasses implement :meth:`start`, :meth:`execute`, :meth:`object_pose` and :meth:`close`.
    Drivers are context managers (``close`` on exit).
    """

    #: The name the registry knows the driver by.
    name: ClassVar[str] = ""

    @abc.abstractmethod
    def start(self, scene: Any, q_start: np.ndarray) -> None:
        """Get ready to execute a plan.

        Args:
            scene: The scene (a :class:`~simify_scene.scene_format.SceneSpec` or a scene
                directory; the dry run also accepts None).
            q_start: ``(7,)`` joint positions the arm starts from (rad).
        """

    @abc.abstractmethod
    def execute(self, segment: Segment) -> SegmentResult:
        """Execute one segment: its arm trajectory, then its gripper command.

        Args:
            segment: The segment; a guarded one stops when the contact force passes its
                ``force_threshold``.

        Returns:
            The outcome; a refused or failed segment is an ``"error"`` result (nothing raised).
        """

    @abc.abstractmethod
    def object_pose(self, name: str) -> np.ndarray:
        """The current pose ``[x, y, z, qw, qx, qy, qz]`` of an object in the world frame."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release what the driver holds (simulation, connection); safe to call twice."""

    def use_planner(self, planner: Any) -> None:
        """Take the executor's planner before :meth:`start`.

        While a segment the planner planned runs, the planner's world holds the scene's
        obstacles as they are then (the other objects, the table), so a driver that checks
        commands before sending them (``franka``) checks them against that world. Default:
        ignored.

        Args:
            planner: A :class:`robot.planning.Planner`.
        """

    def snapshots(self) -> list[Snapshot]:
        """Snapshots recorded during execution (the ``sim`` driver's); empty by default."""
        return []

    def frames(self) -> list[np.ndarray]:
        """RGB frames recorded during execution (``(H, W, 3)`` uint8); empty without a renderer."""
        return []

    def run(self, segments: Iterable[Segment]) -> list[SegmentResult]:
        """Execute segments in order until one fails; returns the results so far."""
        results = []
        for segment in segments:
            results.append(self.execute(segment))
            if not results[-1].ok:
                break
        return results

    def __enter__(self) -> Driver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@functools.cache
def panda_limits() -> JointLimits:
    """The Panda's limits, read once from mani-skill's ``panda_v2.urdf`` (see
    :meth:`robot.timing.JointLimits.panda`, which the planner uses too).
    """
    return JointLimits.panda()


def stage_of(segment_name: str) -> str:
    """The plan stage a segment belongs to."""
    return SEGMENT_STAGE.get(segment_name, "planning")


def check_segment(
    segment: Segment,
    limits: JointLimits | None = None,
    previous: np.ndarray | None = None,
    continuity_tolerance: float = 1e-3,
    position_tolerance: float = 1e-6,
) -> list[str]:
    """Everything wrong with a segment before it is executed.

    Checks the name, the gripper command, the force threshold, and the trajectory: shapes,
    finite numbers, times from 0 and increasing, joint positions within their limits, joint
    velocities (both the ``qvel`` samples and the finite differences of ``qpos``) within their
    limits, and a start that continues from ``previous``.

    Args:
        segment: The segment to check.
        limits: Joint limits (the Panda's by default).
        previous: ``(7,)`` joint positions the segment must start from, or None.
        continuity_tolerance: Largest allowed jump from ``previous`` to the first sample (rad).
        position_tolerance: Slack on the position limits (rad).

    Returns:
        One message per problem, each naming the segment; empty when the segment is fine.
    """
    limits = limits or panda_limits()
    name = segment.name
    problems: list[str] = []
    if name not in SEGMENTS:
        problems.append(f"{name}: unknown segment name; expected one of {list(SEGMENTS)}")
    if segment.gripper is not None:
        width = float(segment.gripper)
        if not np.isfinite(width) or not 0.0 <= width <= limits.gripper_max + 1e-9:
            problems.append(
                f"{name}: gripper opening {width} m is outside [0, {limits.gripper_max}] m"
            )
    if segment.guarded:
        threshold = float(segment.force_threshold)
        if not np.isfinite(threshold) or threshold <= 0:
            problems.append(f"{name}: force_threshold must be positive, got {threshold}")
    traj = segment.trajectory
    if traj is None:
        if segment.guarded:
            problems.append(f"{name}: a guarded segment needs a trajectory")
        return problems
    problems += check_trajectory_arrays(name, traj, limits, position_tolerance)
    if problems or previous is None:
        return problems
    jump = np.abs(np.asarray(traj.qpos[0], dtype=float) - np.asarray(previous, dtype=float))
    if float(jump.max()) > continuity_tolerance:
        j = int(jump.argmax())
        problems.append(
            f"{name}: starts {jump[j]:.4f} rad away from the previous joint positions at"
            f" {limits.names[j]} (tolerance {continuity_tolerance} rad)"
        )
    return problems


def check_trajectory_arrays(
    name: str, traj: TimedTrajectory, limits: JointLimits, position_tolerance: float = 1e-6
) -> list[str]:
    """Shape, finiteness, time and limit checks of one trajectory (see :func:`check_segment`)."""
    times = np.asarray(traj.times, dtype=float)
    arrays = {k: np.asarray(getattr(traj, k), dtype=float) for k in ("qpos", "qvel", "qacc")}
    n = len(times)
    if times.ndim != 1 or n < 1:
        return [f"{name}: times must be a non-empty 1-D array, got shape {times.shape}"]
    shape_problems = [
        f"{name}: {k} must have shape ({n}, {PANDA_DOF}), got {a.shape}"
        for k, a in arrays.items()
        if a.shape != (n, PANDA_DOF)
    ]
    if shape_problems:
        return shape_problems
    for key, values in {"times": times, **arrays}.items():
        if not np.all(np.isfinite(values)):
            index = int(np.argwhere(~np.isfinite(values))[0][0])
            return [f"{name}: {key} has a non-finite value at sample {index}"]
    problems = []
    if abs(times[0]) > 1e-9:
        problems.append(f"{name}: times must start at 0, got {times[0]}")
    if n > 1 and not np.all(np.diff(times) > 0):
        index = int(np.argwhere(np.diff(times) <= 0)[0][0]) + 1
        problems.append(f"{name}: times must increase, sample {index} does not")
    qpos = arrays["qpos"]
    problems += _limit_problems(name, "position", qpos, limits, position_tolerance)
    problems += _velocity_problems(name, arrays["qvel"], limits.velocity * (1 + 1e-6), limits)
    if n > 1 and not problems:
        fd = np.diff(qpos, axis=0) / np.diff(times)[:, None]
        problems += _velocity_problems(
            name, fd, limits.velocity * (1 + 1e-3), limits, "finite-difference velocity"
        )
    return problems


def _limit_problems(
    name: str, what: str, qpos: np.ndarray, limits: JointLimits, tol: float
) -> list[str]:
    problems = []
    for side, bound, bad in (
        ("below its lower", limits.lower, qpos < limits.lower - tol),
        ("above its upper", limits.upper, qpos > limits.upper + tol),
    ):
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            problems.append(
                f"{name}: sample {i}: {limits.names[j]} {what} {qpos[i, j]:.4f} rad is {side}"
                f" limit {bound[j]:.4f} rad ({int(bad.sum())} sample(s) out of limits)"
            )
    return problems


def _velocity_problems(
    name: str,
    qvel: np.ndarray,
    bound: np.ndarray,
    limits: JointLimits,
    what: str = "velocity",
) -> list[str]:
    bad = np.abs(qvel) > bound
    if not bad.any():
        return []
    i, j = (int(v) for v in np.argwhere(bad)[0])
    return [
        f"{name}: sample {i}: {limits.names[j]} {what} {qvel[i, j]:.4f} rad/s exceeds its"
        f" limit {limits.velocity[j]:.4f} rad/s"
    ]


def resample(traj: TimedTrajectory, dt: float) -> np.ndarray:
    """Joint targets of a trajectory at a driver's control period.

    Target ``k`` is where the arm should be at time ``(k + 1) * dt``: the command sent at the
    start of control step ``k``. The last target is the trajectory's last sample. Between
    samples the positions are cubic Hermite splines through ``qpos`` with slopes ``qvel``.

    Args:
        traj: The timed trajectory.
        dt: The control period (s).

    Returns:
        ``(K, 7)`` joint targets, ``K = ceil(duration / dt)`` (1 for a single sample).
    """
    qpos = np.asarray(traj.qpos, dtype=float)
    qvel = np.asarray(traj.qvel, dtype=float)
    steps, intervals = control_intervals(traj.times, dt)
    if intervals is None:
        return np.repeat(qpos[:1], steps, axis=0)
    i, h, s = intervals
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    out = h00 * qpos[i] + h10 * h * qvel[i] + h01 * qpos[i + 1] + h11 * h * qvel[i + 1]
    out[-1] = qpos[-1]
    return out


def control_intervals(times, dt: float) -> tuple[int, tuple | None]:
    """The control steps of a trajectory sampled at ``times`` and where each target falls.

    Target ``k`` is at ``(k + 1) * dt`` after the first sample, the last one at the last
    sample.

    Returns:
        ``(K, (i, h, s))``: ``K = ceil(duration / dt)`` targets (at least 1); for each, the
        sample interval ``i`` it falls in, that interval's length ``h`` and the fraction ``s``
        of it elapsed (both ``(K, 1)``); ``(K, None)`` for a single sample.
    """
    times = np.asarray(times, dtype=float)
    steps = max(1, int(np.ceil((times[-1] - times[0]) / dt - 1e-9)))
    if len(times) == 1:
        return steps, None
    t = np.minimum(times[0] + dt * np.arange(1, steps + 1), times[-1])
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    h = (times[i + 1] - times[i])[:, None]
    return steps, (i, h, (t - times[i])[:, None] / h)


def command_stream_problems(
    name: str,
    commands: np.ndarray,
    previous: np.ndarray,
    limits: JointLimits,
    jerk: np.ndarray,
    period: float,
    *,
    finished: bool = True,
) -> list[str]:
    """Joint position, velocity, acceleration and jerk limits of a stream of joint commands.

    The velocities, accelerations and jerks are the finite differences a Franka takes of what
    it receives, one command per ``period``: from the three commands before the stream
    (``previous``; at rest, three copies of the pose it starts from) through the stream and,
    when the stream ends a motion, three copies of its last command (the arm holds it, at rest).

    Args:
        name: The segment's name (every message starts with it).
        commands: ``(K, 7)`` joint commands (rad).
        previous: ``(3, 7)`` the commands before them, oldest first.
        limits: Position, velocity and acceleration limits (``limits.acceleration``).
        jerk: ``(7,)`` jerk limits (rad/s^3).
        period: Seconds per command.
        finished: The stream ends the motion (the arm comes to rest at its last command).

    Returns:
        At most one message per kind (the first offending command); empty when it is fine.
    """
    commands = np.asarray(commands, dtype=float).reshape(-1, PANDA_DOF)
    if not len(commands):
        return []
    tail = np.repeat(commands[-1:], 3 if finished else 0, axis=0)
    path = np.vstack([np.asarray(previous, dtype=float).reshape(3, PANDA_DOF), commands, tail])
    vel = np.diff(path, axis=0) / period  # vel[k] belongs to command k - 2
    acc = np.diff(vel, axis=0) / period  # acc[k] to command k - 1
    jrk = np.diff(acc, axis=0) / period  # jrk[k] to command k
    problems = []
    outside = (commands < limits.lower) | (commands > limits.upper)
    if outside.any():
        i, j = (int(v) for v in np.argwhere(outside)[0])
        problems.append(
            f"{name}: command {i}: {limits.names[j]} = {commands[i, j]:.4f} rad is outside"
            f" [{limits.lower[j]:.4f}, {limits.upper[j]:.4f}]"
        )
    n = len(commands)
    for what, values, bound, unit, shift in (
        ("velocity", vel, limits.velocity, "rad/s", 2),
        ("acceleration", acc, limits.acceleration, "rad/s^2", 1),
        ("jerk", jrk, np.asarray(jerk, dtype=float), "rad/s^3", 0),
    ):
        bad = np.abs(values) > bound
        if bad.any():
            k, j = (int(v) for v in np.argwhere(bad)[0])
            i = k - shift
            at = f"command {i}" if 0 <= i < n else "the stop after the last command"
            if i < 0:
                at = "command 0 (from the pose before it)"
            problems.append(
                f"{name}: {at}: {limits.names[j]} {what} {values[k, j]:.2f} {unit} exceeds"
                f" {bound[j]:.2f} {unit}"
            )
    return problems
