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

Given a camera (:class:`robot.camera_sources.Camera`: a RealSense, saved captures, or a
rendered one), the executor sees only through it, as on a real arm, where no driver knows where
the objects are: a look (a frame, the project's segmenter, each object's mesh registered on its
segment: :class:`robot.perception.RegisteredPoses`) before every pick, after every lift (is the
object in the hand?) and after every release (is it at its goal?); the lift and placement
checks, and without ``oracle`` the score, are the looks'. Each object reports its looks.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from robot.camera_sources import Camera, CameraError, RenderedCamera, driver_world
from robot.cameras import default_camera_pose
from robot.drivers.base import Driver, SegmentResult
from robot.execute_config import PERCEPTIONS, ExecuteConfig  # noqa: F401  (re-exported)
from robot.execution_report import (  # noqa: F401  (ObjectOutcome, ExecutionReport re-exported)
    ExecutionReport,
    ExecutionWatcher,
    ObjectOutcome,
    drop_allowance,
    looks_of,
    noise_dict,
    placement_error,
)
from robot.motion import (
    HeldObject,
    Planner,
    PlanningFailure,
    plan_place_from_hold,
    plan_retreat,
    retrace,
    time_checked,
)
from robot.perception import (
    NoisyPoses,
    RegisteredPoses,
    nearest_equivalent,
    pose_surface_error,
    same_scene,
)
from robot.pick_planning import APPROACH, READY, object_obstacles, plan_pick
from robot.trajectory import GRIPPER_OPEN, STAGES, ObjectMotion, Segment, TimedTrajectory
from simify_gym.tasks import SettledScene, make_task
from simify_scene.geometry import matrix_to_pose, pose_to_matrix, quat_angle
from simify_scene.scene_format import SceneSpec

SHOULDER_HEIGHT = 0.333  # m above the base: where the Panda's reach is measured from
MIN_REACH = 0.35  # m: picks and places closer to the base (horizontally) are hard to reach
BASE_CLEARANCE = 0.12  # m between the base and any object's footprint
#: A hold seen after the lift this far (m) or this turned (degrees) from the one planned is
#: planned for again (:meth:`Executor._replanned`); the looks' registrations agree with the
#: truth to 1-3 mm on the rehearsals' objects.
HOLD_SHIFT_M = 0.005
HOLD_TURN_DEG = 3.0


def carried(planner: Planner, pose: np.ndarray, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """Where an object at ``pose``, held rigidly by the hand, is after ``q_from`` -> ``q_to``."""
    hand = pose_to_matrix(planner.fk(q_to)) @ np.linalg.inv(pose_to_matrix(planner.fk(q_from)))
    return matrix_to_pose(hand @ pose_to_matrix(np.asarray(pose, dtype=float)))


def pose_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """How far apart two poses are: metres between their origins, degrees between their frames."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.linalg.norm(a[:3] - b[:3])), math.degrees(float(quat_angle(a[3:], b[3:])))


#: An object this far below where it stood after the lift was knocked away by the grasp (m):
#: off the table (a simulated world has no floor: it falls on), not left on it.
KNOCKED_AWAY = 0.05


def lift_failure(lifted: float) -> str:
    """Why a lift that raised the object ``lifted`` m (under 5 cm) failed."""
    if lifted < -KNOCKED_AWAY:
        return (
            f"object knocked away by the grasp: {-lifted * 100:.0f} cm below where it stood"
            " after the lift (off the table)"
        )
    return f"object not in the hand after the lift (rose {lifted * 100:.1f} cm)"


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
        camera: The executor's eyes (the caller closes it): a look before every pick, after
            every lift and after every release, each object's mesh registered on the
            segmenter's points (``config.perception="registered"``: the renderer's, a
            :class:`~robot.camera_sources.RenderedCamera` of the scene only). The executor then
            never reads ``driver.object_pose`` to perceive or to check. None: poses as
            ``config.perception`` says.
        oracle: The driver's poses are the truth (a simulation's), to report against: each
            pick's ``perception_error`` and the executed score. Default: True without a camera,
            False with one (on a real arm nothing knows better than the looks).
        watch: Told each segment and each object's outcome as they happen
            (:class:`~robot.execution_report.ExecutionWatcher`), e.g. a live recording.

    Raises:
        ValueError: A camera with ``config.perception_noise``, or the renderer's masks of a
            camera that does not render this scene.
    """

    def __init__(
        self,
        scene: SceneSpec,
        driver: Driver,
        base_pose: np.ndarray | None = None,
        config: ExecuteConfig | None = None,
        log: Callable[[str], None] | None = print,
        camera: Camera | None = None,
        oracle: bool | None = None,
        watch: ExecutionWatcher | None = None,
    ):
        self.scene = scene
        self.driver = driver
        self.base_pose = None if base_pose is None else np.asarray(base_pose, dtype=float)
        self.config = config or ExecuteConfig()
        self.say = log or (lambda _: None)
        self.observes = driver.name != "dry-run"  # a dry run moves nothing: no outcome checks
        self.camera = camera
        self.oracle = camera is None if oracle is None else bool(oracle)
        self.perception = self.config.perception
        self.watch = watch
        self._name = ""  # the object being handled (for the watcher)
        self._drop = 0.0  # m a dropped object may rest below its release pose (set per plan)
        #: Every segment handed to the driver, with its result, in order (the motion record).
        self.sent: list[tuple[Segment, SegmentResult]] = []
        self._held: tuple[np.ndarray, np.ndarray] | None = None  # see _execute
        self._hold: dict[str, Any] | None = None  # see _replanned
        self._ran: ObjectMotion | None = None  # that motion, its tail as planned again
        self._arm_q, self._arm_width = READY.copy(), GRIPPER_OPEN  # the arm's joints and hand
        #: A dry run moves nothing, so its driver reports every object where it started: an
        #: object placed is planned around where it was let go (as the feasibility check does).
        self._let_go: dict[str, np.ndarray] = {}
        #: Where the executor perceives an object's pose (to plan from): the driver's pose,
        #: with the configured pose-estimate noise, or registered depth frames (the camera's,
        #: else set in run: a rendered camera's pose depends on where the arm stands).
        self.perceive: Callable[[str], np.ndarray] = driver.object_pose
        if camera is not None:
            if self.config.perception_noise is not None:
                raise ValueError("perception noise is added to exact poses, not to a camera's")
            masks = "renderer" if self.config.perception == "registered" else "segmenter"
            self.perception = "registered" if masks == "renderer" else "segmented"
            self.perceive = RegisteredPoses(scene, camera, masks, seed=self.config.seed)
        elif self.config.perception_noise is not None:
            pos_std, rot_std = self.config.perception_noise
            self.perceive = NoisyPoses(driver.object_pose, pos_std, rot_std, self.config.seed)

    @property
    def by_looks(self) -> bool:
        """The lift and placement are checked by the camera's looks (not the driver's poses)."""
        return self.camera is not None and self.observes

    def run(self, plan: dict[str, Any]) -> ExecutionReport:
        """Execute every object of the plan in order; stops at the first failed object."""
        start = time.perf_counter()
        goals = goal_poses(plan)
        self._drop, self._let_go = drop_allowance(plan), {}
        base = self.base_pose if self.base_pose is not None else choose_base_pose(self.scene, goals)
        if hasattr(self.driver, "base_pose"):
            self.driver.base_pose = base
        planner = Planner(base)
        self.driver.use_planner(planner)  # the franka driver checks commands against its world
        self._arm_q, self._arm_width = READY.copy(), GRIPPER_OPEN
        self._check_world()
        self.driver.start(self.scene, READY)
        if self.watch is not None:
            self.watch.started(base)
        q = READY.copy()
        outcomes: list[ObjectOutcome] = []
        motions: list[ObjectMotion] = []
        try:
            if self.camera is None and self.config.perception in ("registered", "segmented"):
                self.perceive = self._registered(goals, base)
            if isinstance(self.perceive, RegisteredPoses):  # the arm out of every frame
                self.perceive.arm = lambda: planner.link_poses(self._arm_q, self._arm_width)
            for name in plan["order"]:
                self._name = name
                outcome, motion, q = self._one(planner, name, goals, q)
                if self.watch is not None:
                    self.watch.outcome(outcome)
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
        report = ExecutionReport(
            self.driver.name, outcomes, base, reward, score, expected,
            time.perf_counter() - start, motions, noise_dict(self.config.perception_noise),
            self.perception,
        )  # fmt: skip
        report.checks = "looks" if self.by_looks else "driver" if self.observes else "none"
        report.score_from = None if not self.observes else "driver" if self.oracle else "looks"
        report.camera = None if self.camera is None else repr(self.camera)
        return report

    def _check_world(self) -> None:
        """Refuse the renderer's masks of a world whose bodies are not the executor's objects."""
        world = driver_world(self.driver, self.scene)[0]
        if self.camera is not None or self.config.perception != "registered":
            return  # a camera's masks were checked when the executor was made
        if same_scene(world, self.scene):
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
            camera_pose = default_camera_pose(self.scene, goals, base)
        camera = RenderedCamera.of_world(
            self.driver, self.scene, camera_pose, seed=self.config.seed
        )
        masks = "renderer" if self.config.perception == "registered" else "segmenter"
        return RegisteredPoses(self.scene, camera, masks, seed=self.config.seed)

    @property
    def _eyes(self) -> RegisteredPoses:
        """The registered looks (only called where the executor perceives by them)."""
        assert isinstance(self.perceive, RegisteredPoses), type(self.perceive)
        return self.perceive

    # ------------------------------------------------------------------ one object
    def _poses(self) -> dict[str, np.ndarray]:
        if isinstance(self.perceive, RegisteredPoses):
            self.perceive.look("pick")  # a new frame before each object
        poses = {o.name: self.perceive(o.name) for o in self.scene.objects}
        return poses | self._let_go

    def _perception_error(self, name: str, perceived: np.ndarray) -> dict[str, float] | None:
        if not self.observes or not self.oracle or self.perceive == self.driver.object_pose:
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
        first = len(self.perceive.looks) if isinstance(self.perceive, RegisteredPoses) else 0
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
        if isinstance(self.perceive, RegisteredPoses):
            if outcome.ok and not self.by_looks:
                self.perceive.expect(name, outcome.goal)  # the next look starts where it was put
            outcome.looks = looks_of(self.perceive, name, first)
        return outcome, motion, q

    def _send(self, segment: Segment) -> SegmentResult:
        """Run one segment on the driver and keep it, with its result, in :attr:`sent`."""
        result = self.driver.execute(segment)
        self.sent.append((segment, result))
        self._arm_q = np.asarray(result.qpos, dtype=float)  # where the arm is, for the looks
        if result.gripper is not None:
            self._arm_width = float(result.gripper)
        if self.watch is not None:
            self.watch.segment(self._name, segment, result)
        return result

    def _attempt(self, planner: Planner, name: str, goals: dict, q: np.ndarray, failed: list):
        t0 = time.perf_counter()
        try:
            poses = self._poses()
        except CameraError as exc:
            unseen = ObjectOutcome(name, "planning", False, f"no look before the pick: {exc}")
            return unseen, None, q, None
        if isinstance(self.perceive, RegisteredPoses) and not self._eyes.seen(name):
            q, poses = self._look_from_ready(planner, name, poses, q)
        if self.camera is not None and not self._eyes.seen(name):
            # a pose never seen (the scene's, or a look's long ago) is no place for the hand
            unseen = ObjectOutcome(name, "planning", False, "not seen by the look before the pick")
            return unseen, None, q, None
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
            self._ran = found.motion
            outcome, q = self._execute(
                planner, found.motion, name, poses, found.goal, found.counts, found.seconds
            )
            outcome.hold, found.motion = self._hold, self._ran
        outcome.perception_error, outcome.planning_failures = seen, found.failures
        outcome.symmetry, outcome.goal = found.symmetry, found.goal
        return outcome, found.motion, q, found.grasp

    def _execute(self, planner, motion: ObjectMotion, name, poses, goal, counts, planning):
        pick = poses[name]  # the motion was planned in the world of ``poses``
        results = []
        q = motion.segments[0].trajectory.qpos[0]
        release_error, offset = math.nan, None
        self._held = None  # by looks: the object's pose in the hand after the lift, and q then
        # the lift is judged against where the object truly was (the driver's pose), or, by
        # looks, where the look before the pick saw it
        truth = self.observes and not self.by_looks
        start_z = self.driver.object_pose(name)[2] if truth else pick[2]

        def failed(stage: str, reason: str):
            return self._failed(name, stage, reason, counts, planning, results), q

        self._hold = None
        segments = list(motion.segments)  # the segments after the lift may be planned again
        while segments:
            planned = segments.pop(0)
            segment = self._after_stop(planner, planned, results, q)
            if isinstance(segment, str):
                return failed("placement", segment)
            if segment is None:
                continue
            result = self._send(segment)
            results.append(result)
            q = np.asarray(result.qpos, dtype=float)
            if segment.name == "approach" and (result.status == "stopped" or not result.ok):
                came = segment.trajectory.qpos
                return self._back_out(planner, name, result, came, counts, planning, results)
            if not result.ok:
                return failed(result.stage, result.reason)
            down = segment.name == "descent" or (
                segment.name == "pre_place" and result.status == "stopped"
            )
            if truth and down:
                # Placement is judged where the hand lets go: the goal pose is a release pose
                # (the plan may drop an object from above, as its simulation did).
                offset = self.driver.object_pose(name)[:3] - goal[:3]
                release_error = float(np.linalg.norm(offset))
                offset = tuple(float(v) for v in offset)
            if self.by_looks and down:  # the same, by a look with the object still in the hand
                try:
                    release_error, offset = self._released(name, goal, "place", drop=0.0)
                except CameraError as exc:
                    return failed("placement", f"no look before the release: {exc}")
                if offset is None and self._held is not None:
                    # out of view (a drop from high up): where the hand holds it, carried
                    # rigidly from where the look after the lift saw it
                    held = carried(planner, self._held[0], self._held[1], q)
                    offset = tuple(float(v) for v in held[:3] - np.asarray(goal)[:3])
                    release_error = placement_error(np.asarray(offset))
                    self.say(f"{name}: out of view at its release; judged by the hand's pose")
            if self.observes and segment.name == "lift":
                try:
                    lifted = self._lifted(planner, name, pick, start_z, results)
                except CameraError as exc:
                    return failed("grasp", f"no look after the lift: {exc}")
                if lifted < 0.05:
                    opened = self._send(Segment("release", None, gripper=GRIPPER_OPEN))
                    results.append(opened)
                    outcome, q = failed("grasp", lift_failure(lifted))
                    # the hand is open above the table again; an object knocked away from
                    # where it stood is not grasped again there
                    outcome.retry = opened.ok and lifted > -KNOCKED_AWAY
                    return outcome, np.asarray(opened.qpos, dtype=float)
                if self.by_looks and self._eyes.seen(name):
                    segments = self._replanned(planner, name, poses, goal, results, segments)
        return self._placed(name, goal, release_error, offset, failed, results, counts, planning, q)

    def _look_from_ready(self, planner: Planner, name: str, poses: dict, q: np.ndarray):
        """The arm out of the camera's way (to the ready pose), then another look.

        The hand, just back from a release, can stand between the camera and the next object
        to pick. Returns where the arm is and the poses of the last look.
        """
        if np.abs(np.asarray(q, dtype=float) - READY).max() < 1e-3:
            return q, poses  # already out of the way
        planner.set_obstacles(object_obstacles(self.scene, poses, skip="")[0])
        path = planner.plan_to_qpos(q, READY)
        timed = path if isinstance(path, PlanningFailure) else time_checked(
            planner, path, speed=self.config.speed
        )  # fmt: skip
        if not isinstance(timed, TimedTrajectory):
            self.say(f"{name}: not seen, and no way to the ready pose ({timed})")
            return q, poses
        result = self._send(Segment("approach", timed))
        q = np.asarray(result.qpos, dtype=float)
        if not result.ok:
            return q, poses
        self.say(f"{name}: not seen with the arm in view; looking again from the ready pose")
        try:
            return q, self._poses()
        except CameraError:  # no frame: the last look stands, and does not see it
            return q, poses

    def _replanned(self, planner, name: str, poses, goal, results: list, segments: list):
        """The segments after the lift, planned again where the look saw the object in the hand.

        A grasp that turned or shifted the object as the fingers closed left it elsewhere in the
        hand than the transfer was planned with (:func:`robot.motion.plan_place_from_hold`);
        past :data:`HOLD_SHIFT_M` or :data:`HOLD_TURN_DEG` the transfer and the place are
        planned again from the hold seen. Where that fails, the segments planned before stand
        (the driver's checks refuse what collides). :attr:`_hold` says what happened.

        Returns:
            The segments still to run (they release the object at ``goal``).
        """
        grasped = next(r.qpos for r in results if r.segment == "grasp")
        lifted_q = np.asarray(results[-1].qpos, dtype=float)
        planned = carried(planner, poses[name], grasped, lifted_q)
        obj = self.scene.object(name)
        seen = nearest_equivalent(obj.visual, self._held[0], planned, seed=self.config.seed)
        moved, turned = pose_difference(seen, planned)
        self._hold = {"position_m": moved, "turn_deg": turned, "replanned": False}
        if moved <= HOLD_SHIFT_M and turned <= HOLD_TURN_DEG:
            return segments
        obstacles, _ = object_obstacles(self.scene, poses, skip=name)
        held = HeldObject(name, tuple(obj.convex_parts), tuple(float(v) for v in seen))
        seeds = [s.trajectory.qpos[-1] for s in segments if s.name == "transfer"]
        motion = plan_place_from_hold(
            planner, lifted_q, grasped, held, goal, obstacles, approach=APPROACH,
            speed=self.config.speed, ik_seeds=[*seeds, READY], via=READY,
        )  # fmt: skip
        if not isinstance(motion, ObjectMotion):
            self._hold["replan_failure"] = str(motion)
            self.say(f"{name}: held {moved * 100:.1f} cm, {turned:.0f} deg off; kept the plan")
            return segments
        self._hold["replanned"] = True
        self.say(f"{name}: held {moved * 100:.1f} cm, {turned:.0f} deg off; planned again")
        first = self._ran
        done = [s for s in first.segments if s.name in ("approach", "grasp", "lift")]
        self._ran = ObjectMotion(name, first.grasp_pose, motion.place_pose, done + motion.segments)
        return list(motion.segments)

    def _after_stop(self, planner, segment: Segment, results: list, q) -> Segment | str | None:
        """``segment`` as it runs after a guarded stop on the way down.

        Returns:
            The segment to run, None to skip it, or why it cannot run.
        """
        stopped = any(
            r.segment in ("pre_place", "descent") and r.status == "stopped" for r in results
        )
        if not stopped:
            return segment
        if segment.name == "descent":
            return None  # the way down met its contact already (the object slid in the hand)
        if segment.name == "release":
            return Segment("release", None, gripper=segment.gripper)  # open where it stopped
        if segment.name == "retreat":
            # The guard stopped the descent early: retreat from where the arm is.
            place = self._ran.place_pose
            retreat = plan_retreat(planner, q, APPROACH, place=place, speed=self.config.speed)
            if not isinstance(retreat, TimedTrajectory):
                return f"retreat after the guarded stop: {retreat}"
            return Segment("retreat", retreat, gripper=segment.gripper)
        return segment

    def _placed(self, name, goal, error, offset, failed, results, counts, planning, q):
        """The outcome once every segment ran.

        Judged where the object was let go: the driver's pose then, or the look then
        (``error`` and ``offset``); by looks, a look after the release follows, and judges where
        the one before did not see the object.
        """
        if self.observes:
            if hasattr(self.driver, "hold"):
                self.driver.hold(self.config.settle_time)
            if self.by_looks:
                try:
                    after = self._released(name, goal, "release", drop=self._drop)
                except CameraError as exc:
                    return failed("placement", f"no look after the release: {exc}")
                if offset is None:  # the hand hid it before the release: judged where it lies
                    error, offset = after
                if offset is None:
                    return failed("placement", "not seen before or after the release")
            if error > self.config.place_tolerance:
                outcome, q = failed("placement", f"released {error * 100:.1f} cm from its goal")
                outcome.position_error, outcome.release_offset = error, offset
                return outcome, q
        else:
            error = math.nan
            self._let_go[name] = np.asarray(goal, dtype=float)
        outcome = ObjectOutcome(
            name, "done", True, "", counts, planning, error, [r.to_dict() for r in results]
        )
        outcome.release_offset = offset
        return outcome, q

    def _lifted(self, planner: Planner, name: str, pick, start_z: float, results) -> float:
        """How far the object rose in the lift (m): the driver's pose, or a look's."""
        if not self.by_looks:
            return float(self.driver.object_pose(name)[2] - start_z)
        grasped = next(r.qpos for r in results if r.segment == "grasp")
        lifted_q = np.asarray(results[-1].qpos, dtype=float)
        held = carried(planner, pick, grasped, lifted_q)
        eyes = self._eyes
        eyes.expect(name, held)  # where it is if it is in the hand
        eyes.look("lift")
        self._held = (held, lifted_q)
        if not eyes.seen(name):
            # Seen nowhere, so not where it was on the table (a segment there is refound):
            # hidden in the hand, or knocked out of view; the look after the release tells.
            self.say(f"{name}: not seen after the lift; the look after the release checks it")
            return float(held[2] - start_z)
        self._held = (eyes(name), lifted_q)  # where the hand holds it
        return float(eyes(name)[2] - start_z)

    def _released(
        self, name: str, goal: np.ndarray, purpose: str, drop: float
    ) -> tuple[float, tuple | None]:
        """A look at the release pose: ``"place"``, the hand about to let go (where a placement
        is judged, as a plan's goal is a release pose), or ``"release"``, once it came to rest.

        Returns:
            The placement error (:func:`placement_error`, ``drop`` m straight down allowed) and
            where the object was minus its goal (m); ``(nan, None)`` where it was not seen.
        """
        eyes = self._eyes
        eyes.expect(name, goal)
        eyes.look(purpose)
        if not eyes.seen(name):
            return math.nan, None
        offset = eyes(name)[:3] - np.asarray(goal, dtype=float)[:3]
        return placement_error(offset, drop), tuple(float(v) for v in offset)

    def _back_out(self, planner, name, result, came, counts, planning, results):
        """An approach stopped by a contact (or blocked): back out along the approach line, or
        where the look puts something on it, back the way the arm came (``came``, the
        approach's joint samples: :func:`robot.motion.retrace`).
        """
        q = np.asarray(result.qpos, dtype=float)
        reason = f"approach stopped by a contact ({result.reason})"
        if result.status == "error":
            reason = f"approach blocked ({result.reason})"
        back = plan_retreat(planner, q, APPROACH, speed=self.config.speed)
        if not isinstance(back, TimedTrajectory):
            self.say(f"{name}: no straight way back out ({back}); back the way the arm came")
            back = retrace(planner, came, q, speed=self.config.speed)
        if not isinstance(back, TimedTrajectory):
            reason += f"; no way back out: {back}"
            return self._failed(name, "grasp", reason, counts, planning, results), q
        backed = self._send(Segment("retreat", back))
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
        did to the world, not by the executor's picture of it). Without an oracle (a camera on
        a real arm), the scene's task of the poses in the last look.
        """
        if not self.observes:
            return None, None
        scene, pose = driver_world(self.driver, self.scene)
        if not self.oracle:
            if isinstance(self.perceive, RegisteredPoses) and not self.perceive.frames:
                return None, None  # the camera never gave a frame: nothing to score
            scene, pose = self.scene, self.perceive
        task = make_task(scene)
        poses = np.stack([pose(o.name) for o in scene.dynamic])[None]
        fell = poses[..., 2] < scene.table.top_z - 0.05
        reward = float(task.reward(SettledScene(poses=poses, fell=fell))[0])
        return reward, float(task.score(np.array([reward]))[0])
