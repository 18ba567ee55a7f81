"""Read and write real2sim input folders: RGB-D images, intrinsics and camera poses.

One view::

    INPUT/
      rgb.png | rgb.jpg      colour, registered to the depth image
      depth.png | depth.npy  16-bit PNG (metres = value * depth_scale, 0 = invalid), or float
                             metres (NaN or 0 = invalid)
      intrinsics.json        {"fx", "fy", "cx", "cy", "width", "height", "depth_scale"}
                             (depth_scale needed only with depth.png)
      camera_pose.json       optional: {"world_from_camera": 4 x 4 nested list}

Several views: ``INPUT/view_*/``, each laid out as above. With more than one view every view needs
``camera_pose.json`` (fusion needs the poses). Every problem is a
:class:`real2sim.frames.Real2SimError` that names the file, the field and the reason.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image

from real2sim.frames import Intrinsics, Real2SimError, RGBDFrame
from simify_scene.files import find_non_finite

INTRINSIC_FIELDS = ("fx", "fy", "cx", "cy", "width", "height")
#: Median depths (metres) outside this range are taken for a wrong unit or scale.
PLAUSIBLE_MEDIAN_DEPTH = (0.05, 20.0)


def load_input(folder: str | os.PathLike) -> list[RGBDFrame]:
    """Load an input folder: one view, or several in ``view_*`` subfolders.

    Args:
        folder: The input folder.

    Returns:
        One frame per view (sorted by subfolder name), named after its folder.

    Raises:
        Real2SimError: On any missing, unreadable or inconsistent file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise Real2SimError(folder, "-", "input folder not found")
    views = sorted(p for p in folder.glob("view_*") if p.is_dir())
    if not views:
        return [load_view(folder)]
    own = [n for n in ("rgb.png", "rgb.jpg", "depth.png", "depth.npy") if (folder / n).exists()]
    if own:
        raise Real2SimError(
            folder / own[0], "-", "both a single view and view_* subfolders: use one layout"
        )
    frames = [load_view(v) for v in views]
    if len(frames) > 1:
        for view, frame in zip(views, frames):
            if frame.camera_pose is None:
                raise Real2SimError(
                    view / "camera_pose.json",
                    "world_from_camera",
                    f"missing: each of the {len(frames)} views needs a camera pose to be fused",
                )
    return frames


def load_view(folder: str | os.PathLike) -> RGBDFrame:
    """Load one view's folder (``rgb``, ``depth``, ``intrinsics.json``, ``camera_pose.json``)."""
    folder = Path(folder)
    rgb_path = _one_of(folder, "rgb", ("rgb.png", "rgb.jpg", "rgb.jpeg"))
    depth_path = _one_of(folder, "depth", ("depth.png", "depth.npy"))
    intr_path = folder / "intrinsics.json"
    intrinsics = read_intrinsics(intr_path, need_depth_scale=depth_path.suffix == ".png")
    rgb = read_rgb(rgb_path)
    depth = (
        read_depth_png(depth_path, intrinsics.depth_scale)
        if depth_path.suffix == ".png"
        else read_depth_npy(depth_path)
    )
    if rgb.shape[:2] != depth.shape:
        raise Real2SimError(
            depth_path,
            "shape",
            f"depth is {depth.shape[1]} x {depth.shape[0]} but {rgb_path.name} is "
            f"{rgb.shape[1]} x {rgb.shape[0]} (width x height)",
        )
    for name, size in (("width", depth.shape[1]), ("height", depth.shape[0])):
        if getattr(intrinsics, name) != size:
            raise Real2SimError(
                intr_path, name, f"{getattr(intrinsics, name)} but the images' {name} is {size}"
            )
    pose_path = folder / "camera_pose.json"
    pose = read_camera_pose(pose_path) if pose_path.exists() else None
    return RGBDFrame(
        rgb=rgb, depth=depth, intrinsics=intrinsics, camera_pose=pose, name=str(folder)
    )


def _one_of(folder: Path, what: str, names: Sequence[str]) -> Path:
    found = [folder / n for n in names if (folder / n).exists()]
    if not found:
        raise Real2SimError(folder / names[0], "-", f"missing: need one of {', '.join(names)}")
    if len(found) > 1:
        raise Real2SimError(
            found[1], "-", f"more than one {what} file ({', '.join(p.name for p in found)})"
        )
    return found[0]


def read_json(path: str | os.PathLike) -> Any:
    """Parse a JSON file, any value.

    Raises:
        Real2SimError: The file is missing or not JSON.
    """
    path = Path(path)
    if not path.exists():
        raise Real2SimError(path, "-", "missing")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise Real2SimError(path, "-", f"unreadable JSON: {exc}") from exc


def _read_json(path: Path) -> dict:
    data = read_json(path)
    if not isinstance(data, dict):
        raise Real2SimError(path, "-", f"expected a JSON object, got {type(data).__name__}")
    bad = find_non_finite(data)
    if bad is not None:
        raise Real2SimError(path, bad[0], f"{bad[1]} is not a finite number")
    return data


def read_intrinsics(path: str | os.PathLike, need_depth_scale: bool = True) -> Intrinsics:
    """Read ``intrinsics.json``; ``depth_scale`` may be left out when ``need_depth_scale`` is False.

    Raises:
        Real2SimError: Missing file or field, a non-number, a non-finite or non-positive focal
            length, size or depth scale, or a non-integer size.
    """
    path = Path(path)
    data = _read_json(path)
    values: dict[str, float] = {}
    with_scale = need_depth_scale or "depth_scale" in data
    fields = INTRINSIC_FIELDS + (("depth_scale",) if with_scale else ())
    for name in fields:
        if name not in data:
            raise Real2SimError(path, name, "missing")
        value = data[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise Real2SimError(path, name, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise Real2SimError(path, name, f"{value} is not finite")
        if name not in ("cx", "cy") and value <= 0:
            raise Real2SimError(path, name, f"must be positive, got {value}")
        if name in ("width", "height") and float(value) != int(value):
            raise Real2SimError(path, name, f"must be a whole number of pixels, got {value}")
        values[name] = value
    return Intrinsics(
        fx=float(values["fx"]),
        fy=float(values["fy"]),
        cx=float(values["cx"]),
        cy=float(values["cy"]),
        width=int(values["width"]),
        height=int(values["height"]),
        depth_scale=float(values.get("depth_scale", 0.001)),
    )


def read_camera_pose(path: str | os.PathLike, tolerance: float = 1e-4) -> np.ndarray:
    """Read ``camera_pose.json``: ``{"world_from_camera": 4 x 4}``, checked to be rigid.

    Args:
        path: The file.
        tolerance: Largest error allowed in ``R^T R = I``, ``det R = 1`` and the last row.

    Raises:
        Real2SimError: Missing file or field, wrong shape, or not a rigid transform.
    """
    path = Path(path)
    field = "world_from_camera"
    data = _read_json(path)
    if field not in data:
        raise Real2SimError(path, field, "missing")
    try:
        pose = np.asarray(data[field], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise Real2SimError(path, field, f"not a 4 x 4 array of numbers: {exc}") from exc
    if pose.shape != (4, 4):
        raise Real2SimError(path, field, f"expected shape 4 x 4, got {pose.shape}")
    rot = pose[:3, :3]
    if np.abs(pose[3] - [0.0, 0.0, 0.0, 1.0]).max() > tolerance:
        raise Real2SimError(path, field, f"last row must be [0, 0, 0, 1], got {pose[3].tolist()}")
    ortho = np.abs(rot.T @ rot - np.eye(3)).max()
    if ortho > tolerance:
        raise Real2SimError(
            path, field, f"not a rigid transform: rotation part is not orthonormal ({ortho:.2g})"
        )
    if np.linalg.det(rot) < 0:
        raise Real2SimError(path, field, "not a rigid transform: the rotation is a reflection")
    return pose


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """Read a colour image as ``(H, W, 3)`` uint8 RGB (grey and alpha are converted)."""
    path = Path(path)
    try:
        with Image.open(path) as image:
            image.load()
            if image.mode in ("I;16", "I", "F"):
                raise Real2SimError(path, "-", f"not a colour image (mode {image.mode})")
            return np.asarray(image.convert("RGB"), dtype=np.uint8).copy()
    except Real2SimError:
        raise
    except Exception as exc:  # Pillow raises many kinds of errors on a bad file
        raise Real2SimError(path, "-", f"unreadable image: {exc}") from exc


def read_depth_png(path: str | os.PathLike, depth_scale: float) -> np.ndarray:
    """Read a 16-bit depth PNG as float32 metres (``value * depth_scale``, NaN where 0).

    Raises:
        Real2SimError: Unreadable, not single-channel 16-bit, all invalid, or implausible at
            this scale.
    """
    path = Path(path)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.exists() else None
    if raw is None:
        raise Real2SimError(path, "-", "unreadable image")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        channels = 1 if raw.ndim == 2 else raw.shape[2]
        raise Real2SimError(
            path,
            "-",
            f"expected a single-channel 16-bit PNG, got {channels} channel(s) of {raw.dtype}",
        )
    depth = raw.astype(np.float64) * depth_scale
    depth[raw == 0] = np.nan
    _check_depth(path, depth, f"at depth_scale {depth_scale:g} m per unit")
    return depth.astype(np.float32)


def read_depth_npy(path: str | os.PathLike) -> np.ndarray:
    """Read ``depth.npy`` (float metres, NaN or 0 invalid) as float32 metres, NaN invalid.

    Raises:
        Real2SimError: Unreadable, not a 2-D array of numbers, negative, all invalid, or in
            the wrong unit (millimetres given as metres).
    """
    path = Path(path)
    try:
        depth = np.load(path, allow_pickle=False)
    except Exception as exc:  # numpy raises OSError, ValueError, EOFError, ...
        raise Real2SimError(path, "-", f"unreadable .npy: {exc}") from exc
    if depth.ndim != 2 or not (
        np.issubdtype(depth.dtype, np.floating) or np.issubdtype(depth.dtype, np.integer)
    ):
        raise Real2SimError(
            path, "-", f"expected a 2-D array of depths, got shape {depth.shape} of {depth.dtype}"
        )
    depth = depth.astype(np.float64)
    with np.errstate(invalid="ignore"):
        if (depth < 0).any():
            raise Real2SimError(path, "-", f"negative depths (min {np.nanmin(depth):.3g})")
    depth[~np.isfinite(depth) | (depth == 0)] = np.nan
    _check_depth(path, depth, "in metres")
    return depth.astype(np.float32)


def _check_depth(path: Path, depth: np.ndarray, unit: str) -> None:
    valid = np.isfinite(depth)
    if not valid.any():
        raise Real2SimError(path, "-", "depth is all invalid (every pixel 0 or NaN)")
    median = float(np.median(depth[valid]))
    lo, hi = PLAUSIBLE_MEDIAN_DEPTH
    if median > hi:
        hint = (
            "looks like millimetres; divide by 1000"
            if path.suffix == ".npy"
            else "the depth_scale looks too large (millimetre PNGs use 0.001)"
        )
        raise Real2SimError(path, "-", f"median depth {median:.4g} m {unit}: {hint}")
    if median < lo:
        hint = (
            "the values look like the wrong unit"
            if path.suffix == ".npy"
            else "the depth_scale looks too small (millimetre PNGs use 0.001)"
        )
        raise Real2SimError(path, "-", f"median depth {median:.4g} m {unit}: {hint}")


def write_input(
    folder: str | os.PathLike, frames: Sequence[RGBDFrame], overwrite: bool = False
) -> Path:
    """Write frames as an input folder that :func:`load_input` reads back.

    One frame gives the single-view layout, several give ``view_000/``, ``view_001/``, ...
    Depth goes to a 16-bit ``depth.png`` at each frame's ``intrinsics.depth_scale`` (NaN -> 0),
    colour to ``rgb.png``. The folder is built beside the destination and renamed into place,
    so a reader never sees half of it.

    Args:
        folder: The destination folder.
        frames: The frames (several need camera poses to be loadable).
        overwrite: Replace an existing non-empty destination.

    Returns:
        The destination folder.

    Raises:
        Real2SimError: A frame's depth does not fit 16 bits at its depth scale, or its images
            do not match its intrinsics.
        FileExistsError: The destination exists, is not empty, and ``overwrite`` is False.
    """
    folder = Path(folder)
    if not frames:
        raise ValueError("write_input: no frames")
    if len(frames) > 1:
        for frame in frames:
            if frame.camera_pose is None:
                raise Real2SimError(
                    frame.name, "camera_pose", "missing: several views each need a camera pose"
                )
    if folder.exists() and any(folder.iterdir()) and not overwrite:
        raise FileExistsError(f"{folder}: exists and is not empty (pass overwrite=True)")
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    try:
        if len(frames) == 1:
            _write_view(tmp, frames[0])
        else:
            for i, frame in enumerate(frames):
                _write_view(tmp / f"view_{i:03d}", frame)
        if folder.exists():
            old = Path(
                tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".old", dir=folder.parent)
            )
            os.replace(folder, old / "x")
            os.replace(tmp, folder)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def _write_view(folder: Path, frame: RGBDFrame) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    intr = frame.intrinsics
    depth = np.asarray(frame.depth, dtype=np.float64)
    rgb = np.asarray(frame.rgb)
    if depth.shape != (intr.height, intr.width) or rgb.shape != (intr.height, intr.width, 3):
        raise Real2SimError(
            frame.name,
            "intrinsics",
            f"images are {rgb.shape} and {depth.shape}, "
            f"intrinsics say {intr.width} x {intr.height}",
        )
    valid = np.isfinite(depth) & (depth > 0)
    units = np.zeros(depth.shape, dtype=np.float64)
    units[valid] = np.rint(depth[valid] / intr.depth_scale)
    if units.max(initial=0) > np.iinfo(np.uint16).max:
        raise Real2SimError(
            frame.name,
            "depth",
            f"{np.nanmax(depth[valid]):.3f} m does not fit 16 bits at depth_scale "
            f"{intr.depth_scale:g}",
        )
    if not cv2.imwrite(str(folder / "depth.png"), units.astype(np.uint16)):
        raise OSError(f"{folder / 'depth.png'}: could not write")
    Image.fromarray(rgb.astype(np.uint8)).save(folder / "rgb.png")
    info = {
        "fx": intr.fx,
        "fy": intr.fy,
        "cx": intr.cx,
        "cy": intr.cy,
        "width": intr.width,
        "height": intr.height,
        "depth_scale": intr.depth_scale,
    }
    (folder / "intrinsics.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    if frame.camera_pose is not None:
        pose = {"world_from_camera": np.asarray(frame.camera_pose, dtype=float).tolist()}
        (folder / "camera_pose.json").write_text(
            json.dumps(pose, indent=2) + "\n", encoding="utf-8"
        )
