"""Carry a plan into motion: per object, grasps, a planned pick-and-place, execution, checks.

For each object in the plan's order: read where it is now (the driver), sample antipodal grasps
on its complete mesh, keep those that are collision-free at the pick and at the place, plan the
eight segments with mplib for the best reachable ones, execute them (the approach and the descent
guarded by the contact force), and check what happened. An approach stopped by a contact backs
out, and a grasp that did not lift the object lets go; then the executor looks again and plans
with another grasp (``ExecuteConfig.grasp_attempts``). Each object reports the stage it reached —
planning, grasp, transfer, placement — and why it stopped there. At the end the task reward of
the poses the objects came to rest in is compared with the plan's expected score.

A driver may simulate a world other than the executor's scene (the sim driver's ``world``: a
reconstruction's found scene against the true one). The executor still plans with its own
scene's meshes and names, its camera draws the world (``driver.world_scene`` at
``driver.world_pose``), and the score is the world's task of the world's bodies.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot.cameras import SimCamera, scene_camera
from robot.drivers.base import Driver
from robot.execute_config import PERCEPTIONS, ExecuteConfig  # noqa: F401  (re-exported)
from robot.motion import (
    Planner,
    plan_retreat,
)
from robot.perception import NoisyPoses, RegisteredPoses, pose_surface_error, same_scene
from robot.pick_planning import APPROACH, READY, plan_pick
from robot.trajectory import GRIPPER_OPEN, STAGES, ObjectMotion, Segment, TimedTrajectory
from simify_gym.tasks import SettledScene, make_task
from simify_scene.scene_format import SceneSpec

SHOULDER_HEIGHT = 0.333  # m above the base: where the Panda's reach is measured from
MIN_REACH = 0.35  # m: picks and places closer to the base (horizontally) are hard to reach
BASE_CLEARANCE = 0.12  # m between the base and any object's footprint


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
        }


@dataclass
class ExecutionReport:
    """The whole execution."""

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
        }


def _noise_dict(noise: tuple[float, float] | None) -> dict[str, float] | None:
    if noise is None:
        return None
    return {"position_std": float(noise[0]), "rotation_std": float(noise[1])}


def goal_poses(plan: dict[str, Any]) -> dict[str, np.ndarray]:
    """Goal pose ``[x, y, z, qw, qx, qy, qz]`` of each object of a plan."""
    return {
        o["name"]: np.array([*o["goal_pose"]["p"], *o["goal_pose"]["q"]], dtype=np.float64)
        for o in plan["objects"]
    }


def base_pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """A robot base pose ``[x, y, z, qw, qx, qy, qz]`` standing upright, turned by ``yaw``."""
    return np.array([x, y, z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def planned_base_pose(
    plan: dict[str, Any], table_z: float, given: tuple[float, float, float] | None = None
) -> np.ndarray | None:
    """Where the arm stands for a plan: ``given`` ``(x, y, yaw)``, else where the plan's
    feasibility check planned, else None (the executor chooses: :func:`choose_base_pose`).
    """
    chosen = given if given is not None else plan.get("feasibility", {}).get("base_pose")
    return None if chosen is None else base_pose(*chosen, z=table_z)


def choose_base_pose(scene: SceneSpec, goals: dict[str, np.ndarray]) -> np.ndarray:
    """Where to stand the arm: close to every pick and place, clear of every object.

    Candidates lie on circles around the centre of the picks and places; the one whose farthest
    pick or place (measured from the shoulder) is nearest wins, facing that centre.
    """
    return base_pose_candidates(scene, goals, 1)[0]


def base_pose_candidates(
    scene: SceneSpec, goals: dict[str, np.ndarray], count: int, spacing: float = 0.25
) -> list[np.ndarray]:
    """The ``count`` best base poses of :func:`choose_base_pose`, at least ``spacing`` m apart.

    Raises:
        ValueError: No candidate is clear of the objects.
    """
    targets = [o.initial_pose.as_array()[:3] for o in scene.movable] + [
        g[:3] for g in goals.values()
    ]
    targets = np.array(targets)
    centre = targets[:, :2].mean(axis=0)
    footprints = [
        (o.initial_pose.as_array()[:2], float(np.linalg.norm(o.visual.extents[:2])) / 2)
        for o in scene.objects
    ] + [(g[:2], 0.05) for g in goals.values()]
    scored = []
    for radius in (0.35, 0.45, 0.55, 0.65):
        for angle in np.linspace(-np.pi, np.pi, 24, endpoint=False):
            xy = centre + radius * np.array([np.cos(angle), np.sin(angle)])
            if any(np.linalg.norm(xy - c) < r + BASE_CLEARANCE for c, r in footprints):
                continue
            shoulder = np.array([*xy, scene.table.top_z + SHOULDER_HEIGHT])
            reach = float(np.linalg.norm(targets - shoulder, axis=1).max())
            # The arm cannot fold onto itself: keep every target out of the base's dead zone.
            near = float(np.linalg.norm(targets[:, :2] - xy, axis=1).min())
            scored.append((reach + max(0.0, MIN_REACH - near) * 4.0, len(scored), xy))
    if not scored:
        raise ValueError("no room beside the objects for the robot base; pass a base pose")
    chosen: list[np.ndarray] = []
    for _, _, xy in sorted(scored):
        if len(chosen) < count and all(np.linalg.norm(xy - c) >= spacing for c in chosen):
            chosen.append(xy)
    return [
        base_pose(xy[0], xy[1], math.atan2(*(centre - xy)[::-1]), scene.table.top_z)
        for xy in chosen
    ]


class Executor:
    """Executes plans on one driver.

    Args:
        scene: The scene the plan was made for.
        driver: A driver (``sim``, ``dry-run``, ``franka``); :meth:`run` starts and closes it.
        base_pose: The robot base pose; default :func:`choose_base_pose`.
        config: Speeds, grasp budget, tolerances.
        log: Progress lines (None: quiet).
    """

    def __init__(
        self,
        scene: SceneSpec,
        driver: Driver,
        base_pose: np.ndarray | None = None,
        config: ExecuteConfig | None = None,
        log: Callable[[str], None] | None = print,
    ):
        self.scene = scene
        self.driver = driver
        self.base_pose = None if base_pose is None else np.asarray(base_pose, dtype=float)
        self.config = config or ExecuteConfig()
        self.say = log or (lambda _: None)
        self.observes = driver.name != "dry-run"  # a dry run moves nothing: no outcome checks
        #: Where the executor perceives an object's pose (to plan from): the driver's pose,
        #: with the configured pose-estimate noise, or a registered depth frame (set in run:
        #: its camera depends on where the arm stands).
        self.perceive: Callable[[str], np.ndarray] = driver.object_pose
        if self.config.perception_noise is not None:
            pos_std, rot_std = self.config.perception_noise
            self.perceive = NoisyPoses(driver.object_pose, pos_std, rot_std, self.config.seed)

    def run(self, plan: dict[str, Any]) -> ExecutionReport:
        """Execute every object of the plan in order; stops at the first failed object."""
        start = time.perf_counter()
        goals = goal_poses(plan)
        base = self.base_pose if self.base_pose is not None else choose_base_pose(self.scene, goals)
        if hasattr(self.driver, "base_pose"):
            self.driver.base_pose = base
        planner = Planner(base)
        self.driver.use_planner(planner)  # the franka driver checks commands against its world
        self._check_world()
        self.driver.start(self.scene, READY)
        q = READY.copy()
        outcomes: list[ObjectOutcome] = []
        motions: list[ObjectMotion] = []
        try:
            if self.config.perception in ("registered", "segmented"):
                self.perceive = self._registered(goals, base)
            for name in plan["order"]:
                outcome, motion, q = self._one(planner, name, goals, q)
                outcomes.append(outcome)
                if motion is not None:
                    motions.append(motion)
                self.say(
                    f"{name}: {'placed' if outcome.ok else 'failed at ' + outcome.stage}"
                    + (f" ({outcome.reason})" if outcome.reason else "")
                )
                if not outcome.ok:
                    break
            reward, score = self._score()
        finally:
            self.driver.close()
        expected = float(plan["expected"]["task_score_mean"])
        return ExecutionReport(
            self.driver.name,
            outcomes,
            base,
            reward,
            score,
            expected,
            time.perf_counter() - start,
            motions,
            _noise_dict(self.config.perception_noise),
            self.config.perception,
        )

    def _simulated(self) -> tuple[SceneSpec, Callable[[str], np.ndarray]]:
        """The scene the driver simulates and how to read its bodies: a driver's world (the
        sim driver's true scene, ``world_pose``), else the executor's own at ``object_pose``.
        """
        scene = getattr(self.driver, "world_scene", None)
        if scene is None or not hasattr(self.driver, "world_pose"):
            return self.scene, self.driver.object_pose
        return scene, self.driver.world_pose

    def _check_world(self) -> None:
        """Refuse the renderer's masks of a world whose bodies are not the executor's objects."""
        world = self._simulated()[0]
        if self.config.perception != "registered" or same_scene(world, self.scene):
            return
        raise ValueError(
            "perception 'registered' takes each object's pixels from the renderer's ids,"
            f" which are the world's bodies ({world.name!r}), not the plan's"
            f" objects ({self.scene.name!r}): use perception 'segmented'"
        )

    def _registered(self, goals: dict[str, np.ndarray], base: np.ndarray) -> RegisteredPoses:
        """A registered-frame perception whose camera draws what the driver simulates."""
        camera_pose = self.config.camera_pose
        if camera_pose is None:
            targets = [o.initial_pose.as_array()[:3] for o in self.scene.movable]
            targets += [g[:3] for g in goals.values()]
            camera_pose = scene_camera(np.array(targets), base, self.scene.table.top_z)
        scene, poses = self._simulated()
        camera = SimCamera(scene, poses, camera_pose, seed=self.config.seed)
        masks = "renderer" if self.config.perception == "registered" else "segmenter"
        return RegisteredPoses(self.scene, camera, masks, seed=self.config.seed)

    # ------------------------------------------------------------------ one object
    def _poses(self) -> dict[str, np.ndarray]:
        if isinstance(self.perceive, RegisteredPoses):
            self.perceive.look()  # a new frame before each object
        return {o.name: self.perceive(o.name) for o in self.scene.objects}

    def _perception_error(self, name: str, perceived: np.ndarray) -> dict[str, float] | None:
        if not self.observes or self.perceive == self.driver.object_pose:
            return None
        truth = self.driver.object_pose(name)
        surface = pose_surface_error(self.scene.object(name).visual, perceived, truth)
        position = float(np.linalg.norm(perceived[:3] - truth[:3]))
        return {"position_m": position, "surface_m": surface}

    def _one(self, planner: Planner, name: str, goals: dict, q: np.ndarray):
        """Pick and place one object, with up to ``grasp_attempts`` tries at the grasp."""
        failed_grasps: list[np.ndarray] = []
        earlier: list[str] = []
        planning = 0.0
        for attempt in range(1, self.config.grasp_attempts + 1):
            outcome, motion, q, grasp = self._attempt(planner, name, goals, q, failed_grasps)
            planning += outcome.planning_seconds
            if outcome.ok or not outcome.retry or attempt == self.config.grasp_attempts:
                break
            earlier.append(f"{outcome.stage}: {outcome.reason}")
            failed_grasps.append(grasp.pose)
            self.say(f"{name}: {outcome.reason}; looking again (attempt {attempt + 1})")
        outcome.attempts, outcome.earlier_failures = attempt, earlier
        outcome.planning_seconds = planning
        if outcome.ok and isinstance(self.perceive, RegisteredPoses):
            self.perceive.expect(name, outcome.goal)  # the next look starts where it was put
        return outcome, motion, q

    def _attempt(self, planner: Planner, name: str, goals: dict, q: np.ndarray, failed: list):
        t0 = time.perf_counter()
        poses = self._poses()
        seen = self._perception_error(name, poses[name])
        if seen is not None:
            seen["seconds"] = time.perf_counter() - t0
        # planning time starts once the poses are known
        found = plan_pick(planner, self.scene, name, poses, goals[name], q, self.config, failed)
        if found.motion is None:
            outcome = ObjectOutcome(
                name, "planning", False, found.failure, found.counts, found.seconds
            )
        else:
            outcome, q = self._execute(
                planner, found.motion, name, poses[name], found.goal, found.counts, found.seconds
            )
        outcome.perception_error, outcome.planning_failures = seen, found.failures
        outcome.symmetry, outcome.goal = found.symmetry, found.goal
        return outcome, found.motion, q, found.grasp

    def _execute(self, planner, motion: ObjectMotion, name, pick, goal, counts, planning):
        results = []
        q = motion.segments[0].trajectory.qpos[0]
        release_error, offset = math.nan, None
        # the lift is judged against where the object truly was, not where it was perceived
        start_z = self.driver.object_pose(name)[2] if self.observes else pick[2]

        def failed(stage: str, reason: str):
            return self._failed(name, stage, reason, counts, planning, results), q

        for segment in motion.segments:
            stopped = any(
                r.segment in ("pre_place", "descent") and r.status == "stopped" for r in results
            )
            if segment.name == "descent" and stopped:
                continue  # the way down met its contact already (the object slid in the hand)
            if segment.name == "release" and stopped:
                # Contact reached early: open the hand where the arm stopped.
                segment = Segment("release", None, gripper=segment.gripper)
            if segment.name == "retreat" and stopped:
                # The guard stopped the descent early: retreat from where the arm is.
                retreat = plan_retreat(planner, q, APPROACH, speed=self.config.speed)
                if not isinstance(retreat, TimedTrajectory):
                    return failed("placement", f"retreat after the guarded stop: {retreat}")
                segment = Segment("retreat", retreat, gripper=segment.gripper)
            result = self.driver.execute(segment)
            results.append(result)
            q = np.asarray(result.qpos, dtype=float)
            if segment.name == "approach" and (result.status == "stopped" or not result.ok):
                return self._back_out(planner, name, result, counts, planning, results)
            if not result.ok:
                return failed(result.stage, result.reason)
            down = segment.name == "descent" or (
                segment.name == "pre_place" and result.status == "stopped"
            )
            if self.observes and down:
                # Placement is judged where the hand lets go: the goal pose is a release pose
                # (the plan may drop an object from above, as its simulation did).
                offset = self.driver.object_pose(name)[:3] - goal[:3]
                release_error = float(np.linalg.norm(offset))
                offset = tuple(float(v) for v in offset)
            if self.observes and segment.name == "lift":
                lifted = self.driver.object_pose(name)[2] - start_z
                if lifted < 0.05:
                    reason = f"object not in the hand after the lift (rose {lifted * 100:.1f} cm)"
                    opened = self.driver.execute(Segment("release", None, gripper=GRIPPER_OPEN))
                    results.append(opened)
                    outcome, q = failed("grasp", reason)
                    outcome.retry = opened.ok  # the hand is open above the table again
                    return outcome, np.asarray(opened.qpos, dtype=float)
        error = math.nan
        if self.observes:
            if hasattr(self.driver, "hold"):
                self.driver.hold(self.config.settle_time)
            error = release_error
            if error > self.config.place_tolerance:
                outcome, q = failed("placement", f"released {error * 100:.1f} cm from its goal")
                outcome.position_error, outcome.release_offset = error, offset
                return outcome, q
        outcome = ObjectOutcome(
            name, "done", True, "", counts, planning, error, [r.to_dict() for r in results]
        )
        outcome.release_offset = offset
        return outcome, q

    def _back_out(self, planner, name, result, counts, planning, results):
        """An approach stopped by a contact (or blocked): back out along the approach line."""
        q = np.asarray(result.qpos, dtype=float)
        reason = f"approach stopped by a contact ({result.reason})"
        if result.status == "error":
            reason = f"approach blocked ({result.reason})"
        back = plan_retreat(planner, q, APPROACH, speed=self.config.speed)
        if not isinstance(back, TimedTrajectory):
            reason += f"; no way back out: {back}"
            return self._failed(name, "grasp", reason, counts, planning, results), q
        backed = self.driver.execute(Segment("retreat", back))
        results.append(backed)
        outcome = self._failed(name, "grasp", reason, counts, planning, results)
        outcome.retry = backed.ok
        return outcome, np.asarray(backed.qpos, dtype=float)

    @staticmethod
    def _failed(name, stage, reason, counts, planning, results) -> ObjectOutcome:
        assert stage in STAGES, stage
        return ObjectOutcome(
            name, stage, False, reason, counts, planning, segments=[r.to_dict() for r in results]
        )

    def _score(self) -> tuple[float | None, float | None]:
        """The task reward and score of where the objects came to rest (None on a dry run).

        With a driver's world, the world's task of its true bodies (a plan is judged by what it
        did to the world, not by the executor's picture of it).
        """
        if not self.observes:
            return None, None
        scene, pose = self._simulated()
        task = make_task(scene)
        poses = np.stack([pose(o.name) for o in scene.dynamic])[None]
        fell = poses[..., 2] < scene.table.top_z - 0.05
        reward = float(task.reward(SettledScene(poses=poses, fell=fell))[0])
        return reward, float(task.score(np.array([reward]))[0])
