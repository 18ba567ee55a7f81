"""The viewer's layout: one tab per stage shown, each a 3D view beside its plots and tables."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from simify.view.canvas import EXECUTION_TIME, GENERATION


def _eye(rrb, centre: Sequence[float], distance: float, towards=(0.55, -0.75)) -> Any:
    """A camera looking down at ``centre`` from ``towards`` (x, y), ``distance`` m away."""
    centre = np.asarray(centre, dtype=np.float64)
    flat = np.asarray(towards, dtype=np.float64)
    flat = flat / max(float(np.linalg.norm(flat)), 1e-9)
    direction = np.array([*(0.8 * flat), 0.6])
    return rrb.EyeControls3D(
        position=centre + distance * direction, look_target=centre, eye_up=[0.0, 0.0, 1.0]
    )


def scene_tab(rrb, centre: Sequence[float], radius: float) -> Any:
    """The scene: the 3D world, the masks and the numbers."""
    return rrb.Horizontal(
        rrb.Spatial3DView(
            origin="scene/world",
            name="scene: points over meshes",
            eye_controls=_eye(rrb, centre, 2.8 * radius),
        ),
        rrb.Vertical(
            rrb.TextDocumentView(origin="scene/numbers", name="objects"),
            rrb.Spatial2DView(origin="scene/masks", name="masks"),
        ),
        column_shares=[3, 2],
        name="scene",
    )


def search_tab(rrb, centre: Sequence[float], radius: float) -> Any:
    """The search: the best arrangement, the rewards per generation, the candidates."""
    return rrb.Horizontal(
        rrb.Spatial3DView(
            origin="search/world",
            name="best arrangement",
            eye_controls=_eye(rrb, centre, 2.8 * radius),
        ),
        rrb.Vertical(
            rrb.TimeSeriesView(origin="search/rewards", name="reward per generation"),
            rrb.BarChartView(origin="search/validation", name="validated candidates: mean reward"),
            rrb.TextDocumentView(origin="search/summary", name="plan"),
        ),
        column_shares=[3, 2],
        name="search",
    )


def execution_tab(rrb, centre: Sequence[float], base: Sequence[float]) -> Any:
    """The execution: the arm and the objects, the joints over time, the pictures, the log.

    The camera looks at the objects (``centre``) from across the table from the arm's ``base``.
    """
    away = np.asarray(centre, dtype=np.float64)[:2] - np.asarray(base, dtype=np.float64)[:2]
    away = away if np.linalg.norm(away) > 1e-6 else np.array([0.55, -0.75])
    eye = _eye(rrb, np.asarray(centre) + [0.0, 0.0, 0.15], 1.15, towards=away)
    return rrb.Horizontal(
        rrb.Spatial3DView(origin="execution/world", name="execution", eye_controls=eye),
        rrb.Vertical(
            rrb.TimeSeriesView(origin="execution/joints", name="joints (rad)"),
            rrb.Spatial2DView(origin="execution/pictures", name="simulation"),
            rrb.Tabs(
                rrb.TextDocumentView(origin="execution/summary", name="objects"),
                rrb.TextLogView(origin="execution/log", name="log"),
            ),
        ),
        column_shares=[3, 2],
        name="execution",
    )


def blueprint(rr, tabs: list[Any], *, timeline: str | None = None) -> Any:
    """The layout with ``tabs`` (the last one chosen first), the time panel on ``timeline``."""
    rrb = rr.blueprint
    if timeline is None:  # a scene alone: nothing changes over time
        panel = rrb.TimePanel(state="collapsed")
    else:
        panel = rrb.TimePanel(timeline=timeline, state="expanded")
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=len(tabs) - 1) if len(tabs) > 1 else tabs[0],
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        panel,
        collapse_panels=False,
    )


def timeline_for(kinds: Sequence[str]) -> str | None:
    """The timeline to show first: the execution's, else the search's."""
    if "execution" in kinds:
        return EXECUTION_TIME
    if "search" in kinds:
        return GENERATION
    return None
