"""The ``franka`` driver: a real Franka Panda over ``pylibfranka`` (optional extra).

Nothing reaches the arm before the whole segment has been checked: the trajectory (shapes,
finite numbers, joint and velocity limits), then the exact commands that will be streamed at
the robot's control period (joint limits, velocities and accelerations by finite differences
from the measured start, the TCP inside a workspace box through a forward-kinematics callback,
and collision checks: a callback, and the executor's planner, whose world holds the scene's
obstacles, once :meth:`FrankaDriver.use_planner` has handed it over). Commands go through an
injected connection object (:class:`FrankaConnection`); :class:`PylibfrankaConnection` speaks
to a real arm and :class:`FakeFranka` is a documented test double with the same interface. A
guarded segment reads the robot's estimated external force and, past its threshold, decelerates
to a stop and holds. Any error mid-motion stops the arm and reports the segment and its stage;
the driver then refuses further segments until it is started again.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from robot.drivers.base import (
    Driver,
    DriverError,
    DriverUnavailable,
    JointLimits,
    SegmentResult,
    check_segment,
    panda_limits,
    resample,
    stage_of,
)
from robot.timing import PANDA_ACC_LIMITS
from robot.trajectory import GRIPPER_OPEN, PANDA_DOF, Segment

EXTRA_HINT = "pip install 'simify[franka]' (or pip install pylibfranka)"
#: Joint acceleration limits of the Panda (rad/s^2), from Franka's datasheet.
ACCELERATION_LIMITS = np.asarray(PANDA_ACC_LIMITS, dtype=float)
#: Default TCP workspace box (m) in the scene's world frame (table top at z = 0).
DEFAULT_WORKSPACE = ((-0.9, -0.7, -0.02), (0.7, 0.7, 0.9))

#: ``q (7,) -> TCP position (3,), pose (7,) or 4x4 transform`` in the workspace's frame.
ForwardKinematics = Callable[[np.ndarray], np.ndarray]
#: ``(qpos (N, 7), segment) -> (N,) bool``, True where the arm would be in collision.
CollisionCheck = Callable[[np.ndarray, Segment], Any]


def planner_checks(planner: Any) -> dict[str, Any]:
    """The ``fk`` and ``collision_check`` callbacks of :class:`FrankaDriver` from a planner.

    Args:
        planner: A :class:`robot.planning.Planner` (anything with ``fk(q)`` and
            ``collisions(q)``) whose world holds the scene's obstacles.

    Returns:
        ``{"fk": ..., "collision_check": ...}``; the planned contact of the guarded descent
        is allowed, any other collision is not (a guarded approach is checked: its guard is
        for an object that is not where it was perceived).
    """

    def collision_check(qs: np.ndarray, segment: Segment) -> np.ndarray:
        if segment.guarded and segment.name == "descent":  # planned to end in a contact
            return np.zeros(len(qs), dtype=bool)
        return np.array([bool(planner.collisions(q)) for q in qs])

    return {"fk": planner.fk, "collision_check": collision_check}


def import_pylibfranka() -> Any:
    """Import ``pylibfranka`` or raise :class:`DriverUnavailable` naming the extra."""
    try:
        return importlib.import_module("pylibfranka")
    except ImportError as exc:
        raise DriverUnavailable(
            f"the franka driver needs the optional package pylibfranka: {EXTRA_HINT}"
        ) from exc


@dataclass
class FrankaState:
    """What the driver reads from the arm once per control period.

    Attributes:
        q: ``(7,)`` measured joint positions (rad).
        dq: ``(7,)`` measured joint velocities (rad/s).
        external_force: ``(3,)`` estimated external force on the end effector (N).
    """

    q: np.ndarray
    dq: np.ndarray = field(default_factory=lambda: np.zeros(PANDA_DOF))
    external_force: np.ndarray = field(default_factory=lambda: np.zeros(3))


class FrankaConnection(Protocol):
    """What the driver needs of an arm.

    One motion: ``begin_motion``, then per control period ``read_state`` followed by
    ``send_joint_positions``, the last with ``finished=True``.
    """

    control_period: float

    def read_state(self) -> FrankaState:
        """The current state (inside a motion: waits for the next control period)."""

    def begin_motion(self) -> None:
        """Start streaming joint positions."""

    def send_joint_positions(self, q: np.ndarray, finished: bool = False) -> None:
        """Command joint positions for this control period."""

    def move_gripper(self, width: float) -> float:
        """Move the gripper to an opening (m), grasping when closing; returns the opening."""

    def stop(self) -> None:
        """Stop any motion now; the arm holds where it is."""

    def close(self) -> None:
        """Close the connection."""


class PylibfrankaConnection:
    """A :class:`FrankaConnection` over ``pylibfranka`` (a real arm; untested here).

    Args:
        host: The robot's FCI address.
        gripper: Connect to the Franka Hand too.
        realtime: Enforce a real-time kernel (``RealtimeConfig.kEnforce``).
        controller_mode: ``pylibfranka.ControllerMode`` member for joint position control.
        gripper_speed: Finger speed (m/s).
        grasp_force: Grasp force when closing (N).
    """

    control_period = 0.001

    def __init__(
        self,
        host: str,
        gripper: bool = True,
        realtime: bool = False,
        controller_mode: str = "JointImpedance",
        gripper_speed: float = 0.05,
        grasp_force: float = 20.0,
    ):
        self._lib = import_pylibfranka()
        config = self._lib.RealtimeConfig
        self._robot = self._lib.Robot(host, config.kEnforce if realtime else config.kIgnore)
        self._gripper = self._lib.Gripper(host) if gripper else None
        self._mode = getattr(self._lib.ControllerMode, controller_mode)
        self._control = None
        self.gripper_speed = gripper_speed
        self.grasp_force = grasp_force

    def read_state(self) -> FrankaState:
        """See :class:`FrankaConnection`."""
        if self._control is not None:
            state, _ = self._control.readOnce()
        else:
            state = self._robot.read_once()
        return FrankaState(
            q=np.asarray(state.q, dtype=float),
            dq=np.asarray(state.dq, dtype=float),
            external_force=np.asarray(state.O_F_ext_hat_K, dtype=float)[:3],
        )

    def begin_motion(self) -> None:
        """See :class:`FrankaConnection`."""
        self._control = self._robot.start_joint_position_control(self._mode)

    def send_joint_positions(self, q: np.ndarray, finished: bool = False) -> None:
        """See :class:`FrankaConnection`."""
        if self._control is None:
            raise DriverError("no motion in progress: begin_motion() first")
        command = self._lib.JointPositions([float(v) for v in q])
        command.motion_finished = bool(finished)
        self._control.writeOnce(command)
        if finished:
            self._control = None

    def move_gripper(self, width: float) -> float:
        """See :class:`FrankaConnection`."""
        if self._gripper is None:
            raise DriverError("no gripper connection (gripper=False)")
        if width <= 1e-3:  # closing: grasp whatever lies between the fingers
            self._gripper.grasp(0.0, self.gripper_speed, self.grasp_force, 0.005, GRIPPER_OPEN)
        else:
            self._gripper.move(float(width), self.gripper_speed)
        return float(self._gripper.read_once().width)

    def stop(self) -> None:
        """See :class:`FrankaConnection`."""
        self._control = None
        self._robot.stop()

    def close(self) -> None:
        """See :class:`FrankaConnection`."""
        self._control = None
        self._robot = None
        self._gripper = None


class FakeFranka:
    """A test double for :class:`FrankaConnection`: it follows every command exactly.

    Args:
        q: Start joint positions.
        control_period: Seconds per command.
        fail_at: Raise ``RuntimeError`` when asked to send command number ``fail_at``
            (counted over the fake's lifetime, from 0): an injected mid-motion fault.
        force: Optional ``q -> (3,)`` external force (N), to exercise force guards.

    Attributes:
        commands: Every joint command received, in order.
        finished: The ``finished`` flag of each command.
        gripper_commands: Every gripper opening received.
        motions: How many motions were begun.
        stopped: Whether :meth:`stop` was called.
    """

    def __init__(
        self,
        q: np.ndarray,
        control_period: float = 0.001,
        fail_at: int | None = None,
        force: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        self.q = np.asarray(q, dtype=float).copy()
        self.control_period = control_period
        self.fail_at = fail_at
        self.force = force
        self.width = GRIPPER_OPEN
        self.commands: list[np.ndarray] = []
        self.finished: list[bool] = []
        self.gripper_commands: list[float] = []
        self.motions = 0
        self.stopped = False
        self._active = False

    def read_state(self) -> FrankaState:
        """See :class:`FrankaConnection`."""
        force = np.zeros(3) if self.force is None else np.asarray(self.force(self.q), float)
        return FrankaState(q=self.q.copy(), external_force=force)

    def begin_motion(self) -> None:
        """See :class:`FrankaConnection`."""
        self.motions += 1
        self._active = True

    def send_joint_positions(self, q: np.ndarray, finished: bool = False) -> None:
        """See :class:`FrankaConnection`."""
        if not self._active:
            raise RuntimeError("command outside a motion")
        if self.fail_at is not None and len(self.commands) == self.fail_at:
            raise RuntimeError("communication_constraints_violation (injected fault)")
        self.commands.append(np.asarray(q, dtype=float).copy())
        self.finished.append(bool(finished))
        self.q = self.commands[-1].copy()
        self._active = not finished

    def move_gripper(self, width: float) -> float:
        """See :class:`FrankaConnection`."""
        self.gripper_commands.append(float(width))
        self.width = float(width)
        return self.width

    def stop(self) -> None:
        """See :class:`FrankaConnection`."""
        self.stopped = True
        self._active = False

    def close(self) -> None:
        """See :class:`FrankaConnection`."""


class CommandCheckError(DriverError):
    """A segment's commands failed a check before anything was sent."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("; ".join(problems))


class FrankaDriver(Driver):
    """Executes segments on a Franka Panda.

    Args:
        connection: An object with the :class:`FrankaConnection` interface; without one,
            ``host`` opens a :class:`PylibfrankaConnection` (needs the ``franka`` extra).
        host: The robot's FCI address when no connection is given.
        fk: Forward kinematics of the TCP for the workspace check; default the planner's.
        collision_check: Collision check of configurations; for a guarded segment it should
            allow the contact the segment is planned to make. A planner's check (see
            :meth:`use_planner`) runs as well: a command is refused if either finds a collision.
        planner: A :class:`robot.planning.Planner` whose world holds the obstacles (the
            executor hands over its own through :meth:`use_planner`). Without a planner, both
            ``fk`` and ``collision_check`` are required before :meth:`start`.
        workspace: ``(low, high)`` corners of the box the TCP must stay in (m).
        pose_estimator: ``name -> pose`` callback (e.g. an RGB-D frame registered against the
            scene's meshes) for :meth:`object_pose`.
        limits: Joint limits (the Panda's URDF limits by default).
        acceleration_limits: ``(7,)`` joint acceleration limits (rad/s^2).
        start_tolerance: Largest distance between the measured arm and a trajectory's first
            sample (rad); smaller gaps are blended out over ``blend_time``.
        blend_time: Seconds over which a start gap is blended out.
        max_tracking_error: Stop when the arm lags its command by more than this (rad).
        stop_time: Deceleration time of a guarded stop (s).
        check_period: Longest time between two workspace or collision checks (s).
    """

    name = "franka"

    def __init__(
        self,
        connection: FrankaConnection | None = None,
        host: str | None = None,
        fk: ForwardKinematics | None = None,
        collision_check: CollisionCheck | None = None,
        planner: Any = None,
        workspace: tuple = DEFAULT_WORKSPACE,
        pose_estimator: Callable[[str], np.ndarray] | None = None,
        limits: JointLimits | None = None,
        acceleration_limits: np.ndarray = ACCELERATION_LIMITS,
        start_tolerance: float = 2e-3,
        blend_time: float = 0.2,
        max_tracking_error: float = 0.05,
        stop_time: float = 0.1,
        check_period: float = 0.01,
    ):
        if connection is None:
            import_pylibfranka()  # a clear error naming the extra before anything else
            if host is None:
                raise DriverError("the franka driver needs host= (the FCI address) or connection=")
            connection = PylibfrankaConnection(host)
        self.connection = connection
        self.fk = fk
        self.collision_check = collision_check
        self.planner = planner
        self.workspace = tuple(np.asarray(c, dtype=float) for c in workspace)
        self.pose_estimator = pose_estimator
        self.limits = limits or panda_limits()
        self.acceleration_limits = np.asarray(acceleration_limits, dtype=float)
        self.start_tolerance = float(start_tolerance)
        self.blend_time = float(blend_time)
        self.max_tracking_error = float(max_tracking_error)
        self.stop_time = float(stop_time)
        self.check_period = float(check_period)
        self.scene: Any = None
        self._started = False
        self._fault: str | None = None

    # ------------------------------------------------------------------ lifecycle
    def use_planner(self, planner: Any) -> None:
        """Check every command against ``planner``'s world too (see :meth:`Driver.use_planner`).

        Args:
            planner: A :class:`robot.planning.Planner`: its ``fk`` serves the workspace check
                when no ``fk`` was given, its ``collisions`` the collision check.
        """
        self.planner = planner

    def _checks(self) -> tuple[ForwardKinematics, list[CollisionCheck]]:
        """The forward kinematics and every collision check a command must pass."""
        checks = [self.collision_check] if self.collision_check is not None else []
        fk = self.fk
        if self.planner is not None:
            planned = planner_checks(self.planner)
            checks.append(planned["collision_check"])
            fk = fk or planned["fk"]
        if fk is None or not checks:
            raise DriverError(
                "the franka driver needs fk= (TCP forward kinematics, for the workspace check)"
                " and collision_check= callbacks, or a planner (planner= or use_planner()):"
                " nothing is sent unchecked"
            )
        return fk, checks

    def start(self, scene: Any, q_start: np.ndarray) -> None:
        """Check that the arm is at ``q_start`` and clear any earlier fault.

        Raises:
            DriverError: The arm is elsewhere, or there is nothing to check commands with.
        """
        self._checks()
        q = np.asarray(q_start, dtype=float)
        measured = self.connection.read_state().q
        gap = float(np.abs(measured - q).max())
        if gap > self.start_tolerance:
            raise DriverError(
                f"the arm is {gap:.4f} rad away from q_start (tolerance {self.start_tolerance})"
            )
        self.scene = scene
        self._started = True
        self._fault = None

    def close(self) -> None:
        """Close the connection."""
        if self.connection is not None:
            self.connection.close()
        self._started = False

    def object_pose(self, name: str) -> np.ndarray:
        """The pose from the pose estimator."""
        if self.pose_estimator is None:
            raise DriverError("the franka driver needs pose_estimator= to know object poses")
        return np.asarray(self.pose_estimator(name), dtype=float)

    # ------------------------------------------------------------------ checks
    def commands_for(self, segment: Segment, q_now: np.ndarray) -> np.ndarray:
        """The exact joint commands a segment streams from ``q_now``, after every check.

        Raises:
            CommandCheckError: A check failed; nothing must be sent.
        """
        problems = check_segment(segment, self.limits, q_now, self.start_tolerance)
        if problems:
            raise CommandCheckError(problems)
        traj = segment.trajectory
        if traj is None:
            return np.zeros((0, PANDA_DOF))
        period = self.connection.control_period
        commands = resample(traj, period)
        gap = np.asarray(q_now, dtype=float) - np.asarray(traj.qpos[0], dtype=float)
        t = period * np.arange(1, len(commands) + 1)
        s = np.clip(t / max(self.blend_time, period), 0.0, 1.0)
        commands = commands + (1 - (3 * s**2 - 2 * s**3))[:, None] * gap  # blend out the gap
        self._check_commands(segment.name, commands, np.asarray(q_now, dtype=float), period)
        self._check_space(segment, commands, period)
        return commands

    def _check_commands(
        self, name: str, commands: np.ndarray, q_now: np.ndarray, period: float
    ) -> None:
        lim = self.limits
        problems = []
        low = commands < lim.lower
        high = commands > lim.upper
        if (low | high).any():
            i, j = (int(v) for v in np.argwhere(low | high)[0])
            problems.append(
                f"{name}: command {i}: {lim.names[j]} = {commands[i, j]:.4f} rad is outside"
                f" [{lim.lower[j]:.4f}, {lim.upper[j]:.4f}]"
            )
        path = np.vstack([q_now, commands])
        vel = np.diff(path, axis=0) / period
        fast = np.abs(vel) > lim.velocity
        if fast.any():
            i, j = (int(v) for v in np.argwhere(fast)[0])
            problems.append(
                f"{name}: command {i}: {lim.names[j]} velocity {vel[i, j]:.3f} rad/s exceeds"
                f" {lim.velocity[j]:.3f} rad/s"
            )
        acc = np.diff(np.vstack([np.zeros(PANDA_DOF), vel, np.zeros(PANDA_DOF)]), axis=0)
        acc /= period
        hard = np.abs(acc) > self.acceleration_limits
        if hard.any():
            i, j = (int(v) for v in np.argwhere(hard)[0])
            problems.append(
                f"{name}: command {i}: {lim.names[j]} acceleration {acc[i, j]:.2f} rad/s^2"
                f" exceeds {self.acceleration_limits[j]:.2f} rad/s^2 (starting or ending at rest)"
            )
        if problems:
            raise CommandCheckError(problems)

    def _check_space(self, segment: Segment, commands: np.ndarray, period: float) -> None:
        fk, collision_checks = self._checks()
        stride = max(1, int(round(self.check_period / period)))
        index = np.unique(np.append(np.arange(0, len(commands), stride), len(commands) - 1))
        low, high = self.workspace
        for i in index:
            tcp = np.asarray(fk(commands[i]), dtype=float)
            p = tcp[:3, 3] if tcp.shape == (4, 4) else tcp.reshape(-1)[:3]
            if np.any(p < low) or np.any(p > high):
                raise CommandCheckError(
                    [
                        f"{segment.name}: command {i}: TCP at {np.round(p, 3).tolist()} m leaves"
                        f" the workspace box {low.tolist()} .. {high.tolist()}"
                    ]
                )
        for check in collision_checks:
            hits = np.asarray(check(commands[index], segment), dtype=bool)
            if hits.shape != index.shape:
                raise CommandCheckError(
                    [f"{segment.name}: a collision check returned shape {hits.shape},"
                     f" not {index.shape}"]
                )  # fmt: skip
            if hits.any():
                i = int(index[np.argmax(hits)])
                what = self._collision_names(commands[i], check)
                raise CommandCheckError(
                    [f"{segment.name}: command {i}: the arm would be in collision{what}"]
                )

    def _collision_names(self, q: np.ndarray, check: CollisionCheck) -> str:
        """`` (a-b, ...)``: the colliding pairs the planner names, when the planner found them."""
        if self.planner is None or check is self.collision_check:
            return ""
        pairs = self.planner.collisions(q)
        return f" ({', '.join(pairs)})" if pairs else ""

    # ------------------------------------------------------------------ execution
    def execute(self, segment: Segment) -> SegmentResult:
        """Check a segment completely, then stream it (see :class:`Driver`)."""
        if not self._started:
            raise DriverError("the franka driver is not started: call start(scene, q_start)")
        where = f"segment {segment.name!r} (stage {stage_of(segment.name)})"
        if self._fault is not None:
            q = self._safe_q()
            return SegmentResult(segment.name, "error", q, reason=f"refused: {self._fault}")
        try:
            q_now = self.connection.read_state().q
            commands = self.commands_for(segment, q_now)
        except CommandCheckError as exc:
            reason = f"{where}: refused before sending anything: {exc}"
            return SegmentResult(segment.name, "error", self._safe_q(), reason=reason)
        except Exception as exc:  # a failed read: nothing was sent
            return self._fail(segment, f"{where}: reading the arm failed: {exc}", 0.0, 0.0)
        try:
            return self._stream(segment, commands, where)
        except Exception as exc:  # any fault mid-motion stops the arm
            return self._fail(segment, f"{where}: error mid-motion: {exc}", 0.0, 0.0)

    def _stream(self, segment: Segment, commands: np.ndarray, where: str) -> SegmentResult:
        conn, period = self.connection, self.connection.control_period
        max_force, sent = 0.0, 0
        if len(commands):
            baseline = conn.read_state().external_force
            conn.begin_motion()
            previous = commands[0]
            for k, q in enumerate(commands):
                try:
                    state = conn.read_state()
                    lag = float(np.abs(state.q - previous).max()) if k else 0.0
                    if lag > self.max_tracking_error:
                        raise DriverError(f"the arm lags its command by {lag:.3f} rad")
                    force = float(np.linalg.norm(state.external_force - baseline))
                    max_force = max(max_force, force)
                    if segment.guarded and force > segment.force_threshold:
                        velocity = (previous - commands[k - 2]) / period if k > 1 else 0 * q
                        self._decelerate(previous, velocity)
                        progress = k / len(commands)
                        reason = f"contact: {force:.1f} N > {segment.force_threshold:.1f} N"
                        return SegmentResult(
                            segment.name,
                            "stopped",
                            conn.read_state().q,
                            max_force,
                            reason=reason,
                            time=k * period,
                            progress=progress,
                        )
                    conn.send_joint_positions(q, finished=k == len(commands) - 1)
                    previous, sent = q, k + 1
                except Exception as exc:  # a fault in the loop: stop and report
                    reason = f"{where}: error mid-motion at command {sent}/{len(commands)}: {exc}"
                    return self._fail(segment, reason, max_force, sent * period)
        gripper = None
        if segment.gripper is not None:
            gripper = conn.move_gripper(float(segment.gripper))
        reason = "guarded segment ended without contact" if segment.guarded else ""
        q_end = conn.read_state().q
        return SegmentResult(
            segment.name, "reached", q_end, max_force, gripper, reason, len(commands) * period
        )

    def _decelerate(self, q: np.ndarray, velocity: np.ndarray) -> None:
        """Ramp the commanded velocity down to zero over ``stop_time`` and end the motion."""
        conn, period = self.connection, self.connection.control_period
        steps = max(1, int(round(self.stop_time / period)))
        t = period * np.arange(1, steps + 1)
        ramp = q + velocity * (t - t**2 / (2 * self.stop_time))[:, None]
        ramp = np.clip(ramp, self.limits.lower, self.limits.upper)
        for i, target in enumerate(ramp):
            conn.read_state()
            conn.send_joint_positions(target, finished=i == steps - 1)

    def _fail(
        self, segment: Segment, reason: str, max_force: float, elapsed: float
    ) -> SegmentResult:
        try:
            self.connection.stop()
        except Exception as exc:  # report both faults
            reason += f"; stopping failed too: {exc}"
        self._fault = reason
        total = segment.trajectory.duration if segment.trajectory is not None else 0.0
        progress = min(1.0, elapsed / total) if total else 0.0
        return SegmentResult(
            segment.name, "error", self._safe_q(), max_force, None, reason, elapsed, progress
        )

    def _safe_q(self) -> np.ndarray:
        try:
            return np.asarray(self.connection.read_state().q, dtype=float)
        except Exception:  # the connection may be gone
            return np.full(PANDA_DOF, np.nan)
