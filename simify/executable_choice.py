"""The best validated candidate an arm can carry out (``simify optimize --executable``).

The search ranks arrangements by their physics alone. This stage takes the validation's
candidates best first (:meth:`optim.validation.ValidationResult.preference`) and checks each with
the executor's own planning (:func:`robot.feasibility.check_plan`: grasps, IK, collision-free
paths and a way out after every release, object after object in the plan's order); the first
that plans wins. Where none of the candidates checked plans, the validation's own choice stays
and the plan says so.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

from optim.validation import ValidationResult
from simify_scene.scene_format import SceneSpec

#: Candidates checked at most, best first (a check costs about 1-10 s).
MAX_CHECKS = 8
#: Base poses a check tries where the arm may stand anywhere (no ``base_pose`` given): the
#: executor's best few, 25 cm apart (a tower placed close to the base folds the arm onto it).
BASE_TRIES = 3
#: Seconds of checks at most: where nothing is reachable every check tries every grasp, base
#: pose and goal (a TSDF scene's 8 checks took 312 s), and the validation's choice stays anyway.
MAX_SECONDS = 120.0


def choose_executable(
    scene: SceneSpec,
    validation: ValidationResult,
    plans: Callable[[Sequence[ValidationResult]], list[dict[str, Any]]],
    scores: Callable[[ValidationResult], tuple[float, int]],
    *,
    max_checks: int = MAX_CHECKS,
    check_all: bool = False,
    max_seconds: float | None = MAX_SECONDS,
    base_pose=None,
    tcp_box=None,
    log: Callable[[str], None] | None = print,
) -> tuple[ValidationResult, dict[str, Any], dict[str, Any]]:
    """The first of the validation's best candidates whose plan the executor can plan.

    Args:
        scene: The scene searched.
        validation: The validation of the search.
        plans: The plan of each of a list of candidates (one batched call).
        scores: A candidate's mean task score (%) and the rollouts behind it.
        max_checks: Candidates checked at most.
        check_all: Check all ``max_checks`` candidates, not only up to the first that plans
            (to measure what share plans); the first that plans is still chosen.
        max_seconds: No further candidate is checked once the checks have taken this long
            (None: no limit); the record's ``stopped`` says so.
        base_pose: The robot base pose (a fixed arm); default: the executor's best
            :data:`BASE_TRIES` base poses are tried, and the one that plans is recorded
            (``base_pose``: x, y, yaw) for the execution.
        tcp_box: ``(low, high)``: the checks keep the TCP inside this box, as the driver that
            will execute the plan does (:func:`robot.drivers.franka.planner_tcp_box`).
        log: Progress lines (None: quiet).

    Returns:
        The chosen candidate (the validation with its row chosen), its plan, and the plan's
        ``feasibility`` record (schema: ``simify-plan/1``).
    """
    from robot.feasibility import check_plan

    say = log or (lambda _: None)
    rows = validation.preference()[: max(1, int(max_checks))]
    candidates = [validation.chosen(int(row)) for row in rows]
    checked, made, first = [], plans(candidates), None
    start, stopped = time.perf_counter(), None
    for rank, (candidate, plan) in enumerate(zip(candidates, made)):
        spent = time.perf_counter() - start
        if max_seconds is not None and rank > 0 and spent >= max_seconds:
            stopped = f"{spent:.0f} s of checks (limit {max_seconds:.0f} s) after {rank}"
            say(f"stopped checking: {stopped} of {len(candidates)} candidates")
            break
        found = check_plan(scene, plan, base_pose=base_pose, base_tries=BASE_TRIES, tcp_box=tcp_box)
        score, rollouts = scores(candidate)
        checked.append(
            {"rank": rank, "task_score_mean": score, "rollouts": rollouts, "ok": found.ok,
             "failure": found.failure, "seconds": round(found.seconds, 2)}
        )  # fmt: skip
        verdict = "executable" if found.ok else f"not executable ({found.failure})"
        say(f"candidate {rank} ({score:.1f} %): {verdict} [{found.seconds:.1f} s]")
        if found.ok and first is None:
            first, base = rank, found.base_pose
            if not check_all:
                break
    if first is None:
        say(f"none of the {len(checked)} best candidates is executable: keeping the best")
        record = {"ok": False, "chosen": 0, "checked": checked}
        return candidates[0], made[0], record | ({"stopped": stopped} if stopped else {})
    record = {"ok": True, "chosen": first, "checked": checked}
    if base_pose is None:  # where the check stood the arm: the execution stands it there too
        yaw = 2.0 * math.atan2(float(base[6]), float(base[3]))
        record["base_pose"] = [round(float(base[0]), 4), round(float(base[1]), 4), round(yaw, 4)]
    return candidates[first], made[first], record
