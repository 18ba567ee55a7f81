"""A search results folder (``simify optimize``) read for the viewer.

``plan.json`` gives the best arrangement (goal poses, placement order, expectation and the
executability check); ``history.csv`` the rewards of every generation; ``run.json`` the
validation's candidates. The objects' meshes come from the scene the plan names, which must be
inside the folders the viewer was given (a ``simify run`` folder holds it), a built-in scene of
the package, or the ``--scene`` folder given explicitly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from simify.view.errors import ViewError
from simify.view.folders import field as json_field
from simify.view.folders import inside, member, read_csv_rows, read_json
from simify.view.scene_reader import SceneView, builtin_scene_folder, read_scene


@dataclass(frozen=True)
class SearchView:
    """A search as the viewer shows it.

    Attributes:
        root: The search folder.
        env_id: The env id searched (``Simify-Scene``, ...), None if unknown.
        order: The objects' names in placement order (empty without a plan).
        goals: Each planned object's goal pose ``(7,)``.
        expected: The plan's expected reward and task score.
        history: One row per generation (``history.csv``'s columns).
        validation: ``run.json``'s validation (the candidates' means, stds, counts), or None.
        feasibility: The plan's executability check, or None.
        scene: The scene the plan was made for, None where it is not shown.
        notes: What could not be shown, and why.
    """

    root: Path
    env_id: str | None
    order: list[str]
    goals: dict[str, np.ndarray]
    expected: dict[str, Any]
    history: list[dict[str, float]]
    validation: dict[str, Any] | None
    feasibility: dict[str, Any] | None
    scene: SceneView | None
    notes: list[str] = field(default_factory=list)


def read_search(
    folder: str | Path, *, scene: SceneView | None = None, scene_dir: str | Path | None = None
) -> SearchView:
    """Read a search folder.

    Args:
        folder: The folder ``simify optimize --out`` wrote.
        scene: The plan's scene, already read (a ``simify run`` folder's own).
        scene_dir: A scene folder given explicitly (``simify view --scene``).

    Raises:
        ViewError: A missing, corrupt or invalid file, or a plan whose scene lies outside the
            folder and was not given with ``--scene``.
    """
    root = Path(folder).resolve()
    plan_file = member(root, "plan.json")
    plan = read_json(plan_file, required=False)
    notes: list[str] = []
    order: list[str] = []
    goals: dict[str, np.ndarray] = {}
    if plan is not None:
        _check_plan(plan, plan_file)
        order = list(plan["order"])
        goals = {o["name"]: _pose(o["goal_pose"], plan_file) for o in plan["objects"]}
        if scene is None:
            scene = _plan_scene(plan, plan_file, root, scene_dir)
        _check_scene(scene, plan, plan_file, order, notes)
    else:
        notes.append("no plan.json yet (a search still running, or stopped): rewards only")
    run = read_json(member(root, "run.json"), required=False)
    return SearchView(
        root=root,
        env_id=(plan or {}).get("scene", {}).get("env_id"),
        order=order,
        goals=goals,
        expected=dict((plan or {}).get("expected", {})),
        history=read_csv_rows(member(root, "history.csv")),
        validation=None if run is None else run.get("validation"),
        feasibility=(plan or {}).get("feasibility"),
        scene=scene,
        notes=notes,
    )


def _check_plan(plan: Any, plan_file: Path) -> None:
    """The fields of ``plan.json`` the viewer uses, checked with the plan's own validator."""
    from simify_scene.plan_format import PlanError, validate_plan

    try:
        validate_plan(plan, plan_file)
    except PlanError as exc:
        raise ViewError(exc.file, f"{exc.field}: {exc.reason}") from None


def _pose(data: dict[str, Any], file: Path) -> np.ndarray:
    pose = np.asarray([*data["p"], *data["q"]], dtype=np.float64)
    if pose.shape != (7,) or not np.all(np.isfinite(pose)):
        raise ViewError(file, f"not a pose: {data}")
    return pose


def _plan_scene(
    plan: dict[str, Any], plan_file: Path, root: Path, scene_dir: str | Path | None
) -> SceneView:
    """The scene a lone search folder's plan was made for.

    Raises:
        ViewError: The plan names a scene folder outside ``root`` and none was given.
    """
    if scene_dir is not None:
        return read_scene(scene_dir)
    path = json_field(plan, "scene.path", plan_file)
    if path is None:
        name = json_field(plan, "scene.name", plan_file)
        builtin = builtin_scene_folder(name)
        if builtin is None:
            raise ViewError(plan_file, f"scene.name: {name!r} is no built-in scene; pass --scene")
        return read_scene(builtin)
    try:  # a relative path is as it was given to simify optimize: from the working folder
        return read_scene(inside([root], Path(path).absolute(), plan_file))
    except ViewError as exc:
        if "outside the folder" not in exc.reason:
            raise
        raise ViewError(
            plan_file,
            f"scene.path names {path}, outside {root}: the viewer reads nothing outside the"
            " folder it is given; pass that scene with --scene DIR to show it",
        ) from None


def _check_scene(
    scene: SceneView, plan: dict[str, Any], plan_file: Path, order: list[str], notes: list[str]
) -> None:
    """Refuse a scene without the plan's objects; note a scene changed since the search."""
    missing = [name for name in order if scene.object(name) is None]
    if missing:
        raise ViewError(
            plan_file, f"objects {missing} of the plan are not in the scene {scene.root}"
        )
    if scene.sha256 and plan["scene"].get("sha256") not in (None, scene.sha256):
        notes.append(f"the scene {scene.root} changed since the search (its sha256 differs)")
