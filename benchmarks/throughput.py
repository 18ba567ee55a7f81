"""Rollout throughput (episodes per second) of the Simify arrangement envs.

For each task and two kinds of actions ("random": uniform in [-1, 1], what an optimizer's first
generation evaluates; "plausible": a fixed good arrangement plus the env's placement noise) it
measures:

  (a) loop   a Python loop over a ``num_envs=1`` env, one episode per ``step``;
  (b) batch  one process with N copies, for each N in ``--sizes`` (default 16 64 256 1024);
  (b') refill one process, ``--rollouts`` rollouts per step (default 1024) on ``--copies``
             copies (default 128): finished copies take the next episode;
  (c) cores  ``num_workers=os.cpu_count()`` processes, the same rollouts per step, each worker
             with ``--copies`` copies; (c)/(b') is the gain from the cores alone;
  (d) gpu    ``sim_backend="gpu"`` with 1024 copies, when ``torch.cuda.is_available()``.

Every env is warmed up with one ``step`` before it is timed (the first step pays setup costs);
each row is then timed for at least ``--min-time`` seconds and ``--min-steps`` steps. Building
the env is not timed as throughput (its time is in the JSON). "sim steps/rollout" is the number
of physics steps a rollout was simulated for: in a batch every copy is stepped until the slowest
copy has finished (each copy keeps its own schedule), so it is the batch's step count (the max
over workers with ``num_workers``).

    python benchmarks/throughput.py --quick             # stacking, N in 16 64 256
    python benchmarks/throughput.py                     # all tasks, ~10 min on 2 cores
    python benchmarks/throughput.py --tasks cantilever --sizes 16 64

Results (and machine info) go to ``--out`` (default benchmarks/results/throughput.json).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import subprocess
import sys
import time
import traceback
from pathlib import Path

import numpy as np

TASKS = {
    "stacking": "Simify-Stacking",
    "cantilever": "Simify-Cantilever",
    "dominoes": "Simify-Dominoes",
}
ACTION_KINDS = ("random", "plausible")
DEFAULT_SIZES = (16, 64, 256, 1024)
QUICK_SIZES = (16, 64, 256)
REFILL_ROLLOUTS = 1024
REFILL_COPIES = 128
GPU_NUM_ENVS = 1024
PLACEMENT_NOISE = 0.01
TARGETS = {"batch_over_loop": 2.5, "cores_over_batch": 1.8, "stacking_plausible_cores": 800.0}
DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "throughput.json"

UPRIGHT = [1.0, 0.0, 0.0, 0.0]


def _yaw(angle: float) -> list[float]:
    return [math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)]


def _roll(angle: float) -> list[float]:
    return [math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0]


# A good arrangement per task: (order, poses) with poses [x, y, z, qw, qx, qy, qz] of the movable
# objects in scene.json order (scene frame, table top at z=0, origins at bounding-box centres).
PLAUSIBLE = {
    # camera_box (0.12x0.07x0.09), glass_bottle (r0.035 h0.22), tape_roll (r0.05 w0.05).
    # Tape flat on the table, the box flat on the tape, the bottle upright on the box.
    "stacking": (
        [2, 0, 1],
        [
            [0.0, 0.0, 0.05 + 0.045 + 0.002, *UPRIGHT],
            [0.0, 0.0, 0.05 + 0.09 + 0.11 + 0.003, *UPRIGHT],
            [0.0, 0.0, 0.026, *UPRIGHT],
        ],
    ),
    # smoothie_bottle (r0.036 h0.20), baking_paper_box (0.33x0.045x0.045) on a 0.30 x 0.30 x 0.20
    # support whose +y edge is at y=0.15: the paper box turned along y across the edge, the
    # bottle upright on its inner end as a counterweight.
    "cantilever": (
        [1, 0],
        [
            [0.0, 0.0, 0.2 + 0.045 + 0.10 + 0.003, *UPRIGHT],
            [0.0, 0.12, 0.2225 + 0.002, *_yaw(math.pi / 2)],
        ],
    ),
    # tall_bottle upright next to the target (tea bottle at x=0.56), the tin can on its side at
    # the top of the ramp. It need not knock the target over: it is a realistic workload.
    "dominoes": (
        [0, 1],
        [
            [0.45, 0.0, 0.141, *UPRIGHT],
            [0.08, 0.0, 0.15, *_roll(math.pi / 2)],
        ],
    ),
}


def log(message: str) -> None:
    """Progress on stderr, so that stdout holds the tables."""
    print(message, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------- machine


def machine_info() -> dict:
    import sapien
    import torch

    info = {
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "sapien": getattr(sapien, "__version__", "unknown"),
        "cuda_available": torch.cuda.is_available(),
    }
    try:
        import mani_skill

        info["mani_skill"] = getattr(mani_skill, "__version__", "unknown")
    except Exception:  # pragma: no cover - informational only
        info["mani_skill"] = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        if names:
            info["cpu_model"] = names[0]
    except OSError:
        pass
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    try:
        root = Path(__file__).resolve().parent.parent
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout
        # Which tracked files differ from the commit (then the code measured is not the commit's).
        changed = [line[3:] for line in status.splitlines() if line.strip()]
        info["git_commit"] = commit + ("-dirty" if changed else "")
        info["git_changed"] = changed
        diff = subprocess.run(
            ["git", "diff", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        ).stdout
        if diff:
            import hashlib

            info["git_diff_sha1"] = hashlib.sha1(diff.encode()).hexdigest()
    except Exception:
        pass
    return info


# --------------------------------------------------------------------------------- envs


class Bench:
    """One env (one task, N copies, workers, backend) and the timing of its steps."""

    def __init__(
        self,
        task: str,
        num_envs: int,
        num_workers: int = 1,
        backend: str = "cpu",
        max_copies: int | None = None,
        placement_noise: float = PLACEMENT_NOISE,
        rotation_noise: float | None = None,
        seed: int = 0,
    ):
        import gymnasium as gym

        import simify_gym  # registers the ids

        self.task = task
        self.num_envs = num_envs
        self.num_workers = num_workers
        self.backend = backend
        start = time.perf_counter()
        kwargs = {"rotation_noise": rotation_noise} if rotation_noise is not None else {}
        self.env = gym.make(
            TASKS[task],
            num_envs=num_envs,
            sim_backend=backend,
            placement_noise=placement_noise,
            num_workers=num_workers,
            max_copies=max_copies or num_envs,
            **kwargs,
        )
        try:
            self.env.reset(seed=seed)
            self.unwrapped = self.env.unwrapped
            self.dim = self.unwrapped.codec.dim
            self.sim_steps: list[int] = []
            run = self.unwrapped.run_arrangements

            def recording_run(order, goals):
                result = run(order, goals)
                self.sim_steps.append(int(result.sim_steps))
                return result

            # The instance attribute shadows the method that ArrangementEnv.step calls.
            self.unwrapped.run_arrangements = recording_run
            order, poses = PLAUSIBLE[task]
            arrangement = simify_gym.Arrangement(
                order=np.array([order], dtype=np.int64), poses=np.array([poses], dtype=np.float64)
            )
            single = np.asarray(self.unwrapped.encode(arrangement), dtype=np.float32)
            self.plausible = np.repeat(single, num_envs, axis=0)
        except BaseException:
            self.env.close()
            raise
        self.build_s = time.perf_counter() - start
        self.rng = np.random.default_rng(seed)

    def actions(self, kind: str) -> np.ndarray:
        if kind == "random":
            return self.rng.uniform(-1.0, 1.0, (self.num_envs, self.dim)).astype(np.float32)
        return self.plausible

    def step(self, kind: str) -> dict:
        _, reward, _, _, info = self.env.step(self.actions(kind))
        return {
            "reward": float(reward.float().mean()),
            "task_score": float(info["task_score"].float().mean()),
            "settled": float(info["settled"].float().mean()),
            "failed": float(info["failed"].float().mean()),
        }

    def warm_up(self, kind: str) -> float:
        start = time.perf_counter()
        self.step(kind)
        return time.perf_counter() - start

    def time(self, kind: str, min_time: float, min_steps: int) -> dict:
        """Step until both ``min_time`` seconds and ``min_steps`` steps have passed."""
        self.sim_steps.clear()
        outs = []
        steps = 0
        start = time.perf_counter()
        while True:
            outs.append(self.step(kind))
            steps += 1
            elapsed = time.perf_counter() - start
            if steps >= min_steps and elapsed >= min_time:
                break
        rollouts = steps * self.num_envs
        return {
            "steps": steps,
            "rollouts": rollouts,
            "seconds": elapsed,
            "rollouts_per_s": rollouts / elapsed,
            "sim_steps_per_rollout": float(np.mean(self.sim_steps)) if self.sim_steps else None,
            "mean_reward": float(np.mean([o["reward"] for o in outs])),
            "mean_task_score": float(np.mean([o["task_score"] for o in outs])),
            "settled_frac": float(np.mean([o["settled"] for o in outs])),
            "failed_frac": float(np.mean([o["failed"] for o in outs])),
        }

    def close(self) -> None:
        self.env.close()


def run_config(
    task: str,
    mode: str,
    num_envs: int,
    workers: int,
    kinds,
    args,
    backend: str = "cpu",
    copies: int | None = None,
) -> list[dict]:
    """Build one env, warm it up once, time each action kind on it; rows for the table."""
    copies = copies or num_envs
    label = f"{task} {mode} N={num_envs} copies={copies} workers={workers} {backend}"
    log(f"[{time.perf_counter() - T0:7.1f}s] {label}: building")
    rows = []
    base = {
        "task": task,
        "mode": mode,
        "N": num_envs,
        "copies": copies,
        "workers": workers,
        "backend": backend,
    }
    bench = None
    try:
        bench = Bench(task, num_envs, workers, backend, max_copies=copies, seed=args.seed)
        # Setup costs do not depend on the actions: warm up with the cheaper plausible ones.
        warm = bench.warm_up("plausible" if "plausible" in kinds else kinds[0])
    except Exception:
        err = traceback.format_exc()
        log(f"  build or warm-up failed:\n{err}")
        if bench is not None:
            bench.close()
        return [{**base, "actions": k, "error": err.strip().splitlines()[-1]} for k in kinds]
    try:
        log(f"  built in {bench.build_s:.2f}s, warm-up step {warm:.2f}s")
        for kind in kinds:
            try:
                res = bench.time(kind, args.min_time, args.min_steps)
            except Exception:
                err = traceback.format_exc()
                log(f"  {kind} failed:\n{err}")
                rows.append({**base, "actions": kind, "error": err.strip().splitlines()[-1]})
                continue
            log(
                f"  {kind:9s} {res['rollouts_per_s']:9.1f} rollouts/s"
                f" ({res['steps']} steps, {res['seconds']:.1f}s)"
            )
            rows.append(
                {**base, "actions": kind, "build_s": bench.build_s, "warmup_s": warm, **res}
            )
    finally:
        bench.close()
    return rows


def plausible_check(task: str, seed: int) -> dict:
    """Reward of the plausible arrangement without any noise (one episode)."""
    bench = Bench(task, 1, placement_noise=0.0, rotation_noise=0.0, seed=seed)
    try:
        out = bench.step("plausible")
    finally:
        bench.close()
    return out


# --------------------------------------------------------------------------------- report


def rps(rows, **match) -> float | None:
    for row in rows:
        if all(row.get(k) == v for k, v in match.items()) and "rollouts_per_s" in row:
            return row["rollouts_per_s"]
    return None


def best_batch(rows, task: str, kind: str) -> tuple[int, float] | None:
    cands = [
        (r["N"], r["rollouts_per_s"])
        for r in rows
        if r["task"] == task
        and r["actions"] == kind
        and r["mode"] == "batch"
        and "rollouts_per_s" in r
    ]
    return max(cands, key=lambda c: c[1]) if cands else None


def fmt(value, spec: str = ".1f") -> str:
    return "-" if value is None else format(value, spec)


def markdown_table(rows) -> str:
    lines = [
        "| task | actions | mode | rollouts/step | copies/process | workers | rollouts/s"
        " | sim steps/step | score % |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        if "error" in r:
            value, steps, score = f"error: {r['error'][:60]}", "-", "-"
        else:
            value = fmt(r["rollouts_per_s"])
            steps = fmt(r["sim_steps_per_rollout"], ".0f")
            score = fmt(r["mean_task_score"])
        mode = r["mode"] if r["backend"] == "cpu" else f"{r['mode']} ({r['backend']})"
        lines.append(
            f"| {r['task']} | {r['actions']} | {mode} | {r['N']} | {r.get('copies', r['N'])}"
            f" | {r['workers']} | {value} | {steps} | {score} |"
        )
    return "\n".join(lines)


def ratios(rows, tasks) -> list[dict]:
    out = []
    for task in tasks:
        for kind in ACTION_KINDS:
            loop = rps(rows, task=task, actions=kind, mode="loop")
            best = best_batch(rows, task, kind)
            refill = rps(rows, task=task, actions=kind, mode="refill")
            cores = rps(rows, task=task, actions=kind, mode="cores")
            b_over_a = best[1] / loop if best and loop else None
            # Like for like: the same rollouts per step and copies per process, more cores.
            c_over_b = cores / refill if refill and cores else None
            out.append(
                {
                    "task": task,
                    "actions": kind,
                    "loop": loop,
                    "best_batch_N": best[0] if best else None,
                    "best_batch": best[1] if best else None,
                    "refill": refill,
                    "cores": cores,
                    "batch_over_loop": b_over_a,
                    "cores_over_batch": c_over_b,
                }
            )
    return out


def target_checks(ratio_rows) -> list[dict]:
    checks = []
    for r in ratio_rows:
        for key in ("batch_over_loop", "cores_over_batch"):
            value = r[key]
            checks.append(
                {
                    "target": f"{r['task']} {r['actions']} {key} >= {TARGETS[key]}",
                    "value": value,
                    "met": None if value is None else bool(value >= TARGETS[key]),
                }
            )
    stack = next(
        (r for r in ratio_rows if r["task"] == "stacking" and r["actions"] == "plausible"), None
    )
    if stack is not None:
        value = stack["cores"]
        goal = TARGETS["stacking_plausible_cores"]
        checks.append(
            {
                "target": f"stacking plausible all cores >= {goal:.0f} rollouts/s",
                "value": value,
                "met": None if value is None else bool(value >= goal),
            }
        )
    return checks


def ratio_table(ratio_rows) -> str:
    lines = [
        "| task | actions | loop (a) | best batch (b) | N | refill (b') | all cores (c)"
        " | (b)/(a) | (c)/(b') |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in ratio_rows:
        lines.append(
            f"| {r['task']} | {r['actions']} | {fmt(r['loop'])} | {fmt(r['best_batch'])}"
            f" | {fmt(r['best_batch_N'], 'd')} | {fmt(r['refill'])} | {fmt(r['cores'])}"
            f" | {fmt(r['batch_over_loop'], '.2f')} | {fmt(r['cores_over_batch'], '.2f')} |"
        )
    return "\n".join(lines)


def target_lines(checks) -> str:
    marks = {True: "MET", False: "MISSED", None: "n/a"}
    return "\n".join(
        f"- {c['target']}: {fmt(c['value'], '.2f')} -> {marks[c['met']]}" for c in checks
    )


# --------------------------------------------------------------------------------- main


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help="N in 16 64 256 only, and only stacking unless --tasks is given",
    )
    parser.add_argument(
        "--tasks",
        nargs="+",
        choices=sorted(TASKS),
        default=None,
        help="tasks to run (default: all; stacking with --quick)",
    )
    parser.add_argument(
        "--sizes",
        nargs="+",
        type=int,
        default=None,
        help="N for the one-process batches (default 16 64 256 1024)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="processes for the all-cores mode (default: os.cpu_count())",
    )
    parser.add_argument(
        "--rollouts",
        type=int,
        default=REFILL_ROLLOUTS,
        help="rollouts per step in the refill and all-cores modes (default 1024)",
    )
    parser.add_argument(
        "--copies",
        type=int,
        default=REFILL_COPIES,
        help="simulated copies per process in the refill and all-cores modes (default 128)",
    )
    parser.add_argument(
        "--min-time", type=float, default=3.0, help="time each row for at least this many seconds"
    )
    parser.add_argument("--min-steps", type=int, default=2, help="and at least this many env steps")
    parser.add_argument("--no-gpu", action="store_true", help="skip the GPU mode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON results file")
    args = parser.parse_args(argv)
    if args.tasks is None:
        args.tasks = ["stacking"] if args.quick else list(TASKS)
    if args.sizes is None:
        args.sizes = list(QUICK_SIZES if args.quick else DEFAULT_SIZES)
    if any(n < 1 for n in args.sizes) or min(args.workers, args.rollouts, args.copies) < 1:
        parser.error("--sizes, --workers, --rollouts and --copies must be positive")
    return args


T0 = time.perf_counter()


def main(argv=None) -> int:
    global T0
    T0 = time.perf_counter()
    args = parse_args(argv)
    import torch

    info = machine_info()
    log(
        f"machine: {info['cpu_count']} CPUs, {info['platform']}, torch {info['torch']},"
        f" sapien {info['sapien']}"
    )
    rows: list[dict] = []
    checks_noise_free = {}
    skipped: list[str] = []

    for task in args.tasks:
        try:
            checks_noise_free[task] = plausible_check(task, args.seed)
            log(f"{task}: plausible arrangement without noise -> {checks_noise_free[task]}")
        except Exception:
            checks_noise_free[task] = {"error": traceback.format_exc().strip().splitlines()[-1]}
        # (a) a Python loop over one env with one copy.
        rows += run_config(task, "loop", 1, 1, ACTION_KINDS, args)
        # (b) one process, N copies.
        for n in args.sizes:
            rows += run_config(task, "batch", n, 1, ACTION_KINDS, args)
        # (b') one process, more rollouts than copies; (c) the same on all cores.
        rows += run_config(task, "refill", args.rollouts, 1, ACTION_KINDS, args, copies=args.copies)
        if args.workers < 2:
            skipped.append(f"{task} cores: only {args.workers} worker(s)")
        else:
            rows += run_config(
                task, "cores", args.rollouts, args.workers, ACTION_KINDS, args, copies=args.copies
            )
        # (d) the GPU.
        if args.no_gpu:
            skipped.append(f"{task} gpu: --no-gpu")
        elif not torch.cuda.is_available():
            skipped.append(f"{task} gpu: torch.cuda.is_available() is False")
        else:
            rows += run_config(task, "gpu", GPU_NUM_ENVS, 1, ACTION_KINDS, args, backend="gpu")

    order = {"loop": 0, "batch": 1, "refill": 2, "cores": 3, "gpu": 4}
    rows.sort(
        key=lambda r: (
            args.tasks.index(r["task"]),
            ACTION_KINDS.index(r["actions"]),
            order[r["mode"]],
            r["N"],
        )
    )
    ratio_rows = ratios(rows, args.tasks)
    checks = target_checks(ratio_rows)
    total = time.perf_counter() - T0

    print("## Rollout throughput\n")
    print(
        f"{info['cpu_count']} CPUs ({info.get('cpu_model', info['processor'])}),"
        f" {info['platform']}, torch {info['torch']}, sapien {info['sapien']},"
        f" placement noise {PLACEMENT_NOISE} m, code {info.get('git_commit', '?')}"
        f" {' '.join(info.get('git_changed', []))}\n"
    )
    print(markdown_table(rows))
    print(
        "\nsim steps/step: physics steps per env step (a batch runs until its last episode"
        " is over); score %: mean task score.\n"
    )
    print("## Ratios ((b) = best N copies; (c)/(b') = all cores over one process, same load)\n")
    print(ratio_table(ratio_rows))
    print("\n## Targets\n")
    print(target_lines(checks))
    print("\nNoise-free plausible arrangements (one episode):")
    for task, out in checks_noise_free.items():
        print(f"- {task}: {out}")
    for line in skipped:
        print(f"- skipped: {line}")
    print(f"\ntotal time {total:.1f}s")

    report = {
        "machine": info,
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "placement_noise": PLACEMENT_NOISE,
        "plausible_arrangements": {
            t: {"order": PLAUSIBLE[t][0], "poses": PLAUSIBLE[t][1]} for t in args.tasks
        },
        "plausible_noise_free": checks_noise_free,
        "results": rows,
        "ratios": ratio_rows,
        "targets": checks,
        "skipped": skipped,
        "total_seconds": total,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
