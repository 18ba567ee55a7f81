"""What the camera saw: pinhole intrinsics, an RGB-D frame, and back-projection to points.

Conventions used everywhere in ``real2sim``:

* depth is in metres, ``float32``, NaN where the sensor gave nothing;
* the camera frame is OpenCV's (x right, y down, z forward);
* ``camera_pose`` is the 4 x 4 ``world_from_camera`` transform; the world is z up with the
  table top at z = 0 once the table plane has been found.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simify_scene.errors import FileFieldError


class Real2SimError(FileFieldError):
    """Bad real2sim input: the message names the file (or folder), the field and the reason."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth camera (pixels), and the scale of its 16-bit depth PNGs.

    Attributes:
        fx, fy: Focal lengths in pixels.
        cx, cy: Principal point in pixels (pixel centres at integer + 0.5 is *not* assumed:
            pixel ``(u, v)`` looks along ``((u - cx) / fx, (v - cy) / fy, 1)``).
        width, height: Image size in pixels.
        depth_scale: Metres per unit of a 16-bit depth PNG (0.001 for millimetres).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float = 0.001

    @property
    def matrix(self) -> np.ndarray:
        """The 3 x 3 camera matrix K."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def pixel_rays(self) -> np.ndarray:
        """Camera-frame ray directions with z = 1, one per pixel, shape ``(height, width, 3)``."""
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        x = (u - self.cx) / self.fx
        y = (v - self.cy) / self.fy
        return np.stack([x, y, np.ones_like(x)], axis=-1).astype(np.float64)


@dataclass
class RGBDFrame:
    """One colour + depth image pair from a calibrated camera.

    Attributes:
        rgb: ``(H, W, 3)`` uint8 colour image, registered to the depth image.
        depth: ``(H, W)`` float32 depth in metres, NaN where invalid.
        intrinsics: The camera's intrinsics (the size matches both images).
        camera_pose: ``(4, 4)`` world_from_camera transform, or None when unknown (the table
            plane then defines the world).
        name: Where the frame came from (a folder, or a description), for error messages.
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    camera_pose: np.ndarray | None = None
    name: str = field(default="frame")

    @property
    def valid(self) -> np.ndarray:
        """``(H, W)`` True where the depth is a finite, positive measurement."""
        return np.isfinite(self.depth) & (self.depth > 0)

    def points_camera(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Back-project valid pixels (inside ``mask`` if given) to camera points ``(P, 3)``."""
        keep = self.valid if mask is None else self.valid & mask
        rays = self.intrinsics.pixel_rays()[keep]
        return rays * self.depth[keep][:, None].astype(np.float64)

    def points_world(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Back-project to world points ``(P, 3)``; needs ``camera_pose``."""
        if self.camera_pose is None:
            raise ValueError(f"{self.name}: no camera pose, so no world frame")
        return transform(self.camera_pose, self.points_camera(mask))

    def colors(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Colours in [0, 1] of the same pixels as :meth:`points_camera`, ``(P, 3)``."""
        keep = self.valid if mask is None else self.valid & mask
        return self.rgb[keep].astype(np.float64) / 255.0


def transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4 x 4 rigid transform to ``(P, 3)`` points."""
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The world_from_camera pose of an OpenCV camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("look_at: the view direction is parallel to 'up'")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, eye
    return pose
