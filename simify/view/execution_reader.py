"""An execution folder (``simify execute``) read for the viewer.

``execution.json`` gives the base pose, per object the stage it reached, its goal, where it was
when the hand let go and its looks (points, fitness, RMSE: their poses are not written), and per
segment the arm's joints at the segment's end and the segment's duration: the arm's keyframes.
``trajectories.json`` (written by every execution, as far as the arm ran) adds the whole timed
joint trajectory; a simulated run's ``pictures/`` the rendered key instants. The objects' poses
over time are not written.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from simify.view.errors import ViewError
from simify.view.folders import field as json_field
from simify.view.folders import inside, member, read_json
from simify.view.scene_reader import SceneView

TRAJECTORIES = "trajectories.json"


@dataclass(frozen=True)
class Keyframe:
    """The end of one segment of a pick-and-place.

    Attributes:
        time: Seconds since the start of the execution.
        name: The object handled.
        segment: ``approach``, ``grasp``, ``lift``, ... (robot.trajectory.SEGMENTS).
        stage: The segment's stage (``grasp``, ``transfer``, ``placement``).
        status: The driver's word on it (``reached``, ...).
        qpos: ``(7,)`` the arm's joints at the end, None if not recorded.
        gripper: The hand's opening at the end (m), None if not recorded.
    """

    time: float
    name: str
    segment: str
    stage: str
    status: str
    qpos: np.ndarray | None
    gripper: float | None


@dataclass(frozen=True)
class Outcome:
    """What happened to one object (a row of ``execution.json``'s objects)."""

    name: str
    stage: str
    ok: bool
    reason: str
    goal: np.ndarray | None
    release_offset: np.ndarray | None
    position_error: float | None
    looks: list[dict[str, Any]] = field(default_factory=list)


@dataclass(frozen=True)
class Trajectory:
    """The execution's timed joint trajectory: ``times (T,)``, ``qpos (T, 7)``, ``gripper (T,)``."""

    times: np.ndarray
    qpos: np.ndarray
    gripper: np.ndarray


@dataclass(frozen=True)
class ExecutionView:
    """An execution as the viewer shows it."""

    root: Path
    driver: str
    base_pose: np.ndarray
    outcomes: list[Outcome]
    keyframes: list[Keyframe]
    trajectory: Trajectory | None
    pictures: list[tuple[float, Path]]
    summary: dict[str, Any]
    scene: SceneView | None = None
    notes: list[str] = field(default_factory=list)


def read_execution(folder: str | Path, *, scene: SceneView | None = None) -> ExecutionView:
    """Read an execution folder (``scene``: the plan's scene, for the objects' meshes).

    Raises:
        ViewError: A missing, corrupt or malformed file.
    """
    root = Path(folder).resolve()
    path = member(root, "execution.json")
    data = read_json(path)
    try:
        outcomes = [_outcome(o) for o in json_field(data, "objects", path)]
        keyframes = _keyframes(json_field(data, "objects", path))
        base = np.asarray(json_field(data, "base_pose", path), dtype=np.float64).reshape(7)
    except (KeyError, TypeError, ValueError) as exc:
        raise ViewError(path, f"malformed execution report: {exc!r}") from None
    notes = []
    if scene is None:
        notes.append("no scene given (simify view --scene DIR): objects drawn as their goal frames")
    summary = {k: data.get(k) for k in ("driver", "executed_score", "expected_score", "seconds",
                                        "perception", "checks", "camera")}  # fmt: skip
    end = keyframes[-1].time if keyframes else 0.0
    return ExecutionView(
        root=root,
        driver=str(data.get("driver", "?")),
        base_pose=base,
        outcomes=outcomes,
        keyframes=keyframes,
        trajectory=_trajectory(member(root, TRAJECTORIES)),
        pictures=_pictures(root, data.get("pictures") or [], keyframes, end, path),
        summary=summary,
        scene=scene,
        notes=notes,
    )


def _vector(value: Any, size: int) -> np.ndarray | None:
    return None if value is None else np.asarray(value, dtype=np.float64).reshape(size)


def _outcome(row: dict[str, Any]) -> Outcome:
    return Outcome(
        name=str(row["name"]),
        stage=str(row["stage"]),
        ok=bool(row["ok"]),
        reason=str(row.get("reason", "")),
        goal=_vector(row.get("goal_pose"), 7),
        release_offset=_vector(row.get("release_offset_m"), 3),
        position_error=row.get("position_error_m"),
        looks=list(row.get("looks") or []),
    )


def _keyframes(rows: list[dict[str, Any]]) -> list[Keyframe]:
    """Every segment's end, timed by adding up the segments' durations in order."""
    out, clock = [], 0.0
    for row in rows:
        for seg in row.get("segments") or []:
            clock += max(0.0, float(seg.get("time") or 0.0))
            qpos = seg.get("qpos")
            out.append(
                Keyframe(
                    time=clock,
                    name=str(row["name"]),
                    segment=str(seg.get("segment", "?")),
                    stage=str(seg.get("stage", "?")),
                    status=str(seg.get("status", "?")),
                    qpos=None if qpos is None else np.asarray(qpos, dtype=np.float64)[:7],
                    gripper=None if seg.get("gripper") is None else float(seg["gripper"]),
                )
            )
    return out


def _trajectory(path: Path) -> Trajectory | None:
    """The trajectories as they ran, one after the other on one clock; None without the file."""
    data = read_json(path, required=False)
    if data is None:
        return None
    if not isinstance(data, dict) or data.get("format") != "simify-trajectories/1":
        raise ViewError(path, "format: expected 'simify-trajectories/1'")
    try:
        q = np.asarray(data["q_start"], dtype=np.float64)[:7]
        times, qpos, grip = [0.0], [q], [0.08]
        for seg in data["segments"]:
            traj = seg.get("trajectory")
            if traj is not None:
                t = np.asarray(traj["times"], dtype=np.float64)
                times += list(times[-1] + t[1:] - t[0])
                qpos += list(np.asarray(traj["qpos"], dtype=np.float64)[1:, :7])
                grip += [grip[-1]] * (len(t) - 1)
            if seg.get("gripper") is not None:
                grip[-1] = float(seg["gripper"])
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ViewError(path, f"malformed trajectories: {exc!r}") from None
    return Trajectory(np.asarray(times), np.asarray(qpos), np.asarray(grip))


def _pictures(
    root: Path, names: list[str], keyframes: list[Keyframe], end: float, named_in: Path
) -> list[tuple[float, Path]]:
    """The key-instant pictures (``NN_<object>_<segment>.png``) with the time each shows."""
    out = []
    for name in names:
        path = inside([root], name, named_in)
        match = re.fullmatch(r"\d+_(.+)\.png", path.name)
        if match is None or not path.is_file():
            continue  # the grid and the GIF; a picture removed since
        what = match.group(1)
        if what == "start":
            out.append((0.0, path))
        elif what == "end":
            out.append((end, path))
        else:
            time = next((k.time for k in keyframes if f"{k.name}_{k.segment}" == what), None)
            if time is not None:
                out.append((time, path))
    return out
