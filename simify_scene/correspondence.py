"""Which object of one scene is which body of another: a reconstruction against its world.

A scene reconstructed from a capture (``simify real2sim``) and the world the capture came from
(for a benchmark, a scene built from the true meshes and poses) describe the same objects in
different frames and under different names. A :class:`SceneCorrespondence` pairs them: each
found object with the true body it stands for, and the fixed transform between their frames,
taken where both start (``found_from_true = inv(found initial) @ true initial``). A pose of
the found object's frame then maps to the true body's frame and back, so a plan made in the
reconstruction can be placed, scored and executed in the world.

:func:`match_scenes` pairs the objects by where they stand on the table (the Hungarian
assignment of their initial positions in x, y, within a gate), which is what a reconstruction
of one view can be judged by: it names nothing the world knows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from simify_scene.geometry import matrix_to_pose, pose_to_matrix
from simify_scene.scene_format import SceneSpec

#: Found and true objects farther apart than this in x, y (m) are not the same object.
MATCH_GATE = 0.05


@dataclass
class SceneCorrespondence:
    """Found objects paired with true bodies, and the transform between their frames.

    Attributes:
        found: The reconstructed scene (the one a plan and the executor know).
        truth: The world's scene.
        pairs: Found object name -> true object name.
        found_from_true: Per found name, ``(4, 4)`` the true body's frame in the found
            object's frame (constant: both are rigid and start together).
        distances: Per found name, how far apart the pair's initial positions are in x, y (m).
        unmatched_found: Found objects with no true body (a spurious or split segment).
        unmatched_true: True bodies nothing was found for (missed, or merged into another).
    """

    found: SceneSpec
    truth: SceneSpec
    pairs: dict[str, str]
    found_from_true: dict[str, np.ndarray]
    distances: dict[str, float] = field(default_factory=dict)
    unmatched_found: list[str] = field(default_factory=list)
    unmatched_true: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """Every found object has a true body and every true body was found."""
        return not self.unmatched_found and not self.unmatched_true

    def to_true(self, name: str, pose: np.ndarray) -> np.ndarray:
        """Pose(s) ``(..., 7)`` of found object ``name``'s frame -> of its true body's frame."""
        return _compose(pose, self._offset(name))

    def to_found(self, name: str, pose: np.ndarray) -> np.ndarray:
        """Pose(s) ``(..., 7)`` of the true body paired with ``name`` -> of ``name``'s frame."""
        return _compose(pose, np.linalg.inv(self._offset(name)))

    def true_name(self, name: str) -> str:
        """The true body paired with found object ``name``."""
        self._offset(name)
        return self.pairs[name]

    def _offset(self, name: str) -> np.ndarray:
        if name not in self.pairs:
            raise KeyError(f"found object {name!r} has no true body; paired: {sorted(self.pairs)}")
        return self.found_from_true[name]

    def to_dict(self) -> dict[str, Any]:
        """The pairing as JSON: pairs, their distances (m) and what is unmatched."""
        return {
            "pairs": dict(self.pairs),
            "distances_m": {k: round(v, 4) for k, v in self.distances.items()},
            "unmatched_found": list(self.unmatched_found),
            "unmatched_true": list(self.unmatched_true),
        }


def match_scenes(
    found: SceneSpec, truth: SceneSpec, gate: float = MATCH_GATE
) -> SceneCorrespondence:
    """Pair found and true objects of the same role by their initial x, y positions.

    Args:
        found: The reconstructed scene.
        truth: The world's scene.
        gate: Largest x, y distance of a pair (m).

    Returns:
        The correspondence; objects left over are listed as unmatched.
    """
    pairs: dict[str, str] = {}
    distances: dict[str, float] = {}
    for role in ("movable", "static", "target"):
        a = [o for o in found.objects if o.role == role]
        b = [o for o in truth.objects if o.role == role]
        if not a or not b:
            continue
        xy_a = np.array([o.initial_pose.as_array()[:2] for o in a])
        xy_b = np.array([o.initial_pose.as_array()[:2] for o in b])
        cost = np.linalg.norm(xy_a[:, None] - xy_b[None], axis=-1)
        for i, j in zip(*linear_sum_assignment(cost)):
            if cost[i, j] <= gate:
                pairs[a[i].name] = b[j].name
                distances[a[i].name] = float(cost[i, j])
    offsets = {
        f: np.linalg.inv(pose_to_matrix(found.object(f).initial_pose.as_array()))
        @ pose_to_matrix(truth.object(t).initial_pose.as_array())
        for f, t in pairs.items()
    }
    return SceneCorrespondence(
        found,
        truth,
        pairs,
        offsets,
        distances,
        [o.name for o in found.objects if o.name not in pairs],
        [o.name for o in truth.objects if o.name not in set(pairs.values())],
    )


def _compose(pose: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """``pose @ offset`` for one pose or a stack of them, as ``[x, y, z, qw, qx, qy, qz]``."""
    pose = np.asarray(pose, dtype=np.float64)
    flat = pose.reshape(-1, 7)
    out = np.stack([matrix_to_pose(pose_to_matrix(p) @ offset) for p in flat])
    return out.reshape(pose.shape)
