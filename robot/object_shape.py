"""What the executor holds and where it may put it: an object's grasp surface and half-turns.

Two facts about an object's shape that pick planning needs beyond its meshes:

- :func:`grasp_surface`: the closed surface grasps are sampled on. A reconstruction that keeps
  only what the camera saw (the ``tsdf`` completion) has an open visual mesh: a ray cast into it
  from a seen face leaves through the missing back, so almost no antipodal pair is found
  (9 to 34 grasps of 400 samples on the benchmark's TSDF objects). The simulator holds the
  object's convex parts, which are closed; their union (manifold3d, through trimesh) is the
  surface the hand closes on there.
- :func:`half_turn_symmetries`: the half turns about the object's axes that map its surface onto
  itself (a can, a box). A plan may ask for a can upside down: the search scores shapes, and
  the flipped can stands exactly as the upright one. Turning it over on the way takes a side
  grasp low over the table at both ends, which the Panda seldom reaches; putting it down the
  same way up fills the same space. :func:`equivalent_goals` lists the goals that do, the
  least tilt from the object's present orientation first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from robot.identity_cache import IdentityCache
from robot.segment_assignment import distance_to
from simify_scene.geometry import matrix_to_pose, pose_to_matrix
from simify_scene.scene_format import ObjectSpec

#: A half turn is a symmetry when the turned surface lies this close to the surface on
#: average (m) ...
SYMMETRY_MEAN_M = 0.002
#: ... and 95 % of it this close (m).
SYMMETRY_P95_M = 0.005
#: Tilts (rad) closer than this count as equal when twins are ordered (:func:`equivalent_goals`).
TILT_STEP = 0.2
_SAMPLES = 2000
#: Meshes whose grasp surface and symmetries are kept (a few scenes' worth), by visual mesh
#: and centre of mass.
_shapes = IdentityCache(64)


@dataclass(frozen=True)
class Symmetry:
    """A half turn that maps an object's surface onto itself.

    Attributes:
        axis: The axis turned about: the object frame's ``"x"``, ``"y"`` or ``"z"``, or
            ``"principal i"``, the i-th principal axis of the surface's convex hull; all
            through the hull's centre of mass.
        transform: ``(4, 4)`` the turn in the object frame.
        mean_m: Mean distance of the turned surface from the surface (m).
    """

    axis: str
    transform: np.ndarray
    mean_m: float


def grasp_surface(obj: ObjectSpec) -> trimesh.Trimesh:
    """The closed surface to sample ``obj``'s grasps on.

    The visual mesh when it is closed (no edge bounds a single face); else the union of the
    convex parts (the shape the simulator holds) when that union is watertight; else the
    visual mesh as it is.
    """
    return _shape(obj)[0]


def _shape(obj: ObjectSpec) -> tuple:
    """``(grasp surface, symmetries)`` of ``obj``, computed once per visual mesh and centre of
    mass.
    """

    def compute() -> tuple:
        surface = _closed_surface(obj)
        return surface, _find_symmetries(surface, obj.center_of_mass)

    return _shapes.get(obj.visual, (obj.center_of_mass,), compute)


def _closed_surface(obj: ObjectSpec) -> trimesh.Trimesh:
    if _is_closed(obj.visual) or not obj.convex_parts:
        return obj.visual
    try:
        union = trimesh.boolean.union(list(obj.convex_parts), engine="manifold")
    except (ValueError, ImportError, RuntimeError):
        return obj.visual
    return union if union.is_watertight and len(union.faces) else obj.visual


def _is_closed(mesh: trimesh.Trimesh) -> bool:
    """No edge bounds a single face. A scanned mesh may be closed but not watertight in
    trimesh's sense (an edge shared by three faces); its rays still meet a far side.
    """
    return len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)) == 0


def half_turn_symmetries(obj: ObjectSpec) -> list[Symmetry]:
    """The half turns about ``obj``'s frame axes or its hull's principal axes (through the
    hull's centre of mass) that map its grasp surface onto itself.

    A turn counts when the turned surface lies within :data:`SYMMETRY_MEAN_M` of the surface on
    average and :data:`SYMMETRY_P95_M` at the 95th percentile, and it moves the centre of mass
    by no more than :data:`SYMMETRY_MEAN_M` (so the turned object also balances the same).
    """
    return _shape(obj)[1]


def _find_symmetries(surface: trimesh.Trimesh, center_of_mass) -> list[Symmetry]:
    hull = surface.convex_hull
    center = np.asarray(hull.center_mass, dtype=float)
    com = np.asarray(center if center_of_mass is None else center_of_mass, dtype=float)
    points, _ = trimesh.sample.sample_surface(surface, _SAMPLES, seed=0)
    distance = distance_to(surface)
    found = []
    for name, axis in _candidate_axes(hull):
        turn = np.eye(4)
        turn[:3, :3] = Rotation.from_rotvec(np.pi * axis).as_matrix()
        turn[:3, 3] = center - turn[:3, :3] @ center
        gaps = distance(points @ turn[:3, :3].T + turn[:3, 3])
        moved = float(np.linalg.norm(turn[:3, :3] @ com + turn[:3, 3] - com))
        if (
            gaps.mean() <= SYMMETRY_MEAN_M
            and np.quantile(gaps, 0.95) <= SYMMETRY_P95_M
            and moved <= SYMMETRY_MEAN_M
        ):
            found.append(Symmetry(name, turn, float(gaps.mean())))
    return found


def _candidate_axes(hull: trimesh.Trimesh) -> list[tuple[str, np.ndarray]]:
    """The object frame's axes, then the hull's principal axes that are not among them.

    The frame's axes are a primitive's or a scanned model's own; the principal axes find a
    box whose frame is turned against it (a reconstruction's frame is the camera's yaw).
    """
    axes = [(name, np.eye(3)[i]) for i, name in enumerate("xyz")]
    for i, vector in enumerate(np.asarray(hull.principal_inertia_vectors, dtype=float)):
        vector = vector / np.linalg.norm(vector)
        if all(abs(vector @ a) < 0.999 for _, a in axes):
            axes.append((f"principal {i}", vector))
    return axes


def equivalent_goals(
    goal: np.ndarray, pick: np.ndarray, symmetries: list[Symmetry]
) -> list[tuple[np.ndarray, str]]:
    """The goal and its symmetric twins, the ones that tilt the object least first.

    Tilting (turning the object's up over) is what the hand cannot do with a top-down grasp
    and its wrist; a turn about the vertical it can. So the twins are ordered by the angle
    between the object's up direction at the pick and at each goal, in steps of
    :data:`TILT_STEP`; within a step the plan's own goal comes first.

    Args:
        goal: ``(7,)`` the plan's goal pose.
        pick: ``(7,)`` the object's pose now.
        symmetries: From :func:`half_turn_symmetries`.

    Returns:
        ``(pose (7,), axis)`` pairs: the plan's own goal has axis ``""``.
    """
    goal_m = pose_to_matrix(goal)
    options = [(np.asarray(goal, dtype=float), "")]
    options += [(matrix_to_pose(goal_m @ s.transform), s.axis) for s in symmetries]
    up_at_pick = pose_to_matrix(pick)[:3, :3].T @ np.array([0.0, 0.0, 1.0])

    def tilt_step(option: tuple[np.ndarray, str]) -> int:
        up = pose_to_matrix(option[0])[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        return int(np.arccos(np.clip(up @ up_at_pick, -1.0, 1.0)) // TILT_STEP)

    return sorted(options, key=tilt_step)
