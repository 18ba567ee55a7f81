"""The ``franka`` driver: a real Franka Panda over ``pylibfranka`` (optional extra).

Nothing reaches the arm before the whole segment has been checked: the trajectory (shapes,
finite numbers, joint and velocity limits), then the exact commands that will be streamed at
the robot's control period. Those are the trajectory resampled by quintic interpolation and
jerk-limited by a moving average (:mod:`robot.drivers.command_stream`), and every one of them
is checked as the robot checks what it receives: joint positions, and the finite-difference
velocities, accelerations and jerks from the commanded start at rest to the stop at rest
(:func:`robot.drivers.base.command_stream_problems`, Franka's published limits). The TCP must
stay inside a workspace box (a forward-kinematics callback) and the arm out of collision (a
callback, and the executor's planner, whose world holds the scene's obstacles, with the object
the hand carries: :mod:`robot.drivers.space_checks`), both checked at commands chosen so that
no point of the arm moves more than ``sweep_tolerance`` between two checks. Commands go through
an injected connection object (:class:`FrankaConnection`); :class:`PylibfrankaConnection` speaks
to a real arm, :class:`FakeFranka` is a trivial test double with the same interface, and
:mod:`robot.drivers.fake_franka` a simulated arm that checks what it receives as libfranka does.
A guarded segment reads the robot's estimated external force and, past its threshold, brakes
to rest along its direction of motion within the velocity, acceleration and jerk limits (the
braking commands are checked like any others) and holds. Any error mid-motion stops the arm
and reports the segment and its stage; the driver then refuses further segments until it is
started again.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from robot.drivers.base import (
    PANDA_JERK_LIMITS,
    Driver,
    DriverError,
    JointLimits,
    SegmentResult,
    check_segment,
    command_stream_problems,
    panda_limits,
    stage_of,
)
from robot.drivers.command_stream import CommandStream, smoothing_window
from robot.drivers.franka_connection import (  # noqa: F401  (re-exported)
    EXTRA_HINT,
    CollisionBehavior,
    FakeFranka,
    FrankaConnection,
    FrankaState,
    PylibfrankaConnection,
    import_pylibfranka,
)
from robot.drivers.space_checks import (
    CARRYING,
    PlannerChecks,
    check_indices,
    find_carried,
    reach,
    tcp_position,
)
from robot.timing import PANDA_ACC_LIMITS
from robot.trajectory import PANDA_DOF, Segment

#: Joint acceleration limits of the Panda (rad/s^2), from Franka's datasheet.
ACCELERATION_LIMITS = np.asarray(PANDA_ACC_LIMITS, dtype=float)
#: Joint jerk limits of the Panda (rad/s^3), from Franka's datasheet.
JERK_LIMITS = np.asarray(PANDA_JERK_LIMITS, dtype=float)
#: How far inside the workspace box's checked margin the planner keeps the TCP (m): the timed
#: commands between a path's waypoints stray a few millimetres from its checked edges.
PLANNER_SLACK = 0.01
#: Default TCP workspace box (m) in the scene's world frame (table top at z = 0).
DEFAULT_WORKSPACE = ((-0.9, -0.7, -0.02), (0.7, 0.7, 0.9))
#: A gripper command at most this wide (m) closes the hand; a measured opening wider than
#: :data:`HELD_WIDTH` after it means something is held.
CLOSED = 1e-3
HELD_WIDTH = 2e-3
#: A command within this of the pose the arm holds (rad, every joint) does not move it.
STILL = 1e-6
#: The arm's reflex force (N along each axis) the driver sets: well above the executor's
#: guards (10 N descents, 30 N approaches), so that a guard stops its segment first.
REFLEX_FORCE = 60.0
#: A guard's threshold may be at most this share of the reflex force: a contact's force keeps
#: rising while the arm brakes (libfranka's examples' 20 N reflex stopped 10 N descents).
GUARD_SHARE = 2.0 / 3.0

DEFAULT_SWEEP_TOLERANCE = 0.005  # m; see FrankaDriver's sweep_tolerance


def planner_tcp_box(
    workspace=DEFAULT_WORKSPACE, sweep_tolerance: float = DEFAULT_SWEEP_TOLERANCE
) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)``: where the driver's planner keeps the TCP (world frame, m).

    The workspace box less the sweep tolerance the driver checks the TCP against and
    :data:`PLANNER_SLACK`, so that a plan is not refused at the box's edge. The feasibility
    check of a plan for this driver plans inside the same box.
    """
    margin = float(sweep_tolerance) + PLANNER_SLACK
    low, high = (np.asarray(c, dtype=float) for c in workspace)
    return low + margin, high - margin


#: ``q (7,) -> TCP position (3,), pose (7,) or 4x4 transform`` in the workspace's frame.
ForwardKinematics = Callable[[np.ndarray], np.ndarray]
#: ``(qpos (N, 7), segment) -> (N,) bool``, True where the arm would be in collision.
CollisionCheck = Callable[[np.ndarray, Segment], Any]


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
            scene's meshes) for :meth:`object_pose`; also how the driver finds the object the
            hand holds after a grasp (to collision-check it).
        limits: Joint limits (the Panda's URDF limits by default).
        acceleration_limits: ``(7,)`` joint acceleration limits (rad/s^2).
        jerk_limits: ``(7,)`` joint jerk limits (rad/s^3).
        start_tolerance: Largest distance between the commanded arm and a trajectory's first
            sample (rad); smaller gaps are blended out over ``blend_time``.
        blend_time: Seconds over which a start gap is blended out.
        max_tracking_error: Stop when the arm lags its command by more than this (rad).
        stop_time: Shortest braking time of a guarded stop (s); longer where the limits need.
        check_period: Longest time between two workspace or collision checks (s).
        sweep_tolerance: Largest distance any point of the arm (or a held object) may move
            between two checked commands (m); see :mod:`robot.drivers.space_checks`.
        smoothing_window: Moving-average length (commands); None: the shortest that holds the
            jerk limits (:func:`~robot.drivers.command_stream.smoothing_window`); 1: none.
        brake_fraction: Fraction of the acceleration limits a guarded stop brakes with.
        contact_allowance: The guarded descent's last this many metres (TCP distance to its
            planned end) are not collision-checked: it is planned to meet the support there.
        reflex_force: The arm's reflex force along each axis (N), set by :meth:`start`
            (libfranka's example torque and wrench thresholds scaled to it); a guarded
            segment's threshold must stay under :data:`GUARD_SHARE` of it.
        ceiling: A height (world z, m) no link may be planned above (a cell's roof, a camera
            mount); it binds every link, so it is not the workspace box's top, which binds the
            TCP only (a ceiling there kept a lying can's high release out of reach in 8 of 10
            Dominoes rehearsals). None: no ceiling.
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
        jerk_limits: np.ndarray = JERK_LIMITS,
        start_tolerance: float = 2e-3,
        blend_time: float = 0.2,
        max_tracking_error: float = 0.05,
        stop_time: float = 0.1,
        check_period: float = 0.01,
        sweep_tolerance: float = DEFAULT_SWEEP_TOLERANCE,
        smoothing_window: int | None = None,
        brake_fraction: float = 0.9,
        contact_allowance: float = 0.015,
        reflex_force: float = REFLEX_FORCE,
        ceiling: float | None = None,
    ):
        if connection is None:
            import_pylibfranka()  # a clear error naming the extra before anything else
            if host is None:
                raise DriverError("the franka driver needs host= (the FCI address) or connection=")
            connection = PylibfrankaConnection(host)
        self.connection = connection
        self.fk = fk
        self.collision_check = collision_check
        self.workspace = tuple(np.asarray(c, dtype=float) for c in workspace)
        self.ceiling = None if ceiling is None else float(ceiling)
        self.planner = None
        self.pose_estimator = pose_estimator
        acc = np.asarray(acceleration_limits, dtype=float).reshape(PANDA_DOF)
        self.limits = replace(limits or panda_limits(), acceleration=acc)
        self.jerk_limits = np.asarray(jerk_limits, dtype=float).reshape(PANDA_DOF)
        self.start_tolerance = float(start_tolerance)
        self.blend_time = float(blend_time)
        self.max_tracking_error = float(max_tracking_error)
        self.stop_time = float(stop_time)
        self.check_period = float(check_period)
        self.sweep_tolerance = float(sweep_tolerance)
        period = connection.control_period
        self.window = int(smoothing_window or self._default_window(period))
        self.brake_fraction = float(brake_fraction)
        self.contact_allowance = float(contact_allowance)
        self.collision_behavior = CollisionBehavior.scaled(reflex_force)
        if planner is not None:  # last: it reads the workspace and the sweep tolerance
            self.use_planner(planner)
        self.scene: Any = None
        self._started = False
        self._fault: str | None = None
        self._planner_checks: PlannerChecks | None = None

    def _default_window(self, period: float) -> int:
        return smoothing_window(self.limits.acceleration, self.jerk_limits, period)

    # ------------------------------------------------------------------ lifecycle
    def use_planner(self, planner: Any) -> None:
        """Check every command against ``planner``'s world too (see :meth:`Driver.use_planner`).

        Args:
            planner: A :class:`robot.planning.Planner`: its ``fk`` serves the workspace check
                when no ``fk`` was given, its ``collisions`` the collision check. The planner
                then keeps the TCP inside the workspace box, less the sweep tolerance and
                :data:`PLANNER_SLACK` (so what it plans is not refused at the box's edge: 2 of
                30 rehearsals were, their paths 5 mm from it); with a ``ceiling``, no link of
                the arm is planned above it.
        """
        self.planner = planner
        self._planner_checks = None
        if self.fk is None:  # the box is in the planner's world frame
            planner.set_tcp_box(*planner_tcp_box(self.workspace, self.sweep_tolerance))
        if self.ceiling is not None:
            planner.set_ceiling(self.ceiling)

    def _checks(self) -> tuple[ForwardKinematics, list[CollisionCheck], PlannerChecks | None]:
        """The forward kinematics, the collision callbacks and the planner's checks."""
        callbacks = [self.collision_check] if self.collision_check is not None else []
        fk = self.fk
        if self.planner is not None:
            if self._planner_checks is None:
                self._planner_checks = PlannerChecks(self.planner, self.contact_allowance)
                self._planner_checks.carried = self.carried
            fk = fk or self.planner.fk
        if fk is None or not (callbacks or self._planner_checks):
            raise DriverError(
                "the franka driver needs fk= (TCP forward kinematics, for the workspace check)"
                " and collision_check= callbacks, or a planner (planner= or use_planner()):"
                " nothing is sent unchecked"
            )
        return fk, callbacks, self._planner_checks

    def start(self, scene: Any, q_start: np.ndarray) -> None:
        """Check that the arm is at ``q_start``, clear any earlier fault and set the reflex.

        Raises:
            DriverError: The arm is elsewhere, or there is nothing to check commands with.
        """
        self._checks()
        if self._fault is not None:
            self.connection.recover()
        self.connection.set_collision_behavior(self.collision_behavior)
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
        self.carry(None)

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

    def carry(self, carried: Any) -> None:
        """Check the transfer and the approach to the place with this object in the hand.

        The driver finds it itself after a grasp that closed on something (the movable object
        nearest the TCP, at :meth:`object_pose`); an executor that knows better may say.

        Args:
            carried: A :class:`~robot.drivers.space_checks.Carried`, or None (empty hand).
        """
        self._carried = carried
        if self._planner_checks is not None:
            self._planner_checks.carried = carried

    @property
    def carried(self) -> Any:
        """The object the commands are checked with while carried, or None."""
        return getattr(self, "_carried", None)

    def _after_gripper(self, segment: Segment, width: float | None, q: np.ndarray) -> None:
        """Track what the hand holds: found after a grasp, dropped when the hand opens."""
        if segment.gripper is None or width is None:
            return
        if float(segment.gripper) > CLOSED:
            self.carry(None)
            return
        found = None
        if width > HELD_WIDTH and self.planner is not None and self.scene is not None:
            try:
                found = find_carried(self.scene, self.object_pose, self.planner.fk(q), q)
            except DriverError:  # no pose estimator: the held object stays unknown
                found = None
        self.carry(found)

    def _refind_carried(self, q: np.ndarray) -> None:
        """The held object again where the pose source sees it now, lifted in the hand.

        Found at the grasp, it was where the fingers closed on it; they may have turned or
        shifted it, and a look after the lift sees where it sits for the transfer.
        """
        held = self.carried
        if held is None or self.planner is None or self.scene is None:
            return
        try:
            found = find_carried(self.scene, self.object_pose, self.planner.fk(q), held.q_grasp)
        except DriverError:  # no pose source: the hold found at the grasp stands
            return
        if found is not None and found.name == held.name:
            self.carry(found)

    # ------------------------------------------------------------------ checks
    def commands_for(self, segment: Segment, q_now: np.ndarray) -> np.ndarray:
        """The exact joint commands a segment streams from ``q_now``, after every check.

        Raises:
            CommandCheckError: A check failed; nothing must be sent.
        """
        return self.plan_stream(segment, q_now)[1]

    def plan_stream(
        self, segment: Segment, q_now: np.ndarray
    ) -> tuple[CommandStream | None, np.ndarray]:
        """A segment's command stream from the commanded pose ``q_now``, and its commands.

        Raises:
            CommandCheckError: A check failed; nothing must be sent.
        """
        q_now = np.asarray(q_now, dtype=float)
        problems = check_segment(segment, self.limits, q_now, self.start_tolerance)
        problems += self._guard_problems(segment)
        if problems:
            raise CommandCheckError(problems)
        traj = segment.trajectory
        if traj is None:
            return None, np.zeros((0, PANDA_DOF))
        period = self.connection.control_period
        limits = (self.limits.velocity, self.limits.acceleration)
        stream = CommandStream.plan(traj, q_now, period, self.window, self.blend_time, limits)
        commands = stream.commands
        self._check_commands(segment.name, commands, stream.history(commands, 0))
        self._check_space(segment, commands, q_now, commands[-1])
        return stream, commands

    def _guard_problems(self, segment: Segment) -> list[str]:
        """A guard the arm's reflex would pre-empt (see :data:`GUARD_SHARE`)."""
        reflex = min(self.collision_behavior.force[:3])
        if not segment.guarded or segment.force_threshold <= GUARD_SHARE * reflex:
            return []
        return [
            f"{segment.name}: its guard stops at {segment.force_threshold:.1f} N, over"
            f" {GUARD_SHARE:.2f} of the arm's {reflex:.1f} N reflex: the reflex would stop the"
            " arm first (raise reflex_force, or lower the guard)"
        ]

    def _check_commands(self, name: str, commands: np.ndarray, previous: np.ndarray) -> None:
        """Positions, velocities, accelerations and jerks, as the robot checks them."""
        period = self.connection.control_period
        problems = command_stream_problems(
            name, commands, previous, self.limits, self.jerk_limits, period
        )
        if problems:
            raise CommandCheckError(problems)

    def _check_space(
        self, segment: Segment, commands: np.ndarray, start: np.ndarray, end: np.ndarray
    ) -> None:
        """The workspace box and the collision checks, at the commands of the sweep bound.

        Args:
            segment: The segment.
            commands: ``(K, 7)`` its commands (or a braking ramp's).
            start: ``(7,)`` the pose before the first command.
            end: ``(7,)`` the segment's planned last command.
        """
        fk, callbacks, planned = self._checks()
        carried = self.carried if segment.name in CARRYING else None
        radii = reach(carried.radius if carried is not None else 0.0)
        stride = max(1, int(round(self.check_period / self.connection.control_period)))
        index = check_indices(commands, start, radii, self.sweep_tolerance, stride)
        tcp = np.array([tcp_position(fk(commands[i])) for i in index]).reshape(-1, 3)
        low, high = self.workspace
        margin = self.sweep_tolerance  # between checks the TCP moves at most this far
        outside = np.any((tcp < low + margin) | (tcp > high - margin), axis=1)
        if outside.any():
            k = int(np.argmax(outside))
            raise CommandCheckError(
                [
                    f"{segment.name}: command {index[k]}: TCP at {np.round(tcp[k], 3).tolist()} m"
                    f" leaves the workspace box {low.tolist()} .. {high.tolist()}"
                    f" (less {margin} m, what the TCP may move between checks)"
                ]
            )
        # A command at the pose the arm already holds cannot take it into anything: where it
        # touches there (a release at the end of a descent that met its support), it already
        # does, and refusing to open the hand would leave the object held.
        moving = np.abs(commands[index] - np.asarray(start, dtype=float)).max(axis=1) > STILL
        index, tcp = index[moving], tcp[moving]
        if not len(index):
            return
        for check in callbacks:
            hits = np.asarray(check(commands[index], segment), dtype=bool)
            if hits.shape != index.shape:
                raise CommandCheckError(
                    [f"{segment.name}: a collision check returned shape {hits.shape},"
                     f" not {index.shape}"]
                )  # fmt: skip
            if hits.any():
                i = int(index[np.argmax(hits)])
                raise CommandCheckError(
                    [f"{segment.name}: command {i}: the arm would be in collision"]
                )
        if planned is not None:
            ends = tcp_position(fk(end)), tcp_position(fk(start))
            hit = planned.first_hit(commands[index], segment, tcp, *ends)
            if hit is not None:
                held = f", holding {carried.name}" if carried is not None else ""
                raise CommandCheckError(
                    [f"{segment.name}: command {index[hit[0]]}: the arm would be in collision"
                     f"{held} ({', '.join(hit[1])})"]
                )  # fmt: skip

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
            q_now = self.connection.read_state().commanded
            if segment.name == "transfer":
                self._refind_carried(q_now)
            stream, commands = self.plan_stream(segment, q_now)
        except CommandCheckError as exc:
            reason = f"{where}: refused before sending anything: {exc}"
            return SegmentResult(segment.name, "error", self._safe_q(), reason=reason)
        except Exception as exc:  # a failed read: nothing was sent
            return self._fail(segment, f"{where}: reading the arm failed: {exc}", 0.0, 0.0)
        try:
            return self._stream(segment, stream, commands, where)
        except Exception as exc:  # any fault mid-motion stops the arm
            return self._fail(segment, f"{where}: error mid-motion: {exc}", 0.0, 0.0)

    def _stream(
        self, segment: Segment, stream: CommandStream | None, commands: np.ndarray, where: str
    ) -> SegmentResult:
        conn, period = self.connection, self.connection.control_period
        max_force, sent = 0.0, 0
        if stream is not None and len(commands):
            baseline = conn.read_state().external_force
            conn.begin_motion()
            previous = stream.start
            for k, q in enumerate(commands):
                try:
                    state = conn.read_state()
                    lag = float(np.abs(state.q - previous).max()) if k else 0.0
                    if lag > self.max_tracking_error:
                        raise DriverError(f"the arm lags its command by {lag:.3f} rad")
                    force = float(np.linalg.norm(state.external_force - baseline))
                    max_force = max(max_force, force)
                    if segment.guarded and force > segment.force_threshold:
                        return self._guarded_stop(segment, stream, commands, k, force, max_force)
                    conn.send_joint_positions(q, finished=k == len(commands) - 1)
                    previous, sent = q, k + 1
                except Exception as exc:  # a fault in the loop: stop and report
                    reason = f"{where}: error mid-motion at command {sent}/{len(commands)}: {exc}"
                    return self._fail(segment, reason, max_force, sent * period)
        gripper = None
        if segment.gripper is not None:
            gripper = conn.move_gripper(float(segment.gripper))
        reason = "guarded segment ended without contact" if segment.guarded else ""
        # the next motion starts where the robot's own reference stands (libfranka refuses a
        # start away from q_d), so that is where the segment ended for the planner too
        q_end = conn.read_state().commanded
        self._after_gripper(segment, gripper, q_end)
        return SegmentResult(
            segment.name, "reached", q_end, max_force, gripper, reason, len(commands) * period
        )

    def _guarded_stop(
        self,
        segment: Segment,
        stream: CommandStream,
        commands: np.ndarray,
        k: int,
        force: float,
        max_force: float,
    ) -> SegmentResult:
        """Brake to rest from command ``k`` on (checked first), and report the stop.

        Raises:
            DriverError: The braking commands failed a check: the caller stops the arm.
        """
        conn, period = self.connection, self.connection.control_period
        ramp = stream.brake(k, self.limits.acceleration, self.brake_fraction, self.stop_time)
        history = stream.history(commands, k)
        try:
            self._check_commands(segment.name, ramp, history)
            self._check_space(segment, ramp, history[-1], commands[-1])
        except CommandCheckError as exc:
            raise DriverError(f"contact at {force:.1f} N, but braking is refused: {exc}") from exc
        for i, target in enumerate(ramp):
            conn.read_state()
            conn.send_joint_positions(target, finished=i == len(ramp) - 1)
        reason = f"contact: {force:.1f} N > {segment.force_threshold:.1f} N"
        return SegmentResult(
            segment.name,
            "stopped",
            conn.read_state().commanded,
            max_force,
            reason=reason,
            time=(k + len(ramp)) * period,
            progress=k / len(commands),
        )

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
