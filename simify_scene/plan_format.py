"""The ``simify-plan/1`` file: an optimised arrangement, ready for a robot or a replay.

``plan.json`` names the scene (env id or path, and the SHA-256 of its ``scene.json`` and mesh
files), the movable objects in placement order with their absolute goal poses, the expected
reward and task score over the validation rollouts, the placement noise, the optimizer with its
settings and budget, the seed and the timings. :func:`write_plan` validates and writes one
atomically, :func:`load_plan` reads and validates it and :func:`check_plan_scene` refuses a
plan made for another scene. Building a plan from an env's action, and turning it back into
one, is :mod:`simify_gym.plans`.
"""

from __future__ import annotations

import json
import math
import os
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema

from simify_scene.errors import FileFieldError
from simify_scene.files import atomic_write_text, find_non_finite, json_path, to_jsonable
from simify_scene.scene_format import SceneSpec

FORMAT = "simify-plan/1"
UNNAMED = "<plan>"  # the "file" of a plan that only lives in memory
#: ``(low, high)`` range of a drop gap (m) unless an env or search config names its own. Plans
#: that do not record their range were searched with this one, so it stays as it is.
DEFAULT_DROP_GAP = (0.002, 0.05)
#: Deepest a placement may start inside the table or a body already placed (m) unless an env
#: or search config names its own. Plans that do not record theirs were searched with it.
DEFAULT_MAX_PENETRATION = 0.02


class PlanError(FileFieldError):
    """A plan that cannot be used (names the plan file, the field and the reason)."""


def schema() -> dict[str, Any]:
    """The JSON Schema of plan.json (shipped inside the package)."""
    text = resources.files("simify_scene").joinpath("schema/plan.schema.json").read_text()
    return json.loads(text)


def check_drop_gap(drop_gap) -> tuple[float, float]:
    """A drop-gap range as ``(low, high)`` floats (m).

    Raises:
        ValueError: Not two numbers with ``0 <= low < high``.
    """
    try:
        low, high = (float(v) for v in drop_gap)
    except (TypeError, ValueError):
        raise ValueError(f"drop_gap must be (low, high), got {drop_gap!r}") from None
    if not 0 <= low < high:
        raise ValueError(f"drop_gap must satisfy 0 <= low < high, got {(low, high)}")
    return low, high


# ---------------------------------------------------------------------------- checking
def validate_plan(plan: Any, plan_file: str | os.PathLike = UNNAMED) -> None:
    """Check a plan against the schema and for consistency.

    Beyond the schema: every number is finite, ``order`` lists the names of ``objects`` in
    the same order, object names are unique, a ``drop_gap`` range is increasing and every goal
    quaternion has unit length.

    Args:
        plan: The plan (as loaded from JSON).
        plan_file: Named in errors.

    Raises:
        PlanError: The first problem found, naming file, field and reason.

    """
    bad = find_non_finite(plan)
    if bad is not None:
        raise PlanError(plan_file, bad[0], f"number must be finite, got {bad[1]}")
    validator = jsonschema.Draft202012Validator(schema())
    errors = list(validator.iter_errors(plan))
    if errors:
        best = jsonschema.exceptions.best_match(errors)
        raise PlanError(plan_file, json_path(best.absolute_path), best.message)
    names = [o["name"] for o in plan["objects"]]
    seen: dict[str, int] = {}
    for i, name in enumerate(names):
        if name in seen:
            raise PlanError(
                plan_file,
                f"objects[{i}].name",
                f"duplicate name {name!r} (also objects[{seen[name]}])",
            )
        seen[name] = i
    if plan["order"] != names:
        raise PlanError(
            plan_file,
            "order",
            f"order {plan['order']} must list the objects in placement order, {names}",
        )
    if "drop_gap" in plan:
        try:
            check_drop_gap(plan["drop_gap"])
        except ValueError as exc:
            raise PlanError(plan_file, "drop_gap", str(exc)) from None
    for i, obj in enumerate(plan["objects"]):
        norm = math.sqrt(sum(v * v for v in obj["goal_pose"]["q"]))
        if abs(norm - 1.0) > 1e-3:
            raise PlanError(
                plan_file,
                f"objects[{i}].goal_pose.q",
                f"quaternion must be unit length, got {norm:.4f}",
            )


def write_plan(path: str | os.PathLike, plan: dict[str, Any]) -> Path:
    """Validate a plan and write it atomically (a temporary file, then ``os.replace``).

    A plan that fails validation, or a failed write, leaves any existing file untouched.

    Args:
        path: Where to write ``plan.json``; missing parent folders are created.
        plan: The plan (numpy scalars and arrays are converted to plain JSON values).

    Returns:
        The path written.

    Raises:
        PlanError: The plan is invalid (names field and reason).

    """
    path = Path(path)
    data = to_jsonable(plan)
    validate_plan(data, path)
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


def load_plan(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a plan file.

    Args:
        path: A ``plan.json``.

    Returns:
        The plan as a dict.

    Raises:
        PlanError: Missing file, invalid JSON or an invalid plan, naming file, field and reason.

    """
    path = Path(path)
    if not path.exists():
        raise PlanError(path, "-", "plan file does not exist")
    if not path.is_file():
        raise PlanError(path, "-", "not a file")
    try:
        data = json.loads(path.read_bytes())
    except json.JSONDecodeError as exc:
        raise PlanError(
            path, "-", f"not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}"
        ) from exc
    except UnicodeDecodeError as exc:
        raise PlanError(path, "-", f"not UTF-8 text: {exc.reason}") from exc
    validate_plan(data, path)
    return data


def check_plan_scene(
    plan: dict[str, Any], scene_spec: SceneSpec, plan_file: str | os.PathLike = UNNAMED
) -> None:
    """Refuse a plan that was made for another scene.

    Args:
        plan: A validated plan.
        scene_spec: The scene it is about to be used with.
        plan_file: Named in errors.

    Raises:
        PlanError: The scene.json hash differs, or the plan's objects are not exactly the
            scene's movable objects.

    """
    want = plan["scene"]["sha256"]
    have = scene_spec.sha256
    if want != have:
        raise PlanError(
            plan_file,
            "scene.sha256",
            f"plan was made for a scene with sha256 {want[:12]}…, this scene is {have[:12]}… "
            f"({scene_spec.scene_file}): refusing (the scene changed after the plan was made; "
            "optimize again)",
        )
    names = [o["name"] for o in plan["objects"]]
    movable = [o.name for o in scene_spec.movable]
    if sorted(names) != sorted(movable):
        raise PlanError(
            plan_file,
            "objects",
            f"plan places {sorted(names)} but the scene's movable objects are {sorted(movable)}: "
            "refusing",
        )


def plan_drop_gap(plan: dict[str, Any]) -> tuple[float, float]:
    """The drop-gap range (m) a plan's action was searched with.

    Plans written before the range was recorded were all searched with the default.
    """
    return tuple(float(v) for v in plan.get("drop_gap", DEFAULT_DROP_GAP))


def plan_max_penetration(plan: dict[str, Any]) -> float | None:
    """The penetration tolerance (m; None: no check) a plan was searched and validated with.

    Plans written before the tolerance was recorded were all searched with the default.
    """
    value = plan.get("max_penetration", DEFAULT_MAX_PENETRATION)
    return None if value is None else float(value)
