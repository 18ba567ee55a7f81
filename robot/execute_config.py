"""How the executor executes: speeds, the grasp budget, tolerances, where poses come from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Where the executor's object poses come from (see :attr:`ExecuteConfig.perception`).
PERCEPTIONS = ("exact", "registered", "segmented")


@dataclass
class ExecuteConfig:
    """How to execute.

    Attributes:
        speed: Speed factor of every motion (0 < speed <= 1).
        grasp_samples: Contact samples per object for the grasp sampler.
        grasps_to_try: Reachable grasps handed to the planner, best first, per object.
        planning_budget: Seconds the planner may spend on one attempt's grasps (ranking
            included) before no further grasp is handed to it (a grasp that fails on a
            straight line costs about 0.1 s, one whose RRT never connects about 1 s). The
            third object of a crowded Stacking layout took 5.4-5.5 s to plan where 4 s gave
            up (benchmarks/end_to_end.py, layout 2: 9 of 10 placed at 8 s, 7 of 10 at 4 s).
        rank_pool: Test at most this many of the best collision-free grasps for reachability
            (None: all).
        place_tolerance: An object released farther than this from its goal (m) failed at
            placement.
        settle_time: Seconds to let the scene settle after each release (sim).
        seed: Seed of the grasp sampling (and of the perception noise).
        perception: Where the executor's object poses (the ones it plans grasps and obstacles
            from) come from: ``"exact"``, the driver's poses (with ``perception_noise`` if
            set); ``"registered"``, a depth frame of the driver's scene before each object,
            each object's mesh registered by ICP onto its pixels as the renderer knows them
            (:class:`robot.perception.RegisteredPoses`; for the ``sim`` driver, whose poses
            are the truth; refused for a driver whose world is another scene, whose ids are
            not the plan's objects); ``"segmented"``, the same frames with the pixels the
            project's segmenter finds (what a real arm's camera gives), which also works in a
            driver's world (the sim driver's ``world``). The driver keeps the true poses, and
            the outcome checks and the score use them: this is the benchmark's judge. An
            executor given a camera (``Executor(camera=...)``, ``simify execute --camera``)
            perceives and checks by that camera's looks instead, and never asks the driver;
            there ``"exact"`` (the default) means ``"segmented"``, and ``"registered"`` needs
            a rendered camera of the executor's own scene.
        perception_noise: ``(position_std m, rotation_std rad)`` of a Gaussian error added to
            the exact poses (:class:`robot.perception.NoisyPoses`). None: no error.
        camera_pose: ``(4, 4)`` world_from_camera of the registered frames' rendered camera
            (``"registered"``, ``"segmented"``, without a camera of the executor's own);
            default :func:`robot.cameras.default_camera_pose`, across the table from the arm.
        grasp_attempts: Tries per object at the grasp stage: an approach stopped by a contact
            (past ``approach_force`` on the hand) backs out along the approach line, and a
            grasp that did not lift the object opens the hand; then the executor looks again
            and plans again without the grasps that failed.
        approach_force: Contact force (N) on the hand that stops an approach; None: approaches
            are not guarded.
        symmetric_goals: Goals tried per object, the least tilt from the object's present
            orientation first: the plan's and its half-turned twins, which fill the same
            space (a can upright instead of upside down; :mod:`robot.object_shape`). 0: the
            plan's goal only.
    """

    speed: float = 0.5
    grasp_samples: int = 400
    grasps_to_try: int = 16
    planning_budget: float = 8.0
    rank_pool: int | None = None
    place_tolerance: float = 0.03
    settle_time: float = 1.0
    seed: int = 0
    perception: str = "exact"
    perception_noise: tuple[float, float] | None = None
    camera_pose: np.ndarray | None = None
    grasp_attempts: int = 2
    approach_force: float | None = 30.0
    symmetric_goals: int = 2

    def __post_init__(self) -> None:
        if int(self.grasp_attempts) != self.grasp_attempts or self.grasp_attempts < 1:
            raise ValueError(
                f"grasp_attempts must be a positive integer, got {self.grasp_attempts}"
            )
        if int(self.symmetric_goals) != self.symmetric_goals or self.symmetric_goals < 0:
            raise ValueError(
                f"symmetric_goals must be a non-negative integer, got {self.symmetric_goals}"
            )
        if self.perception not in PERCEPTIONS:
            raise ValueError(
                f"unknown perception {self.perception!r}; valid: {', '.join(PERCEPTIONS)}"
            )
        if self.perception != "exact" and self.perception_noise is not None:
            raise ValueError("perception noise is added to exact poses only (perception='exact')")
