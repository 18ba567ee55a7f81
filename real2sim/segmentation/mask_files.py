"""Masks given as files: a folder of PNGs per frame, and optional names.

A folder holds either ``labels.png`` — one label image, pixel value k = object k, 0 = none —
or one binary PNG per object (zero = outside, anything else = inside), taken in file-name
order as objects 1, 2, ...  An optional ``names.json`` names the objects: a list (object k is
entry k - 1) or an object mapping ``"k"`` to a name. With several frames, give one folder per
frame; object k is the same object in all of them. The table plane is fitted to the pixels
outside every mask, and the objects are numbered like every backend's: by their centroid's x,
then y, in the table's world (``names.json`` keeps each object's name).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from real2sim.frames import Real2SimError, RGBDFrame
from real2sim.observations import Segmentation
from real2sim.segmentation.base import (
    SEGMENTERS,
    Segmenter,
    TableSettings,
    centre_on_objects,
    fit_table,
    observations,
    segmentation,
)

#: The file name of a label image.
LABELS_FILE = "labels.png"
#: The file name of the optional object names.
NAMES_FILE = "names.json"


@SEGMENTERS.register("masks")
@dataclass
class MaskFileSegmenter(Segmenter):
    """Objects from mask files; the table plane still comes from the depth.

    Attributes:
        path: The mask folder, or one folder per frame.
        plane_distance: RANSAC inlier distance, metres.
        min_table_fraction: Least share of the unmasked valid points on the table plane.
        max_tilt_deg: With camera poses, most the table may tilt from the world's xy plane.
        min_height: Masked pixels lower than this above the table give no point, metres.
        min_points: Objects with fewer points than this are skipped.
    """

    path: str | Path | Sequence[str | Path]
    plane_distance: float = 0.01
    min_table_fraction: float = 0.15
    max_tilt_deg: float = 10.0
    min_height: float = 0.003
    min_points: int = 30

    def segment(self, frames: Sequence[RGBDFrame]) -> Segmentation:
        """See :meth:`Segmenter.segment`."""
        frames = list(frames)
        folders = [self.path] if isinstance(self.path, (str, Path)) else list(self.path)
        if len(folders) != len(frames):
            raise Real2SimError(
                "masks", "path", f"{len(folders)} mask folder(s) for {len(frames)} frame(s)"
            )
        labels, names = [], {}
        for folder, frame in zip(folders, frames):
            lab, found = read_masks(folder, frame.depth.shape)
            labels.append(lab)
            names = {**found, **names}
        settings = TableSettings(
            self.plane_distance, self.min_table_fraction, max_tilt_deg=self.max_tilt_deg
        )
        fit = fit_table(frames, settings, exclude=[lab > 0 for lab in labels])
        objects, skipped = observations(fit, labels, names, self.min_height, self.min_points)
        centre_on_objects(fit, objects)
        return segmentation(fit, objects, skipped, self.name)


def read_masks(folder: str | Path, shape: tuple[int, int]) -> tuple[np.ndarray, dict[int, str]]:
    """Read one frame's mask folder.

    Args:
        folder: The folder (see the module docstring for its layout).
        shape: The frame's ``(height, width)``.

    Returns:
        An ``(H, W)`` int label image (0 = no object; a pixel in two binary masks goes to the
        later file) and the names by label.

    Raises:
        Real2SimError: Missing folder or masks, unreadable or non-binary PNG, wrong size, empty
            mask, bad names.json; the error names the file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise Real2SimError(folder, "-", "mask folder not found")
    if (folder / LABELS_FILE).exists():
        labels = _read_png(folder / LABELS_FILE, shape).astype(np.int64)
        if not labels.any():
            raise Real2SimError(folder / LABELS_FILE, "-", "the label image labels no pixel")
    else:
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".png")
        if not files:
            raise Real2SimError(folder, "-", f"no {LABELS_FILE} and no mask PNG in the folder")
        labels = np.zeros(shape, dtype=np.int64)
        for k, file in enumerate(files, start=1):
            mask = _read_png(file, shape)
            values = np.unique(mask)
            if len(values) > 2 or (len(values) == 2 and values[0] != 0):
                raise Real2SimError(
                    file,
                    "-",
                    f"not a binary mask (values {values[:5].tolist()}...); "
                    f"a label image must be named {LABELS_FILE}",
                )
            if not mask.any():
                raise Real2SimError(file, "-", "the mask is empty")
            labels[mask > 0] = k
    return labels, _read_names(folder / NAMES_FILE, np.unique(labels[labels > 0]).tolist())


def _read_png(file: Path, shape: tuple[int, int]) -> np.ndarray:
    """A single-channel image as an array, checked against the frame's size."""
    try:
        with Image.open(file) as image:
            array = np.asarray(image)
    except (OSError, UnidentifiedImageError) as err:
        raise Real2SimError(file, "-", f"cannot read the image: {err}") from err
    if array.ndim == 3:  # an RGB(A) mask: any channel set counts
        array = array[..., :3].max(axis=2) if array.shape[2] >= 3 else array[..., 0]
    if array.shape != tuple(shape):
        raise Real2SimError(
            file,
            "size",
            f"the mask is {array.shape[1]}x{array.shape[0]} pixels, the frame "
            f"{shape[1]}x{shape[0]}",
        )
    return array


def _read_names(file: Path, labels: list[int]) -> dict[int, str]:
    """The object names from ``names.json`` (empty when the file is absent)."""
    if not file.exists():
        return {}
    try:
        data = json.loads(file.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise Real2SimError(file, "-", f"not valid JSON: {err}") from err
    if isinstance(data, list):
        data = {str(k): name for k, name in enumerate(data, start=1)}
    if not isinstance(data, dict):
        raise Real2SimError(file, "-", "must be a list of names or an object {label: name}")
    names = {}
    for key, name in data.items():
        if not str(key).isdigit() or int(key) not in labels:
            raise Real2SimError(file, str(key), f"no mask has label {key!r} (labels: {labels})")
        if not isinstance(name, str) or not name.strip():
            raise Real2SimError(file, str(key), "a name must be a non-empty string")
        names[int(key)] = name.strip()
    return names
