"""What segmentation hands to the later stages: the table, and each object's partial view.

The world frame here is the table's: z up, the table top at z = 0, the origin on the table under
the objects (or the given camera poses' world, moved so that the table top is z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from real2sim.frames import RGBDFrame


@dataclass
class ObjectObservation:
    """One object as the camera(s) saw it.

    Attributes:
        number: The object's number, 1-based, as drawn on the mask picture and used in roles.json.
        points: ``(P, 3)`` world-frame points of the object's visible surface (all views fused).
        colors: ``(P, 3)`` their colours in [0, 1].
        masks: One ``(H, W)`` bool mask per frame of :attr:`Segmentation.frames`.
        name: A name, where a backend gives one (a VLM, a mask file); else None.
    """

    number: int
    points: np.ndarray
    colors: np.ndarray
    masks: list[np.ndarray]
    name: str | None = None

    @property
    def label(self) -> str:
        """``name`` if known, else ``object_<number>``."""
        return self.name or f"object_{self.number}"


@dataclass
class Segmentation:
    """The table and the objects found on it.

    Attributes:
        frames: The input frames, each with ``camera_pose`` in the table's world frame.
        table_extent: ``(2, 2)`` min and max (x, y) of the table points seen, metres.
        objects: The objects found, numbered 1..K.
        skipped: A line for every candidate dropped and why (too small, too thin, ...).
        backend: Name of the segmentation backend that made this.
    """

    frames: list[RGBDFrame]
    table_extent: np.ndarray
    objects: list[ObjectObservation]
    skipped: list[str] = field(default_factory=list)
    backend: str = ""
