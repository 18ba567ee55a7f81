"""The ``dry-run`` driver: validates every segment and writes the trajectories to a JSON file.

Nothing moves. Each segment is checked (finite numbers, times, joint and velocity limits, a start
that continues from the previous segment's end, gripper command); a valid one is appended and
the whole file is rewritten atomically, so the file always holds exactly the segments that
passed, and a bad segment writes nothing. :func:`load_trajectories` reads the file back and
:func:`validate_file` checks it again.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from robot.drivers.base import (
    Driver,
    DriverError,
    JointLimits,
    SegmentResult,
    check_segment,
    panda_limits,
    stage_of,
)
from robot.trajectory import PANDA_DOF, Segment, TimedTrajectory
from simify_scene.files import atomic_write_text
from simify_scene.scene_format import SceneSpec, load_scene

FORMAT = "simify-trajectories/1"


class DryRunDriver(Driver):
    """Checks segments and records them in a JSON file; moves nothing.

    Args:
        path: The JSON file to write (replaced atomically after every valid segment).
        limits: Joint limits (the Panda's, from the URDF, by default).
        continuity_tolerance: Largest jump allowed between one segment's end and the next
            segment's start (rad).
        pose_source: Optional ``name -> pose`` callback for :meth:`object_pose`; by default the
            scene's initial poses (nothing moves in a dry run).
    """

    name = "dry-run"

    def __init__(
        self,
        path: str | Path,
        limits: JointLimits | None = None,
        continuity_tolerance: float = 1e-3,
        pose_source: Callable[[str], np.ndarray] | None = None,
    ):
        self.path = Path(path)
        self.limits = limits or panda_limits()
        self.continuity_tolerance = float(continuity_tolerance)
        self.pose_source = pose_source
        self.scene: SceneSpec | None = None
        self._q: np.ndarray | None = None
        self._doc: dict[str, Any] | None = None

    def start(self, scene: SceneSpec | str | Path | None, q_start: np.ndarray) -> None:
        """Record the scene and the start joint positions, and write an empty file."""
        q = np.asarray(q_start, dtype=float)
        if q.shape != (PANDA_DOF,) or not np.all(np.isfinite(q)):
            raise DriverError(f"q_start must be 7 finite joint positions, got {q!r}")
        bad = (q < self.limits.lower) | (q > self.limits.upper)
        if bad.any():
            j = int(np.argwhere(bad)[0][0])
            raise DriverError(
                f"q_start: {self.limits.names[j]} = {q[j]:.4f} rad is outside"
                f" [{self.limits.lower[j]:.4f}, {self.limits.upper[j]:.4f}]"
            )
        if scene is not None and not isinstance(scene, SceneSpec):
            scene = load_scene(scene)
        self.scene = scene
        self._q = q
        self._doc = trajectories_doc(scene, q, [])
        self._write()

    def execute(self, segment: Segment) -> SegmentResult:
        """Validate a segment; if valid, append it to the file."""
        if self._doc is None or self._q is None:
            raise DriverError("the dry-run driver is not started: call start(scene, q_start)")
        problems = check_segment(segment, self.limits, self._q, self.continuity_tolerance)
        if problems:
            reason = "; ".join(problems) + f" (not written to {self.path.name})"
            return SegmentResult(segment.name, "error", self._q.copy(), reason=reason)
        self._doc["segments"].append(segment_to_dict(segment))
        self._write()
        if segment.trajectory is not None:
            self._q = np.asarray(segment.trajectory.qpos[-1], dtype=float).copy()
        duration = segment.trajectory.duration if segment.trajectory is not None else 0.0
        return SegmentResult(
            segment.name, "reached", self._q.copy(), gripper=segment.gripper, time=duration
        )

    def object_pose(self, name: str) -> np.ndarray:
        """The pose from ``pose_source``, else the object's initial pose in the scene."""
        if self.pose_source is not None:
            return np.asarray(self.pose_source(name), dtype=float)
        if self.scene is None:
            raise DriverError("no scene and no pose_source: object poses are unknown")
        return self.scene.object(name).initial_pose.as_array()

    def close(self) -> None:
        """Nothing to release: the file is complete after every segment."""

    def _write(self) -> None:
        atomic_write_text(self.path, json.dumps(self._doc, indent=1) + "\n")


def trajectories_doc(
    scene: SceneSpec | None, q_start: np.ndarray, segments: list[Segment]
) -> dict[str, Any]:
    """A ``simify-trajectories/1`` document: the scene, the start joints and the segments."""
    return {
        "format": FORMAT,
        "scene": None
        if scene is None
        else {"name": scene.name, "path": str(scene.root), "sha256": scene.sha256},
        "q_start": np.asarray(q_start, dtype=float).tolist(),
        "segments": [segment_to_dict(s) for s in segments],
    }


def as_ran(segment: Segment, result: SegmentResult) -> Segment | None:
    """The part of a segment the arm ran: cut where a guard stopped it or an error ended it
    (its samples up to the result's time, then the measured end at rest); None where nothing
    was sent.
    """
    traj = segment.trajectory
    if result.status == "reached" or traj is None:
        return segment if result.status != "error" or result.time > 0 else None
    if result.time <= 0:
        return None
    keep = traj.times < result.time
    end = np.asarray(result.qpos, dtype=float)[None]
    zero = np.zeros_like(end)
    cut = TimedTrajectory(
        np.r_[traj.times[keep], result.time],
        np.concatenate([traj.qpos[keep], end]),
        np.concatenate([traj.qvel[keep], zero]),
        np.concatenate([traj.qacc[keep], zero]),
    )
    return Segment(segment.name, cut, segment.gripper, segment.guarded, segment.force_threshold)


def segment_to_dict(segment: Segment) -> dict[str, Any]:
    """A segment as JSON-ready data."""
    traj = segment.trajectory
    return {
        "name": segment.name,
        "stage": stage_of(segment.name),
        "guarded": bool(segment.guarded),
        "force_threshold": float(segment.force_threshold),
        "gripper": None if segment.gripper is None else float(segment.gripper),
        "trajectory": None if traj is None else traj.to_dict(),
    }


def segment_from_dict(data: dict[str, Any]) -> Segment:
    """Inverse of :func:`segment_to_dict`."""
    traj = data.get("trajectory")
    return Segment(
        name=data["name"],
        trajectory=None if traj is None else TimedTrajectory.from_dict(traj),
        gripper=data.get("gripper"),
        guarded=bool(data.get("guarded", False)),
        force_threshold=float(data.get("force_threshold", 10.0)),
    )


def load_trajectories(path: str | Path) -> tuple[np.ndarray, list[Segment]]:
    """Read a dry-run file back.

    Returns:
        The start joint positions ``(7,)`` and the segments in order.

    Raises:
        ValueError: Not a dry-run file, named with the reason.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON: {exc.msg}") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"{path}: format: expected {FORMAT!r}")
    try:
        return np.asarray(doc["q_start"], dtype=float), [
            segment_from_dict(s) for s in doc["segments"]
        ]
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: malformed segment data: {exc}") from exc


def validate_file(
    path: str | Path, limits: JointLimits | None = None, continuity_tolerance: float = 1e-3
) -> list[str]:
    """Check a dry-run file again, segment after segment; empty when everything passes."""
    q, segments = load_trajectories(path)
    problems: list[str] = []
    for segment in segments:
        problems += check_segment(segment, limits, q, continuity_tolerance)
        if segment.trajectory is not None:
            q = np.asarray(segment.trajectory.qpos[-1], dtype=float)
    return problems
