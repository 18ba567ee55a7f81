"""Reconstruction against real YCB scans: the paper's table II, and RGB-D -> env time.

Run: ``python benchmarks/reconstruction.py [--seeds 0 1 2] [--out FILE]``.

Each of the paper's four objects (YCB 003 cracker box, 006 mustard bottle, 019 pitcher base,
024 bowl) stands on a table and is seen once by a D435-like camera (640 x 480) with depth noise
that grows with depth and drops pixels at edges (``real2sim.depth_noise``), at low occlusion (the
object alone) and at high occlusion (another YCB object in front hides about 40 % of it). The
object's pixels are cut out with the renderer's instance mask, so the table measures completion
alone. Methods: ``geometric`` (the default completion), ``tsdf`` (visible surface only, the
paper's TSDF-EA) and ``hull`` (convex hull of the points and their shadow on the table: the
floor of docs/design.md). Metrics after ICP alignment (``real2sim.metrics``), averaged over seeds.

Then a three-object scene goes from an RGB-D folder to a loaded, stepped env, timed.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from real2sim.completion import make_completer
from real2sim.completion.evidence import clean_points, hull_with_table
from real2sim.depth_noise import DepthNoise
from real2sim.metrics import ReconstructionMetrics, evaluate_reconstruction, format_table
from real2sim.observations import ObjectObservation
from real2sim.ycb_scenes import (
    PAPER_OBJECTS,
    build_scene,
    occlusion_setup,
    orbit_camera,
    render_scene,
)

RESULTS = Path(__file__).resolve().parent.parent / "docs" / "results"
METHODS = ("geometric", "tsdf", "hull")
PAPER = {  # table II means: F1@1cm, normal consistency, completeness (m)
    "low": {"tsdf": (0.682, 0.765, 0.018), "generated": (0.927, 0.902, 0.004)},
    "high": {"tsdf": (0.579, None, None), "generated": (0.825, None, None)},
}


def complete(method: str, obs: ObjectObservation, frame):
    if method == "hull":
        return hull_with_table(clean_points(obs.points)), "hull"
    out = make_completer(method).complete(obs, [frame])
    return out.mesh, out.fit


def mean_of(metrics: list[ReconstructionMetrics]) -> ReconstructionMetrics:
    keys = ("completeness", "accuracy", "precision", "recall", "f1", "normal_consistency")
    values = {k: float(np.mean([getattr(m, k) for m in metrics])) for k in keys}
    return ReconstructionMetrics(threshold=metrics[0].threshold, **values)


def reconstruction_table(seeds: list[int]) -> tuple[dict, list[dict]]:
    runs, results = [], {}
    for level in ("low", "high"):
        results[level] = {m: {} for m in METHODS}
        for name in PAPER_OBJECTS:
            setup = occlusion_setup(name, level)
            per_method = {m: [] for m in METHODS}
            for seed in seeds:
                shot = render_scene(setup.scene, setup.camera, DepthNoise(), rng=seed)
                mask = (shot.instance == setup.target_id) & shot.noisy.valid
                frame = shot.noisy
                obs = ObjectObservation(1, frame.points_world(mask), frame.colors(mask), [mask])
                for method in METHODS:
                    start = time.perf_counter()
                    mesh, fit = complete(method, obs, frame)
                    seconds = time.perf_counter() - start
                    m = evaluate_reconstruction(mesh, shot.meshes[name])
                    per_method[method].append(m)
                    runs.append(
                        {
                            "level": level,
                            "object": name,
                            "seed": seed,
                            "method": method,
                            "fit": fit,
                            "occluded_fraction": setup.occluded_fraction,
                            "seconds": seconds,
                            **m.to_dict(),
                        }
                    )
                    print(
                        f"{level:4s} {name:20s} seed {seed} {method:9s} {fit:10s}"
                        f" F1 {m.f1:.3f} NC {m.normal_consistency:.3f}"
                        f" comp {m.completeness * 1000:5.1f} mm ({seconds:.1f} s)",
                        flush=True,
                    )
            for method in METHODS:
                results[level][method][name] = mean_of(per_method[method])
    return results, runs


def targets(results: dict) -> dict[str, bool]:
    out = {}
    for level in ("low", "high"):
        geo, tsdf = results[level]["geometric"], results[level]["tsdf"]
        out[f"{level}: geometric beats tsdf on completeness, F1, NC for every object"] = all(
            geo[o].completeness < tsdf[o].completeness
            and geo[o].f1 > tsdf[o].f1
            and geo[o].normal_consistency > tsdf[o].normal_consistency
            for o in geo
        )
        need = 0.85 if level == "low" else 0.75
        mean_f1 = float(np.mean([m.f1 for m in geo.values()]))
        out[f"{level}: mean F1@1cm {mean_f1:.3f} >= {need}"] = mean_f1 >= need
    return out


def scene_to_env_seconds() -> dict[str, float]:
    """A three-object YCB scene: RGB-D folder -> real2sim -> gym.make -> one step."""
    import gymnasium as gym

    import simify_gym  # noqa: F401
    from real2sim.inputs import write_input
    from real2sim.pipeline import Real2SimConfig, run_real2sim

    scene = build_scene(
        [
            ("003_cracker_box", -0.15, 0.06, 20.0),
            ("006_mustard_bottle", 0.02, -0.06, 0.0),
            ("024_bowl", 0.17, 0.10, 0.0),
        ]
    )
    camera = orbit_camera((0.0, 0.02, 0.05), 0.8, 45.0, -90.0)
    frame = render_scene(scene, camera, DepthNoise(), rng=0).noisy
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_input(Path(tmp) / "input", [frame])
        start = time.perf_counter()
        result = run_real2sim(folder, Path(tmp) / "scene", Real2SimConfig(task="stacking"))
        built = time.perf_counter()
        env = gym.make("Simify-Scene", scene=str(result.scene_dir), num_envs=8).unwrapped
        env.reset(seed=0)
        env.step(np.zeros((8, env.codec.dim)))
        env.close()
        done = time.perf_counter()
    return {
        "objects": len(result.objects),
        "real2sim_s": built - start,
        "env_s": done - built,
        "total_s": done - start,
        **{f"stage_{k}_s": v for k, v in result.seconds.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, default=RESULTS / "reconstruction.json")
    parser.add_argument("--skip-scene", action="store_true", help="no RGB-D -> env timing")
    args = parser.parse_args()

    results, runs = reconstruction_table(args.seeds)
    for level in ("low", "high"):
        print(f"\n{level} occlusion (mean over seeds {args.seeds}):\n")
        print(format_table(results[level]))
    checks = targets(results)
    print()
    for text, ok in checks.items():
        print(f"[{'x' if ok else ' '}] {text}")
    timing = None if args.skip_scene else scene_to_env_seconds()
    if timing is not None:
        print(
            f"\nthree-object scene, RGB-D -> loaded env: {timing['total_s']:.1f} s"
            f" (real2sim {timing['real2sim_s']:.1f} s, env {timing['env_s']:.1f} s)"
        )
    summary = {
        level: {
            method: {name: m.to_dict() for name, m in per.items()}
            for method, per in results[level].items()
        }
        for level in results
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "seeds": args.seeds,
                "summary": summary,
                "targets": checks,
                "scene_to_env": timing,
                "paper": PAPER,
                "runs": runs,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
