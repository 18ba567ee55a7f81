"""The Panda's inverse kinematics, made cheap: an exact reach test, then seeded CLIK restarts.

Grasp ranking asks for thousands of reachability answers per execution, so each IK query

1. first passes a necessary geometric test (:func:`reach_problem`): the Panda's ``panda_link7``
   origin lies a fixed 0.2104 m behind the TCP on its approach axis, ``panda_link6``'s origin
   lies 0.088 m from it perpendicular to that axis, and joint 4 alone sets the distance from
   the shoulder (joint 2) to ``panda_link6`` (0.201 to 0.719 m over its range). A TCP pose whose
   wrist cannot lie in that shell has no solution, whatever the other joints do;
2. then runs pinocchio's joint-limited CLIK from the given seeds (e.g. the previous solution),
   then from random configurations of a seeded generator (reproducible answers), and stops at
   the first collision-free solution when only reachability is asked.

mplib's own ``Planner.IK`` always runs all its restarts, uses the unlimited CLIK (whose answers
often leave the joint limits and are then thrown away) and 1000 small steps per restart; that
made a failed query cost about 17 ms instead of a few.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import numpy as np

#: Distance of ``panda_link7``'s origin behind ``panda_hand_tcp`` along the TCP's z axis (m).
WRIST_OFFSET = 0.2104
#: Distance of ``panda_link6``'s origin from ``panda_link7``'s, perpendicular to joint 7 (m).
LINK6_OFFSET = 0.088
#: Range of the distance between the shoulder (joint 2) and ``panda_link6``'s origin (m).
LINK6_REACH = (0.2012, 0.7194)
#: Joint 2's height above the base (m).
SHOULDER_HEIGHT = 0.333
#: CLIK settings: step fraction and iteration cap (converges in ~20 steps when it converges).
CLIK_DT = 0.5
CLIK_MAX_ITER = 200


def reach_problem(pose_in_base: np.ndarray, margin: float = 0.005) -> str | None:
    """Why the arm cannot reach a TCP pose (a necessary test), or None when it may.

    Args:
        pose_in_base: ``(4, 4)`` TCP pose in the robot base frame.
        margin: Slack on both ends of the reach shell (m).

    Returns:
        A reason naming the distance, or None.
    """
    z = pose_in_base[:3, 2]
    wrist = pose_in_base[:3, 3] - WRIST_OFFSET * z
    v = wrist - np.array([0.0, 0.0, SHOULDER_HEIGHT])
    along = float(v @ z)
    across = float(np.linalg.norm(v - along * z))
    # panda_link6 lies on a circle of radius LINK6_OFFSET about the wrist, normal to z
    nearest = float(np.hypot(along, max(0.0, across - LINK6_OFFSET)))
    farthest = float(np.hypot(along, across + LINK6_OFFSET))
    low, high = LINK6_REACH
    if nearest > high + margin:
        return f"the wrist is {nearest:.2f} m from the shoulder, the arm reaches {high:.2f} m"
    if farthest < low - margin:
        return f"the wrist is {farthest:.2f} m from the shoulder, closer than {low:.2f} m"
    return None


def search_ik(
    solve: Callable[[np.ndarray], tuple[np.ndarray, bool]],
    collides: Callable[[np.ndarray], bool],
    seeds: Iterable[np.ndarray],
    random_start: Callable[[], np.ndarray],
    restarts: int,
    *,
    first: bool = False,
    unique: float = 0.1,
) -> tuple[list[np.ndarray], int]:
    """Collision-free IK solutions from the seeds, then from random starts.

    Args:
        solve: ``q_init -> (q, converged)``, a joint-limited CLIK towards the goal.
        collides: ``q -> bool``.
        seeds: Start configurations tried first, in order.
        random_start: A random start configuration.
        restarts: Random starts after the seeds.
        first: Stop at the first solution (a reachability test).
        unique: Solutions closer than this (rad, Euclidean) to a kept one are dropped.

    Returns:
        ``(solutions, converged)``: the collision-free solutions found (empty: none) and how
        many starts converged at all (so a failure can tell "unreachable" from "in collision").
    """
    out: list[np.ndarray] = []
    converged = 0
    starts: Sequence[np.ndarray] = list(seeds)
    for k in range(len(starts) + restarts):
        q, ok = solve(starts[k] if k < len(starts) else random_start())
        if not ok:
            continue
        converged += 1
        if collides(q):
            continue
        if all(np.linalg.norm(q - s) >= unique for s in out):
            out.append(q)
        if first:
            break
    return out, converged


class SeededReach:
    """A reachability test for grasp ranking: each IK starts from the nearest pose solved so far.

    Neighbouring grasps (and a grasp and the same grasp 10 cm higher) have neighbouring joint
    solutions, so a seed from the nearest solved pose usually converges at once.

    Args:
        ik: ``(pose, q_seed, seeds) -> q or None``, e.g. a bound :meth:`robot.planning.Planner.ik`
            called as ``ik(pose, q_seed, seeds=seeds)``.
        home: The seed when nothing has been solved yet (and the second seed after).
        keep: How many solved poses to remember.

    Attributes:
        queries: Poses asked about.
        reached: Poses found reachable.
    """

    def __init__(
        self, ik: Callable[..., np.ndarray | None], home: np.ndarray, keep: int = 32
    ) -> None:
        self.ik = ik
        self.home = np.asarray(home, dtype=float)
        self.keep = keep
        self._solved: list[tuple[np.ndarray, np.ndarray]] = []
        self.queries = 0
        self.reached = 0

    def solutions(self, count: int = 4) -> list[np.ndarray]:
        """The last ``count`` solutions found, newest first (after a grasp passed: its own)."""
        return [q for _, q in self._solved[::-1][:count]]

    def __call__(self, pose: np.ndarray) -> bool:
        """Whether the TCP reaches ``pose`` ``(7,)`` (world frame) without collision."""
        self.queries += 1
        pose = np.asarray(pose, dtype=float)
        if self._solved:
            near = min(self._solved, key=lambda s: _pose_gap(s[0], pose))[1]
            q = self.ik(pose, near, seeds=[self.home])
        else:
            q = self.ik(pose, self.home, seeds=[])
        if q is None:
            return False
        self.reached += 1
        self._solved = [*self._solved[-(self.keep - 1) :], (pose, np.asarray(q, dtype=float))]
        return True


def _pose_gap(a: np.ndarray, b: np.ndarray) -> float:
    """A distance between poses: metres plus a tenth of a metre per radian of turn."""
    turn = 2.0 * np.arccos(min(1.0, abs(float(np.dot(a[3:], b[3:])))))
    return float(np.linalg.norm(a[:3] - b[:3])) + 0.1 * turn
