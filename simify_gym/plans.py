"""Plans and env actions: :func:`make_plan` builds a ``simify-plan/1`` plan from one action of
an :class:`~simify_gym.env.ArrangementEnv`, :func:`plan_to_action` turns a plan back into one.
The file format itself (schema, validation, reading and writing) is
:mod:`simify_scene.plan_format`.
"""

from __future__ import annotations

import os
from datetime import datetime, timezone
from typing import Any

import numpy as np

from simify_gym.codec import Arrangement
from simify_scene.files import to_jsonable
from simify_scene.geometry import quat_angle
from simify_scene.plan_format import FORMAT, UNNAMED, PlanError, plan_drop_gap, validate_plan
from simify_scene.scene_format import SceneSpec

_POSITION_TOL = 1e-5  # m: a replayed goal must land this close to the plan's
_ANGLE_TOL = 1e-4  # rad


# ---------------------------------------------------------------------------- making
def make_plan(
    env: Any,
    action: Any,
    *,
    env_id: str | None,
    scene_path: str | os.PathLike | None,
    reward_mean: float,
    reward_std: float,
    task_score_mean: float,
    task_score_std: float,
    rollouts: int,
    optimizer: dict[str, Any],
    validation: dict[str, Any] | None,
    seed: int | None,
    timings: dict[str, float],
    goal_poses: Any = None,
    notes: str | None = None,
) -> dict[str, Any]:
    """Build a plan from one action of an :class:`~simify_gym.env.ArrangementEnv`.

    Args:
        env: The (unwrapped) env the action belongs to.
        action: One arrangement, ``(dim,)`` or ``(1, dim)``.
        env_id: Gymnasium id the plan was optimised with, or None.
        scene_path: Scene directory as the user gave it (kept as given), or None.
        reward_mean: Mean reward over the validation rollouts.
        reward_std: Standard deviation of that reward.
        task_score_mean: Mean task score (%) over the validation rollouts.
        task_score_std: Standard deviation of that task score.
        rollouts: Number of rollouts behind the expected values.
        optimizer: ``{"name", "settings", "generations", "popsize", "rollouts"}``.
        validation: ``{"candidates", "repeats", "rounds"}`` (``repeats``: rollouts behind the
            chosen candidate's expectation), or None when no validation was done.
        seed: The run's seed, or None.
        timings: ``{"optimize_s", "validate_s", "total_s"}`` in seconds.
        goal_poses: ``(M, 7)`` resolved goal poses of the movable objects (scene-file order),
            e.g. ``info["goal_poses"][n]`` of a step. Required when ``env.height_mode`` is
            ``"drop"``: the action's z is then a gap, and the plan takes each object's absolute
            z from here (x, y and orientation still come from the action). Ignored otherwise.
        notes: Optional free text.

    Returns:
        The plan as a JSON-ready dict (validated).

    Raises:
        ValueError: The action is not a single arrangement, or ``goal_poses`` is missing or
            has the wrong shape in drop mode.
        PlanError: The assembled plan violates the schema (e.g. a bad ``optimizer`` dict).

    """
    order, poses = _goals(env, action, goal_poses)
    movable = env.scene_spec.movable
    plan: dict[str, Any] = {
        "format": FORMAT,
        "scene": _scene_entry(env.scene_spec, env_id, scene_path),
        "objects": [
            {"name": movable[i].name, "goal_pose": _pose_dict(poses[i])} for i in order.tolist()
        ],
        "order": [movable[i].name for i in order.tolist()],
        "expected": _expected(reward_mean, reward_std, task_score_mean, task_score_std, rollouts),
        "placement_noise": {
            "position_std": float(env.placement_noise),
            "rotation_std": float(env.rotation_noise),
        },
        "optimizer": to_jsonable(optimizer),
        "validation": to_jsonable(validation),
        "seed": None if seed is None else int(seed),
        "timings": {k: float(v) for k, v in timings.items()},
        "height_mode": env.height_mode,
        "max_penetration": env.max_penetration,
        "action": [float(v) for v in np.clip(_as_numpy(action).reshape(-1), -1.0, 1.0)],
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if env.height_mode == "drop":
        plan["drop_gap"] = [float(v) for v in env.drop_gap]
    if notes is not None:
        plan["notes"] = str(notes)
    validate_plan(plan)
    return plan


def _expected(
    reward_mean: float,
    reward_std: float,
    task_score_mean: float,
    task_score_std: float,
    rollouts: int,
) -> dict[str, Any]:
    """The plan's ``expected``: the mean and spread over the rollouts behind them."""
    return {
        "reward_mean": float(reward_mean),
        "reward_std": float(reward_std),
        "task_score_mean": float(task_score_mean),
        "task_score_std": float(task_score_std),
        "rollouts": int(rollouts),
    }


def _goals(env: Any, action: Any, goal_poses: Any) -> tuple[np.ndarray, np.ndarray]:
    """The order ``(M,)`` and absolute goal poses ``(M, 7)`` of one action.

    In drop mode the action's z is a gap: the heights come from the resolved ``goal_poses``.
    """
    arrangement = env.decode(action)
    if len(arrangement) != 1:
        raise ValueError(f"make_plan needs one arrangement, got a batch of {len(arrangement)}")
    order = np.asarray(arrangement.order[0], dtype=int)
    poses = np.array(arrangement.poses[0], dtype=np.float64)
    if env.height_mode == "drop":
        movable = env.scene_spec.movable
        if goal_poses is None:
            raise ValueError(
                "height_mode 'drop': the action's z is a gap, not a height; pass the resolved "
                "goal_poses (M, 7) of the movable objects"
            )
        goals = _as_numpy(goal_poses).astype(np.float64)
        if goals.shape != (len(movable), 7):
            raise ValueError(f"goal_poses has shape {goals.shape}, expected ({len(movable)}, 7)")
        poses[:, 2] = goals[:, 2]
    return order, poses


def _scene_entry(
    spec: SceneSpec, env_id: str | None, scene_path: str | os.PathLike | None
) -> dict[str, Any]:
    """The plan's ``scene``: how to find the scene again, and the hash that pins it."""
    return {
        "env_id": env_id,
        "path": None if scene_path is None else os.fspath(scene_path),
        "name": spec.name,
        "sha256": spec.sha256,
    }


def _pose_dict(pose: np.ndarray) -> dict[str, list[float]]:
    q = pose[3:] / np.linalg.norm(pose[3:])
    return {"p": [float(v) for v in pose[:3]], "q": [float(v) for v in q]}


def _as_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):  # a torch tensor, possibly on a GPU
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def plan_to_action(
    plan: dict[str, Any],
    env: Any,
    *,
    plan_file: str | os.PathLike = UNNAMED,
    strict: bool = True,
) -> np.ndarray:
    """Encode a plan's order and goal poses back into an action of ``env``.

    An env with ``height_mode="absolute"`` gets the goal poses as they are (a plan's goal
    heights are absolute). An env with ``height_mode="drop"`` replays the plan's own
    ``action`` (its z entries are gaps, resolved at placement time under noise as during the
    search); that needs a drop plan that records its action, and the action must decode to
    the plan's order, x, y and orientations.

    Args:
        plan: A validated plan.
        env: An (unwrapped) env of the plan's scene.
        plan_file: Named in errors.
        strict: Raise if a goal pose cannot be expressed by the env's action (outside the
            task's bounds, or off its fixed dofs); with False it is clipped silently (absolute
            mode only; a drop replay is always checked).

    Returns:
        A ``(1, dim)`` float64 action in ``[-1, 1]`` that decodes to the plan's arrangement.

    Raises:
        ValueError: A drop env with a plan that was not searched in drop mode.
        PlanError: The plan's objects are not the env's movable objects, (``strict``) a goal
            pose is not reachable through the action, or a drop plan's ``action`` is missing
            or does not match its goal poses.

    """
    movable = [o.name for o in env.scene_spec.movable]
    names = [o["name"] for o in plan["objects"]]
    if sorted(names) != sorted(movable):
        raise PlanError(
            plan_file,
            "objects",
            f"plan places {sorted(names)} but the env's movable objects are {sorted(movable)}",
        )
    index = {name: i for i, name in enumerate(movable)}
    order = np.array([[index[name] for name in names]], dtype=int)
    poses = np.zeros((1, len(movable), 7))
    for obj in plan["objects"]:
        pose = obj["goal_pose"]
        poses[0, index[obj["name"]]] = [*pose["p"], *pose["q"]]
    if env.height_mode == "drop":
        return _drop_action(plan, env, order, poses, index, plan_file)
    if env.height_mode != "absolute":
        raise ValueError(f"unknown height_mode {env.height_mode!r}")
    action = env.encode(Arrangement(order=order, poses=poses))
    if strict:
        _check_replay(plan, env.decode(action), poses, index, plan_file, check_z=True)
    return action


def _drop_action(
    plan: dict[str, Any],
    env: Any,
    order: np.ndarray,
    poses: np.ndarray,
    index: dict[str, int],
    plan_file: str | os.PathLike,
) -> np.ndarray:
    """The recorded action of a drop plan, checked against its order and goal poses."""
    if plan["height_mode"] != "drop":
        raise ValueError(
            f"an env with height_mode='drop' replays a drop plan's action; this plan was "
            f"searched with height_mode={plan['height_mode']!r}: use an absolute env"
        )
    if "action" not in plan:
        raise PlanError(
            plan_file, "action", "a drop plan needs its action to be replayed in drop mode"
        )
    searched = plan_drop_gap(plan)
    if searched != tuple(env.drop_gap):
        # The action's z entries are fractions of the gap range: another range, other heights.
        raise PlanError(
            plan_file,
            "drop_gap",
            f"the action's gaps lie in {list(searched)} m but this env's drop gaps are"
            f" {list(env.drop_gap)} m; build the env with drop_gap={searched}",
        )
    action = np.asarray(plan["action"], dtype=np.float64).reshape(1, -1)
    if action.shape[1] != env.codec.dim:
        raise PlanError(
            plan_file,
            "action",
            f"has {action.shape[1]} numbers but this env's actions have {env.codec.dim}",
        )
    decoded = env.decode(action)
    if not np.array_equal(decoded.order, order):
        raise PlanError(plan_file, "action", "decodes to another placement order than 'order'")
    _check_replay(plan, decoded, poses, index, plan_file, check_z=False, field="action")
    return action


def _check_replay(
    plan: dict[str, Any],
    decoded: Arrangement,
    poses: np.ndarray,
    index: dict[str, int],
    plan_file: str | os.PathLike,
    *,
    check_z: bool,
    field: str | None = None,
) -> None:
    """Raise unless every decoded goal pose is the plan's (z only with ``check_z``)."""
    back = decoded.poses[0]
    axes = slice(0, 3) if check_z else slice(0, 2)
    for k, obj in enumerate(plan["objects"]):
        i = index[obj["name"]]
        dp = float(np.linalg.norm(back[i, axes] - poses[0, i, axes]))
        da = float(quat_angle(back[i, 3:], poses[0, i, 3:]))
        if dp > _POSITION_TOL or da > _ANGLE_TOL:
            if field is not None:
                raise PlanError(
                    plan_file,
                    field,
                    f"decodes to another goal pose of {obj['name']!r} than objects[{k}] "
                    f"({dp * 1000:.1f} mm, {np.degrees(da):.2f} deg away)",
                )
            raise PlanError(
                plan_file,
                f"objects[{k}].goal_pose",
                f"goal pose of {obj['name']!r} is outside this env's task bounds or fixed "
                f"dofs (replay would move it by {dp * 1000:.1f} mm and {np.degrees(da):.2f} "
                "deg); pass strict=False to clip",
            )
