"""The :class:`Recorder`: Simify's events logged to a rerun recording, one call per event.

``simify view`` logs a finished folder through it (:mod:`simify.view.record`); ``--record
FILE`` on optimize and execute calls the same methods while the work happens
(:mod:`simify.view.live`)::

    recorder = Recorder(file="run.rrd")
    recorder.scene(read_scene(scene_dir))             # real2sim: the scene it wrote
    recorder.generation(row)                          # optimize: each history.csv row
    recorder.look(seconds, "box", look)               # execute: each look of the camera
    recorder.placed(seconds, "box", pose, ok=True)    # execute: each object let go
    recorder.close()
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from simify.view.arm import panda
from simify.view.canvas import PALETTE, Canvas
from simify.view.scene_reader import SceneView

#: Series of a search's history that are plotted, with their colours.
REWARD_SERIES = {"best_reward": (214, 38, 41), "gen_best": (31, 120, 181),
                 "gen_mean": (120, 120, 120)}  # fmt: skip
ARM_COLOUR = (200, 204, 210)


class Recorder:
    """Simify's scenes, searches and executions in one rerun recording.

    Args:
        application_id: The recording's application (shown in the viewer).
        file: Also write the recording to this ``.rrd`` file.
        relay_port: Host the recording on a local relay at this port, for a web viewer.

    Attributes:
        canvas: The drawing calls (:class:`simify.view.canvas.Canvas`).
    """

    def __init__(
        self,
        application_id: str = "simify",
        *,
        file: str | Path | None = None,
        relay_port: int | None = None,
    ):
        self.canvas = Canvas(application_id, file=file, relay_port=relay_port)

    # -- a scene --------------------------------------------------------------------------
    def scene(self, scene: SceneView, root: str = "scene") -> None:
        """The scene as captured: objects at their initial poses, their points, the camera."""
        c = self.canvas
        c.world(root, scene.table_top, scene.table_size)
        for i, obj in enumerate(scene.objects):
            colour = PALETTE[i % len(PALETTE)]
            path = f"{root}/world/objects/{obj.name}"
            c.pose(path, obj.pose, static=True)
            c.mesh(path, obj.vertices, obj.faces, colour, alpha=150, label=obj.name)
            if obj.points is not None:
                dark = [int(v * 0.55) for v in colour]
                c.points(f"{root}/world/points/{obj.name}", obj.points, dark)
        for v, pose in enumerate(scene.camera_poses if scene.camera_poses is not None else []):
            c.pose(f"{root}/world/camera_{v}", matrix=pose, static=True)
            c.axes(f"{root}/world/camera_{v}", 0.08)
        if scene.masks is not None:
            c.picture(f"{root}/masks", scene.masks, static=True)

    # -- a search -------------------------------------------------------------------------
    def arrangement(
        self,
        scene: SceneView,
        order: Sequence[str],
        goals: Mapping[str, np.ndarray],
        root: str = "search",
    ) -> None:
        """The objects at their goal poses (the others where they stand), numbered in order."""
        c = self.canvas
        c.world(root, scene.table_top, scene.table_size)
        for i, obj in enumerate(scene.objects):
            path = f"{root}/world/objects/{obj.name}"
            step = f"{order.index(obj.name) + 1}. " if obj.name in order else ""
            c.pose(path, goals.get(obj.name, obj.pose), static=True)
            c.mesh(path, obj.vertices, obj.faces, PALETTE[i % len(PALETTE)],
                   label=f"{step}{obj.name}")  # fmt: skip

    def generation(self, row: Mapping[str, float], root: str = "search") -> None:
        """One generation of a search (a ``history.csv`` row) on the ``generation`` timeline."""
        c = self.canvas
        generation = int(row.get("generation", 0))
        if generation <= 1:
            for key, colour in REWARD_SERIES.items():
                c.series(f"{root}/rewards/{key}", key, colour)
        c.at_generation(generation)
        for key in REWARD_SERIES:
            c.scalar(f"{root}/rewards/{key}", row.get(key))
        c.scalar(f"{root}/throughput/rollouts_per_s", row.get("rollouts_per_s"))

    def validation(self, validation: Mapping[str, Any], root: str = "search") -> None:
        """The validated candidates' mean rewards as bars (NaN for none)."""
        means = [np.nan if m is None else float(m) for m in validation.get("means", [])]
        if means:
            self.canvas.bars(f"{root}/validation", means)

    # -- an execution ---------------------------------------------------------------------
    def execution_world(
        self, scene: SceneView | None, base_pose: np.ndarray, root: str = "execution"
    ) -> None:
        """The table, the objects where they stand at the start, the arm's meshes and base."""
        c = self.canvas
        c.world(root, 0.0 if scene is None else scene.table_top,
                None if scene is None else scene.table_size)  # fmt: skip
        c.at_seconds(0.0)
        for i, obj in enumerate(scene.objects if scene is not None else ()):
            path = f"{root}/world/objects/{obj.name}"
            c.mesh(path, obj.vertices, obj.faces, PALETTE[i % len(PALETTE)], label=obj.name)
            c.pose(path, obj.pose)
        c.pose(f"{root}/world/base", base_pose, static=True)
        c.axes(f"{root}/world/base", 0.15)
        for k, part in enumerate(panda().meshes):
            c.mesh(f"{root}/world/arm/{part.link}/part_{k}", part.vertices, part.faces,
                   ARM_COLOUR)  # fmt: skip

    def arm(
        self, times: np.ndarray, links: Mapping[str, np.ndarray], root: str = "execution"
    ) -> None:
        """The arm's links over time: ``links[name]`` is ``(T, 4, 4)`` world poses at ``times``."""
        for name, matrices in links.items():
            self.canvas.poses_over_time(f"{root}/world/arm/{name}", times, matrices)

    def moved(
        self, name: str, times: np.ndarray, matrices: np.ndarray, root: str = "execution"
    ) -> None:
        """An object's poses over time, ``(T, 4, 4)`` at ``times`` (s)."""
        self.canvas.poses_over_time(f"{root}/world/objects/{name}", times, matrices)

    def look(
        self, seconds: float, name: str, look: Mapping[str, Any], root: str = "execution"
    ) -> None:
        """A camera's look at ``name``: its fitness and points, and a line in the log."""
        c = self.canvas
        c.at_seconds(seconds)
        c.scalar(f"{root}/looks/{name}/fitness", look.get("fitness"))
        fitness = look.get("fitness")
        shown = "not registered" if fitness is None else f"fitness {fitness:.2f}"
        c.event(f"{root}/log", f"look {look.get('look')} ({look.get('purpose')}) at {name}:"
                f" {look.get('points')} points, {shown}")  # fmt: skip

    def placed(
        self,
        seconds: float,
        name: str,
        pose: np.ndarray | None,
        *,
        ok: bool,
        stage: str = "done",
        reason: str = "",
        root: str = "execution",
    ) -> None:
        """An object let go at ``pose`` (None: where it is), or the stage where it stopped."""
        c = self.canvas
        c.at_seconds(seconds)
        if pose is not None:
            c.pose(f"{root}/world/objects/{name}", pose)
        line = f"{name}: placed" if ok else f"{name}: stopped at {stage}: {reason}"
        c.event(f"{root}/log", line.rstrip(": "), warning=not ok)

    # -- anything -------------------------------------------------------------------------
    def note(self, path: str, markdown: str) -> None:
        """A Markdown table or summary."""
        self.canvas.text(path, markdown)

    def close(self) -> None:
        """Flush the recording; its file (if any) is complete afterwards."""
        self.canvas.close()

    def discard(self) -> None:
        """Drop a recording that failed half-way (no file is left)."""
        self.canvas.discard()
