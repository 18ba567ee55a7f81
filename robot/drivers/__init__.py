"""Drivers that execute timed trajectories: ``sim``, ``dry-run``, ``franka`` and ``fake-franka``
(the Franka driver over a simulated arm that checks its commands as libfranka does), in
:data:`DRIVERS`.

:data:`DRIVERS` is a :class:`simify_scene.registry.Registry` of lazy entries: a driver's module
loads on first use (the simulated arm imports ManiSkill, the real one pylibfranka), so
``make_driver("dry-run", path=...)`` costs nothing of the others.
"""

from __future__ import annotations

from typing import Any

from robot.drivers.base import (
    Driver,
    DriverError,
    DriverUnavailable,
    SegmentResult,
    check_segment,
    panda_limits,
    resample,
)
from simify_scene.registry import Registry

#: Driver names and their classes, imported on first use.
DRIVERS: Registry[type[Driver]] = Registry("driver")
DRIVERS.register_lazy("sim", "robot.drivers.sim:SimDriver")
DRIVERS.register_lazy("dry-run", "robot.drivers.dry_run:DryRunDriver")
DRIVERS.register_lazy("franka", "robot.drivers.franka:FrankaDriver")
DRIVERS.register_lazy("fake-franka", "robot.drivers.fake_franka:FakeFrankaDriver")


def driver_class(name: str) -> type[Driver]:
    """The class registered under ``name`` (its module is imported now).

    Raises:
        ValueError: Unknown name; the message lists the valid ones.
    """
    return DRIVERS.get(name)


def make_driver(name: str, **kwargs: Any) -> Driver:
    """A driver by name, constructed with ``kwargs``.

    Raises:
        ValueError: Unknown name (the message lists the valid ones).
        DriverUnavailable: The driver's optional dependency is missing (``franka``).
    """
    return DRIVERS.make(name, **kwargs)


__all__ = [
    "DRIVERS",
    "Driver",
    "DriverError",
    "DriverUnavailable",
    "SegmentResult",
    "check_segment",
    "driver_class",
    "make_driver",
    "panda_limits",
    "resample",
]
