"""Completion: a whole, watertight mesh of each object from its partial view.

Backends (see :data:`COMPLETERS`): ``geometric`` (default: boxes, surfaces of revolution,
extrusions, mirror symmetry, hull fallback; no model weights), ``tsdf`` (the visible surface
only, the paper's TSDF-EA baseline) and ``image_to_3d`` (optional: Hunyuan3D-2 after amodal
inpainting, local weights).
"""

from real2sim.completion.base import (
    COMPLETERS,
    BackendUnavailableError,
    Completer,
    Completion,
    CompletionError,
    make_completer,
)
from real2sim.completion.geometric import GeometricCompleter
from real2sim.completion.image_to_3d import ImageTo3DCompleter
from real2sim.completion.tsdf import TSDFCompleter

__all__ = [
    "COMPLETERS",
    "BackendUnavailableError",
    "Completer",
    "Completion",
    "CompletionError",
    "GeometricCompleter",
    "ImageTo3DCompleter",
    "TSDFCompleter",
    "make_completer",
]
