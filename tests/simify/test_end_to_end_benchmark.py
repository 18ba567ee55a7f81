"""The end-to-end benchmark's quick mode: one capture through the chain, judged in its world.

Runs ``benchmarks/end_to_end.py --quick`` as a user would: two YCB boxes captured in one noisy
view, real2sim's geometric completion, a short search, the plan scored in the true scene and
executed once by the simulated arm in the true world, with poses from segmented renders.
"""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STAGES = {None, "search", "planning", "grasp", "transfer", "placement"}


def test_the_quick_benchmark_runs_the_chain_into_the_true_world(tmp_path):
    out = tmp_path / "end_to_end.json"
    script = str(ROOT / "benchmarks" / "end_to_end.py")
    command = [sys.executable, script, "--quick", "--methods", "geometric",
               "--keep", str(tmp_path / "jobs"), "--out", str(out)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    (row,) = json.loads(out.read_text())["rows"]
    assert row["method"] == "geometric" and "failure" not in row
    found = row["reconstruction"]
    # the project's segmenter found both boxes, each paired with its true one
    assert (found["objects"], found["found"], found["matched"]) == (2, 2, 2)
    assert 0.0 < found["mean_f1"] <= 1.0
    assert row["true"]["rollouts"] == 64 and 0.0 <= row["true"]["task_score_mean"] <= 100.0
    (execution,) = row["executions"]
    assert row["failures"][0] in STAGES
    placed_all = execution["placed"] == 2
    assert (row["failures"][0] is None) == placed_all
    if not placed_all:  # a partial execution's state is no arrangement
        assert execution["executed_score"] == 0.0
    # the executor perceived every object it tried from the world's renders
    for obj in execution["objects"]:
        assert obj["perception_error"] is not None
    assert "geometric: found 2/2" in done.stdout
