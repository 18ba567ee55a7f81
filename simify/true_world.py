"""A plan made in a reconstruction, scored and executed in the world the capture came from.

A search in a reconstructed scene expects a score from its own meshes. What a user gets is the
score of the same arrangement in the true world: each found object's goal pose moved into its
true body's frame (:class:`simify_scene.correspondence.SceneCorrespondence`), placed in the
same order under the same placement noise, in an env of the true scene. With drop heights the
goal's z is the plan's gap above whatever is below, as in the search (the gap, not the found
mesh's height, is what an arm's guarded descent reproduces); with absolute heights it is the
goal's height, moved with the frame.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from simify.envs import make_env
from simify_gym.codec import Arrangement, ArrangementCodec
from simify_scene.correspondence import SceneCorrespondence
from simify_scene.plan_format import plan_drop_gap, plan_max_penetration


def world_goals(plan: dict[str, Any], pairing: SceneCorrespondence) -> tuple[list[str], np.ndarray]:
    """The plan's order as true names, and each one's goal pose in its true frame.

    Args:
        plan: A plan of the found scene (``pairing.found``).
        pairing: The found scene against the true one.

    Returns:
        ``(names, poses)``: true names in placement order, ``(M, 7)`` goal poses (z: the gap
        for a drop plan, decoded from its action by the found scene's codec).

    Raises:
        ValueError: A planned object with no true body.
    """
    names = [o["name"] for o in plan["objects"]]
    missing = [n for n in names if n not in pairing.pairs]
    if missing:
        raise ValueError(f"planned objects {missing} have no true body: the plan cannot be scored")
    goals = np.array([[*o["goal_pose"]["p"], *o["goal_pose"]["q"]] for o in plan["objects"]])
    poses = np.stack([pairing.to_true(n, g) for n, g in zip(names, goals)])
    if plan["height_mode"] == "drop":
        codec = ArrangementCodec(pairing.found, "drop", plan_drop_gap(plan))
        decoded = codec.decode(np.asarray(plan["action"], dtype=np.float64)[None])
        movable = [o.name for o in pairing.found.movable]
        poses[:, 2] = [decoded.poses[0, movable.index(n), 2] for n in names]
    return [pairing.true_name(n) for n in names], poses


def score_in_world(
    plan: dict[str, Any],
    pairing: SceneCorrespondence,
    truth_dir: str | Path,
    *,
    repeats: int = 2048,
    seed: int = 0,
    num_envs: int = 256,
    num_workers: int = 1,
) -> dict[str, Any]:
    """Score a found scene's plan over noisy rollouts in the true scene.

    Args:
        plan: A plan of the found scene.
        pairing: The found scene against the true one.
        truth_dir: The true scene's folder.
        repeats: Noisy rollouts.
        seed: Seed of the noise.
        num_envs: Copies per batch.
        num_workers: Processes.

    Returns:
        ``task_score_mean`` / ``task_score_std`` (%, of the true scene's score range),
        ``rollouts`` and ``failed`` (share of rollouts that failed: rejected, fell, unsettled).
    """
    names, poses = world_goals(plan, pairing)
    noise = plan["placement_noise"]
    env = make_env(
        "Simify-Scene", str(truth_dir), num_envs=min(num_envs, repeats), num_workers=num_workers,
        height_mode=plan["height_mode"], drop_gap=plan_drop_gap(plan),
        max_penetration=plan_max_penetration(plan),
        placement_noise=float(noise["position_std"]), rotation_noise=float(noise["rotation_std"]),
    )  # fmt: skip
    try:
        movable = [o.name for o in env.scene_spec.movable]
        if sorted(names) != sorted(movable):
            raise ValueError(f"the plan places {sorted(names)}; the world's movable objects are"
                             f" {sorted(movable)}")  # fmt: skip
        goals = np.zeros((len(movable), 7))
        for name, pose in zip(names, poses):
            goals[movable.index(name)] = pose
        order = np.array([movable.index(n) for n in names])
        scores, failed = _rollouts(env, order, goals, repeats, seed)
    finally:
        env.close()
    return {
        "task_score_mean": float(scores.mean()),
        "task_score_std": float(scores.std()),
        "rollouts": int(repeats),
        "failed": float(failed.mean()),
    }


def _rollouts(env: Any, order: np.ndarray, goals: np.ndarray, repeats: int, seed: int):
    """Task scores and failures of ``repeats`` noisy rollouts of one arrangement."""
    env.reset(seed=seed)
    n = env.num_envs
    arrangement = Arrangement(order=np.tile(order, (n, 1)), poses=np.tile(goals, (n, 1, 1)))
    scores, failed = [], []
    for _ in range(-(-repeats // n)):
        *_, info = env.step_arrangement(arrangement)
        scores.append(info["task_score"].cpu().numpy())
        failed.append(info["failed"].cpu().numpy())
    return np.concatenate(scores)[:repeats], np.concatenate(failed)[:repeats]


def execute_in_world(
    plan: dict[str, Any],
    pairing: SceneCorrespondence,
    *,
    seed: int = 0,
    perception: str = "segmented",
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Execute a found scene's plan in the true world with the simulated arm.

    The simulation runs the true scene (:class:`robot.drivers.sim.SimDriver` with ``world``);
    the executor knows only the found scene and plans with its meshes, perceiving each pose by
    registering them on fresh depth renders of the world, segmented by the project's segmenter
    (``perception="segmented"``). The arm stands where the plan's feasibility check planned, if
    it has one.

    Returns:
        The execution report as JSON (its score is the true world's), plus ``placed`` (how
        many objects) and ``failure`` (the stage of the first failed object, or None).
    """
    from robot.drivers.sim import SimDriver
    from robot.executor import ExecuteConfig, Executor, planned_base_pose

    found = pairing.found
    base = planned_base_pose(plan, found.table.top_z)
    config = ExecuteConfig(seed=seed, perception=perception)
    report = Executor(found, SimDriver(world=pairing), base, config, log=log).run(plan)
    data = report.to_dict()
    data["placed"] = sum(o.ok for o in report.objects)
    failed = [o.stage for o in report.objects if not o.ok]
    data["failure"] = failed[0] if failed else None
    return data
