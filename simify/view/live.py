"""Recordings written while the work happens: ``--record FILE.rrd`` on real2sim, optimize and
execute.

A :class:`LiveRecording` logs each event as the command meets it — real2sim's progress lines, a
search's generations, an arm's segments as they ran, each look and each object's outcome — to
``FILE.rrd.part`` (and, with ``watch``, to a web viewer served on 127.0.0.1 while the command
runs). When the command has written its folder, :meth:`LiveRecording.finish` logs what only the
finished folder holds (the scene's points and meshes; the arrangement and the validation of a
search; the objects' motion, the pictures and the summary of an execution) as ``simify view``
would, with its layout, and renames the file to ``FILE.rrd``. A command that fails part-way
keeps what was logged so far in ``FILE.rrd.part``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from simify.view.arm import TCP_LINK, panda
from simify.view.motion import links_over_time, shown_samples
from simify.view.recorder import Recorder
from simify.view.scene_reader import SceneView


class LiveRecording:
    """A recording a command writes while it works.

    Args:
        file: The ``.rrd`` file (written as ``FILE.rrd.part`` until :meth:`finish`).
        kind: What the command makes: ``"scene"``, ``"search"`` or ``"execution"``.
        watch_port: Also serve the recording live in rerun's web viewer on this port of
            127.0.0.1 (0: a free one); None: the file only.

    Attributes:
        url: The live viewer's address, None without ``watch_port``.
    """

    def __init__(self, file: str | Path, kind: str, watch_port: int | None = None):
        from simify.view import server

        port = None if watch_port is None else server.check_port(watch_port)
        relay = None if port is None else 0
        self.file, self.kind = Path(file), kind
        self.recorder = Recorder(f"simify {kind}", file=self.file, relay_port=relay)
        self.url = None if port is None else server.serve(self.recorder, port, open_browser=False)
        self._clock = 0.0  # s of the execution so far (the arm's trajectories one after another)
        self._base: np.ndarray | None = None
        self._scene: SceneView | None = None
        self._gripper = 0.08  # the hand's opening (m), open at the start as in simify view

    # -- a scene (real2sim) ----------------------------------------------------------------
    def line(self, text: str) -> None:
        """A progress line of real2sim (its ``log``), in the scene's log as it comes."""
        self.recorder.canvas.event("scene/log", str(text))

    # -- a search -------------------------------------------------------------------------
    def generation(self, row: dict[str, Any]) -> None:
        """One generation's ``history.csv`` row (``optim.run``'s ``on_generation``)."""
        self.recorder.generation(row)

    # -- an execution (robot.execution_report.ExecutionWatcher) ----------------------------
    def execution_scene(self, scene: SceneView | None) -> None:
        """The scene the execution's objects are drawn from (before it starts)."""
        self._scene = scene

    def started(self, base_pose: np.ndarray) -> None:
        """The table, the objects and the arm at its base, at 0 s."""
        self._base = np.asarray(base_pose, dtype=float)
        self.recorder.execution_world(self._scene, self._base)

    def segment(self, name: str, segment: Any, result: Any) -> None:
        """The arm's links over the part of ``segment`` it ran, and a line in the log."""
        from robot.drivers.dry_run import as_ran

        ran = as_ran(segment, result)
        traj = None if ran is None else ran.trajectory
        if traj is not None and len(traj.times) > 1 and self._base is not None:
            keep = shown_samples(traj.times)
            grip = np.full(len(keep), self._gripper)
            drawn = {m.link for m in panda().meshes} - {TCP_LINK}
            links = links_over_time(traj.qpos[keep], grip, self._base, drawn)
            self.recorder.arm(self._clock + traj.times[keep] - traj.times[0], links)
            self._clock += float(traj.times[-1] - traj.times[0])
        if segment.gripper is not None and result.status != "error":
            self._gripper = float(segment.gripper)  # drawn from the next segment on
        canvas = self.recorder.canvas
        canvas.at_seconds(self._clock)
        canvas.event("execution/log", f"{name}: {segment.name} {result.status}")

    def outcome(self, outcome: Any) -> None:
        """An object done with: its looks and where it stopped, at the execution's clock."""
        for look in outcome.looks:
            self.recorder.look(self._clock, outcome.name, look)
        self.recorder.placed(self._clock, outcome.name, None, ok=outcome.ok,
                             stage=outcome.stage, reason=outcome.reason)  # fmt: skip

    # -- the end --------------------------------------------------------------------------
    def finish(self, folder: str | Path, scene_dir: str | Path | None = None) -> None:
        """Log what the finished ``folder`` adds, with its layout, and complete the file."""
        from simify.view import layout
        from simify.view.record import finish_execution, finish_search, record_scene
        from simify.view.scene_reader import read_scene

        tabs: list[Any] = []
        if self.kind == "scene":
            record_scene(read_scene(folder), self.recorder, tabs)
        elif self.kind == "search":
            finish_search(Path(folder), self.recorder, tabs, scene_dir=scene_dir)
        else:
            finish_execution(Path(folder), self.recorder, tabs, scene_dir=scene_dir)
        rr = self.recorder.canvas.rr
        self.recorder.canvas.layout(
            layout.blueprint(rr, tabs, timeline=layout.timeline_for([self.kind]))
        )
        self.close()

    def close(self) -> None:
        """Complete the file: ``FILE.rrd`` (:meth:`finish` calls it)."""
        self.recorder.close()

    def abandon(self) -> None:
        """The command failed: keep what was logged so far in ``FILE.rrd.part``."""
        stream = self.recorder.canvas.stream
        stream.flush()
        stream.disconnect()
