"""Can the executor carry a plan out? Plan every pick-and-place of it without moving anything.

The search scores an arrangement by its physics alone; an arm may still find no grasp, no IK
or no way out for it (the paper names kinematic feasibility as its main limitation).
:func:`check_plan` runs the executor's own planning (:func:`robot.pick_planning.plan_pick`) for
each object in the plan's order, in the world the executor would see if every earlier object
came to rest at its goal: the same grasps, reachability ranking, collision world and motion
planner, from the same ready pose and base pose.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot.execute_config import ExecuteConfig
from robot.executor import base_pose_candidates, goal_poses
from robot.motion import Planner
from robot.pick_planning import READY, plan_pick
from simify_scene.scene_format import SceneSpec


@dataclass
class Feasibility:
    """The outcome of :func:`check_plan`.

    Attributes:
        ok: Every object of the plan was planned.
        objects: Per object in order, until the first that failed: ``name``, ``ok``,
            ``reason`` (why it failed: the planner's stage and reason), ``grasps`` (sampled /
            free / tried) and ``seconds``.
        seconds: Wall time of the check.
        base_pose: ``(7,)`` the robot base pose checked last (the one that planned, if any).
        goal_blocked: The object that failed has no way down to its goal for any grasp
            (:attr:`robot.pick_planning.PickPlan.goal_blocked`): no base pose plans it.
    """

    ok: bool
    objects: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    base_pose: np.ndarray | None = None
    goal_blocked: bool = False

    @property
    def failure(self) -> str:
        """``"<object>: <reason>"`` of the object that failed; empty when feasible."""
        bad = [o for o in self.objects if not o["ok"]]
        return f"{bad[0]['name']}: {bad[0]['reason']}" if bad else ""

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly copy."""
        base = None if self.base_pose is None else [float(v) for v in self.base_pose]
        return {"ok": self.ok, "objects": self.objects, "seconds": self.seconds, "base_pose": base}


def check_plan(
    scene: SceneSpec,
    plan: dict[str, Any],
    *,
    base_pose: np.ndarray | None = None,
    config: ExecuteConfig | None = None,
    base_tries: int = 1,
    tcp_box: tuple[np.ndarray, np.ndarray] | None = None,
) -> Feasibility:
    """Plan every pick-and-place of ``plan`` as the executor would, moving nothing.

    Args:
        scene: The plan's scene; objects start at their initial poses.
        plan: A ``simify-plan/1`` dict (its ``order`` and goal poses are read).
        base_pose: The robot base pose (a fixed arm's); default: the executor's choice
            (:func:`robot.executor.choose_base_pose`).
        config: The executor's settings (grasp samples, budget, speed); default its defaults.
        base_tries: Without ``base_pose``: the best this many base poses of the executor's
            (:func:`robot.executor.base_pose_candidates`) are tried in turn, for an arm that
            may stand anywhere beside the table (the simulated one).
        tcp_box: ``(low, high)``: plan the TCP inside this box (world frame), as the driver
            that will execute the plan has its planner do
            (:func:`robot.drivers.franka.planner_tcp_box`); None: no box.

    Returns:
        The :class:`Feasibility`: with the first base pose that plans every object, or the
        first object that cannot be planned from the best base pose.
    """
    start = time.perf_counter()
    config = config or ExecuteConfig()
    goals = goal_poses(plan)
    try:
        bases = (
            [base_pose]
            if base_pose is not None
            else base_pose_candidates(scene, goals, max(1, int(base_tries)))
        )
    except ValueError as exc:
        return Feasibility(False, [{"name": "base", "ok": False, "reason": str(exc)}])
    checks = []
    for base in bases:
        base = np.asarray(base, dtype=float)
        checks.append(_check_from(scene, plan, goals, base, config, tcp_box))
        if checks[-1].ok or checks[-1].goal_blocked:  # a blocked goal is blocked from anywhere
            break
    found = checks[-1] if checks[-1].ok else checks[0]  # else: the best base pose's failure
    found.seconds = time.perf_counter() - start
    return found


def _check_from(scene, plan, goals, base: np.ndarray, config, tcp_box) -> Feasibility:
    """:func:`check_plan` from one base pose."""
    planner = Planner(base)
    if tcp_box is not None:
        planner.set_tcp_box(*tcp_box)
    poses = {o.name: o.initial_pose.as_array() for o in scene.objects}
    q = READY.copy()
    out = Feasibility(True, base_pose=base)
    for name in plan["order"]:
        found = plan_pick(planner, scene, name, poses, goals[name], q, config)
        ok = found.motion is not None
        out.objects.append(
            {"name": name, "ok": ok, "reason": found.failure, "grasps": list(found.counts),
             "seconds": found.seconds, "symmetry": found.symmetry}
        )  # fmt: skip
        if not ok:
            out.ok, out.goal_blocked = False, found.goal_blocked
            break
        poses[name] = found.goal  # as if it came to rest where it was released
        q = found.motion.segments[-1].trajectory.qpos[-1]
    return out
