"""What a Franka checks of the joint positions it receives, with libfranka's error names.

The robot, not libfranka's client, rejects a joint-position stream whose commands or their
finite differences (one command per millisecond) pass its limits; libfranka then raises a
``franka::ControlException`` naming the robot's error flags. :class:`CommandMonitor` checks what
it receives against Franka's published limits ("Robot and interface specifications"), defined
here again and not taken from the driver, so that a test shows the fake arm rejects what the
robot rejects, whatever the driver checked:

- a command outside the joint limits: ``joint_motion_generator_position_limits_violation``;
- a velocity past ``q̇_max``: ``joint_motion_generator_velocity_limits_violation``;
- an acceleration past ``q̈_max`` (a jump in velocity):
  ``joint_motion_generator_velocity_discontinuity``;
- a jerk past the jerk limit (a jump in acceleration):
  ``joint_motion_generator_acceleration_discontinuity``;
- a motion's first command away from the pose the robot holds:
  ``joint_position_motion_generator_start_pose_invalid``.

The differences start from rest at the held pose; the last command of a motion must bring the
arm to rest too (the robot holds it: the stop it implies is checked like a command).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robot.trajectory import PANDA_DOF

#: Franka's published limits of the Panda, panda_joint1..7.
FRANKA_Q_MIN = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
FRANKA_Q_MAX = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
FRANKA_DQ_MAX = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
FRANKA_DDQ_MAX = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
FRANKA_DDDQ_MAX = (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)
#: Largest distance of a motion's first command from the held pose (rad). Franka does not
#: publish the robot's tolerance; this one is far above a valid first step (the jerk limit
#: allows ``J dt^3``, under 1e-5 rad) and far below a wrong start.
START_POSE_TOLERANCE = 1e-3

POSITION = "joint_motion_generator_position_limits_violation"
VELOCITY = "joint_motion_generator_velocity_limits_violation"
VELOCITY_JUMP = "joint_motion_generator_velocity_discontinuity"
ACCELERATION_JUMP = "joint_motion_generator_acceleration_discontinuity"
START_POSE = "joint_position_motion_generator_start_pose_invalid"
REFLEX = "cartesian_reflex"


class FrankaError(RuntimeError):
    """What libfranka raises: its exception's class and the robot's error flags.

    Args:
        errors: libfranka error names (``franka::Errors`` members), or, for an exception that
            carries none, a name for what went wrong.
        detail: More words for the message.
        exception: The libfranka exception class (``ControlException``, ``CommandException``,
            ``InvalidOperationException``).

    Attributes:
        errors: The names, in the order found.
        error: The first of them.
        exception: See above.
    """

    def __init__(
        self, errors: Sequence[str], detail: str = "", exception: str = "ControlException"
    ):
        self.errors = tuple(errors)
        self.error = self.errors[0]
        self.exception = exception
        more = f": {detail}" if detail else ""
        super().__init__(f"libfranka {exception}: [{', '.join(self.errors)}]{more}")


class CommandMonitor:
    """The robot's checks of one joint-position motion, command by command.

    Args:
        period: Seconds per command (1 ms).
        lower: ``(7,)`` joint position limits (rad); default Franka's.
        upper: ``(7,)`` see ``lower``.
        velocity: ``(7,)`` velocity limits (rad/s).
        acceleration: ``(7,)`` acceleration limits (rad/s^2).
        jerk: ``(7,)`` jerk limits (rad/s^3).
        start_tolerance: See :data:`START_POSE_TOLERANCE`.
    """

    def __init__(
        self,
        period: float = 0.001,
        lower: Sequence[float] = FRANKA_Q_MIN,
        upper: Sequence[float] = FRANKA_Q_MAX,
        velocity: Sequence[float] = FRANKA_DQ_MAX,
        acceleration: Sequence[float] = FRANKA_DDQ_MAX,
        jerk: Sequence[float] = FRANKA_DDDQ_MAX,
        start_tolerance: float = START_POSE_TOLERANCE,
    ):
        self.period = float(period)
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self.bounds = (np.asarray(velocity, float), np.asarray(acceleration, float))
        self.jerk = np.asarray(jerk, float)
        self.start_tolerance = float(start_tolerance)
        self._q = np.zeros(PANDA_DOF)
        self.velocity = np.zeros(PANDA_DOF)
        self.acceleration = np.zeros(PANDA_DOF)
        self.received = 0

    def begin(self, q_d: np.ndarray) -> None:
        """A motion starts at rest at the held pose ``q_d``."""
        self._q = np.asarray(q_d, dtype=float).copy()
        self.velocity = np.zeros(PANDA_DOF)
        self.acceleration = np.zeros(PANDA_DOF)
        self.received = 0

    def receive(self, q: np.ndarray, finished: bool = False) -> None:
        """Check one command; it becomes the held pose once accepted.

        Raises:
            FrankaError: The robot would reject it; nothing of it is taken.
        """
        q = np.asarray(q, dtype=float)
        if self.received == 0 and np.abs(q - self._q).max() > self.start_tolerance:
            gap = float(np.abs(q - self._q).max())
            raise FrankaError([START_POSE], f"first command {gap:.4f} rad from the held pose")
        errors, state = self._differences(q)
        if finished and not errors:  # the robot holds the last command: it must come to rest
            held = state
            for _ in range(2):
                more, held = self._differences(q, held)
                errors += [e for e in more if e not in errors]
        if (q < self.lower).any() or (q > self.upper).any():
            errors.insert(0, POSITION)
        if errors:
            raise FrankaError(errors, f"command {self.received} of the motion")
        self._q, self.velocity, self.acceleration = q.copy(), state[1], state[2]
        self.received += 1

    def _differences(self, q: np.ndarray, state: tuple | None = None) -> tuple[list[str], tuple]:
        """The errors of ``q`` after ``state`` (the held one by default), and the new state."""
        q0, v0, a0 = state or (self._q, self.velocity, self.acceleration)
        v = (q - q0) / self.period
        a = (v - v0) / self.period
        j = (a - a0) / self.period
        errors = []
        vmax, amax = self.bounds
        for name, value, bound in (
            (VELOCITY, v, vmax),
            (VELOCITY_JUMP, a, amax),
            (ACCELERATION_JUMP, j, self.jerk),
        ):
            if (np.abs(value) > bound).any():
                errors.append(name)
        return errors, (q, v, a)
