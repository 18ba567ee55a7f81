"""Optional backend: SAM-2 mask proposals, grouped into objects and named by a VLM.

SAM-2's automatic mask generator proposes regions at every scale (whole objects, their parts,
the table, the background). :func:`select_regions` keeps those that stand above the table and
paints them largest first, so that a part inside a kept whole adds nothing; an optional
vision-language model (any OpenAI-compatible chat endpoint) then sees the numbered regions,
groups those that belong to one object and names each object (:func:`vlm_messages`,
:func:`parse_vlm_answer`). Without a VLM every kept region is one unnamed object.

Neither ``sam2`` (with torch) nor ``openai`` is imported before the backend runs; a missing
package raises :class:`MissingDependency`, a missing checkpoint a ``Real2SimError`` naming it.
Environment: ``SIMIFY_SAM2_CHECKPOINT``, ``SIMIFY_VLM_MODEL``, ``SIMIFY_VLM_BASE_URL``,
``SIMIFY_VLM_API_KEY`` (else ``OPENAI_API_KEY``).
"""

from __future__ import annotations

import base64
import json
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial import cKDTree

from real2sim.frames import Real2SimError, RGBDFrame
from real2sim.observations import Segmentation
from real2sim.segmentation.base import (
    SEGMENTERS,
    Segmenter,
    TableFit,
    TableSettings,
    centre_on_objects,
    fit_table,
    observations,
    segmentation,
)

#: Install hints named by :class:`MissingDependency`.
INSTALL = {"sam2": "pip install sam2  (SAM-2, needs torch)", "openai": "pip install openai"}
#: Where a VLM answer comes from, in error messages.
VLM_SOURCE = "vlm answer"


class MissingDependency(ImportError):
    """An optional package that a backend needs is not installed."""

    def __init__(self, package: str, needed_for: str):
        super().__init__(
            f"{needed_for} needs the optional package {package!r}, which is not installed: "
            f"{INSTALL.get(package, 'pip install ' + package)}"
        )
        self.package = package


def load_sam2_generator(
    checkpoint: str | Path | None, config: str, device: str = "cpu", **options
) -> Any:
    """Build SAM-2's automatic mask generator from a local checkpoint.

    Args:
        checkpoint: The ``.pt`` file (None: ``$SIMIFY_SAM2_CHECKPOINT``).
        config: SAM-2's model config name, e.g. ``configs/sam2.1/sam2.1_hiera_l.yaml``.
        device: Torch device.
        **options: ``SAM2AutomaticMaskGenerator`` options (``points_per_side``, ...).

    Raises:
        Real2SimError: No checkpoint given, or the file does not exist.
        MissingDependency: ``sam2`` is not installed.
    """
    checkpoint = checkpoint or os.environ.get("SIMIFY_SAM2_CHECKPOINT")
    if not checkpoint:
        raise Real2SimError(
            "sam2",
            "checkpoint",
            "no SAM-2 checkpoint given: pass checkpoint=PATH or set SIMIFY_SAM2_CHECKPOINT",
        )
    if not Path(checkpoint).is_file():
        raise Real2SimError(checkpoint, "checkpoint", "SAM-2 checkpoint file not found")
    try:
        from sam2.automatic_mask_generator import SAM2AutomaticMaskGenerator
        from sam2.build_sam import build_sam2
    except ImportError as err:
        raise MissingDependency("sam2", "the 'sam2' segmentation backend") from err
    model = build_sam2(config, str(checkpoint), device=device, apply_postprocessing=False)
    return SAM2AutomaticMaskGenerator(model, **options)


def openai_chat(
    model: str, base_url: str | None = None, api_key: str | None = None, timeout: float = 120.0
) -> Callable[[list[dict]], str]:
    """A function that sends chat messages to an OpenAI-compatible endpoint, returns the text.

    Raises:
        MissingDependency: ``openai`` is not installed.
    """
    try:
        import openai
    except ImportError as err:
        raise MissingDependency("openai", "the VLM of the 'sam2' segmentation backend") from err
    key = api_key or os.environ.get("SIMIFY_VLM_API_KEY") or os.environ.get("OPENAI_API_KEY")
    client = openai.OpenAI(base_url=base_url, api_key=key or "none", timeout=timeout)

    def ask(messages: list[dict]) -> str:
        reply = client.chat.completions.create(model=model, messages=messages, temperature=0)
        return reply.choices[0].message.content or ""

    return ask


def select_regions(
    proposals: Sequence[dict],
    valid: np.ndarray,
    heights: np.ndarray,
    min_height: float = 0.004,
    min_object_share: float = 0.5,
    max_area_fraction: float = 0.4,
    min_new_share: float = 0.5,
    min_pixels: int = 30,
) -> tuple[list[np.ndarray], list[str]]:
    """Keep the proposals that are objects on the table, as disjoint regions.

    Args:
        proposals: SAM-2 style dicts with a ``segmentation`` ``(H, W)`` bool mask.
        valid: ``(H, W)`` valid-depth pixels.
        heights: ``(H, W)`` heights above the table (NaN invalid).
        min_height: A pixel higher than this counts as above the table.
        min_object_share: Least share of a proposal's valid pixels above the table.
        max_area_fraction: Proposals covering more of the image are background.
        min_new_share: Least share of a proposal not yet covered by a larger kept one.
        min_pixels: Least valid pixels of a proposal.

    Returns:
        The regions, largest first, and lines for the proposals left out (as counts).
    """
    high = valid & (np.nan_to_num(heights, nan=-1.0) > min_height)
    masks = [np.asarray(p["segmentation"], dtype=bool) for p in proposals]
    for i, mask in enumerate(masks):
        if mask.shape != valid.shape:
            raise Real2SimError(
                "sam2",
                f"proposals[{i}].segmentation",
                f"mask shape {mask.shape} differs from the frame's {valid.shape}",
            )
    order = sorted(range(len(masks)), key=lambda i: (-int(masks[i].sum()), i))
    painted = np.zeros(valid.shape, dtype=bool)
    regions, dropped = [], {"background": 0, "on the table": 0, "too small": 0, "part": 0}
    for i in order:
        mask = masks[i]
        seen = int((mask & valid).sum())
        if mask.mean() > max_area_fraction:
            dropped["background"] += 1
        elif seen < min_pixels:
            dropped["too small"] += 1
        elif (mask & high).sum() < min_object_share * seen:
            dropped["on the table"] += 1
        elif (mask & ~painted).sum() < min_new_share * mask.sum():
            dropped["part"] += 1
        else:
            regions.append(mask & ~painted)
            painted |= mask
    lines = [
        f"sam2: {n} proposal(s) left out: {why}"
        for why, n in dropped.items()
        if n and why != "part"
    ]
    return regions, lines


def vlm_messages(rgb: np.ndarray, regions: Sequence[np.ndarray], max_crops: int = 16) -> list:
    """The chat messages asking a VLM to group the numbered regions into named objects."""
    overlay = rgb.copy()
    for k, region in enumerate(regions, start=1):
        contours, _ = cv2.findContours(
            region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
        )
        cv2.drawContours(overlay, contours, -1, (255, 255, 0), 1)
        inside = cv2.distanceTransform(region.astype(np.uint8), cv2.DIST_L2, 3)
        y, x = np.unravel_index(np.argmax(inside), inside.shape)
        cv2.putText(
            overlay,
            str(k),
            (int(x) - 4, int(y) + 4),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (255, 255, 255),
            2,
        )
        cv2.putText(
            overlay, str(k), (int(x) - 4, int(y) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1
        )
    content: list[dict] = [
        {
            "type": "text",
            "text": (
                "The image shows a table seen by a robot's camera, with numbered regions outlined. "
                "Crops of the regions follow. Group the regions that belong to the same physical "
                'object, give each object a short lowercase name (such as "mustard bottle"), and '
                "leave out regions that are no object on the table (table, wall, shadow). Answer "
                'with JSON only: {"objects": [{"name": "...", "regions": [1, 2]}]}'
            ),
        },
        {"type": "image_url", "image_url": {"url": _data_url(overlay)}},
    ]
    for k, region in enumerate(regions[:max_crops], start=1):
        ys, xs = np.nonzero(region)
        pad = 8
        crop = rgb[
            max(ys.min() - pad, 0) : ys.max() + pad + 1, max(xs.min() - pad, 0) : xs.max() + pad + 1
        ]
        content += [
            {"type": "text", "text": f"region {k}:"},
            {"type": "image_url", "image_url": {"url": _data_url(crop)}},
        ]
    return [
        {"role": "system", "content": "You label objects for a robot. Answer in JSON."},
        {"role": "user", "content": content},
    ]


def _data_url(rgb: np.ndarray) -> str:
    ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ValueError("could not encode an image for the VLM")
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode("ascii")


def parse_vlm_answer(text: str, n_regions: int) -> tuple[list[tuple[str, list[int]]], list[str]]:
    """Read a VLM's grouping: ``[(name, 0-based region indices)]`` and notes.

    Accepts the JSON alone, in a code fence, or amid prose. A region named by two objects
    stays with the first (a note says so); regions named by none are left out (a note).

    Raises:
        Real2SimError: No JSON object, no ``objects`` list, an object without a name, or a
            region that is no integer in 1..n_regions.
    """
    fenced = re.search(r"```(?:json)?\s*(.*?)```", text, flags=re.S)
    body = fenced.group(1) if fenced else text
    start, end = body.find("{"), body.rfind("}")
    if start < 0 or end < start:
        raise Real2SimError(VLM_SOURCE, "-", "no JSON object in the answer")
    try:
        data = json.loads(body[start : end + 1])
    except json.JSONDecodeError as err:
        raise Real2SimError(VLM_SOURCE, "-", f"not valid JSON: {err}") from err
    if not isinstance(data, dict) or not isinstance(data.get("objects"), list):
        raise Real2SimError(VLM_SOURCE, "objects", 'expected {"objects": [...]}')
    groups, notes, owner = [], [], {}
    for i, obj in enumerate(data["objects"]):
        name = obj.get("name") if isinstance(obj, dict) else None
        if not isinstance(name, str) or not name.strip():
            raise Real2SimError(VLM_SOURCE, f"objects[{i}].name", "missing or empty name")
        regions = obj.get("regions")
        regions = [regions] if isinstance(regions, (int, str)) else regions
        if not isinstance(regions, list) or not regions:
            raise Real2SimError(VLM_SOURCE, f"objects[{i}].regions", "expected a list of numbers")
        picked = []
        for r in regions:
            if not re.fullmatch(r"\s*\d+\s*", str(r)) or not 1 <= int(r) <= n_regions:
                raise Real2SimError(
                    VLM_SOURCE,
                    f"objects[{i}].regions",
                    f"{r!r} is no region number in 1..{n_regions}",
                )
            if int(r) in owner:
                notes.append(f"vlm: region {int(r)} named twice; kept in {owner[int(r)]!r}")
            elif int(r) - 1 not in picked:
                owner[int(r)] = name.strip()
                picked.append(int(r) - 1)
        if picked:
            groups.append((name.strip(), picked))
    left = [k for k in range(1, n_regions + 1) if k not in owner]
    if left:
        notes.append(f"vlm: region(s) {left} are no object on the table: left out")
    return groups, notes


@SEGMENTERS.register("sam2")
@dataclass
class Sam2Segmenter(Segmenter):
    """SAM-2 proposals on each frame, grouped and named by an optional VLM.

    Attributes:
        checkpoint: SAM-2 checkpoint file (None: ``$SIMIFY_SAM2_CHECKPOINT``).
        model_config: SAM-2 model config name.
        device: Torch device for SAM-2.
        generator_options: Options of ``SAM2AutomaticMaskGenerator``.
        vlm_model: Chat model name (None: ``$SIMIFY_VLM_MODEL``; neither: no VLM).
        vlm_base_url: OpenAI-compatible endpoint (None: ``$SIMIFY_VLM_BASE_URL`` or OpenAI).
        plane_distance, min_table_fraction, max_tilt_deg: The table fit (see geometric).
        min_height: Least height above the table of an object pixel, metres.
        min_points: Objects with fewer points are skipped.
        max_area_fraction: Proposals covering more of the image are background.
        associate_distance: With several frames, a region joins the object (seen in earlier
            frames) within this distance of at least 30% of its points, metres.
        mask_generator: Anything with ``generate(rgb) -> list[dict]`` to use instead of SAM-2.
        vlm: A function ``messages -> answer text`` to use instead of the OpenAI client.
    """

    checkpoint: str | Path | None = None
    model_config: str = "configs/sam2.1/sam2.1_hiera_l.yaml"
    device: str = "cpu"
    generator_options: dict = field(default_factory=dict)
    vlm_model: str | None = None
    vlm_base_url: str | None = None
    plane_distance: float = 0.01
    min_table_fraction: float = 0.15
    max_tilt_deg: float = 10.0
    min_height: float = 0.004
    min_points: int = 50
    max_area_fraction: float = 0.4
    associate_distance: float = 0.01
    mask_generator: Any = None
    vlm: Callable[[list[dict]], str] | None = None

    def segment(self, frames: Sequence[RGBDFrame]) -> Segmentation:
        """See :meth:`Segmenter.segment`."""
        if self.mask_generator is None:  # loaded once, on first use
            self.mask_generator = load_sam2_generator(
                self.checkpoint, self.model_config, self.device, **self.generator_options
            )
        model = self.vlm_model or os.environ.get("SIMIFY_VLM_MODEL")
        if self.vlm is None and model:
            self.vlm = openai_chat(
                model, self.vlm_base_url or os.environ.get("SIMIFY_VLM_BASE_URL")
            )
        fit = fit_table(
            frames,
            TableSettings(
                self.plane_distance, self.min_table_fraction, max_tilt_deg=self.max_tilt_deg
            ),
        )
        notes, per_frame = [], []
        for i, frame in enumerate(fit.frames):
            regions, lines = select_regions(
                self.mask_generator.generate(frame.rgb),
                frame.valid,
                fit.heights(i),
                self.min_height,
                max_area_fraction=self.max_area_fraction,
            )
            notes += lines
            groups = [(None, [k]) for k in range(len(regions))]
            if self.vlm is not None and regions:
                groups, lines = parse_vlm_answer(
                    self.vlm(vlm_messages(frame.rgb, regions)), len(regions)
                )
                notes += lines
            per_frame.append(
                [(name, np.any([regions[k] for k in ks], axis=0)) for name, ks in groups]
            )
        labels, names = self._associate(fit, per_frame)
        objects, skipped = observations(fit, labels, names, self.min_height, self.min_points)
        centre_on_objects(fit, objects)
        return segmentation(fit, objects, skipped + notes, self.name)

    def _associate(self, fit: TableFit, per_frame: list) -> tuple[list[np.ndarray], dict]:
        """One label per object over all frames: later frames' groups join by 3D overlap."""
        labels = [np.zeros(f.depth.shape, dtype=np.int64) for f in fit.frames]
        names: dict[int, str] = {}
        clouds: list[np.ndarray] = []
        for i, groups in enumerate(per_frame):
            high = fit.frames[i].valid & (np.nan_to_num(fit.heights(i), nan=-1) > self.min_height)
            for name, mask in groups:
                pts = fit.points[i][mask & high]
                label = 0
                if i > 0 and len(pts) and clouds:
                    shares = [
                        np.mean(
                            cKDTree(c).query(pts, distance_upper_bound=self.associate_distance)[0]
                            < np.inf
                        )
                        if len(c)
                        else 0.0
                        for c in clouds
                    ]
                    if max(shares) >= 0.3:
                        label = int(np.argmax(shares)) + 1
                if label == 0:
                    clouds.append(pts)
                    label = len(clouds)
                else:
                    clouds[label - 1] = np.concatenate([clouds[label - 1], pts])
                labels[i][mask & (labels[i] == 0)] = label
                if name and label not in names:
                    names[label] = name
        return labels, names
