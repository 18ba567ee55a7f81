"""Log an output folder of simify to a :class:`~simify.view.recorder.Recorder`.

:func:`record_folder` finds the folder's kind (:func:`simify.view.folders.folder_kind`), reads
it (``*_reader`` modules) and logs it, with a layout of one tab per stage. A ``simify run``
folder is logged whole: its scene, its search on the ``generation`` timeline, its evaluation
and its execution on the ``execution_s`` timeline, the same scene's meshes in every stage.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from simify.view import layout, tables
from simify.view.arm import TCP_LINK
from simify.view.execution_reader import ExecutionView, read_execution
from simify.view.folders import (
    EXECUTION,
    PIPELINE,
    PIPELINE_PARTS,
    SCENE,
    SEARCH,
    folder_kind,
    inside,
    member,
    read_json,
)
from simify.view.motion import arm_motion, look_time, object_motion
from simify.view.recorder import Recorder
from simify.view.scene_reader import SceneView, read_scene
from simify.view.search_reader import SearchView, read_search


def record_folder(folder: str | Path, recorder: Recorder, *, scene_dir: str | Path | None = None):
    """Log ``folder`` (a scene, search, execution or ``simify run`` folder).

    Args:
        folder: The output folder.
        recorder: Where to log it.
        scene_dir: The scene of a lone search or execution folder (``--scene``).

    Returns:
        The folder's kind.

    Raises:
        ViewError: The folder, or a file in it, cannot be shown (named with the reason).
    """
    root = Path(folder)
    kind = folder_kind(root)
    scene = None if scene_dir is None or kind in (SCENE, PIPELINE) else read_scene(scene_dir)
    tabs: list[Any] = []
    kinds: list[str] = []
    if kind == PIPELINE:
        kinds = record_pipeline(root, recorder, tabs)
    elif kind == SCENE:
        record_scene(read_scene(root), recorder, tabs)
    elif kind == SEARCH:
        record_search(read_search(root, scene=scene), recorder, tabs)
    else:
        record_execution(read_execution(root, scene=scene), recorder, tabs)
    rr = recorder.canvas.rr
    kinds = kinds or [kind]
    recorder.canvas.layout(layout.blueprint(rr, tabs, timeline=layout.timeline_for(kinds)))
    recorder.close()
    return kind


def _extent(scene: SceneView | None, poses: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """Centre and radius of the objects (for the camera of a 3D view)."""
    points = [p[:3] for p in poses]
    if scene is not None:
        points += [o.pose[:3] for o in scene.objects]
    if not points:
        return np.zeros(3), 0.3
    points = np.asarray(points)
    radius = max(0.12, float(np.linalg.norm(points.max(0) - points.min(0))) / 2 + 0.08)
    return points.mean(axis=0), radius


def record_scene(scene: SceneView, recorder: Recorder, tabs: list[Any]) -> None:
    """A scene folder: points over meshes, per-object numbers, the masks."""
    recorder.canvas.no_time()
    recorder.scene(scene)
    recorder.note("scene/numbers", tables.scene_table(scene))
    centre, radius = _extent(scene, [])
    tabs.append(layout.scene_tab(recorder.canvas.rr.blueprint, centre, radius))


def record_search(
    search: SearchView, recorder: Recorder, tabs: list[Any], *, live: bool = False
) -> None:
    """A search folder: the best arrangement, the rewards per generation, the candidates.

    ``live``: the generations were logged as they ran (:mod:`simify.view.live`).
    """
    recorder.canvas.no_time()
    if search.scene is not None:
        recorder.arrangement(search.scene, search.order, search.goals)
    for row in () if live else search.history:
        recorder.generation(row)
    if search.validation:
        recorder.validation(search.validation)
    recorder.note("search/summary", tables.search_summary(search))
    centre, radius = _extent(search.scene, list(search.goals.values()))
    tabs.append(layout.search_tab(recorder.canvas.rr.blueprint, centre, radius))


def record_execution(
    view: ExecutionView, recorder: Recorder, tabs: list[Any], *, live: bool = False
) -> None:
    """An execution folder: the arm and the objects over time, the looks, the pictures.

    ``live``: the world, the arm's motion, the looks, the outcomes and the segments' lines were
    logged as they happened (:mod:`simify.view.live`); the rest is logged here.
    """
    recorder.canvas.no_time()
    if not live:
        recorder.execution_world(view.scene, view.base_pose)
    motion = arm_motion(view)
    canvas = recorder.canvas
    if motion is not None:
        drawn = {k: v for k, v in motion.links.items() if k != TCP_LINK}  # the TCP: no mesh
        if not live:
            recorder.arm(motion.times, drawn)
        for j in range(motion.qpos.shape[1]):
            canvas.series(f"execution/joints/joint{j + 1}", f"joint {j + 1}")
            canvas.values_over_time(f"execution/joints/joint{j + 1}", motion.times,
                                    motion.qpos[:, j])  # fmt: skip
    for outcome in view.outcomes:
        obj = None if view.scene is None else view.scene.object(outcome.name)
        if obj is not None:
            times, poses = object_motion(view, motion, outcome.name, obj.pose)
            recorder.moved(outcome.name, times, poses)
        elif outcome.goal is not None:  # no scene: the goal's frame alone
            canvas.pose(f"execution/world/goals/{outcome.name}", outcome.goal, static=True)
            canvas.axes(f"execution/world/goals/{outcome.name}", 0.05)
        if live:
            continue
        for look in outcome.looks:
            recorder.look(look_time(view, outcome.name, str(look.get("purpose"))),
                          outcome.name, look)  # fmt: skip
        own = [k.time for k in view.keyframes if k.name == outcome.name]
        recorder.placed(own[-1] if own else 0.0, outcome.name, None, ok=outcome.ok,
                        stage=outcome.stage, reason=outcome.reason)  # fmt: skip
    for key in () if live else view.keyframes:
        canvas.at_seconds(key.time)
        canvas.event("execution/log", f"{key.name}: {key.segment} {key.status}")
    for seconds, path in view.pictures:
        canvas.at_seconds(seconds)
        canvas.picture("execution/pictures", path)
    recorder.note("execution/summary", tables.execution_summary(view, motion))
    goals = [o.goal for o in view.outcomes if o.goal is not None]
    centre = _extent(view.scene, goals)[0]
    tabs.append(layout.execution_tab(canvas.rr.blueprint, centre, view.base_pose[:3]))


def finish_search(
    folder: Path, recorder: Recorder, tabs: list[Any], scene_dir: str | Path | None = None
) -> None:
    """What a finished search folder adds to its live recording (see :func:`record_search`)."""
    scene = None if scene_dir is None else read_scene(scene_dir)
    record_search(read_search(folder, scene=scene), recorder, tabs, live=True)


def finish_execution(
    folder: Path, recorder: Recorder, tabs: list[Any], scene_dir: str | Path | None = None
) -> None:
    """What a finished execution folder adds to its live recording (see
    :func:`record_execution`).
    """
    scene = None if scene_dir is None else read_scene(scene_dir)
    record_execution(read_execution(folder, scene=scene), recorder, tabs, live=True)


def record_pipeline(root: Path, recorder: Recorder, tabs: list[Any]) -> list[str]:
    """A ``simify run`` folder: every stage that finished, in one recording."""
    record_file = member(root, "pipeline.json")
    record = read_json(record_file)
    folders = {kind: inside([root], name, record_file) for kind, name in PIPELINE_PARTS}
    kinds: list[str] = []
    scene = None
    if (folders[SCENE] / "scene.json").is_file():
        scene = read_scene(folders[SCENE])
        record_scene(scene, recorder, tabs)
        kinds.append(SCENE)
    if folders[SEARCH].is_dir() and any(folders[SEARCH].iterdir()):
        if scene is None:
            scene = _no_scene(folders[SCENE])
        record_search(read_search(folders[SEARCH], scene=scene), recorder, tabs)
        kinds.append(SEARCH)
    evaluation = read_json(member(root, "evaluation", "evaluate.json"), required=False)
    if (folders[EXECUTION] / "execution.json").is_file():
        record_execution(read_execution(folders[EXECUTION], scene=scene), recorder, tabs)
        kinds.append(EXECUTION)
    recorder.note("pipeline/summary", tables.pipeline_summary(record, evaluation))
    rrb = recorder.canvas.rr.blueprint
    tabs.insert(0, rrb.TextDocumentView(origin="pipeline/summary", name="run"))
    if not kinds:
        from simify.view.errors import ViewError

        raise ViewError(record_file, "no stage has finished yet: nothing to show")
    return kinds


def _no_scene(folder: Path) -> None:
    """A run folder whose search finished without its scene: refused, naming the scene."""
    from simify.view.errors import ViewError

    raise ViewError(folder / "scene.json", "missing, but the search of this run needs it")
