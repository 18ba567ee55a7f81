"""simify optimize --executable: the best validated candidate the executor can plan wins."""

import numpy as np

from optim.validation import ValidationResult
from simify.executable_choice import choose_executable
from simify_scene.plan_format import load_plan, write_plan
from tests.robot.test_executor import GOAL, box_scene, full_plan, plan_for

SUNK = [GOAL[0], GOAL[1], -0.05]  # a goal 7.5 cm into the table: no grasp is free there


def validation(xs: list[float], means: list[float]) -> ValidationResult:
    """A one-round validation of candidates ``[x]`` whose rewards are their means."""
    rewards = [np.full(4, m) for m in means]
    best = int(np.argmax(means))
    return ValidationResult(
        index=best, action=np.array([xs[best]]), means=np.array(means), stds=np.zeros(len(xs)),
        rewards=rewards, best_mean=max(means), best_std=0.0,
        nan_counts=np.zeros(len(xs), dtype=int), seed=0, rounds=[(len(xs), 4)],
        candidates=np.array(xs)[:, None],
    )  # fmt: skip


def chooser(scene, result, **kwargs):
    """Candidate x < 0 sinks the box into the table; x >= 0 puts it at GOAL."""

    def plans(candidates):
        return [plan_for(scene, SUNK if c.action[0] < 0 else GOAL) for c in candidates]

    def scores(candidate):
        return 100 * candidate.best_mean, candidate.repeats

    return choose_executable(scene, result, plans, scores, log=None, **kwargs)


def test_the_best_candidate_the_executor_cannot_plan_gives_way_to_the_next(tmp_path):
    scene = box_scene(tmp_path)
    result = validation([-1.0, 1.0, 2.0], [0.9, 0.5, 0.7])  # the best sinks the box
    chosen, plan, record = chooser(scene, result)
    assert chosen.index == 2 and chosen.action[0] == 2.0  # the next best by mean that plans
    assert chosen.best_mean == 0.7
    assert plan["objects"][0]["goal_pose"]["p"] == list(GOAL)
    assert record["ok"] and record["chosen"] == 1
    first, second = record["checked"]
    assert not first["ok"] and first["failure"].startswith("box: no collision-free")
    assert second["ok"] and second["task_score_mean"] == 70.0 and second["rollouts"] == 4
    assert len(record["base_pose"]) == 3  # where the check stood the arm, for the execution


def test_a_given_base_pose_is_the_only_one_checked_and_not_recorded(tmp_path):
    from robot.executor import base_pose

    scene = box_scene(tmp_path)
    result = validation([1.0], [0.9])
    far = base_pose(1.6, 0.0, np.pi)  # out of reach; another base pose would plan
    _, _, record = chooser(scene, result, base_pose=far)
    assert not record["ok"] and "base_pose" not in record


def test_the_best_candidate_stays_when_none_plans(tmp_path):
    scene = box_scene(tmp_path)
    result = validation([-1.0, -2.0], [0.9, 0.5])
    chosen, plan, record = chooser(scene, result, max_checks=2)
    assert chosen.index == 0 and not record["ok"] and record["chosen"] == 0
    assert len(record["checked"]) == 2 and not any(c["ok"] for c in record["checked"])


def test_check_all_measures_every_candidate_and_still_takes_the_first(tmp_path):
    scene = box_scene(tmp_path)
    result = validation([1.0, -1.0, 2.0], [0.9, 0.8, 0.7])
    chosen, _, record = chooser(scene, result, check_all=True)
    assert chosen.index == 0 and record["chosen"] == 0
    assert [c["ok"] for c in record["checked"]] == [True, False, True]


def test_checks_stop_once_their_time_is_spent(tmp_path):
    scene = box_scene(tmp_path)
    result = validation([-1.0, 1.0], [0.9, 0.8])  # only the second plans
    chosen, _, record = chooser(scene, result, max_seconds=0.0)
    assert len(record["checked"]) == 1  # the first is always checked
    assert not record["ok"] and chosen.index == 0
    assert record["stopped"].endswith("after 1")
    plan = load_plan(full_plan(scene, GOAL, tmp_path / "plan.json"))
    write_plan(tmp_path / "plan.json", {**plan, "feasibility": record})  # a valid plan field
    assert load_plan(tmp_path / "plan.json")["feasibility"]["stopped"] == record["stopped"]
    _, _, unlimited = chooser(scene, result, max_seconds=None)
    assert unlimited["ok"] and unlimited["chosen"] == 1 and "stopped" not in unlimited
