"""Plan one object's pick-and-place in a world of perceived poses: grasps, ranking, motion.

What the executor does for each object before it moves anything, and what the feasibility check
(:mod:`robot.feasibility`) does for every object of a candidate plan without moving anything:
sample antipodal grasps on the object's complete mesh, keep those free of collisions at the pick
and at the place, rank them by reachability (IK at the pick, the place and above both), and plan
the eight segments for the best ones until one plans or the budget is spent.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from robot.execute_config import ExecuteConfig
from robot.grasps import Grasp, filter_pick_place, iter_ranked, sample_grasps, world_parts
from robot.identity_cache import IdentityCache
from robot.kinematics import SeededReach
from robot.motion import (
    HeldObject,
    Obstacles,
    Planner,
    mesh_points,
    plan_pick_and_place,
    table_box,
)
from robot.object_shape import equivalent_goals, grasp_surface, half_turn_symmetries
from robot.trajectory import ObjectMotion
from simify_scene.scene_format import SceneSpec

#: The Panda's ready pose (Franka's: the hand 31 cm in front of the base, 49 cm up), rad.
#: ManiSkill's rest keyframe holds the hand 62 cm out and 17 cm up, among the objects.
READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
APPROACH = 0.08  # m: the pre-grasp and retreat distance along the approach axis
LIFT = np.array([0.0, 0.0, 0.10, 0.0, 0.0, 0.0, 0.0])  # the planner's lift and hover height
#: Fewer collision-free grasps than this at a goal, and none planned: sample DENSER times as
#: many contacts and try again.
FEW_FREE = 8
DENSER = 4
#: The narrowest grasp tried (m). A scanned can's rim and seams are flanges 2-9 mm across that
#: the sampler finds antipodal; pinched there, the can stayed on the table (3 of 5
#: executions). A tape roll's wall, 1-1.5 cm, is still grasped.
MIN_GRASP_WIDTH = 0.01
#: What :attr:`PickPlan.failure` says when no grasp is free and reachable.
NO_GRASP = "no collision-free, reachable grasp"


@dataclass
class PickPlan:
    """The outcome of :func:`plan_pick`.

    Attributes:
        motion: The planned motion, or None.
        failure: Why there is none (empty when planned).
        grasp: The grasp planned (or the last one tried), or None.
        counts: Grasps sampled / collision-free / tried by the planner.
        failures: Each tried grasp's failure, with its planning time.
        seconds: Wall time, grasp sampling included.
        goal: ``(7,)`` the release pose planned to: the plan's goal or a half-turned twin of
            it (at a failure: the one preferred).
        symmetry: ``""`` for the plan's goal, else the twin's half-turn axis.
        goal_blocked: The held object's own way down to the goal is blocked: no grasp or
            base pose plans it (the grasps after the first were not tried).
    """

    motion: ObjectMotion | None
    failure: str
    grasp: Grasp | None
    counts: tuple[int, int, int]
    failures: list[str] = field(default_factory=list)
    seconds: float = 0.0
    goal: np.ndarray | None = None
    symmetry: str = ""
    goal_blocked: bool = False


def object_obstacles(
    scene: SceneSpec, poses: dict[str, np.ndarray], skip: str
) -> tuple[Obstacles, list]:
    """Planner obstacles (the table, the other objects as points) and grasp-filter parts."""
    points, parts = [], []
    for obj in scene.objects:
        if obj.name == skip:
            continue
        pose = poses[obj.name]
        points.append(mesh_points(obj.visual, pose, spacing=0.01))
        parts += world_parts(obj.convex_parts, pose)
    cloud = np.concatenate(points) if points else None
    return Obstacles(boxes=[table_box(scene.table.top_z)], points=cloud), parts


def _among(grasp: Grasp, poses: Sequence[np.ndarray]) -> bool:
    """Whether ``grasp`` (or its half-turned twin) is one of the object-frame ``poses``."""
    twin = grasp.flipped().pose
    return any(
        np.allclose(grasp.pose, p, atol=1e-9) or np.allclose(twin, p, atol=1e-9) for p in poses
    )


def _ranked(free: list, reach: SeededReach, pick, goal, rank_pool: int | None):
    """The grasps the arm reaches at the pick, the place and 10 cm above both, best first.

    Lazy: the planner takes them one by one, so the grasps after the first one it can plan
    for cost no IK. Each IK query is seeded from the nearest pose solved before (see
    :class:`robot.kinematics.SeededReach`) and stops at its first collision-free solution.
    """
    pool = sorted(free, key=lambda g: -g.quality)
    if rank_pool is not None:
        pool = pool[:rank_pool]
    return iter_ranked(pool, reach, object_poses=[pick, goal, pick + LIFT, goal + LIFT])


def plan_pick(
    planner: Planner,
    scene: SceneSpec,
    name: str,
    poses: dict[str, np.ndarray],
    goal: np.ndarray,
    q: np.ndarray,
    config: ExecuteConfig,
    failed: Sequence[np.ndarray] = (),
) -> PickPlan:
    """Plan the pick-and-place of object ``name`` from ``poses[name]`` to ``goal``.

    Grasps are sampled on the object's grasp surface (:func:`robot.object_shape.grasp_surface`),
    none narrower than :data:`MIN_GRASP_WIDTH`; where a goal leaves fewer than
    :data:`FEW_FREE` of them free and none plans, on :data:`DENSER` times as many contacts.
    The goal may be replaced by a half-turned twin that fills the same space
    (:func:`robot.object_shape.equivalent_goals`, the least tilt from the object's present
    orientation first, at most ``config.symmetric_goals`` of them); :attr:`PickPlan.goal` is
    the one planned.

    Args:
        planner: The robot (its world is replaced).
        scene: The scene (meshes, convex parts, the table).
        name: The object to move.
        poses: ``(7,)`` world pose of every object of the scene, as perceived now.
        goal: ``(7,)`` the object's pose at the release.
        q: ``(7,)`` where the arm is.
        config: Grasp samples, budget, speed.
        failed: Object-frame grasp poses that failed before (left out).
    """
    t0 = time.perf_counter()
    obj = scene.object(name)
    sampled = _GraspPool(obj, config, failed)
    world = _PickWorld.of(scene, obj, poses)
    goals = [(np.asarray(goal, dtype=float), "")]
    if config.symmetric_goals > 0:
        twins = equivalent_goals(goal, poses[name], half_turn_symmetries(obj))
        goals = twins[: config.symmetric_goals]
    first, blocked = None, True
    for option, axis in goals:
        out = _plan_to(planner, scene, obj, poses[name], world, option, q, config, sampled.grasps)
        if out.motion is None and out.counts[1] < FEW_FREE and not out.goal_blocked:
            # a pose that leaves few grasps free (a box laid on its side on a tower) is
            # searched again with DENSER times the samples before it is given up
            out = _plan_to(
                planner, scene, obj, poses[name], world, option, q, config, sampled.denser()
            )
        out.goal, out.symmetry = option, axis
        if out.motion is not None:
            break
        first, blocked = first or out, blocked and out.goal_blocked
    else:
        out = first  # the failure at the preferred goal
        out.goal_blocked = blocked  # every twin's way down is blocked too
    out.seconds = time.perf_counter() - t0
    return out


class _GraspPool:
    """An object's grasps (those that failed before left out), and a denser set on demand."""

    def __init__(self, obj, config: ExecuteConfig, failed: Sequence[np.ndarray]):
        self._obj, self._config, self._failed = obj, config, failed
        self.grasps = self._sample(config.grasp_samples, config.seed)
        self._denser: list[Grasp] | None = None

    def denser(self) -> list[Grasp]:
        if self._denser is None:
            seed = self._config.seed + 1  # other contacts than the first set's
            self._denser = self._sample(DENSER * self._config.grasp_samples, seed)
        return self._denser

    def _sample(self, count: int, seed: int) -> list[Grasp]:
        grasps = sampled_grasps(self._obj, count, seed)
        return [g for g in grasps if not _among(g, self._failed)]


#: Grasp sets kept by :func:`sampled_grasps`, by grasp surface, centre of mass, count and seed.
_sampled = IdentityCache(32)


def sampled_grasps(obj, count: int, seed: int) -> list[Grasp]:
    """``obj``'s grasps (object frame) on its grasp surface, sampled once per surface, centre of
    mass, count and seed.

    They do not depend on where the object stands, and the feasibility check plans each object
    of up to 8 candidates from one or more base poses: sampling each time was most of its time
    (7 of 10 s for two candidates of a one-box plan).
    """
    surface = grasp_surface(obj)

    def compute() -> tuple[Grasp, ...]:
        return tuple(
            sample_grasps(
                surface,
                num_samples=count,
                seed=seed,
                center_of_mass=obj.center_of_mass,
                min_width=MIN_GRASP_WIDTH,
            )
        )

    return list(_sampled.get(surface, (obj.center_of_mass, count, seed), compute))


@dataclass(frozen=True)
class _PickWorld:
    """What planning one object sees whatever its goal: the other objects (as the planner's
    obstacles and as the grasp filter's convex parts, the same at the pick and at the place,
    since only this object moves) and the object itself, held and as the approach sees it.
    """

    obstacles: Obstacles
    parts: list
    held: HeldObject
    held_points: np.ndarray

    @classmethod
    def of(cls, scene: SceneSpec, obj, poses: dict[str, np.ndarray]) -> _PickWorld:
        obstacles, parts = object_obstacles(scene, poses, skip=obj.name)
        pick = poses[obj.name]
        held = HeldObject(obj.name, tuple(obj.convex_parts), tuple(float(v) for v in pick))
        held_points = mesh_points(obj.visual, pick, spacing=0.01)  # the approach avoids it
        return cls(obstacles, parts, held, held_points)


def _plan_to(
    planner, scene, obj, pick, world: _PickWorld, goal, q, config: ExecuteConfig, grasps
) -> PickPlan:
    """:func:`plan_pick` to one goal with the grasps sampled."""
    name, obstacles = obj.name, world.obstacles
    parts, top_z = world.parts, scene.table.top_z
    free = filter_pick_place(grasps, pick, parts, goal, parts, table_z=top_z)
    planner.set_obstacles(obstacles)  # the reachability checks see this object's world
    reach = SeededReach(planner.ik, READY)
    ranked = _ranked(free, reach, pick, goal, config.rank_pool)
    out = PickPlan(None, NO_GRASP, None, (len(grasps), len(free), 0))
    held, held_points = world.held, world.held_points
    t_plan = time.perf_counter()
    for tried, grasp in enumerate(itertools.islice(ranked, config.grasps_to_try), 1):
        if tried > 1 and time.perf_counter() - t_plan > config.planning_budget:
            out.failure += f" (then the {config.planning_budget:g} s planning budget ran out)"
            break
        tic = time.perf_counter()
        out.grasp, out.counts = grasp, (len(grasps), len(free), tried)
        result = plan_pick_and_place(
            planner, q, grasp.world_pose(pick), grasp.world_pose(goal), obstacles,
            approach=APPROACH, speed=config.speed, held_object=held, held_points=held_points,
            object_name=name, ik_seeds=[*reach.solutions(4), READY],
            approach_force=config.approach_force, via=READY,
        )  # fmt: skip
        if isinstance(result, ObjectMotion):
            out.motion, out.failure = result, ""
            break
        out.failure = str(result)
        out.failures.append(f"{out.failure} ({time.perf_counter() - tic:.2f} s)")
        if result.grasp_independent:  # another grasp moves the object the same way down
            out.goal_blocked = True
            break
    return out
