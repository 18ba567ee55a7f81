"""What an execution reports: per object the stage it reached and why, and the whole run.

:class:`ObjectOutcome` and :class:`ExecutionReport` are the executor's results
(:class:`robot.executor.Executor`); their ``to_dict`` is ``execution.json``. The helpers here
judge a placement and record the looks. An :class:`ExecutionWatcher` is told each segment and
each object's outcome while the execution runs (a live recording).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from robot.drivers.base import SegmentResult
from robot.perception import RegisteredPoses
from robot.trajectory import ObjectMotion, Segment
from simify_scene.plan_format import plan_drop_gap


@dataclass
class ObjectOutcome:
    """What happened to one object.

    Attributes:
        name: The object.
        stage: The last stage reached (:data:`robot.trajectory.STAGES`), ``"done"`` if placed.
        ok: Placed within tolerance.
        reason: Why it stopped (empty when ok).
        grasps: Grasps sampled / collision-free / tried by the planner.
        planning_seconds: Time spent sampling grasps and planning.
        position_error: Distance of the object from its goal when the hand let go (m), NaN if
            unknown.
        release_offset: Where the object was when the hand let go, minus its goal (m, world
            frame), None if unknown.
        segments: The driver's per-segment results.
        planning_failures: Why the planner failed for each grasp it tried before the one it
            planned (or all of them, at a planning failure), with the seconds each took.
        attempts: Grasp attempts made (see :attr:`ExecuteConfig.grasp_attempts`).
        earlier_failures: Why each attempt before the last one failed.
        perception_error: How far the perceived pick pose was from the driver's:
            ``position_m`` and ``surface_m`` (ADD-S), and the ``seconds`` the look took (not
            part of ``planning_seconds``); None when the executor perceives the driver's poses
            themselves.
        symmetry: ``""`` when the object went to the plan's goal, else the axis of the half
            turn that gave the twin goal it went to (see :mod:`robot.object_shape`).
        goal: ``(7,)`` the release pose planned to, None before planning.
        looks: With a camera, each look's estimate of this object while it was handled, in
            order: ``look`` (the frame's number), ``purpose`` (``"pick"``, ``"lift"``,
            ``"release"``), ``points``, ``fitness`` and ``rmse`` (m; None where too few points
            were seen to register) and ``source`` (how its points were found).
        hold: With a camera, where the look after the lift saw the object in the hand against
            where the grasp was planned to hold it: ``position_m``, ``turn_deg``, and
            ``replanned`` (the transfer and the place planned again from the hold seen) or
            ``replan_failure``; None where the lift was not seen.
    """

    name: str
    stage: str
    ok: bool
    reason: str = ""
    grasps: tuple[int, int, int] = (0, 0, 0)
    planning_seconds: float = 0.0
    position_error: float = math.nan
    segments: list[dict[str, Any]] = field(default_factory=list)
    perception_error: dict[str, float] | None = None
    release_offset: tuple[float, float, float] | None = None
    planning_failures: list[str] = field(default_factory=list)
    attempts: int = 1
    earlier_failures: list[str] = field(default_factory=list)
    symmetry: str = ""
    goal: np.ndarray | None = field(default=None, repr=False)
    looks: list[dict[str, Any]] = field(default_factory=list)
    hold: dict[str, Any] | None = None
    #: The failure can be tried again with another grasp (the hand backed out, or let go).
    retry: bool = field(default=False, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {
            "name": self.name,
            "stage": self.stage,
            "ok": self.ok,
            "reason": self.reason,
            "grasps": {"sampled": self.grasps[0], "free": self.grasps[1], "tried": self.grasps[2]},
            "planning_seconds": self.planning_seconds,
            "position_error_m": None if math.isnan(self.position_error) else self.position_error,
            "segments": self.segments,
            "perception_error": self.perception_error,
            "planning_failures": list(self.planning_failures),
            "attempts": self.attempts,
            "earlier_failures": list(self.earlier_failures),
            "release_offset_m": None if self.release_offset is None else list(self.release_offset),
            "symmetry": self.symmetry,
            "goal_pose": None if self.goal is None else [float(v) for v in self.goal],
            "look_count": len(self.looks),
            "looks": [dict(look) for look in self.looks],
            "hold": None if self.hold is None else dict(self.hold),
        }


class ExecutionWatcher(Protocol):
    """Told what an execution does while it does it (e.g. a live recording of it)."""

    def started(self, base_pose: np.ndarray) -> None:
        """The arm stands at ``base_pose`` ``(7,)``, at the ready pose, before any motion."""

    def segment(self, name: str, segment: Segment, result: SegmentResult) -> None:
        """Object ``name``'s ``segment`` was handed to the driver, which ran it to ``result``."""

    def outcome(self, outcome: ObjectOutcome) -> None:
        """An object is done with: placed, or stopped at a stage (its looks included)."""


@dataclass
class ExecutionReport:
    """The whole execution.

    ``checks`` says what judged the lift and placement checks: ``"driver"`` (its poses),
    ``"looks"`` (the camera's) or ``"none"`` (a dry run); ``score_from`` where the executed
    score's poses came from (``"driver"``, ``"looks"``, None on a dry run); ``camera`` the
    camera given, None without one.
    """

    driver: str
    objects: list[ObjectOutcome]
    base_pose: np.ndarray
    executed_reward: float | None
    executed_score: float | None
    expected_score: float
    seconds: float
    motions: list[ObjectMotion] = field(default_factory=list)
    perception_noise: dict[str, float] | None = None
    perception: str = "exact"
    checks: str = "driver"
    score_from: str | None = "driver"
    camera: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {
            "driver": self.driver,
            "base_pose": [float(v) for v in self.base_pose],
            "objects": [o.to_dict() for o in self.objects],
            "executed_reward": self.executed_reward,
            "executed_score": self.executed_score,
            "expected_score": self.expected_score,
            "seconds": self.seconds,
            "perception": self.perception,
            "perception_noise": self.perception_noise,
            "checks": self.checks,
            "score_from": self.score_from,
            "camera": self.camera,
        }


def noise_dict(noise: tuple[float, float] | None) -> dict[str, float] | None:
    """``(position_std, rotation_std)`` of a perception noise as the report writes it."""
    if noise is None:
        return None
    return {"position_std": float(noise[0]), "rotation_std": float(noise[1])}


def drop_allowance(plan: dict[str, Any]) -> float:
    """How far below its release pose an object may come to rest (m).

    A drop plan's largest gap (it lets go above whatever is below), else 0.
    """
    return float(plan_drop_gap(plan)[1]) if plan.get("height_mode") == "drop" else 0.0


def placement_error(offset: np.ndarray, drop: float = 0.0) -> float:
    """How far an object at rest is from its goal, ``offset`` (rest minus goal, m) away.

    Up to ``drop`` m straight down is the plan's own drop (:func:`drop_allowance`), not an error.
    """
    dz = float(offset[2])
    vertical = max(dz, 0.0) + max(-dz - drop, 0.0)
    return float(math.hypot(float(np.linalg.norm(offset[:2])), vertical))


def looks_of(perceive: RegisteredPoses, name: str, first: int = 0) -> list[dict[str, Any]]:
    """``name``'s estimates in the looks from ``perceive.looks[first]`` on, JSON-ready."""
    keys = ("look", "purpose", "points", "fitness", "rmse", "source")
    records = [r for r in perceive.looks[first:] if r["name"] == name]
    return [{k: _finite(r[k]) if k in ("fitness", "rmse") else r[k] for k in keys} for r in records]


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None
