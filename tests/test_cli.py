"""The ``simify`` console script, end to end on tiny budgets."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from simify_gym.builtin import builtin_scene_dir
from simify_gym.cli import main


def test_envs_lists_every_id(capsys):
    assert main(["envs"]) == 0
    out = capsys.readouterr().out.split()
    assert out == ["Simify-Stacking", "Simify-Cantilever", "Simify-Dominoes", "Simify-Scene"]


def test_check_scene_accepts_a_good_scene_and_names_what_is_wrong(tmp_path, capsys):
    scene = tmp_path / "scene"
    shutil.copytree(builtin_scene_dir("cantilever"), scene)
    assert main(["check-scene", str(scene)]) == 0
    assert "ok" in capsys.readouterr().out
    data = json.loads((scene / "scene.json").read_text())
    data["objects"][1]["mass"] = -1
    (scene / "scene.json").write_text(json.dumps(data))
    assert main(["check-scene", str(scene)]) == 2
    err = capsys.readouterr().err
    assert "scene.json: objects[1].mass:" in err


def test_random_writes_a_summary(tmp_path):
    out = tmp_path / "summary.json"
    args = ["random", "Simify-Cantilever", "--rollouts", "8", "--num-envs", "4", "--out", str(out)]
    assert main(args) == 0
    summary = json.loads(out.read_text())
    assert summary["rollouts"] == 8
    assert 0 <= summary["task_score_mean"] <= 100


@pytest.mark.parametrize(
    "argv, message",
    [
        (["random", "Simify-Nope"], "valid ids: Simify-Stacking"),
        (["random", "Simify-Scene"], "needs --scene"),
        (["random", "Simify-Stacking", "--rollouts", "0"], "must be positive"),
    ],
)
def test_bad_arguments_fail_clearly(argv, message):
    with pytest.raises(SystemExit, match=message):
        main(argv)


def test_console_script_is_installed():
    script = Path(sys.executable).parent / "simify"
    result = subprocess.run([str(script), "envs"], capture_output=True, text=True, check=True)
    assert "Simify-Dominoes" in result.stdout
