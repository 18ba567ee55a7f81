"""The ``fake-franka`` driver: the Franka driver over a simulated arm that behaves as libfranka.

:class:`SimFranka` is a :class:`~robot.drivers.franka.FrankaConnection` whose arm is the sim
driver's ManiSkill Panda (:class:`~robot.drivers.sim.SimDriver`: the same scene, physics and
``world``). It receives joint positions at 1 kHz and checks them as the robot does
(:class:`~robot.drivers.franka_monitor.CommandMonitor`: libfranka's error names), independently
of whatever the driver checked. The physics runs at the sim's control rate: at every control
step the latest command becomes the joints' position target, its velocity (the commands'
finite difference) their velocity target, so the PD drives track as Franka's joint controller
does instead of lagging ``v * damping / stiffness`` behind. The state read back is the
simulation's: joint positions and velocities, the held command ``q_d``, and the external force
on the hand, the net contact force on the hand and fingers from everything else, low-passed.

Past the upper Cartesian force thresholds of ``setCollisionBehavior`` (until the driver sets
its own, :data:`REFLEX_FORCE`: the 20 N along each axis libfranka's examples set) the
arm stops with ``cartesian_reflex``, and it refuses to move again until :meth:`SimFranka.recover`
(libfranka's ``automaticErrorRecovery``). :class:`SimGripper` is a ``franka::Gripper``:
``move(width, speed)`` and ``grasp(width, speed, force, epsilon_inner, epsilon_outer)``,
successful when the fingers stop between ``width - epsilon_inner`` and ``width +
epsilon_outer`` (libfranka's rule), squeezing what they hold with ``force``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.drivers.franka import CollisionBehavior, FrankaDriver, FrankaState
from robot.drivers.franka_monitor import REFLEX, CommandMonitor, FrankaError
from robot.drivers.sim import SimDriver
from robot.trajectory import GRIPPER_OPEN, PANDA_DOF, Segment

#: libfranka examples' ``setDefaultBehavior`` upper force thresholds (N), x, y, z: the fake's
#: reflex until :meth:`SimFranka.set_collision_behavior` sets others.
REFLEX_FORCE = (20.0, 20.0, 20.0)
#: Time constant of the external-force estimate's low-pass filter (s): a contact impulse in
#: one physics step is not a sustained force (Franka's estimate is filtered too).
FORCE_TIME_CONSTANT = 0.01
#: The simulation's control rate for the fake arm (Hz): finer than the sim driver's 50 Hz,
#: so the state read back is at most 5 ms old.
CONTROL_FREQ = 200


class SimFranka:
    """A Franka arm simulated by a started :class:`~robot.drivers.sim.SimDriver`.

    Args:
        sim: The simulated arm (started before :meth:`reset`).
        reflex_force: ``(3,)`` force thresholds of the ``cartesian_reflex`` (N).
        force_time_constant: See :data:`FORCE_TIME_CONSTANT`.
        gripper_speed: Finger speed of the driver's gripper commands (m/s).
        grasp_force: Grasp force when the driver closes the hand (N).
        monitor: The checks of what the arm receives (libfranka's limits by default).

    Attributes:
        gripper: The hand, a :class:`SimGripper`.
        commands: Every command accepted, in order (what the robot executed).
        errors: Every :class:`FrankaError` raised.
    """

    control_period = 0.001

    def __init__(
        self,
        sim: SimDriver,
        reflex_force: tuple = REFLEX_FORCE,
        force_time_constant: float = FORCE_TIME_CONSTANT,
        gripper_speed: float = 0.05,
        grasp_force: float = 20.0,
        monitor: CommandMonitor | None = None,
    ):
        self.sim = sim
        self.reflex_force = np.asarray(reflex_force, dtype=float)
        self.force_time_constant = float(force_time_constant)
        self.monitor = monitor or CommandMonitor(self.control_period)
        self.gripper = SimGripper(self)
        self.gripper_speed = float(gripper_speed)
        self.grasp_force = float(grasp_force)
        self.commands: list[np.ndarray] = []
        self.errors: list[FrankaError] = []
        self._active = False
        self._fault: FrankaError | None = None
        self._q_d = np.zeros(PANDA_DOF)
        self._velocity = np.zeros(PANDA_DOF)
        self._force = np.zeros(3)
        self._lag = 0.0  # seconds of commands the physics has not stepped yet

    def reset(self) -> None:
        """Hold the simulated arm where it is, at rest, with no fault."""
        self._q_d = self.sim.qpos()
        self._velocity = np.zeros(PANDA_DOF)
        self._force = np.zeros(3)
        self._active, self._fault, self._lag = False, None, 0.0

    # ------------------------------------------------------------------ the arm
    def read_state(self) -> FrankaState:
        """See :class:`~robot.drivers.franka.FrankaConnection`."""
        robot = self.sim.env.agent.robot
        dq = robot.get_qvel()[0, :PANDA_DOF].numpy().astype(float)
        return FrankaState(self.sim.qpos(), dq, self._force.copy(), self._q_d.copy())

    def begin_motion(self) -> None:
        """See :class:`~robot.drivers.franka.FrankaConnection`.

        Raises:
            FrankaError: A motion is running already, or a fault is not recovered from.
        """
        if self._fault is not None:
            detail = "the robot is in reflex mode: automatic_error_recovery() first"
            raise self._raise(FrankaError(self._fault.errors, detail, "CommandException"))
        if self._active:
            detail = "a motion is running already"
            raise self._raise(
                FrankaError(["multiple_motions"], detail, "InvalidOperationException")
            )
        self.monitor.begin(self._q_d)
        self._active = True

    def send_joint_positions(self, q: np.ndarray, finished: bool = False) -> None:
        """See :class:`~robot.drivers.franka.FrankaConnection`.

        Raises:
            FrankaError: No motion is running, the robot rejects the command (it then holds
                its last one), or the contact force passed the reflex thresholds.
        """
        if not self._active:
            detail = "joint positions sent outside a motion (begin_motion() first)"
            raise self._raise(
                FrankaError(["command_outside_motion"], detail, "InvalidOperationException")
            )
        try:
            self.monitor.receive(q, finished)
        except FrankaError as exc:
            self._halt(exc)
            raise self._raise(exc) from None
        self._q_d = np.asarray(q, dtype=float).copy()
        self._velocity = self.monitor.velocity.copy()
        self.commands.append(self._q_d.copy())
        self._lag += self.control_period
        while self._lag >= self.sim.dt - 1e-12:
            self._advance()
            if (np.abs(self._force) > self.reflex_force).any():
                force = np.round(self._force, 1).tolist()
                exc = FrankaError([REFLEX], f"external force {force} N")
                self._halt(exc)
                raise self._raise(exc)
        if finished:
            self._active = False
            self._velocity = np.zeros(PANDA_DOF)

    def _advance(self) -> None:
        """One control step of the physics towards the held command."""
        sim = self.sim
        arm = sim.env.agent.controller.controllers["arm"]
        sim.env.agent.robot.set_joint_drive_velocity_targets(self._velocity[None], arm.joints)
        sim._step(self._q_d)
        self._lag = max(0.0, self._lag - sim.dt)
        alpha = sim.dt / (self.force_time_constant + sim.dt)
        self._force = self._force + alpha * (sim.contact_force() - self._force)

    def _halt(self, exc: FrankaError) -> None:
        """The robot stops: it holds where the arm is, the motion is over, the fault stays."""
        self._active, self._fault = False, exc
        self._q_d = self.sim.qpos()
        self._velocity = np.zeros(PANDA_DOF)

    def _raise(self, exc: FrankaError) -> FrankaError:
        self.errors.append(exc)
        return exc

    def idle(self, duration: float) -> None:
        """Let ``duration`` s pass with the arm holding its command (no motion running)."""
        steps = max(1, int(round(duration / self.sim.dt)))
        for _ in range(steps):
            self._advance()

    def stop(self) -> None:
        """See :class:`~robot.drivers.franka.FrankaConnection`: hold where the arm is."""
        self._active = False
        self._q_d = self.sim.qpos()
        self._velocity = np.zeros(PANDA_DOF)

    def recover(self) -> None:
        """See :class:`~robot.drivers.franka.FrankaConnection`."""
        self._fault = None

    def set_collision_behavior(self, behavior: CollisionBehavior) -> None:
        """See :class:`~robot.drivers.franka.FrankaConnection`: the reflex's force thresholds.

        Raises:
            FrankaError: A motion is running (libfranka refuses the command then).
        """
        if self._active:
            detail = "setCollisionBehavior during a motion"
            raise self._raise(
                FrankaError(["command_rejected"], detail, "CommandException")
            )  # fmt: skip
        self.reflex_force = np.asarray(behavior.force[:3], dtype=float)

    def close(self) -> None:
        """Close the simulation."""
        self._active = False
        self.sim.close()

    # ------------------------------------------------------------------ the hand
    def move_gripper(self, width: float) -> float:
        """See :class:`~robot.drivers.franka.FrankaConnection` (as the pylibfranka one)."""
        if width <= 1e-3:  # closing: grasp whatever lies between the fingers
            self.gripper.grasp(0.0, self.gripper_speed, self.grasp_force, 0.005, GRIPPER_OPEN)
        else:
            self.gripper.move(float(width), self.gripper_speed)
        return self.gripper.read_once().width


@dataclass
class GripperState:
    """``franka::GripperState``: the opening, its maximum, and whether an object is grasped."""

    width: float
    max_width: float
    is_grasped: bool


class SimGripper:
    """A ``franka::Gripper`` on the simulated hand; the arm holds still while it moves.

    Args:
        arm: The :class:`SimFranka` whose simulation it steps.
        settle_time: Longest time a command may take after the fingers' target is reached (s).
    """

    def __init__(self, arm: SimFranka, settle_time: float = 0.5):
        self.arm = arm
        self.settle_time = float(settle_time)
        self.max_width = GRIPPER_OPEN
        self._grasped: tuple[float, float, float] | None = None  # width, eps in, eps out

    def read_once(self) -> GripperState:
        """The current state."""
        width = self.arm.sim.gripper_width()
        held = self._grasped is not None
        if held:
            target, inner, outer = self._grasped
            held = target - inner < width < target + outer
        return GripperState(width, self.max_width, held)

    def homing(self) -> bool:
        """Open fully (a real gripper calibrates its range this way)."""
        return self.move(self.max_width, 0.1)

    def move(self, width: float, speed: float) -> bool:
        """Move the fingers to an opening at a speed; True when it got there.

        Raises:
            FrankaError: ``CommandException`` for a width or speed out of range.
        """
        self._check(width, speed)
        self._grasped = None
        reached = self._drive(width, speed)
        return abs(reached - width) < 2e-3

    def grasp(
        self,
        width: float,
        speed: float,
        force: float,
        epsilon_inner: float = 0.005,
        epsilon_outer: float = 0.005,
    ) -> bool:
        """Close on an object of ``width`` and squeeze it with ``force`` (N).

        Returns:
            True when the fingers stopped with ``width - epsilon_inner < opening < width +
            epsilon_outer``: for a ``width`` the object's, something of that width is held.

        Raises:
            FrankaError: ``CommandException`` for a width, speed or force out of range.
        """
        self._check(width, speed)
        if force <= 0:
            raise FrankaError(["invalid_grasp_force"], f"{force} N", "CommandException")
        self._drive(width, speed)
        opening = self._squeeze(force)
        ok = width - epsilon_inner < opening < width + epsilon_outer
        self._grasped = (width, epsilon_inner, epsilon_outer) if ok else None
        return ok

    def _squeeze(self, force: float) -> float:
        """Close with ``force`` until the fingers stop (on an object, or closed); the opening.

        The PD drives press each finger with ``stiffness * (position - target)``: a target
        ``force / stiffness`` inside the fingers' position, moved with them, is a closing force.
        """
        arm, sim = self.arm, self.arm.sim
        inside = 2.0 * force / float(sim.env.agent.gripper_stiffness)
        previous = sim.gripper_width()
        for k in range(int(round(self.settle_time / sim.dt))):
            sim._gripper_target = previous - inside
            arm.idle(sim.dt)
            now = sim.gripper_width()
            if k >= 2 and abs(now - previous) < 1e-5:
                break
            previous = now
        return sim.gripper_width()

    def stop(self) -> None:
        """Stop the fingers where they are."""
        self.arm.sim._gripper_target = self.arm.sim.gripper_width()

    def _check(self, width: float, speed: float) -> None:
        if not 0.0 <= width <= self.max_width or speed <= 0:
            detail = f"width {width} m (0 .. {self.max_width}), speed {speed} m/s"
            raise FrankaError(["invalid_gripper_command"], detail, "CommandException")

    def _drive(self, width: float, speed: float) -> float:
        """Ramp the fingers' target to ``width`` at ``speed``; the opening where they stop."""
        arm, sim = self.arm, self.arm.sim
        start = sim.gripper_width()
        steps = max(1, int(np.ceil(abs(width - start) / (speed * sim.dt))))
        previous = start
        for k in range(1, steps + int(round(self.settle_time / sim.dt)) + 1):
            sim._gripper_target = start + (width - start) * min(1.0, k / steps)
            arm.idle(sim.dt)
            now = sim.gripper_width()
            if k >= steps and abs(now - previous) < 1e-5:  # at the target, or on an object
                break
            if k < steps and abs(now - previous) < 1e-6 and abs(now - width) > 2e-3:
                break  # blocked by an object before the target
            previous = now
        return sim.gripper_width()


class FakeFrankaDriver(FrankaDriver):
    """The Franka driver over :class:`SimFranka`: ``make_driver("fake-franka", ...)``.

    Takes the sim driver's arguments (``world=``, ``base_pose=``, ``sim_freq=``, ...; the
    control rate defaults to :data:`CONTROL_FREQ`), and the Franka driver's in ``franka``.
    Object poses are the simulation's (its ``world``'s, mapped to the found scene).

    Args:
        franka: Keyword arguments of :class:`~robot.drivers.franka.FrankaDriver` (not
            ``connection``).
        grasp_force: See :class:`SimFranka`.
        **sim_kwargs: Keyword arguments of :class:`~robot.drivers.sim.SimDriver`.
    """

    name = "fake-franka"

    def __init__(
        self,
        franka: dict[str, Any] | None = None,
        grasp_force: float = 20.0,
        **sim_kwargs: Any,
    ):
        sim_kwargs.setdefault("control_freq", CONTROL_FREQ)
        sim_kwargs.setdefault("sim_freq", max(200, int(sim_kwargs["control_freq"])))
        self.sim = SimDriver(**sim_kwargs)
        connection = SimFranka(self.sim, grasp_force=grasp_force)
        options = {"pose_estimator": self.sim.object_pose, **(franka or {})}
        super().__init__(connection=connection, **options)

    @property
    def base_pose(self) -> np.ndarray | None:
        """The simulated arm's base pose (the executor sets it before :meth:`start`)."""
        return self.sim.base_pose

    @base_pose.setter
    def base_pose(self, pose: np.ndarray | None) -> None:
        self.sim.base_pose = None if pose is None else np.asarray(pose, dtype=float)

    def start(self, scene: Any, q_start: np.ndarray) -> None:
        """Build the simulation with the arm at ``q_start``, then start the Franka driver."""
        self.sim.start(scene, q_start)
        self.connection.reset()
        self._fault = None
        super().start(scene, q_start)

    def execute(self, segment: Segment):
        """See :meth:`FrankaDriver.execute`; a snapshot of the simulation at its end."""
        result = super().execute(segment)
        if self.sim.env is not None:
            self.sim._snap(segment.name)
        return result

    def hold(self, duration: float | None = None) -> None:
        """Let ``duration`` s pass (the sim's ``hold_time`` by default), the arm holding."""
        self.connection.idle(self.sim.hold_time if duration is None else duration)

    @property
    def world_scene(self) -> Any:
        """The simulated scene (see :attr:`SimDriver.world_scene`)."""
        return self.sim.world_scene

    def world_pose(self, name: str) -> np.ndarray:
        """A simulated body's pose (see :meth:`SimDriver.world_pose`)."""
        return self.sim.world_pose(name)

    def link_poses(self) -> dict[str, np.ndarray]:
        """The simulated arm's link poses (see :meth:`SimDriver.link_poses`)."""
        return self.sim.link_poses()

    def snapshots(self) -> list:
        """The simulation's snapshots (see :meth:`SimDriver.snapshots`)."""
        return self.sim.snapshots()

    def frames(self) -> list[np.ndarray]:
        """The simulation's frames (see :meth:`SimDriver.frames`)."""
        return self.sim.frames()
