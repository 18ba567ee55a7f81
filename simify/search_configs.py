"""Search settings per env id: a config per task, as MuJoCo Playground keeps one per environment.

``simify optimize`` takes every setting a user leaves out from :func:`search_config`, and the
paper's experiments (``examples/ablation.py``, ``examples/scaling.py``) search each task with
its config, so the CLI and the experiments agree.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from simify_scene.plan_format import DEFAULT_DROP_GAP, DEFAULT_MAX_PENETRATION
from simify_scene.registry import Registry


@dataclass(frozen=True)
class SearchConfig:
    """How one task is searched by default.

    Attributes:
        num_envs: Population size (parallel copies), the paper's 1024.
        generations: Generations of the search.
        height_mode: The env's z encoding, ``"absolute"`` (the paper's) or ``"drop"`` (a gap
            above the surface under the object, resolved at placement time).
        drop_gap: ``(low, high)`` range of that gap (m), with ``height_mode="drop"``.
        max_penetration: Deepest a noisy placement may start inside the table or a body
            already placed (m) before its rollout fails; None: no check.
        validation_candidates: Final candidates re-evaluated by the validation stage.
        validation_repeats: Noisy rollouts per candidate of a one-round validation; the
            rounds share its budget, ``validation_candidates * validation_repeats``.
        validation_rounds: Rounds of successive halving (each keeps the best quarter); 1 is
            the paper's validation, every candidate ``validation_repeats`` times.
        why: One line on any setting that differs from the defaults.
    """

    num_envs: int = 1024
    generations: int = 16
    height_mode: str = "absolute"
    drop_gap: tuple[float, float] = DEFAULT_DROP_GAP
    max_penetration: float | None = DEFAULT_MAX_PENETRATION
    # 128 x 32 in 4 rounds (128 x 8, 32 x 32, 8 x 128, 2 x 512) instead of the paper's one round
    # of 32 x 128, the same 4096 rollouts: 79.3 / 82.1 / 94.6 vs 78.8 / 79.5 / 93.4 % task
    # score on Stacking / Cantilever / Dominoes (5 seeds, the same searches). The pool's
    # median candidate scores about 56 % on Cantilever: a wider pool holds better ones, and
    # 512 rollouts tell the last two apart where 128 could not.
    validation_candidates: int = 128
    validation_repeats: int = 32
    validation_rounds: int = 4
    why: str = ""

    def to_dict(self) -> dict:
        """The settings as a plain dict (for JSON results)."""
        return asdict(self)


#: Drop gaps of Stacking and Cantilever (m): released 2-5 mm above the surface below, as an
#: arm lowers an object until it nearly touches. A gap of centimetres only adds a fall, and
#: single rollouts cannot tell it apart from the noise: the search chose 4-5 cm gaps that cost
#: a hand-built tower 3 points.
RELEASE_GAP = (0.002, 0.005)

#: Penetration tolerance of Dominoes (m). Its objects are dropped onto the target, never
#: rested on it, so no goal needs to start inside another body; with the default 2 cm the
#: search found goals 2.3-2.9 cm inside a YCB target, pushes PhysX resolves by shoving the
#: target and no arm can place (the executor refuses them). The built-in search scores 95.7 and
#: 95.2 % at 5 mm against 94.1 and 94.9 % at 2 cm (seeds 0 and 1, the main job's command).
DOMINOES_PENETRATION = 0.005

#: Configs of the built-in tasks by env id; any other id (``Simify-Scene``) gets
#: ``SearchConfig()``.
SEARCH_CONFIGS: Registry[SearchConfig] = Registry("search config")
SEARCH_CONFIGS.register(
    "Simify-Stacking",
    SearchConfig(
        generations=32,
        height_mode="drop",
        drop_gap=RELEASE_GAP,
        why=(
            "a tower's heights depend on the order: with absolute heights an order change "
            "leaves every z wrong, with drop gaps each object lands on whatever is below it "
            "(79.6 vs 74.1 % task score, 3 seeds each at 1024 x 16); 32 generations instead "
            "of 16 score 80.8 vs 79.7 % (5 seeds), about 70 s on 2 cores; gaps of 2-5 mm "
            "instead of 2 mm-5 cm score 82.3 vs 80.8 % on seeds 0-4 and 83.5 vs 79.3 % on "
            "seeds 5-9"
        ),
    ),
)
SEARCH_CONFIGS.register(
    "Simify-Cantilever",
    SearchConfig(
        height_mode="drop",
        drop_gap=RELEASE_GAP,
        why=(
            "absolute heights let the search release the box 10 cm above the support, which "
            "the simulation forgives and an arm does not (3 of 10 executions tipped it over "
            "the edge); drop gaps keep releases near the surface below at the same search "
            "score (80.2 vs 79.3 %, 5 seeds); gaps of 2-5 mm instead of 2 mm-5 cm score 84.1 "
            "vs 81.9 % on seeds 0-4 and 83.9 vs 82.6 % on seeds 5-9"
        ),
    ),
)
SEARCH_CONFIGS.register(
    "Simify-Dominoes",
    SearchConfig(
        generations=48,
        max_penetration=DOMINOES_PENETRATION,
        why=(
            "48 generations instead of 16 score 96.8 +- 0.9 vs 94.7 +- 2.3 % (5 seeds; 32 "
            "generations: 96.0 +- 1.0) in about 60 s on 2 cores, inside the main job's "
            "3 minutes; penetration tolerance below"
        ),
    ),
)


#: The built-in env id of each task: a scene directory (``Simify-Scene``) whose task is one of
#: these is searched with that env's config. A real2sim stacking scene is a tower like the
#: built-in one, and its heights depend on the order just the same.
TASK_ENV_IDS = {
    "stacking": "Simify-Stacking",
    "cantilever": "Simify-Cantilever",
    "dominoes": "Simify-Dominoes",
}


def search_config(env_id: str, task: str | None = None) -> SearchConfig:
    """The search config of ``env_id``; for ``Simify-Scene``, that of the scene's ``task``.

    Args:
        env_id: The env id searched.
        task: The scene's task name (``Simify-Scene`` only); None or an unknown task gets the
            defaults.
    """
    if env_id == "Simify-Scene" and task in TASK_ENV_IDS:
        env_id = TASK_ENV_IDS[task]
    return SEARCH_CONFIGS.get(env_id) if env_id in SEARCH_CONFIGS else SearchConfig()
