"""Population evaluation on Ray workers against the local evaluator, measured in one run.

Modes, all evaluating the same populations (an ``EvolutionarySearch`` of ``--num-envs``
candidates, told the local evaluator's rewards) after the same ``reset(seed)``:

  local        ``LocalEvaluator`` on one env of N copies in this process (``--processes 1``);
  local-2proc  the same env with its copies spread over 2 processes (``num_workers=2``, the
               in-env pool of ``--processes 2``), for reference;
  ray-1        ``RayEvaluator`` with 1 worker owning an env of N copies;
  ray-2        ``RayEvaluator`` with 2 workers owning N/2 copies each.

One warm-up generation, then ``--generations`` timed ones; the modes take turns inside every
generation (in a rotating order) so that a change in the machine's load hits all of them.
Targets: ray-1 within 10 % of local, ray-2 >= 1.7 x ray-1 (ratios taken within each generation,
as the populations, and so the cost of a rollout, change from one generation to the next; the
median over generations is reported). It also times the driver's own work
per generation (ask, tell, pickling a population, Ray's dispatch and gather: the wall time of
an evaluation minus its slowest worker's busy time) and projects, from these numbers, what W
workers on a cluster would give (a model, printed as such).

    python benchmarks/scaling_workers.py                       # dominoes, 1024, ~1-2 min
    python benchmarks/scaling_workers.py --task cantilever --generations 3

Writes ``--out`` (default benchmarks/results/scaling_workers.json).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import pickle
import platform
import statistics
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import simify_gym  # noqa: E402,F401 - registers the envs
from optim import EvolutionarySearch, GymMake, LocalEvaluator, RayEvaluator, init_ray  # noqa: E402

TASKS = {
    "stacking": "Simify-Stacking",
    "cantilever": "Simify-Cantilever",
    "dominoes": "Simify-Dominoes",
}
DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "scaling_workers.json"
TARGETS = {"ray1_overhead_max": 0.10, "ray2_over_ray1_min": 1.7}


def build(env_id: str, n: int) -> dict:
    """The four evaluators (and how long each took to start)."""
    made, seconds = {}, {}
    start = time.perf_counter()
    made["local"] = LocalEvaluator(gym.make(env_id, num_envs=n, sim_backend="cpu").unwrapped)
    seconds["local"] = time.perf_counter() - start
    start = time.perf_counter()
    env = gym.make(env_id, num_envs=n, sim_backend="cpu", num_workers=2).unwrapped
    made["local-2proc"] = LocalEvaluator(env)
    seconds["local-2proc"] = time.perf_counter() - start
    for workers in (1, 2):
        kwargs = {"num_envs": -(-n // workers), "sim_backend": "cpu"}
        factory = GymMake(env_id, kwargs, modules=("simify_gym",), unwrapped=True)
        start = time.perf_counter()
        made[f"ray-{workers}"] = RayEvaluator(factory, workers)
        seconds[f"ray-{workers}"] = time.perf_counter() - start
    return {"evaluators": made, "start_seconds": seconds}


def measure(args) -> dict:
    env_id = TASKS[args.task]
    n = args.num_envs
    start = time.perf_counter()
    init_ray(num_cpus=3)  # 3 actors (1 + 2) on 2 cores: the modes never run at the same time
    ray_start = time.perf_counter() - start
    built = build(env_id, n)
    evaluators = built["evaluators"]
    dim = evaluators["local"].dim
    keys = evaluators["local"].env.order_key_indices
    optimizer = EvolutionarySearch(
        dim, n, seed=args.seed, key_indices=keys, generations=args.generations + 1
    )
    modes = list(evaluators)
    rows = {m: [] for m in modes}
    overhead = {m: [] for m in modes if m.startswith("ray")}
    driver = {"ask": [], "tell": [], "pickle": [], "pickle_bytes": 0}
    means = {m: [] for m in modes}
    loads = []
    for g in range(args.generations + 1):
        loads.append(os.getloadavg()[0])
        t = time.perf_counter()
        population = np.asarray(optimizer.ask(), dtype=np.float64)
        ask = time.perf_counter() - t
        t = time.perf_counter()
        blob = pickle.dumps(population, protocol=pickle.HIGHEST_PROTOCOL)
        pickled = time.perf_counter() - t
        rewards = {}
        for m in modes[g % len(modes) :] + modes[: g % len(modes)]:
            ev = evaluators[m]
            ev.reset(args.seed * 1_000_003 + g)
            t = time.perf_counter()
            rewards[m] = ev.evaluate(population)
            wall = time.perf_counter() - t
            if g == 0:
                continue  # warm-up
            rows[m].append(n / wall)
            means[m].append(float(np.nanmean(rewards[m])))
            if m in overhead:
                overhead[m].append(wall - max(ev.last_busy_seconds))
        t = time.perf_counter()
        optimizer.tell(population, rewards["local"])
        tell = time.perf_counter() - t
        if g:
            driver["ask"].append(ask)
            driver["tell"].append(tell)
            driver["pickle"].append(pickled)
            driver["pickle_bytes"] = len(blob)
        done = ", ".join(f"{m} {rows[m][-1]:.0f}" for m in modes) if g else "warm-up"
        print(f"generation {g}: rollouts/s {done}", flush=True)
    per_worker = {m: evaluators[m].describe()["rollouts_per_s_per_worker"] for m in overhead}
    driver["ray_call"] = task_cost(evaluators["ray-2"])
    for ev in evaluators.values():
        if isinstance(ev, RayEvaluator):
            ev.close()
        else:
            ev.env.close()
    import ray

    ray.shutdown()
    med = {m: statistics.median(v) for m, v in rows.items()}

    def ratio(a: str, b: str) -> float:  # median over generations of the per-generation ratio
        return statistics.median(x / y for x, y in zip(rows[a], rows[b]))

    result = {
        "task": args.task,
        "env_id": env_id,
        "num_envs": n,
        "generations": args.generations,
        "seed": args.seed,
        "rollouts_per_s": {m: {"median": med[m], "all": v} for m, v in rows.items()},
        "mean_reward": {m: statistics.mean(v) for m, v in means.items()},
        "per_worker_rollouts_per_s_last": per_worker,
        "ray1_overhead": 1.0 - ratio("ray-1", "local"),
        "ray2_over_ray1": ratio("ray-2", "ray-1"),
        "ray2_over_local_2proc": ratio("ray-2", "local-2proc"),
        "load_average_1min": loads,
        "driver_seconds_per_generation": {
            "ask": statistics.mean(driver["ask"]),
            "tell": statistics.mean(driver["tell"]),
            "pickle_population": statistics.mean(driver["pickle"]),
            "population_bytes": driver["pickle_bytes"],
            "ray_call": driver["ray_call"],
            **{f"ray_dispatch_gather_{m}": statistics.median(v) for m, v in overhead.items()},
        },
        "start_seconds": {"ray_init": ray_start, **built["start_seconds"]},
        "targets": TARGETS,
    }
    result["model"] = model(result)
    return result


def task_cost(evaluator: RayEvaluator, calls: int = 400) -> float:
    """Driver seconds per Ray actor call: ``calls`` no-op calls spread over the workers."""
    actors = evaluator._actors
    start = time.perf_counter()
    refs = [actors[i % len(actors)].info.remote() for i in range(calls)]
    import ray

    ray.get(refs)
    return (time.perf_counter() - start) / calls


def model(r: dict) -> dict:
    """Projected rollouts/s of W workers (one per core of a cluster), from the measured numbers.

    A generation of P rollouts costs the driver its ask + tell (measured at N, scaled by
    P / N), a fixed Ray cost per evaluation (the 1-worker dispatch + gather minus one call) and
    one Ray call per worker; the workers run P / W rollouts each at the per-worker rate of the
    2-worker run. Network transfer is not modelled (a population of 1024 is tens of KiB).
    """
    d = r["driver_seconds_per_generation"]
    per_call = d["ray_call"]
    fixed = max(0.0, d["ray_dispatch_gather_ray-1"] - per_call)
    rate = r["rollouts_per_s"]["ray-2"]["median"] / 2
    rows = []
    for w in (2, 8, 32, 128, 512):
        for p in sorted({r["num_envs"], 512 * w}):
            driver = (d["ask"] + d["tell"]) * p / r["num_envs"] + fixed + w * per_call
            seconds = driver + (p / w) / rate
            rows.append({"workers": w, "population": p, "rollouts_per_s": p / seconds,
                         "driver_share": driver / seconds})  # fmt: skip
    return {"per_worker_rate": rate, "ray_fixed_seconds": fixed, "rows": rows}


def table(r: dict) -> str:
    med = {m: v["median"] for m, v in r["rollouts_per_s"].items()}
    out = [
        f"{r['env_id']}, {r['num_envs']} rollouts per generation, median of {r['generations']}"
        " generations:",
        "",
        "| evaluator | workers | copies/worker | rollouts/s | min-max | vs local | mean reward |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    info = {"local": (1, r["num_envs"]), "local-2proc": (2, r["num_envs"] // 2),
            "ray-1": (1, r["num_envs"]), "ray-2": (2, -(-r["num_envs"] // 2))}  # fmt: skip
    for m, v in r["rollouts_per_s"].items():
        w, c = info[m]
        out.append(
            f"| {m} | {w} | {c} | {med[m]:.0f} | {min(v['all']):.0f}-{max(v['all']):.0f}"
            f" | {med[m] / med['local']:.2f} | {r['mean_reward'][m]:.4f} |"
        )
    d = r["driver_seconds_per_generation"]
    out += [
        "",
        "Medians over generations of the ratios within a generation:"
        f" Ray overhead at 1 worker: {100 * r['ray1_overhead']:.1f} % (target <= 10 %);"
        f" 2 workers / 1 worker: {r['ray2_over_ray1']:.2f} x (target >= 1.7);"
        f" ray-2 / local-2proc: {r['ray2_over_local_2proc']:.2f}.",
        f"Driver per generation: ask {1e3 * d['ask']:.1f} ms, tell {1e3 * d['tell']:.1f} ms,"
        f" pickling the population {1e3 * d['pickle_population']:.2f} ms"
        f" ({d['population_bytes'] / 1024:.0f} KiB), Ray dispatch + gather"
        f" {1e3 * d['ray_dispatch_gather_ray-1']:.1f} ms (1 worker),"
        f" {1e3 * d['ray_dispatch_gather_ray-2']:.1f} ms (2 workers); one Ray actor call"
        f" {1e3 * d['ray_call']:.2f} ms.",
        "Start: " + ", ".join(f"{k} {v:.1f} s" for k, v in r["start_seconds"].items()) + ".",
        "",
        "Model (not measured): W workers at the measured per-worker rate"
        f" ({r['model']['per_worker_rate']:.0f} rollouts/s):",
        "",
        "| workers | population | rollouts/s | driver's share of a generation |",
        "|---:|---:|---:|---:|",
    ]
    for row in r["model"]["rows"]:
        out.append(
            f"| {row['workers']} | {row['population']} | {row['rollouts_per_s']:.0f}"
            f" | {100 * row['driver_share']:.1f} % |"
        )
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="dominoes", choices=sorted(TASKS))
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--generations", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args()
    if args.num_envs < 2 or args.generations < 1:
        parser.error("--num-envs must be >= 2 and --generations >= 1")
    start = time.perf_counter()
    result = measure(args)
    result["seconds"] = time.perf_counter() - start
    result["machine"] = {
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "date": dt.datetime.now().isoformat(timespec="seconds"),
    }
    print(table(result))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nwrote {args.out} ({result['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
