"""Task roles of reconstructed objects, and the task block of their scene.

Objects come out of segmentation numbered 1..K (the numbers are drawn on the mask picture). A
``roles.json`` file says which object plays which part and may override any field of the task
block that :func:`default_task` derives from the objects' sizes::

    {
      "roles": {"2": "static", "3": "target"},    # every other object is movable
      "names": {"1": "mug", "2": "support_box"},  # optional names in the scene
      "task": {"bounds": {"z": [0.2, 0.5]}, "params": {"edge": "-x"}}
    }
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from real2sim.frames import Real2SimError

TASK_NAMES = ("stacking", "cantilever", "dominoes")
ROLES = ("movable", "static", "target")
_TASK_KEYS = ("free_dofs", "bounds", "fixed", "params", "score_range")


@dataclass
class Roles:
    """What roles.json says (all keys optional).

    Attributes:
        roles: Object number -> role.
        names: Object number -> name in the scene.
        task: Fields that replace those of the default task block (``bounds`` and ``params``
            are merged key by key).
        source: The file it came from, for error messages.
    """

    roles: dict[int, str] = field(default_factory=dict)
    names: dict[int, str] = field(default_factory=dict)
    task: dict[str, Any] = field(default_factory=dict)
    source: str = "roles.json (none given; pass --roles)"

    def check(self, count: int) -> None:
        """Every number names one of the ``count`` objects; raises Real2SimError otherwise."""
        for key, table in (("roles", self.roles), ("names", self.names)):
            for number in table:
                if not 1 <= number <= count:
                    reason = f"no object {number}; objects are 1..{count}"
                    raise Real2SimError(self.source, f"{key}.{number}", reason)

    def role(self, number: int) -> str:
        """The role of an object (movable unless told otherwise)."""
        return self.roles.get(number, "movable")


def load_roles(path: str | Path) -> Roles:
    """Read and check a roles.json file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise Real2SimError(path, "-", "file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise Real2SimError(path, "-", f"not readable JSON: {exc}") from None
    if not isinstance(data, dict):
        raise Real2SimError(path, "-", "must be a JSON object")
    unknown = sorted(set(data) - {"roles", "names", "task"})
    if unknown:
        raise Real2SimError(path, unknown[0], "unknown key; expected roles, names, task")
    out = Roles(source=str(path))
    for key in ("roles", "names"):
        table = data.get(key, {})
        if not isinstance(table, dict):
            raise Real2SimError(path, key, "must map object numbers to strings")
        for number, value in table.items():
            if not str(number).isdigit():
                raise Real2SimError(path, f"{key}.{number}", "keys are object numbers (1, 2, ...)")
            if not isinstance(value, str) or not value:
                raise Real2SimError(path, f"{key}.{number}", f"expected a string, got {value!r}")
            if key == "roles" and value not in ROLES:
                raise Real2SimError(path, f"{key}.{number}", f"role must be one of {ROLES}")
            getattr(out, key)[int(number)] = value
    task = data.get("task", {})
    if not isinstance(task, dict):
        raise Real2SimError(path, "task", "must be an object")
    bad = sorted(set(task) - set(_TASK_KEYS))
    if bad:
        raise Real2SimError(path, f"task.{bad[0]}", f"unknown key; expected one of {_TASK_KEYS}")
    out.task = task
    return out


def check_task_roles(task: str, roles: Roles, count: int) -> None:
    """Check, before any mesh is made, that the roles of ``count`` objects fit the task.

    Raises:
        Real2SimError: Unknown task, or not exactly one static support (cantilever) or one
            target (dominoes), or no movable object left.
    """
    _check_roles(task, [roles.role(n) for n in range(1, count + 1)], roles.source)


def _check_roles(task: str, given: list[str], source: str) -> None:
    if task not in TASK_NAMES:
        raise Real2SimError("--task", "-", f"unknown task {task!r}; known: {list(TASK_NAMES)}")
    need = {"cantilever": ("static", "exactly one static support"),
            "dominoes": ("target", "exactly one target")}.get(task)  # fmt: skip
    if need is not None and given.count(need[0]) != 1:
        raise Real2SimError(source, "roles", f"{task} needs {need[1]}, got {given.count(need[0])}")
    if "movable" not in given:
        raise Real2SimError(source, "roles", "no movable object left to arrange")


#: Room kept between a tower's footprint and any object still standing (m): the Panda's hand,
#: 8 cm open and 20 cm wide, places the tower's objects beside the ones not yet moved.
TOWER_CLEARANCE = 0.06
#: How far from the objects' centre a tower may stand (m): the table reaches 15 cm past them.
TOWER_RANGE = 0.3


def tower_spot(objects: list[TaskObject]) -> tuple[float, float]:
    """Where a tower of the movable objects stands: the free spot nearest their centre.

    A tower built where an object still stands cannot be built by an arm: its first object
    would go down onto that one (the centre of three objects in a row is the middle one's
    place). The spot keeps :data:`TOWER_CLEARANCE` between the tower's footprint (a disc of half
    the largest movable object's extent: any of them may lie on its side) and every object's
    footprint disc; it is searched on rings around the centre, out to :data:`TOWER_RANGE`.
    Where no spot is free, the centre.
    """
    movable = [o for o in objects if o.role == "movable"]
    centre = np.mean([o.mesh.bounds.mean(axis=0)[:2] for o in movable], axis=0)
    tower = max(float(o.mesh.extents.max()) for o in movable) / 2
    discs = [(o.mesh.bounds.mean(axis=0)[:2], float(np.linalg.norm(o.mesh.extents[:2])) / 2)
             for o in objects]  # fmt: skip
    for radius in np.arange(0.0, TOWER_RANGE + 1e-9, 0.01):
        for angle in np.linspace(-np.pi, np.pi, 72, endpoint=False):
            xy = centre + radius * np.array([np.cos(angle), np.sin(angle)])
            if all(np.linalg.norm(xy - c) >= tower + r + TOWER_CLEARANCE for c, r in discs):
                return float(xy[0]), float(xy[1])
    return float(centre[0]), float(centre[1])


@dataclass
class TaskObject:
    """What the task defaults need to know of an object: its role and world-frame mesh."""

    name: str
    role: str
    mesh: trimesh.Trimesh


def default_task(task: str, objects: list[TaskObject], roles: Roles | None = None) -> dict:
    """The task block of scene.json for reconstructed objects, sized from their meshes.

    Args:
        task: ``stacking``, ``cantilever`` or ``dominoes``.
        objects: The objects with their roles (world frame, table top at z = 0).
        roles: Overrides from roles.json (``task``), if any.

    Returns:
        A task block: name, free_dofs, bounds, fixed, params, score_range.

    Raises:
        Real2SimError: Unknown task, or roles the task cannot work with.
    """
    _check_roles(task, [o.role for o in objects], roles.source if roles else Roles().source)
    movable = [o for o in objects if o.role == "movable"]
    extents = [float(o.mesh.extents.max()) for o in movable]
    if task == "stacking":
        tallest = sum(extents)
        x, y = tower_spot(objects)
        block = {
            "free_dofs": ["z", "roll", "pitch"],
            "bounds": {
                "z": [0.0, round(tallest, 4)],
                "roll": [-math.pi, math.pi],
                "pitch": [-math.pi / 2, math.pi / 2],
            },
            "fixed": {"x": round(x, 4), "y": round(y, 4), "yaw": 0.0},
            "params": {},
            "score_range": [0.0, round(tallest, 4)],
        }
    elif task == "cantilever":
        (support,) = [o for o in objects if o.role == "static"]
        low, high = support.mesh.bounds
        reach = max(extents)
        block = {
            "free_dofs": ["y", "z", "yaw"],
            "bounds": {
                "y": [round(float((low[1] + high[1]) / 2), 4), round(float(high[1] + reach), 4)],
                "z": [round(float(high[2]), 4), round(float(high[2] + sum(extents)), 4)],
                "yaw": [-math.pi, math.pi],
            },
            "fixed": {"x": round(float((low[0] + high[0]) / 2), 4), "roll": 0.0, "pitch": 0.0},
            "params": {"support": support.name, "edge": "+y", "touch_tolerance": 0.005},
            "score_range": [0.0, round(reach, 4)],
        }
    else:
        (target,) = [o for o in objects if o.role == "target"]
        low, high = (
            np.min([o.mesh.bounds[0] for o in objects], 0),
            np.max([o.mesh.bounds[1] for o in objects], 0),
        )
        ty = float(target.mesh.bounds.mean(axis=0)[1])
        height = float(target.mesh.extents[2])
        block = {
            "free_dofs": ["x", "y", "z"],
            "bounds": {
                "x": [round(float(low[0]), 4), round(float(high[0]), 4)],
                "y": [round(ty - 0.05, 4), round(ty + 0.05, 4)],
                "z": [0.02, round(max(0.3, 3.0 * height), 4)],
            },
            "fixed": {},
            "params": {},
            # A toppled target's centre of mass moves about half its height.
            "score_range": [0.0, round(0.4 * height, 4)],
        }
    if roles is not None:
        for key, value in roles.task.items():
            if key in ("bounds", "params") and isinstance(value, dict):
                block[key] = {**block[key], **value}
            else:
                block[key] = value
    return {"name": task, **block}
