"""The default completion: fit a few closed shapes that rest on the table, keep the one the view
supports best.

Candidates (each closed down to the table, z = 0):

* ``box`` - the min-area rectangle of the footprint, up to the top;
* ``revolution`` - a surface of revolution about a fitted vertical axis, carved by the
  seen-through space, so concave shapes (a bowl's cavity) stay concave
  (:mod:`real2sim.completion.revolution`);
* ``sections`` - the seen front mirrored about the vertical plane through the middle of the
  top, across the line of sight, closed as lofted convex cross-sections: the back of a tall
  bottle, which its front hides (:mod:`real2sim.completion.sections`);
* ``extrusion`` - the concave footprint outline, extruded to the top;
* ``mirror`` - the hull of the points and their mirror image about the best vertical plane;
* ``hull`` - the convex hull of the points and their projection onto the table (the fallback).

A candidate's score (metres, lower is better) is the mean distance of the observed points to
its surface (clipped at 2 cm) plus ``free_weight`` times the share of its surface that lies in
space the camera saw through (in front of a measured depth on the same ray), plus a small
prior that prefers the more specific shapes on a near tie.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import trimesh

from real2sim.completion.base import COMPLETERS, Completer, Completion, CompletionError
from real2sim.completion.evidence import (
    FreeSpace,
    camera_centres,
    clean_points,
    hull_with_table,
    oriented_normals,
    point_distances,
    smooth_points,
)
from real2sim.completion.primitives import fit_box, fit_extrusion, fit_mirror, round_edges
from real2sim.completion.revolution import fit_revolution
from real2sim.completion.sections import fit_top_mirror
from real2sim.frames import RGBDFrame
from real2sim.observations import ObjectObservation

#: Candidate shapes, in the order they are tried.
CANDIDATES = ("box", "revolution", "sections", "extrusion", "mirror", "hull")

_CLIP = 0.02
#: Edge radius of box and extrusion fits (m): sharp by default. The YCB scans' box ends lie 3-4
#: mm below their middles in their outer fifth, so a sugar box set upright under a soup can let
#: the can fall off in 69 % of noisy rollouts on the scan, 38 % on the sharp fit and 53 % with
#: 4 mm edges. Searched on 4 mm edges, Stacking's seed-1 captures scored the same in their true
#: worlds (58.5 against 58.4 %), their expectation nearer it (67.6 against 74.9 %): the search
#: finds other narrow towers (docs/results.md, "Rounded edges").
EDGE_RADIUS = 0.0
#: The sections fit widened across is kept unless it scores this much worse (m): a near tie
#: says the view cannot tell, and a whole bottle is then a better guess than half of one.
_WIDEN_TIE = 0.0005
#: Score added per candidate (m): on a near tie the simpler, more specific shape wins.
_PRIOR = {
    "box": 0.0,
    "revolution": 0.0,
    "sections": 0.0,
    "extrusion": 0.0005,
    "mirror": 0.0005,
    "hull": 0.001,
}


def score_mesh(
    mesh: trimesh.Trimesh,
    points: np.ndarray,
    free_space: FreeSpace,
    free_weight: float = 0.05,
    samples: int = 4000,
) -> tuple[float, float, float]:
    """``(score, residual, free_share)`` of a candidate mesh against the observation.

    Args:
        mesh: The candidate (world frame).
        points: Observed points (a subset is fine).
        free_space: The frames' seen-through space.
        free_weight: Metres of score per unit share of surface in seen-through space.
        samples: Surface samples for the free-space test.

    Returns:
        The score (m, lower is better), the median point-to-surface distance (m), and the
        share of the surface in seen-through space.
    """
    d = point_distances(mesh, points)
    surface, _ = trimesh.sample.sample_surface(mesh, samples, seed=0)
    free, _ = free_space.test(np.asarray(surface))
    share = float(free.mean())
    score = float(np.minimum(d, _CLIP).mean()) + free_weight * share
    return score, float(np.median(d)), share


@COMPLETERS.register("geometric")
class GeometricCompleter(Completer):
    """Shape completion from the support plane and symmetry; no model weights.

    Args:
        candidates: Which candidate shapes to try (a subset of :data:`CANDIDATES`).
        free_weight: Weight of the seen-through share in the score (m per unit share).
        min_points: Fewer cleaned points than this is an error.
        min_height: An object lower than this (m) is too flat: the hull fallback, with a note.
        max_points: Points used for fitting and scoring (a seeded random subset).
        cell: Profile grid cell of the revolution fit (m).
        edge_radius: Radius (m) the edges of a nearly convex ``box`` or ``extrusion`` fit are
            rounded to (:func:`real2sim.completion.primitives.round_edges`); 0 (the default,
            :data:`EDGE_RADIUS`) keeps them sharp. Real boxes' are not: an object set on a
            sharp-edged fit can stand where it falls off the real box.
    """

    def __init__(
        self,
        candidates: tuple[str, ...] | list[str] = CANDIDATES,
        free_weight: float = 0.05,
        min_points: int = 30,
        min_height: float = 0.005,
        max_points: int = 6000,
        cell: float = 0.0015,
        edge_radius: float = EDGE_RADIUS,
    ):
        unknown = sorted(set(candidates) - set(CANDIDATES))
        if unknown:
            raise ValueError(f"unknown candidates {unknown}; valid: {', '.join(CANDIDATES)}")
        self.candidates = tuple(candidates)
        self.free_weight = free_weight
        self.min_points = min_points
        self.min_height = min_height
        self.max_points = max_points
        self.cell = cell
        if edge_radius < 0:
            raise ValueError(f"edge_radius must be >= 0 (m), got {edge_radius}")
        self.edge_radius = edge_radius

    def complete(self, observation: ObjectObservation, frames: list[RGBDFrame]) -> Completion:
        """Fit every candidate, score it against the view, return the best (see module doc)."""
        what = observation.label
        points = clean_points(observation.points)
        if len(points) < self.min_points:
            raise CompletionError(
                what,
                f"only {len(points)} valid points (need {self.min_points}): too small to mesh",
                "points",
            )
        if len(points) > self.max_points:
            rng = np.random.default_rng(0)
            points = points[rng.choice(len(points), self.max_points, replace=False)]
        notes: list[str] = [f"{len(points)} points after cleaning"]
        extent = np.ptp(points, axis=0)
        if float(np.percentile(points[:, 2], 99.5)) < self.min_height or min(extent[:2]) < 1e-3:
            return self._fallback(what, points, notes, "too flat or thin for a shape fit")
        free_space = FreeSpace(frames)
        if free_space.empty:
            notes.append("no frame with a camera pose: candidates scored on residual only")
        normals = oriented_normals(points, camera_centres(frames))
        points = smooth_points(points)

        fitters: dict[str, Callable[[], trimesh.Trimesh | None]] = {
            "box": lambda: fit_box(points),
            "revolution": lambda: self._revolution(points, normals, free_space, notes),
            "sections": lambda: self._sections(points, frames, free_space, notes),
            "extrusion": lambda: fit_extrusion(points),
            "mirror": lambda: self._mirror(points, free_space),
            "hull": lambda: hull_with_table(points),
        }
        results: dict[str, tuple[trimesh.Trimesh, float, float, float]] = {}
        for name in self.candidates:
            start = time.perf_counter()
            try:
                mesh = fitters[name]()
            except (ValueError, np.linalg.LinAlgError, IndexError) as error:
                notes.append(f"{name}: failed ({error})")
                continue
            if mesh is None or len(mesh.faces) == 0 or not mesh.is_watertight:
                notes.append(f"{name}: no closed fit")
                continue
            score, residual, share = score_mesh(mesh, points, free_space, self.free_weight)
            score += _PRIOR[name]
            results[name] = (mesh, score, residual, share)
            notes.append(
                f"{name}: score {score * 1000:.2f} mm (residual {residual * 1000:.1f} mm, "
                f"seen-through {share:.1%}) in {time.perf_counter() - start:.2f} s"
            )
        if not results:
            return self._fallback(what, points, notes, "no candidate fitted")
        best = min(results, key=lambda k: results[k][1])
        mesh, _, residual, _ = results[best]
        notes.append(f"chose {best}")
        if best in ("box", "extrusion") and self.edge_radius > 0:
            mesh = self._rounded(mesh, notes)
        return Completion(
            mesh=mesh,
            fit=best,
            residual=residual,
            notes=notes,
            backend=self.name,
            scores={k: v[1] for k, v in results.items()},
        )

    def _rounded(self, mesh: trimesh.Trimesh, notes: list[str]) -> trimesh.Trimesh:
        rounded = round_edges(mesh, self.edge_radius)
        if rounded is None:
            notes.append("edges left sharp (not convex, or too small for the radius)")
            return mesh
        notes.append(f"edges rounded to {self.edge_radius * 1000:.0f} mm")
        return rounded

    def _revolution(
        self, points: np.ndarray, normals: np.ndarray, free_space: FreeSpace, notes: list[str]
    ) -> trimesh.Trimesh | None:
        if free_space.empty:
            return None
        fit = fit_revolution(points, normals, free_space, cell=self.cell)
        if fit is None:
            return None
        notes.extend(fit.notes)
        return fit.mesh

    def _sections(
        self, points: np.ndarray, frames: list[RGBDFrame], free_space: FreeSpace, notes: list[str]
    ) -> trimesh.Trimesh | None:
        """The sections fit, widened across unless that scores worse (see its docstring)."""
        cameras = camera_centres(frames)
        if free_space.empty or not len(cameras):
            return None
        fits = fit_top_mirror(points, cameras[0], free_space)
        if fits[0] is None or fits[1] is None:
            return fits[1] if fits[0] is None else fits[0]
        deep, wide = (score_mesh(f, points, free_space, self.free_weight)[0] for f in fits)
        notes.append(f"sections: widened across {wide * 1000:.2f} mm, not {deep * 1000:.2f} mm")
        return fits[1] if wide < deep + _WIDEN_TIE else fits[0]

    def _mirror(self, points: np.ndarray, free_space: FreeSpace) -> trimesh.Trimesh | None:
        if free_space.empty:
            return None
        fit = fit_mirror(points, free_space)
        return None if fit is None else fit[0]

    def _fallback(self, what: str, points: np.ndarray, notes: list[str], why: str) -> Completion:
        try:
            mesh = hull_with_table(points)
        except Exception as error:  # qhull fails on degenerate input
            raise CompletionError(what, f"{why}, and no hull either: {error}") from error
        notes.append(f"fallback: convex hull of the points and their table projection ({why})")
        residual = float(np.median(point_distances(mesh, points)))
        return Completion(
            mesh=mesh, fit="hull", residual=residual, notes=notes, backend="geometric"
        )
