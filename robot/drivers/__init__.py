"""Drivers that execute timed trajectories: ``sim``, ``dry-run`` and ``franka``.

Modules load lazily (the simulated arm imports ManiSkill, the real one pylibfranka), so
``make_driver("dry-run", path=...)`` costs nothing of the others.
"""

from __future__ import annotations

import importlib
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

#: Driver names and where their classes live (``module:Class``).
DRIVERS: dict[str, str] = {
    "sim": "robot.drivers.sim:SimDriver",
    "dry-run": "robot.drivers.dry_run:DryRunDriver",
    "franka": "robot.drivers.franka:FrankaDriver",
}


def driver_class(name: str) -> type[Driver]:
    """The class registered under ``name``.

    Raises:
        ValueError: Unknown name; the message lists the valid ones.
    """
    if name not in DRIVERS:
        raise ValueError(f"unknown driver {name!r}; choose one of {sorted(DRIVERS)}")
    module, cls = DRIVERS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_driver(name: str, **kwargs: Any) -> Driver:
    """A driver by name, constructed with ``kwargs``.

    Raises:
        ValueError: Unknown name (the message lists the valid ones).
        DriverUnavailable: The driver's optional dependency is missing (``franka``).
    """
    return driver_class(name)(**kwargs)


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
