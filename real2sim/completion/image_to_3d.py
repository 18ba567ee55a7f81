"""Optional backend: an image-to-3D model (Hunyuan3D-2) after amodal inpainting, the paper's way.

1. The object's crop is cut from the colour image with its mask (alpha = mask).
2. Optional amodal inpainting: where other objects hide it (pixels near the mask whose depth is
   in front of the object), a local ``diffusers`` inpainting pipeline paints the object in.
3. ``hy3dgen``'s ``Hunyuan3DDiTFlowMatchingPipeline`` (local weights) makes a mesh of the image:
   unit-sized, y up.
4. :func:`scale_to_observation` turns it z up and finds its metric scale and pose by ICP with
   scale against the observed points (:func:`real2sim.registration.register`), then sets it on
   the table.

Both models are imported and loaded lazily, from local paths only (nothing is downloaded); a
missing package or path raises :class:`~real2sim.completion.base.BackendUnavailableError`.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy import ndimage

from real2sim.completion.base import (
    COMPLETERS,
    BackendUnavailableError,
    Completer,
    Completion,
    CompletionError,
)
from real2sim.completion.evidence import clean_points, point_distances
from real2sim.frames import RGBDFrame
from real2sim.observations import ObjectObservation

_HY3DGEN_HINT = (
    "install the extra: pip install 'simify[image-to-3d]' (Tencent's Hunyuan3D-2 code, the "
    "'hy3dgen' package, github.com/Tencent/Hunyuan3D-2, and diffusers)"
)
#: Height (m) under which a registered mesh's bottom is snapped onto the table.
_SNAP = 0.03


def _import(module: str, hint: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise BackendUnavailableError(
            f"image_to_3d: cannot import {module!r} ({error}); {hint}"
        ) from error


def _local_path(path: str | Path | None, what: str) -> Path:
    if path is None:
        raise BackendUnavailableError(
            f"image_to_3d: no {what} given; pass a local folder of downloaded weights "
            f"(nothing is downloaded here)"
        )
    path = Path(path).expanduser()
    if not path.exists():
        raise BackendUnavailableError(f"image_to_3d: {what} {str(path)!r} does not exist")
    return path


def y_up_to_z_up(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """A copy of a y-up mesh (glTF, Hunyuan3D-2) turned z up (+y becomes +z)."""
    out = mesh.copy()
    out.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    return out


def scale_to_observation(
    mesh: trimesh.Trimesh, points: np.ndarray, y_up: bool = True
) -> tuple[trimesh.Trimesh, float]:
    """Give a mesh of unknown scale and pose the metric size and pose of the observed object.

    Args:
        mesh: The generated mesh, in its own frame and at any scale.
        points: ``(P, 3)`` observed world points of the object.
        y_up: The mesh is y up (Hunyuan3D-2's convention); else z up.

    Returns:
        The world-frame mesh (bottom on the table when it lands within 3 cm of it) and the
        scale that was applied.
    """
    registration_module = _import(
        "real2sim.registration", "the registration stage (real2sim.registration) is missing"
    )
    points = clean_points(points)
    upright = y_up_to_z_up(mesh) if y_up else mesh.copy()
    upright.apply_translation(-upright.bounds.mean(0))
    result = registration_module.register(upright, points, with_scale=True)
    placed = result.apply(upright)
    bottom = float(placed.bounds[0, 2])
    if abs(bottom) < _SNAP:
        placed.apply_translation([0.0, 0.0, -bottom])
    return placed, float(result.scale)


def object_crop(
    observation: ObjectObservation, frame: RGBDFrame, mask: np.ndarray, pad: float = 0.15
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The object's RGBA crop, and the crop's mask of pixels hidden by something in front.

    Returns:
        ``(rgba, occluded, box)``: ``(h, w, 4)`` uint8 with alpha = mask, ``(h, w)`` bool of
        pixels near the object where a nearer surface (or no depth) hides it, and the crop box
        ``(top, bottom, left, right)``.
    """
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        raise CompletionError(observation.label, "empty mask in the chosen frame", "masks")
    h, w = mask.shape
    dr, dc = int(pad * np.ptp(rows)) + 2, int(pad * np.ptp(cols)) + 2
    top, bottom = max(rows.min() - dr, 0), min(rows.max() + dr + 1, h)
    left, right = max(cols.min() - dc, 0), min(cols.max() + dc + 1, w)
    crop_mask = mask[top:bottom, left:right]
    rgb = frame.rgb[top:bottom, left:right]
    rgba = np.concatenate([rgb, (crop_mask * 255).astype(np.uint8)[..., None]], axis=2)
    depth = frame.depth[top:bottom, left:right]
    object_depth = float(np.nanmedian(np.where(crop_mask, depth, np.nan)))
    near = ndimage.binary_dilation(crop_mask, iterations=max(dr, dc)) & ~crop_mask
    with np.errstate(invalid="ignore"):
        in_front = ~np.isfinite(depth) | (depth < object_depth - 0.01)
    return rgba, near & in_front, np.array([top, bottom, left, right])


@COMPLETERS.register("image_to_3d")
class ImageTo3DCompleter(Completer):
    """Hunyuan3D-2 shape generation (optionally after amodal inpainting), scaled by ICP.

    Args:
        model_path: Local folder of the Hunyuan3D-2 weights (as for ``from_pretrained``).
        subfolder: The shape model's subfolder inside ``model_path``.
        inpaint_model_path: Local folder of a ``diffusers`` inpainting pipeline; None skips
            the amodal inpainting.
        device: Torch device of both models.
        octree_resolution: Hunyuan3D-2's marching-cubes resolution (the paper uses 64).
        steps: Diffusion steps of the shape model.
        seed: Seed of both models.
    """

    def __init__(
        self,
        model_path: str | None = None,
        subfolder: str = "hunyuan3d-dit-v2-0",
        inpaint_model_path: str | None = None,
        device: str = "cuda",
        octree_resolution: int = 64,
        steps: int = 30,
        seed: int = 0,
    ):
        self.model_path = model_path
        self.subfolder = subfolder
        self.inpaint_model_path = inpaint_model_path
        self.device = device
        self.octree_resolution = octree_resolution
        self.steps = steps
        self.seed = seed
        self._shape: Any = None
        self._inpaint: Any = None

    def shape_pipeline(self) -> Any:
        """The loaded Hunyuan3D-2 pipeline (loaded on first use)."""
        if self._shape is None:
            shapegen = _import("hy3dgen.shapegen", _HY3DGEN_HINT)
            path = _local_path(self.model_path, "Hunyuan3D-2 model_path")
            self._shape = shapegen.Hunyuan3DDiTFlowMatchingPipeline.from_pretrained(
                str(path), subfolder=self.subfolder, device=self.device
            )
        return self._shape

    def inpaint_pipeline(self) -> Any:
        """The loaded diffusers inpainting pipeline, or None when none is configured."""
        if self.inpaint_model_path is None:
            return None
        if self._inpaint is None:
            diffusers = _import("diffusers", "pip install 'simify[image-to-3d]' (diffusers)")
            path = _local_path(self.inpaint_model_path, "inpaint_model_path")
            pipeline = diffusers.AutoPipelineForInpainting.from_pretrained(str(path))
            self._inpaint = pipeline.to(self.device)
        return self._inpaint

    def complete(self, observation: ObjectObservation, frames: list[RGBDFrame]) -> Completion:
        """Generate the object's mesh from its best view and fit it to the observed points."""
        points = clean_points(observation.points)
        if len(points) < 30:
            raise CompletionError(observation.label, f"only {len(points)} valid points", "points")
        if not frames or len(frames) != len(observation.masks):
            raise CompletionError(observation.label, "needs one mask per frame", "masks")
        shape = self.shape_pipeline()  # fail early, before any work, if the model is missing
        image_module = _import("PIL.Image", "install pillow")
        best = int(np.argmax([m.sum() for m in observation.masks]))
        rgba, occluded, _ = object_crop(observation, frames[best], observation.masks[best])
        notes = [f"image_to_3d: view {best}, crop {rgba.shape[1]}x{rgba.shape[0]}"]
        image = image_module.fromarray(rgba, mode="RGBA")
        inpaint = self.inpaint_pipeline()
        if inpaint is not None and occluded.any():
            prompt = observation.name or "an object on a table"
            painted = inpaint(
                prompt=prompt,
                image=image_module.fromarray(rgba[..., :3]),
                mask_image=image_module.fromarray((occluded * 255).astype(np.uint8)),
            ).images[0]
            painted = np.asarray(painted.resize(image.size))
            alpha = np.maximum(rgba[..., 3], (occluded * 255).astype(np.uint8))
            image = image_module.fromarray(np.dstack([painted, alpha]), mode="RGBA")
            notes.append(f"amodal inpainting of {int(occluded.sum())} hidden pixels")
        torch = _import("torch", "install torch")
        generated = shape(
            image=image,
            num_inference_steps=self.steps,
            octree_resolution=self.octree_resolution,
            generator=torch.manual_seed(self.seed),
        )[0]
        mesh = (
            generated
            if isinstance(generated, trimesh.Trimesh)
            else trimesh.Trimesh(np.asarray(generated.vertices), np.asarray(generated.faces))
        )
        placed, scale = scale_to_observation(mesh, points)
        notes.append(f"scaled by {scale:.4f} and posed by ICP; watertight: {placed.is_watertight}")
        residual = float(np.median(point_distances(placed, points)))
        return Completion(
            mesh=placed, fit="image_to_3d", residual=residual, notes=notes, backend=self.name
        )
