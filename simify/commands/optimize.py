"""``simify optimize ENV_ID``: search an arrangement, write a plan and its pictures.

``optimize --workers W`` evaluates the populations on W Ray actors (``optim.RayEvaluator``),
each owning a single-process env with ``ceil(num_envs / W)`` copies: on a local Ray instance
started for the run, or with ``--ray-address`` on a running cluster. Without it the env runs in
this process, its copies spread over ``--processes`` processes.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from simify.commands.execute import add_base_pose_argument
from simify.commands.recording import (
    add_record_flags,
    check_record_flags,
    finish_recording,
    live_recording,
)
from simify.envs import make_env, processes


def _defaults(key: str) -> str:
    """A flag's default per env id, from the search configs, for its help text."""
    from simify.search_configs import SEARCH_CONFIGS, SearchConfig

    def text(value) -> str:  # a range as the flag takes it, LOW,HIGH
        return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)

    base = getattr(SearchConfig(), key)
    own = [
        f"{env_id}: {text(getattr(config, key))}"
        for env_id, config in SEARCH_CONFIGS.items()
        if getattr(config, key) != base
    ]
    return f"default {text(base)}" + (f" ({', '.join(own)})" if own else "")


def add_parser(sub) -> None:
    """Register ``optimize`` on the ``simify`` sub-parsers."""
    opt = sub.add_parser("optimize", help="search the best arrangement and write a plan")
    opt.add_argument("env_id")
    opt.add_argument("--scene", default=None, help="scene directory (Simify-Scene only)")
    # Left out, these come from the env id's search config (simify.search_configs); a scene
    # directory's from its task's.
    opt.add_argument(
        "--num-envs", type=int, default=None, help=f"population size ({_defaults('num_envs')})"
    )
    opt.add_argument("--generations", type=int, default=None, help=_defaults("generations"))
    opt.add_argument("--optimizer", default="evo", help="evo, random or cma")
    opt.add_argument("--no-validation", action="store_true", help="skip the validation stage")
    opt.add_argument(
        "--validation-candidates",
        type=int,
        default=None,
        help=f"final candidates validated ({_defaults('validation_candidates')})",
    )
    opt.add_argument(
        "--validation-repeats",
        type=int,
        default=None,
        help="rollouts per candidate of a one-round validation; the rounds share"
        f" candidates x repeats rollouts ({_defaults('validation_repeats')})",
    )
    opt.add_argument(
        "--validation-rounds",
        type=int,
        default=None,
        help="rounds of successive halving, each keeping the best quarter; 1 is the"
        f" paper's validation ({_defaults('validation_rounds')})",
    )
    opt.add_argument(
        "--executable",
        action="store_true",
        help="keep the best validated candidate the executor can plan (grasps, IK, paths:"
        " robot.feasibility), checking them best first",
    )
    opt.add_argument(
        "--executable-checks",
        type=int,
        default=8,
        metavar="N",
        help="with --executable: candidates checked at most (default 8; about 1-10 s each)",
    )
    from simify.executable_choice import MAX_SECONDS

    opt.add_argument(
        "--executable-seconds",
        type=float,
        default=MAX_SECONDS,
        metavar="S",
        help="with --executable: no further candidate is checked after S seconds of checks"
        f" (default {MAX_SECONDS:.0f}; 0: no limit)",
    )
    opt.add_argument(
        "--executable-for",
        default="any",
        choices=["any", "franka"],
        help="with --executable: plan as that driver's planner will (franka: the TCP inside"
        " its workspace box, less its margins; default any: no box)",
    )
    add_base_pose_argument(opt)  # where the arm stands, for --executable
    opt.add_argument("--seed", type=int, default=0)
    opt.add_argument("--out", default=None, help="results folder (default results/ENV_ID)")
    opt.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    _add_compute_arguments(opt)
    _add_encoding_arguments(opt)
    opt.add_argument("--quiet", action="store_true", help="no progress bar")
    add_record_flags(opt)
    opt.set_defaults(func=cmd_optimize)


def _add_compute_arguments(opt) -> None:
    """Where the rollouts run: processes, Ray workers or a cluster, the physics backend."""
    opt.add_argument(
        "--processes",
        type=int,
        default=None,
        help="CPU processes of the env's copies (default: 1 per 128 envs up to the cores on the"
        " CPU, 1 on the GPU; 1 per Ray worker with --workers)",
    )
    opt.add_argument(
        "--workers",
        type=int,
        default=None,
        help="evaluate on W Ray workers, each an env with its share of --num-envs copies",
    )
    opt.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="join the Ray cluster at ADDR (HOST:PORT, ray://HOST:PORT or auto) instead of"
        " starting a local one; --workers defaults to its CPUs",
    )
    opt.add_argument("--sim-backend", default="auto", choices=["auto", "cpu", "gpu"])


def _add_encoding_arguments(opt) -> None:
    """What an action's z means: an absolute height or a drop gap, and the gaps' range."""
    opt.add_argument(
        "--height-mode",
        default=None,
        choices=["absolute", "drop"],
        help=f"z as a height or as a drop gap ({_defaults('height_mode')})",
    )
    opt.add_argument(
        "--drop-gap",
        default=None,
        metavar="LOW,HIGH",
        help="range of the drop gap above the surface below (m), with --height-mode drop"
        f" ({_defaults('drop_gap')})",
    )
    opt.add_argument(
        "--max-penetration",
        default=None,
        metavar="M",
        help="fail a rollout whose noisy placement starts deeper than M metres inside the table"
        f" or a placed body; 'off': no check ({_defaults('max_penetration')})",
    )


def _max_penetration(text: str | None, default: float | None) -> float | None:
    """``--max-penetration M|off`` (m), or the task config's where the flag is left out."""
    if text is None:
        return default
    if text.strip().lower() == "off":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not value >= 0:  # NaN too
        raise SystemExit(f"simify: --max-penetration must be metres >= 0 or 'off', got {text!r}")
    return value


def _drop_gap(text: str | None, default: tuple[float, float]) -> tuple[float, float]:
    """``--drop-gap LOW,HIGH`` (m), or the task config's range where the flag is left out."""
    from simify_scene.plan_format import check_drop_gap

    if text is None:
        return tuple(default)
    try:
        low, high = (float(v) for v in text.split(","))
    except ValueError:
        raise SystemExit(f"simify: --drop-gap must be LOW,HIGH (m), got {text!r}") from None
    try:
        return check_drop_gap((low, high))
    except ValueError:
        raise SystemExit(f"simify: --drop-gap must satisfy 0 <= LOW < HIGH, got {text!r}") from None


@contextlib.contextmanager
def _evaluator(args, env):
    """The env itself, or (``--workers`` / ``--ray-address``) a Ray evaluator for the run."""
    if args.workers is None and args.ray_address is None:
        yield env
        return
    from optim.ray_evaluator import RayEvaluator
    from optim.ray_session import cluster_cpus

    workers = args.workers if args.workers is not None else cluster_cpus()
    if workers < 1:
        raise SystemExit(
            f"simify: the Ray cluster at {args.ray_address} offers no CPUs; pass --workers W"
        )
    factory = functools.partial(
        make_env,
        args.env_id,
        args.scene,
        num_envs=-(-args.num_envs // workers),
        sim_backend=args.sim_backend,
        num_workers=processes(args.processes, args.sim_backend, default=1),
        height_mode=args.height_mode,
        drop_gap=args.drop_gap,
        max_penetration=args.max_penetration,
    )
    evaluator = RayEvaluator(factory, workers, num_cpus_per_worker=1)
    try:
        yield evaluator
    finally:
        evaluator.close()


@contextlib.contextmanager
def _ray_session(args):
    """A Ray session for the run where it asks for Ray (none otherwise)."""
    if args.workers is None and args.ray_address is None:
        yield
        return
    from optim.ray_session import ray_session

    cpus = max(args.workers or 1, os.cpu_count() or 1)
    with ray_session(args.ray_address, num_cpus=cpus):
        yield


def _scene_task(args) -> str | None:
    """The task of ``--scene`` (for its search config); None where it cannot be read yet (the
    env's build names what is wrong with it).
    """
    from simify_scene import SceneError, load_scene

    if args.env_id != "Simify-Scene" or args.scene is None:
        return None
    try:
        return load_scene(args.scene).task.name
    except SceneError:
        return None


def cmd_optimize(args) -> int:
    """Run the search, validate, and write plan.json, history, plots and a picture."""
    import optim
    from optim.ray_evaluator import WorkerStartError
    from optim.ray_session import RayConnectionError, RayUnavailableError
    from simify.search_configs import search_config

    config = search_config(args.env_id, _scene_task(args))
    for key in (
        "num_envs",
        "generations",
        "height_mode",
        "validation_candidates",
        "validation_repeats",
        "validation_rounds",
    ):
        if getattr(args, key) is None:
            setattr(args, key, getattr(config, key))
    args.drop_gap = _drop_gap(args.drop_gap, config.drop_gap)
    args.max_penetration = _max_penetration(args.max_penetration, config.max_penetration)
    if min(args.validation_candidates, args.validation_repeats, args.validation_rounds) < 1:
        raise SystemExit(
            "simify: --validation-candidates, --validation-repeats and --validation-rounds"
            " must be >= 1"
        )
    if args.executable_checks < 1:
        raise SystemExit("simify: --executable-checks must be >= 1")
    if args.executable_seconds < 0:
        raise SystemExit("simify: --executable-seconds must be >= 0 (0: no limit)")
    if args.executable and args.no_validation:
        raise SystemExit(
            "simify: --executable chooses among validated candidates; drop --no-validation"
        )
    if args.num_envs < 2 or args.generations < 1:
        raise SystemExit("simify: --num-envs must be >= 2 and --generations >= 1")
    if args.optimizer not in optim.OPTIMIZERS:
        raise SystemExit(
            f"simify: unknown optimizer {args.optimizer!r}; valid: {', '.join(optim.OPTIMIZERS)}"
        )
    if args.workers is not None and args.workers < 1:
        raise SystemExit("simify: --workers must be >= 1")
    if check_record_flags(args) is not None:
        raise SystemExit(f"simify: {check_record_flags(args)}")
    on_ray = args.workers is not None or args.ray_address is not None
    out = Path(args.out or Path("results") / args.env_id)
    if args.resume:
        try:  # fail before building anything when there is nothing to resume
            optim.load_checkpoint(out / "checkpoint.pkl")
        except optim.CheckpointError as exc:
            print(f"simify: cannot resume: {exc}", file=sys.stderr)
            return 2
    start = time.perf_counter()
    try:
        with contextlib.ExitStack() as stack:
            stack.enter_context(_ray_session(args))  # first: a bad address fails in seconds
            # With Ray the workers own the big envs; this one decodes and renders the result.
            env = make_env(
                args.env_id,
                args.scene,
                num_envs=1 if on_ray else args.num_envs,
                sim_backend=args.sim_backend,
                num_workers=1 if on_ray else processes(args.processes, args.sim_backend),
                height_mode=args.height_mode,
                drop_gap=args.drop_gap,
                max_penetration=args.max_penetration,
            )
            stack.callback(env.close)
            evaluator = stack.enter_context(_evaluator(args, env))
            live = stack.enter_context(live_recording(args, "search"))
            return _optimize(args, env, evaluator, out, start, live)
    except (RayUnavailableError, RayConnectionError, WorkerStartError) as exc:
        print(f"simify: {exc}", file=sys.stderr)
        return 2


def _optimize(args, env, evaluator, out: Path, start: float, live=None) -> int:
    """The search on ``evaluator``, then the plan and pictures from ``env`` (each generation,
    then the finished folder, in the ``live`` recording, if any).
    """
    import optim
    from simify_scene.plan_format import write_plan

    optimizer = _make_optimizer(args, env)
    try:
        result = optim.run(
            evaluator,
            optimizer,
            args.generations,
            out,
            seed=args.seed,
            validation_candidates=args.validation_candidates,
            validation_repeats=args.validation_repeats,
            validation_rounds=args.validation_rounds,
            validate_results=not args.no_validation,
            resume=args.resume,
            progress=not args.quiet,
            action_encoding=env.action_encoding(),
            on_generation=None if live is None else live.generation,
        )
    except (optim.CheckpointError, ValueError) as exc:
        if not args.resume:
            raise
        # A checkpoint of another run (seed, optimizer, population) is refused, not mixed in.
        print(f"simify: cannot resume: {exc}", file=sys.stderr)
        return 2
    if args.executable:
        result, plan = _executable(args, env, optimizer, result, _timings(out, start))
    info = _noise_free_rollout(env, result.best_action[None], args.seed)  # for the picture
    if not args.executable:
        goals = info["goal_poses"].numpy()[0]
        plan = _make_plan(args, env, optimizer, result, goals, _timings(out, start))
    plan["timings"]["total_s"] = round(time.perf_counter() - start, 2)
    write_plan(out / "plan.json", plan)
    _draw_arrangement(args.env_id, env, info, out / "arrangement.png")
    print(
        f"{args.env_id}: expected task score {plan['expected']['task_score_mean']:.1f} %"
        f" (reward {result.best_reward:.4f} ± {plan['expected']['reward_std']:.4f}) after"
        f" {int(result.rollouts)} rollouts in {time.perf_counter() - start:.0f} s"
    )
    print(f"wrote {out / 'plan.json'}, {out / 'arrangement.png'}, {out / 'rewards.png'}")
    finish_recording(live, out, args.scene)
    return 0


def _make_optimizer(args, env):
    """The optimizer the flags name, over the env's action box."""
    import optim

    params = {"generations": args.generations} if args.optimizer == "evo" else {}
    return optim.make_optimizer(
        args.optimizer,
        dim=env.codec.dim,
        popsize=args.num_envs,
        seed=args.seed,
        key_indices=env.order_key_indices,
        **params,
    )


def _executable(args, env, optimizer, result, timings: dict):
    """The run's result and plan with the best candidate the executor can plan chosen."""
    import dataclasses

    from robot.executor import base_pose
    from simify import executable_choice

    def with_candidate(result, candidate):
        return dataclasses.replace(
            result, best_action=candidate.action, best_reward=candidate.best_mean,
            reward_std=candidate.best_std, validation=candidate,
        )  # fmt: skip

    def plans(candidates) -> list[dict]:
        actions = np.stack([c.action for c in candidates])
        goals = _noise_free_rollout(env, actions, args.seed)["goal_poses"].numpy()
        return [
            _make_plan(args, env, optimizer, with_candidate(result, c), g, timings)
            for c, g in zip(candidates, goals)
        ]

    def scores(candidate) -> tuple[float, int]:
        rewards = candidate.best_rewards
        return float(env.task.rollout_scores(rewards).mean()), int(rewards.size)

    base = None
    if args.base_pose is not None:
        base = base_pose(*args.base_pose, z=env.scene_spec.table.top_z)
    log = None if args.quiet else print
    # one batched rollout gives every checked plan its goals
    max_checks = min(args.executable_checks, env.num_envs)
    tcp_box = None
    if args.executable_for == "franka":  # the default workspace: what `execute` gives it
        from robot.drivers.franka import planner_tcp_box

        tcp_box = planner_tcp_box()
    chosen, plan, record = executable_choice.choose_executable(
        env.scene_spec, result.validation, plans, scores, max_checks=max_checks,
        max_seconds=args.executable_seconds or None, base_pose=base, tcp_box=tcp_box, log=log,
    )  # fmt: skip
    record["planned_for"] = args.executable_for
    plan["feasibility"] = record
    return with_candidate(result, chosen), plan


def _noise_free_rollout(env, actions: np.ndarray, seed: int) -> dict:
    """One noise-free rollout of ``actions`` ``(k <= num_envs, dim)``, row ``i`` in copy
    ``i``: the settled picture and the resolved goals of each.
    """
    noise = env.placement_noise, env.rotation_noise
    env.placement_noise = env.rotation_noise = 0.0
    env.reset(seed=seed)
    rows = np.arange(env.num_envs) % len(actions)
    _, _, _, _, info = env.step(np.asarray(actions)[rows])
    env.placement_noise, env.rotation_noise = noise
    return info


def _make_plan(args, env, optimizer, result, goals: np.ndarray, timings: dict) -> dict:
    """The plan of a finished run: its winner (whose resolved goal poses are ``goals``),
    expectation, optimizer and validation.
    """
    from simify_gym.plans import make_plan

    if result.validation is not None:
        per_rollout = env.task.rollout_scores(result.validation.best_rewards)
    else:
        per_rollout = env.task.score(np.array([result.best_reward]))
    return make_plan(
        env,
        result.best_action,
        env_id=args.env_id,
        scene_path=args.scene,
        reward_mean=result.best_reward,
        # Without validation the expectation rests on the one rollout that scored best.
        reward_std=0.0 if result.validation is None else result.reward_std,
        task_score_mean=float(per_rollout.mean()),
        task_score_std=float(per_rollout.std()),
        rollouts=len(per_rollout),
        optimizer={
            "name": args.optimizer,
            "settings": optimizer.settings(),
            "generations": args.generations,
            "popsize": args.num_envs,
            "rollouts": int(result.rollouts),
        },
        validation=None
        if args.no_validation
        else {
            "candidates": args.validation_candidates,
            "repeats": result.validation.repeats,
            "rounds": [list(r) for r in result.validation.rounds],
        },
        seed=args.seed,
        timings=dict(timings),
        goal_poses=goals,
    )


def _draw_arrangement(env_id: str, env, info: dict, path: Path) -> None:
    """The settled winner as a picture, naming what fell off the table."""
    from simify.arrangement_plot import render_arrangement

    fell = info["fell"].numpy()[0]
    gone = [o.name for o, f in zip(env.scene_spec.dynamic, fell) if f]
    render_arrangement(
        env.scene_spec,
        info["final_poses"].numpy()[0],
        path,
        title=f"{env_id}: best arrangement after settling"
        + (f"\n(fell off the table: {', '.join(gone)})" if gone else ""),
        hidden=fell,
    )


def _timings(out: Path, start: float) -> dict:
    """Optimization and validation seconds from the run summary, plus the wall time so far."""
    run_timings = json.loads((out / "run.json").read_text()).get("timings", {})
    return {
        "optimize_s": round(float(run_timings.get("optimization_seconds", 0.0)), 2),
        "validate_s": round(float(run_timings.get("validation_seconds", 0.0)), 2),
        "total_s": round(time.perf_counter() - start, 2),
    }
