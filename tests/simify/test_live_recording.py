"""--record FILE.rrd: optimize and execute write their recording while they work (read back from
the file), it ends as ``simify view`` of the finished folder shows it, and bad flags exit 2.

A real search (a tiny one of Simify-Dominoes) and a real execution (the sim driver placing a box)
run here, unlike tests/simify/test_view.py, whose folders are written by hand.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from simify.cli import main

pytest.importorskip("rerun", reason='the view extra: pip install "simify[view]"')
from tests.simify.test_view import entities, timed  # noqa: E402


@pytest.fixture(scope="module")
def box_plan(tmp_path_factory) -> Path:
    """A one-box scene and a plan for it (tests/robot/test_executor.py's)."""
    from tests.robot.test_executor import GOAL, box_scene, full_plan

    root = tmp_path_factory.mktemp("live")
    return full_plan(box_scene(root), GOAL, root / "plan.json")


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the file is not finished yet
def test_an_execution_is_recorded_segment_by_segment_as_it_runs(box_plan, tmp_path):
    """Each segment's arm motion is in the file once the driver ran it, before the next runs,
    and (``--watch``) the web viewer is served meanwhile.
    """
    import urllib.request

    from robot.drivers.sim import SimDriver
    from robot.executor import Executor
    from simify.view.live import LiveRecording
    from simify_scene.plan_format import load_plan
    from simify_scene.scene_format import load_scene

    plan = load_plan(box_plan)
    scene = load_scene(plan["scene"]["path"])
    live = LiveRecording(tmp_path / "live.rrd", "execution", watch_port=0)
    assert live.url.startswith("http://127.0.0.1:") and "url=rerun+http://127.0.0.1:" in live.url
    seen: list[tuple[str, int]] = []

    class Watched(SimDriver):
        def execute(self, segment):
            if segment.name == "transfer":  # the approach, grasp and lift ran: in the file?
                live.recorder.canvas.stream.flush()
                got = entities(tmp_path / "live.rrd.part")
                rows = timed(got["/execution/world/arm/panda_hand"], "Transform3D:translation")
                lines = timed(got["/execution/log"], "TextLog:text")
                seen.append(([line[0] for line in lines], len(rows)))
                page = urllib.request.urlopen(live.url, timeout=10).read().decode()
                assert "<html" in page.lower()  # a browser opening it now gets the viewer
            return super().execute(segment)

    report = Executor(scene, Watched(), log=None, watch=live).run(plan)
    assert report.objects[0].ok
    ((lines, rows),) = seen
    assert lines == ["box: approach reached", "box: grasp reached", "box: lift reached"]
    assert rows > 10  # the approach's samples, 20 a second
    live.close()
    assert (tmp_path / "live.rrd").is_file() and not (tmp_path / "live.rrd.part").exists()


def test_simify_execute_record_ends_as_simify_view_shows_the_folder(box_plan, tmp_path):
    out, file = tmp_path / "run", tmp_path / "execute.rrd"
    argv = ["execute", str(box_plan), "--driver", "sim", "--no-pictures", "--out", str(out)]
    assert main([*argv, "--record", str(file)]) == 0
    assert file.is_file() and not Path(f"{file}.part").exists()
    live = entities(file)
    viewed_file = tmp_path / "viewed.rrd"
    scene = box_plan.parent / "one_box"
    argv = ["view", str(out), "--scene", str(scene), "--save", str(viewed_file), "--no-serve"]
    assert main(argv) == 0
    viewed = entities(viewed_file)
    # the same entities, the arm's last pose and the objects' motion the same
    assert set(viewed) - set(live) == set()
    for path in ("/execution/world/arm/panda_hand", "/execution/world/objects/box"):
        last_live = timed(live[path], "Transform3D:translation")[-1]
        last_viewed = timed(viewed[path], "Transform3D:translation")[-1]
        np.testing.assert_allclose(last_live, last_viewed, atol=1e-5)
    log = [line[0] for line in timed(live["/execution/log"], "TextLog:text")]
    assert log[0] == "box: approach reached" and log[-1] == "box: placed"
    assert len(log) == len(set(log))  # the finished folder's pass did not log them again


def test_simify_optimize_record_has_every_generation_and_the_arrangement(tmp_path):
    out, file = tmp_path / "search", tmp_path / "search.rrd"
    argv = ["optimize", "Simify-Dominoes", "--num-envs", "8", "--generations", "3", "--quiet",
            "--validation-candidates", "2", "--validation-repeats", "2", "--processes", "1",
            "--out", str(out), "--record", str(file)]  # fmt: skip
    assert main(argv) == 0
    got = entities(file)
    best = timed(got["/search/rewards/best_reward"], "Scalars:scalars", timeline="generation")
    history = (out / "history.csv").read_text().splitlines()[1:]
    assert len(best) == len(history) == 3  # each generation once, as it ran
    column = (out / "history.csv").read_text().splitlines()[0].split(",").index("best_reward")
    np.testing.assert_allclose([b[0] for b in best], [float(r.split(",")[column]) for r in history])
    assert any(path.startswith("/search/world/objects/") for path in got)
    assert "/search/validation" in got


def test_simify_real2sim_record_has_its_progress_and_the_scene(tmp_path):
    from tests.simify.test_view import write_capture

    capture, file = write_capture(tmp_path / "capture"), tmp_path / "scene.rrd"
    argv = ["real2sim", str(capture), "--out", str(tmp_path / "scene"), "--task", "stacking"]
    assert main([*argv, "--quiet", "--record", str(file)]) == 0
    got = entities(file)
    lines = [line[0] for line in got["/scene/log"]["TextLog:text"] if line is not None]
    assert len(lines) >= 3  # real2sim's progress, though --quiet printed none of it
    objects = [p for p in got if p.startswith("/scene/world/objects/") and p.count("/") == 4]
    assert len(objects) == 3  # a box, a can and a block, over their captured points
    assert any(p.startswith("/scene/world/points/") for p in got)


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--watch", "0"], "pass --record FILE.rrd too"),
        (["--record", "run.txt"], "must end in .rrd"),
    ],
)
def test_bad_record_flags_exit_2_before_anything_runs(box_plan, tmp_path, capsys, flags, message):
    out = tmp_path / "run"
    argv = ["execute", str(box_plan), "--driver", "sim", "--no-pictures", "--out", str(out)]
    assert main([*argv, *flags]) == 2
    assert message in capsys.readouterr().err and not out.exists()


def test_without_the_extra_record_says_what_to_install(box_plan, tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "rerun", None)  # as if rerun-sdk were not installed
    out = tmp_path / "run"
    argv = ["execute", str(box_plan), "--driver", "sim", "--out", str(out)]
    assert main([*argv, "--record", str(tmp_path / "x.rrd")]) == 2
    assert 'pip install "simify[view]"' in capsys.readouterr().err and not out.exists()
