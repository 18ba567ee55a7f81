"""Segmentation: RGB-D frames -> the table and the numbered objects on it.

Backends, by registry name: ``geometric`` (default: RANSAC table plane, 3D clusters above it,
refined with the colour image), ``masks`` (masks given as PNG files) and ``sam2`` (SAM-2 mask
proposals grouped and named by an optional VLM; needs the ``sam2`` package and a local
checkpoint, imported only when used).

Example:
    >>> seg = make_segmenter("geometric").segment([frame])  # doctest: +SKIP
"""

from real2sim.segmentation.base import (
    SEGMENTERS,
    Segmenter,
    TableFit,
    TableSettings,
    fit_table,
    make_segmenter,
)
from real2sim.segmentation.geometric import GeometricSegmenter
from real2sim.segmentation.mask_files import MaskFileSegmenter
from real2sim.segmentation.sam2_vlm import Sam2Segmenter

#: The default backend's name.
DEFAULT_SEGMENTER = "geometric"

__all__ = [
    "DEFAULT_SEGMENTER",
    "SEGMENTERS",
    "GeometricSegmenter",
    "MaskFileSegmenter",
    "Sam2Segmenter",
    "Segmenter",
    "TableFit",
    "TableSettings",
    "fit_table",
    "make_segmenter",
]
