"""Hand-built arrangements for Stacking and Cantilever, scored like a search's winner.

Run: ``python examples/reference_arrangements.py [--repeats 2048] [--workers N]``.

They tell how close the search comes to the best arrangements we know, under the same
placement noise (1 cm, 0.02 rad) and the same scoring (``--repeats`` noisy rollouts, task
score in %), in each task's search config (:mod:`simify.search_configs`):

* Stacking, "tape, box, bottle": the tape roll flat on the table, the camera box on its end on
  the tape, the glass bottle upright on the box (0.39 m of the 0.44 m score range). The full
  0.44 m (bottle, box on its end balanced on the bottle's 2.6 cm neck, tape on its rim on top)
  stands without noise but almost never with it.
* Cantilever, "box 2 cm behind the edge": the smoothie bottle upright at the back of the
  support, then the baking-paper box along +y, its centre ``margin`` behind the support's edge.
  Reach is ``half length - margin``; a smaller margin reaches farther but tips more often.

Results go to ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # for ``ablation`` below

from ablation import RESULTS, TASKS, make_env, score_action, write_json  # noqa: E402


def _unit(value: float, low: float, high: float) -> float:
    """``value`` in ``[low, high]`` as a gene in ``[-1, 1]``."""
    return 2.0 * (value - low) / (high - low) - 1.0


def _gap_gene(env, gap: float) -> float:
    """The z gene of a drop gap of ``gap`` metres (both tasks search drop gaps)."""
    if env.height_mode != "drop":
        raise ValueError("the references are written for their configs' drop mode")
    z = env.codec.free_dofs.index("z")
    return _unit(gap, float(env.codec.low[z]), float(env.codec.high[z]))


def stacking_tower(env) -> dict[str, np.ndarray]:
    """Tape flat, box on its end, bottle upright (drop gaps of 2 mm)."""
    gap = _gap_gene(env, 0.002)
    genes = {  # per object: order key, gap, roll, pitch (scaled by pi and pi/2)
        "camera_box": [0.0, gap, 0.0, 1.0],
        "glass_bottle": [0.5, gap, 0.0, 0.0],
        "tape_roll": [-0.5, gap, 0.0, 0.0],
    }
    return {"tape, box on its end, bottle": _action(env, genes)}


def cantilever_reach(env) -> dict[str, np.ndarray]:
    """The box along +y on the support, its centre 1.5, 2 or 2.5 cm behind the edge."""
    y_low, y_high = env.scene_spec.task.bounds["y"]
    edge = 0.15  # the support box is 30 cm wide, centred at y = 0 (builtin/layouts.py)
    gap = _gap_gene(env, 0.005)
    out = {}
    for margin in (0.015, 0.02, 0.025):
        genes = {  # per object: order key, y, gap, yaw / pi
            # The bottle first, upright at the support's back (clear of the box's inner end:
            # a bottle dropped on that end rocks the box over the edge).
            "baking_paper_box": [0.5, _unit(edge - margin, y_low, y_high), gap, 0.5],
            "smoothie_bottle": [-0.5, _unit(-0.10, y_low, y_high), gap, 0.0],
        }
        out[f"box {margin * 100:.1f} cm behind the edge"] = _action(env, genes)
    return out


def _action(env, genes: dict[str, list[float]]) -> np.ndarray:
    names = [o.name for o in env.scene_spec.movable]
    if sorted(names) != sorted(genes):
        raise ValueError(f"the reference places {sorted(genes)}, the scene has {sorted(names)}")
    action = np.concatenate([genes[name] for name in names]).astype(np.float64)
    if (
        action.size != env.codec.dim
        or np.abs(action).max() > 1.0 + 1e-9
        or not all(math.isfinite(v) for v in action)
    ):
        raise ValueError(f"bad reference action {action}")
    return action


REFERENCES = {"stacking": stacking_tower, "cantilever": cantilever_reach}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2048)
    parser.add_argument("--seeds", type=int, default=5, help="evaluation seeds 0..N-1")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, default=RESULTS / "reference_arrangements.json")
    args = parser.parse_args()
    if min(args.repeats, args.seeds, args.workers) < 1:
        parser.error("--repeats, --seeds and --workers must be >= 1")
    rows = []
    print("| task | arrangement | task score % (mean over seeds) |\n|---|---|---:|")
    for task, build in REFERENCES.items():
        env = make_env(task, min(1024, args.repeats), args.workers)
        try:
            for name, action in build(env).items():
                scores = [
                    score_action(env, action, args.repeats, seed)["score_mean"]
                    for seed in range(args.seeds)
                ]
                rows.append({"task": TASKS[task], "arrangement": name, "scores": scores})
                print(f"| {TASKS[task]} | {name} | {np.mean(scores):.1f} |", flush=True)
        finally:
            env.close()
    write_json(args.out, {"repeats": args.repeats, "seeds": args.seeds, "rows": rows})
    print(f"wrote {args.out}")


if __name__ == "__main__":  # the CPU workers start with spawn
    main()
