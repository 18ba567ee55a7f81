"""What a real2sim run made: the per-object and whole-run result types, and their summary rows.

Both the pipeline (:mod:`real2sim.pipeline`, which fills them and writes the stage summary) and
the report (:mod:`real2sim.report`, which draws them) use these; they live here so that neither
of the two imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import trimesh

    from real2sim.completion import Completion
    from real2sim.observations import Segmentation
    from real2sim.physics import PhysicalProperties


@dataclass
class ObjectResult:
    """Everything the pipeline made of one object."""

    number: int
    name: str
    role: str
    points: np.ndarray
    completion: Completion
    mesh: trimesh.Trimesh
    fitness: float
    rmse: float
    physics: PhysicalProperties


@dataclass
class Real2SimResult:
    """The scene folder and what went into it."""

    scene_dir: Path
    segmentation: Segmentation
    objects: list[ObjectResult]
    task: dict
    seconds: dict[str, float]


def object_summary(obj: ObjectResult) -> dict[str, Any]:
    """Per-object numbers for the report and the stage summary."""
    return {
        "number": obj.number,
        "name": obj.name,
        "role": obj.role,
        "points": int(len(obj.points)),
        "fit": obj.completion.fit,
        "residual_m": float(obj.completion.residual),
        "watertight": bool(obj.mesh.is_watertight),
        "size_m": [round(float(v), 4) for v in obj.mesh.extents],
        "icp_fitness": None if np.isnan(obj.fitness) else round(obj.fitness, 4),
        "icp_rmse_m": None if np.isnan(obj.rmse) else round(obj.rmse, 5),
        "mass_kg": round(float(obj.physics.mass), 4),
        "volume_source": obj.physics.volume_source,
        "parts": len(obj.physics.collision.parts),
        "collision": obj.physics.collision.method,
        "notes": [*obj.completion.notes, *obj.physics.notes],
    }


__all__ = ["ObjectResult", "Real2SimResult", "object_summary"]
