"""How the Franka driver talks to an arm: :class:`FrankaConnection` and two of them.

:class:`PylibfrankaConnection` speaks to a real arm over ``pylibfranka`` (the ``franka`` extra;
untested here), :class:`FakeFranka` is a trivial test double that follows every command
exactly. :mod:`robot.drivers.fake_franka` has a simulated arm that checks what it receives as
libfranka does.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from robot.drivers.base import DriverError, DriverUnavailable
from robot.trajectory import GRIPPER_OPEN, PANDA_DOF

EXTRA_HINT = "pip install 'simify[franka]' (or pip install pylibfranka)"
#: libfranka's examples' collision thresholds (``setDefaultBehavior``): joint torques (Nm) and
#: the Cartesian wrench (N along x, y, z; Nm about them) past which the arm stops in a reflex.
EXAMPLE_TORQUE_THRESHOLDS = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)
EXAMPLE_FORCE_THRESHOLDS = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)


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
        q_d: ``(7,)`` the commanded joint positions the robot holds or last received (rad);
            a motion's first command must start from them. None: the same as ``q``.
    """

    q: np.ndarray
    dq: np.ndarray = field(default_factory=lambda: np.zeros(PANDA_DOF))
    external_force: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_d: np.ndarray | None = None

    @property
    def commanded(self) -> np.ndarray:
        """``q_d`` where known, else ``q``: the pose a new motion starts from."""
        return np.asarray(self.q if self.q_d is None else self.q_d, dtype=float)


@dataclass(frozen=True)
class CollisionBehavior:
    """The reflex thresholds set on the arm (libfranka's ``setCollisionBehavior``).

    Past them the robot stops with ``cartesian_reflex`` (or ``joint_reflex``) and moves no
    more until recovered, so they must lie above every guarded segment's own threshold: a
    guarded descent is meant to stop itself, braking within the limits, not to be stopped.

    Attributes:
        torque: ``(7,)`` joint torque thresholds (Nm).
        force: ``(6,)`` Cartesian thresholds: force along x, y, z (N), torque about them (Nm).
    """

    torque: tuple[float, ...]
    force: tuple[float, ...]

    @classmethod
    def scaled(cls, force: float) -> CollisionBehavior:
        """The example thresholds of libfranka, scaled to ``force`` (N) along each axis."""
        factor = float(force) / EXAMPLE_FORCE_THRESHOLDS[0]
        return cls(
            tuple(factor * t for t in EXAMPLE_TORQUE_THRESHOLDS),
            tuple(factor * f for f in EXAMPLE_FORCE_THRESHOLDS),
        )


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

    def set_collision_behavior(self, behavior: CollisionBehavior) -> None:
        """Set the reflex thresholds (outside a motion), lower and upper alike."""

    def stop(self) -> None:
        """Stop any motion now; the arm holds where it is."""

    def recover(self) -> None:
        """Clear a reflex or a rejected command (libfranka's ``automaticErrorRecovery``)."""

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
            q_d=np.asarray(state.q_d, dtype=float) if hasattr(state, "q_d") else None,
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

    def set_collision_behavior(self, behavior: CollisionBehavior) -> None:
        """See :class:`FrankaConnection` (lower thresholds, reported as contacts, the same)."""
        torque, force = list(behavior.torque), list(behavior.force)
        self._robot.set_collision_behavior(torque, torque, force, force)

    def stop(self) -> None:
        """See :class:`FrankaConnection`."""
        self._control = None
        self._robot.stop()

    def recover(self) -> None:
        """See :class:`FrankaConnection`."""
        self._robot.automatic_error_recovery()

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
        collision_behavior: The reflex thresholds last set, None before.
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
        self.collision_behavior: CollisionBehavior | None = None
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

    def set_collision_behavior(self, behavior: CollisionBehavior) -> None:
        """See :class:`FrankaConnection`."""
        if self._active:
            raise RuntimeError("collision behavior set during a motion")
        self.collision_behavior = behavior

    def stop(self) -> None:
        """See :class:`FrankaConnection`."""
        self.stopped = True
        self._active = False

    def recover(self) -> None:
        """See :class:`FrankaConnection`."""

    def close(self) -> None:
        """See :class:`FrankaConnection`."""
