"""One check of the GPU backend on a GPU machine: tests, throughput, a search, CPU vs GPU.

Made for one H100 and under 8 minutes (``--budget``, default 450 s, shared by the stages in
this order; a stage that would overrun is cut and says so):

  1. tests       the env tests (a subset of tests/simify_gym/test_env.py) with
                 ``SIMIFY_TEST_SIM_BACKEND=gpu``: the envs they make run on ``physx_cuda``;
  2. ks          per task, the same 1024 actions (uniform random ones, and the task's plausible
                 arrangement under placement noise) on the GPU and on the CPU (all cores),
                 their rewards compared with ``scipy.stats.ks_2samp``; the GPU env's
                 rollouts/s at 1024 envs;
  3. throughput  rollouts/s of random actions at 4096 and 16384 envs per task, one sub-scene
                 per env (``throughput.run_config``);
  4. optimize    ``simify optimize Simify-Dominoes --sim-backend gpu`` (time and score);
  5. evaluate    ``simify evaluate`` of that plan on the CPU.

Each stage runs in a child process (a crash or hang of PhysX GPU loses that stage only); the
JSON is rewritten after every stage. PhysX's "overflow" messages (contact or patch buffers too
small) on a stage's stderr are listed with it.

    python benchmarks/gpu_check.py --out "$OUT/gpu_check.json"   # on the GPU machine
    python benchmarks/gpu_check.py --cpu-dry-run                 # the same plumbing, CPU, tiny

Without CUDA (and without ``--cpu-dry-run``) it exits with code 2, saying so. Exit code 1: a
stage failed or was cut, or a test failed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))  # throughput.py, whose functions measure the rollouts

import throughput  # noqa: E402

DEFAULT_OUT = ROOT / "docs" / "results" / "gpu_check.json"
# The env tests that simulate; the ones parametrised with the fake GPU scene run on the CPU.
GPU_TEST_FILTER = (
    "((make_reset_step and 64) or known_height or cantilever_that or dominoes_knocking"
    " or blow_up or refilling or drop_heights or same_seed or noise_moves) and not fake"
)
DRY_TEST_FILTER = "(stacking_tower_of_known_height or blow_up) and not fake"
# Shares of the budget; time a stage leaves unused goes to the later ones.
STAGE_SHARES = {"tests": 100, "ks": 140, "throughput": 130, "optimize": 55, "evaluate": 25}
RESERVE_S = 5.0  # kept back from every stage's limit, to write the results
OVERFLOW = "overflow"


# --------------------------------------------------------------------------------- settings


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=None, help=f"JSON file (default {DEFAULT_OUT})")
    parser.add_argument("--budget", type=float, default=450.0, help="seconds for all stages")
    parser.add_argument("--tasks", nargs="+", choices=sorted(throughput.TASKS), default=None)
    parser.add_argument("--ks-envs", type=int, default=1024, help="rollouts per KS sample")
    parser.add_argument("--sizes", nargs="+", type=int, default=[4096, 16384])
    parser.add_argument("--generations", type=int, default=6, help="of the optimize stage")
    parser.add_argument(
        "--validation-candidates", type=int, default=64, help="of the optimize stage"
    )
    parser.add_argument("--repeats", type=int, default=1024, help="of the evaluate stage")
    parser.add_argument("--min-time", type=float, default=2.0, help="per throughput row (s)")
    parser.add_argument("--min-steps", type=int, default=1, help="per throughput row")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--cpu-dry-run",
        action="store_true",
        help="no GPU: every stage on the CPU at tiny sizes, to check the script itself",
    )
    parser.add_argument("--stage", default=None, help=argparse.SUPPRESS)  # child process
    parser.add_argument("--stage-out", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    args.tasks = args.tasks or list(throughput.TASKS)
    if args.cpu_dry_run:
        args.ks_envs, args.sizes, args.repeats = min(args.ks_envs, 16), [16], min(args.repeats, 8)
        args.min_time = min(args.min_time, 0.0)
    if args.out is None:
        dry = Path(tempfile.gettempdir()) / "gpu_check_dry_run.json"
        args.out = dry if args.cpu_dry_run else DEFAULT_OUT
    return args


def gpu_backend(args) -> str:
    """The backend of the GPU side: ``"gpu"``, or ``"cpu"`` in a dry run."""
    return "cpu" if args.cpu_dry_run else "gpu"


def child_args(args) -> list[str]:
    """The settings a stage's child process needs, as flags."""
    flags = ["--ks-envs", str(args.ks_envs), "--min-time", str(args.min_time)]
    flags += ["--min-steps", str(args.min_steps), "--seed", str(args.seed), "--tasks", *args.tasks]
    flags += ["--sizes", *map(str, args.sizes)]
    return flags + (["--cpu-dry-run"] if args.cpu_dry_run else [])


# --------------------------------------------------------------------------------- children


def run_child(command: list[str], timeout: float, env: dict | None = None) -> dict:
    """Run a child process in its own session, killed with its children on timeout."""
    start = time.perf_counter()
    proc = subprocess.Popen(
        command,
        cwd=ROOT,
        env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # worker pools of the child die with it
    )
    timed_out = False
    try:
        out, err = proc.communicate(timeout=max(1.0, timeout))
    except subprocess.TimeoutExpired:
        timed_out = True
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
    overflow = [line for line in err.splitlines() if OVERFLOW in line.lower()]
    return {
        "returncode": proc.returncode,
        "timed_out": timed_out,
        "seconds": round(time.perf_counter() - start, 2),
        "overflow_messages": overflow[:20],
        "stdout_tail": out[-2000:],
        "stderr_tail": err[-3000:],
    }


def run_stage_child(args, stage: str, timeout: float) -> tuple[dict, list[dict]]:
    """Run ``stage`` of this script in a child; its result and the rows it wrote."""
    with tempfile.TemporaryDirectory() as tmp:
        rows_file = Path(tmp) / "rows.jsonl"
        command = [sys.executable, str(Path(__file__).resolve()), "--stage", stage]
        command += ["--stage-out", str(rows_file), *child_args(args)]
        result = run_child(command, timeout)
        rows = []
        if rows_file.exists():
            rows = [json.loads(line) for line in rows_file.read_text().splitlines() if line]
    return result, rows


def emit(path: Path, row: dict) -> None:
    """Append one result row of a child stage (survives a later crash of the child)."""
    with path.open("a") as f:
        f.write(json.dumps(row) + "\n")
        f.flush()


# --------------------------------------------------------------------------------- stages


def stage_tests(args, timeout: float) -> dict:
    """The env tests on the GPU backend (the CPU in a dry run)."""
    with tempfile.TemporaryDirectory() as tmp:
        junit = Path(tmp) / "junit.xml"
        test_filter = DRY_TEST_FILTER if args.cpu_dry_run else GPU_TEST_FILTER
        command = [sys.executable, "-m", "pytest", "-q", "tests/simify_gym/test_env.py"]
        command += ["-k", test_filter, f"--junitxml={junit}", "-p", "no:cacheprovider"]
        result = run_child(command, timeout, env={"SIMIFY_TEST_SIM_BACKEND": gpu_backend(args)})
        result.update(junit_summary(junit))
    result["ok"] = result["returncode"] == 0 and not result["timed_out"]
    return result


def junit_summary(path: Path) -> dict:
    """Counts and failures from a pytest JUnit XML file."""
    if not path.exists():
        return {"tests": 0, "failures": ["no JUnit report (pytest did not finish)"]}
    cases = ET.parse(path).getroot().iter("testcase")
    counts = {"passed": 0, "failed": 0, "skipped": 0}
    failures, durations = [], {}
    for case in cases:
        name = case.get("name")
        durations[name] = round(float(case.get("time", 0.0)), 2)
        bad = case.find("failure")
        bad = bad if bad is not None else case.find("error")
        if bad is not None:
            counts["failed"] += 1
            failures.append(f"{name}: {(bad.get('message') or '').splitlines()[:1]}")
        elif case.find("skipped") is not None:
            counts["skipped"] += 1
        else:
            counts["passed"] += 1
    return {"tests": sum(counts.values()), **counts, "failures": failures, "durations": durations}


def reward_summary(reward, info, seconds: float) -> dict:
    """Mean, spread and flags of one batch of rollouts."""
    flags = {k: float(info[k].float().mean()) for k in ("settled", "failed", "rejected", "fell")}
    r = reward.double().cpu().numpy()
    return {
        "mean": float(r.mean()),
        "std": float(r.std()),
        **{f"{k}_frac": v for k, v in flags.items()},
        "rollouts_per_s": float(r.size / seconds),
    }


def rewards_of(bench, actions: np.ndarray, seed: int) -> tuple[np.ndarray, dict]:
    """Rewards of ``actions`` after ``reset(seed)`` (the same noise on every backend)."""
    bench.env.reset(seed=seed)
    start = time.perf_counter()
    _, reward, _, _, info = bench.env.step(actions)
    summary = reward_summary(reward, info, time.perf_counter() - start)
    return reward.double().cpu().numpy(), summary


def ks_actions(bench, seed: int) -> dict[str, np.ndarray]:
    """The compared actions: uniform random ones, and the plausible arrangement (with noise)."""
    rng = np.random.default_rng(seed)
    random = rng.uniform(-1.0, 1.0, (bench.num_envs, bench.dim)).astype(np.float32)
    return {"random": random, "plausible": bench.plausible}


def gpu_side(task: str, args, out: Path) -> dict[str, tuple]:
    """Build the GPU env of ``task``: its rollouts/s row, and its rewards of the KS actions."""
    n, backend = args.ks_envs, gpu_backend(args)
    bench = throughput.Bench(task, n, backend=backend, max_copies=n, seed=args.seed)
    try:
        warm = bench.warm_up("random")
        res = bench.time("random", args.min_time, args.min_steps)
        base = {"task": task, "mode": "gpu", "N": n, "copies": n, "workers": 1}
        row = {**base, "backend": backend, "actions": "random", "build_s": bench.build_s}
        emit(out, {"kind": "throughput", **row, "warmup_s": warm, **res})
        actions = ks_actions(bench, args.seed)
        return {k: (a, *rewards_of(bench, a, args.seed)) for k, a in actions.items()}
    finally:
        bench.close()


def child_ks(args, out: Path) -> None:
    """Per task: the same actions on the GPU and on every CPU core, compared."""
    from scipy import stats

    workers = 1 if args.cpu_dry_run else max(1, os.cpu_count() or 1)
    for task in args.tasks:
        gpu = gpu_side(task, args, out)
        cpu = throughput.Bench(task, args.ks_envs, num_workers=workers, seed=args.seed)
        try:
            for kind, (actions, r_gpu, s_gpu) in gpu.items():
                r_cpu, s_cpu = rewards_of(cpu, actions, args.seed)
                test = stats.ks_2samp(r_gpu, r_cpu)
                emit(out, {"kind": "ks", "task": task, "actions": kind, "n": int(r_gpu.size),
                           "gpu": s_gpu, "cpu": s_cpu, "cpu_workers": workers,
                           "ks_statistic": float(test.statistic),
                           "ks_pvalue": float(test.pvalue)})  # fmt: skip
        finally:
            cpu.close()


def child_throughput(args, out: Path) -> None:
    """Rollouts/s of random actions at each size, one sub-scene per env."""
    backend = gpu_backend(args)
    for n in args.sizes:
        for task in args.tasks:
            for row in throughput.run_config(task, "gpu", n, 1, ["random"], args, backend=backend):
                emit(out, {"kind": "throughput", **row})


def simify_cli(*argv: str) -> list[str]:
    return [sys.executable, "-m", "simify.cli", *argv]


def stage_optimize(args, timeout: float, plan_dir: Path) -> dict:
    """``simify optimize Simify-Dominoes`` on the GPU: seconds and the plan's expected score."""
    command = simify_cli("optimize", "Simify-Dominoes", "--out", str(plan_dir), "--quiet")
    command += ["--seed", str(args.seed), "--sim-backend", gpu_backend(args)]
    if args.cpu_dry_run:
        command += ["--num-envs", "8", "--generations", "1", "--no-validation", "--processes", "1"]
    else:
        command += ["--generations", str(args.generations)]
        command += ["--validation-candidates", str(args.validation_candidates)]
    result = run_child(command, timeout)
    plan = plan_dir / "plan.json"
    if plan.exists():
        expected = json.loads(plan.read_text())["expected"]
        result["expected_task_score_mean"] = expected.get("task_score_mean")
    result["ok"] = result["returncode"] == 0 and plan.exists()
    return result


def stage_evaluate(args, timeout: float, plan_dir: Path) -> dict:
    """``simify evaluate`` of the GPU's plan on the CPU (every core)."""
    plan = plan_dir / "plan.json"
    if not plan.exists():
        return {"ok": False, "skipped": "no plan (the optimize stage failed)"}
    scores = plan_dir / "evaluate.json"
    command = simify_cli("evaluate", str(plan), "--sim-backend", "cpu", "--out", str(scores))
    command += ["--repeats", str(args.repeats), "--seed", str(args.seed)]
    if args.cpu_dry_run:
        command += ["--processes", "1"]
    result = run_child(command, timeout)
    if scores.exists():
        summary = json.loads(scores.read_text())
        keys = ("task_score_mean", "task_score_std", "expected_task_score")
        result.update({k: summary.get(k) for k in keys}, rollout_seconds=summary.get("seconds"))
    result["ok"] = result["returncode"] == 0 and scores.exists()
    return result


# --------------------------------------------------------------------------------- report


def machine(args) -> dict:
    """Machine info (``throughput.machine_info`` on a GPU run; no git in a dry run)."""
    if not args.cpu_dry_run:
        return throughput.machine_info()
    import torch

    return {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cuda_available": torch.cuda.is_available(),
    }


def ks_table(rows: list[dict]) -> str:
    lines = [
        "| task | actions | n | GPU mean | CPU mean | GPU settled | CPU settled | KS D | KS p |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        g, c = r["gpu"], r["cpu"]
        lines.append(
            f"| {r['task']} | {r['actions']} | {r['n']} | {g['mean']:.4f} | {c['mean']:.4f}"
            f" | {g['settled_frac']:.2f} | {c['settled_frac']:.2f} | {r['ks_statistic']:.3f}"
            f" | {r['ks_pvalue']:.3g} |"
        )
    return "\n".join(lines)


def stage_lines(stages: dict) -> list[str]:
    lines = []
    for name, st in stages.items():
        state = "ok" if st.get("ok") else "FAILED"
        if st.get("timed_out"):
            state = "CUT (time budget)"
        if st.get("skipped"):
            state = f"skipped: {st['skipped']}"
        extra = ""
        if name == "tests" and "passed" in st:
            extra = f" — {st['passed']} passed, {st['failed']} failed, {st['skipped']} skipped"
        if name == "optimize" and st.get("expected_task_score_mean") is not None:
            extra = f" — expected task score {st['expected_task_score_mean']:.1f} %"
        if name == "evaluate" and st.get("task_score_mean") is not None:
            extra = f" — CPU task score {st['task_score_mean']:.1f} ± {st['task_score_std']:.1f} %"
        overflow = len(st.get("overflow_messages", []))
        overflow = f", {overflow} PhysX overflow messages" if overflow else ""
        lines.append(f"- {name}: {state} ({st.get('seconds', 0)} s{overflow}){extra}")
    return lines


def write_report(args, report: dict) -> None:
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")


def print_report(report: dict) -> None:
    print("## GPU check\n")
    print("\n".join(stage_lines(report["stages"])))
    if report["throughput"]:
        print("\n### Rollouts/s\n")
        print(throughput.markdown_table(report["throughput"]))
    if report["ks"]:
        print("\n### The same actions on the GPU and the CPU\n")
        print(ks_table(report["ks"]))
    print(f"\ntotal {report['total_seconds']:.0f} s")


# --------------------------------------------------------------------------------- main


class Budget:
    """The seconds left to the whole check, and each stage's share of them."""

    def __init__(self, seconds: float):
        self.deadline = time.perf_counter() + seconds
        self.waiting = list(STAGE_SHARES)

    def limit(self, stage: str) -> float:
        """Seconds for ``stage``: its share of what is left to it and the stages after it."""
        left = self.deadline - time.perf_counter() - RESERVE_S
        shares = sum(STAGE_SHARES[s] for s in self.waiting)
        self.waiting.remove(stage)
        return left * STAGE_SHARES[stage] / shares


def run_stages(args, report: dict) -> None:
    """Run the stages in order, rewriting the JSON after each."""
    budget = Budget(args.budget)
    stages = report["stages"]
    plan_dir = Path(tempfile.mkdtemp(prefix="gpu_check_plan_"))
    try:
        for name in STAGE_SHARES:
            limit = budget.limit(name)
            if limit < 10:
                stages[name] = {"ok": False, "skipped": "no time left in the budget"}
                continue
            throughput.log(f"[gpu_check] {name} (at most {limit:.0f} s)")
            if name == "tests":
                stages[name] = stage_tests(args, limit)
            elif name in ("ks", "throughput"):
                result, rows = run_stage_child(args, name, limit)
                result["ok"] = result["returncode"] == 0 and not result["timed_out"]
                stages[name] = result
                for row in rows:
                    report[row.pop("kind")].append(row)
            elif name == "optimize":
                stages[name] = stage_optimize(args, limit, plan_dir)
            else:
                stages[name] = stage_evaluate(args, limit, plan_dir)
            report["total_seconds"] = time.perf_counter() - T0
            write_report(args, report)
    finally:
        shutil.rmtree(plan_dir, ignore_errors=True)


def no_gpu() -> str | None:
    """Why the check cannot run here, or None where a CUDA device is visible."""
    try:
        import torch
    except ImportError as exc:
        return f"torch cannot be imported ({exc})"
    if not torch.cuda.is_available():
        return "no CUDA GPU is visible (torch.cuda.is_available() is False)"
    return None


T0 = time.perf_counter()


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.stage is not None:  # a child process running one stage
        child = {"ks": child_ks, "throughput": child_throughput}[args.stage]
        child(args, args.stage_out)
        return 0
    if not args.cpu_dry_run and (why := no_gpu()):
        print(f"gpu_check: {why}; run it on a GPU machine, or pass --cpu-dry-run", file=sys.stderr)
        return 2
    report = {"machine": machine(args), "dry_run": args.cpu_dry_run, "stages": {}}
    report.update(args={k: str(v) for k, v in vars(args).items()}, throughput=[], ks=[])
    report["total_seconds"] = 0.0
    run_stages(args, report)
    print_report(report)
    print(f"wrote {args.out}")
    stages = report["stages"].values()
    return 0 if all(st.get("ok") for st in stages) else 1


if __name__ == "__main__":
    sys.exit(main())
