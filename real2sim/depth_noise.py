"""A depth-sensor noise model: what a structured-light or active-stereo camera does to exact depth.

The model follows Nguyen, Izadi and Lovell, "Modeling Kinect Sensor Noise for Improved 3D
Reconstruction and Tracking" (3DIMPVT 2012), measured on a Kinect v1 and a good match for the
active-stereo RealSense D400 cameras at the 0.4-1.5 m of a tabletop:

* axial noise, Gaussian with ``sigma_z(z, theta) = a + b (z - z0)^2 + c / sqrt(z) * theta^2 /
  (pi/2 - theta)^2`` metres (``a = 1.2 mm, b = 1.9 mm/m^2, z0 = 0.4 m, c = 0.1 mm m^0.5``), where
  ``theta`` is the angle between the surface normal and the viewing ray (the last term only when
  normals are given). ``sigma_z`` is 1.2 mm at 0.5 m and 1.9 mm at 1.0 m. A RealSense-like
  ``sigma_z = k z^2`` is the special case ``a = 0, z0 = 0, b = k`` (``k`` about 2-4 mm/m^2 for a
  D435 at 848 x 480);
* lateral noise: each pixel reads the depth of a neighbour displaced by a Gaussian of
  ``lateral_px`` pixels, rounded (Nguyen measured 0.8 px on a Kinect; the default is smaller);
* missing pixels where the depth jumps between neighbours (a band on both sides of every
  discontinuity, as stereo matching and projector shadows do), at grazing angles, outside the
  working range, and at random;
* quantisation to the camera's 16-bit depth unit (``Intrinsics.depth_scale``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from real2sim.frames import RGBDFrame


@dataclass(frozen=True)
class DepthNoise:
    """Parameters of the depth-noise model (defaults: Nguyen et al. 2012, see the module doc).

    Attributes:
        axial_a: Constant part of the axial standard deviation, metres.
        axial_b: Quadratic part, metres per square metre of ``(z - axial_z0)``.
        axial_z0: Depth of least noise, metres.
        axial_angle: Coefficient of the incidence-angle term, metres times sqrt(metre)
            (used only when normals are given).
        lateral_px: Standard deviation of the lateral displacement, pixels (0: none).
        edge_jump: A depth difference between 4-neighbours above this many metres is a
            discontinuity.
        edge_band: Pixels dropped on each side of a discontinuity (0: none), at the frame's own
            resolution (a 160 x 120 render loses a larger share of an object than 640 x 480).
        edge_at_invalid: Treat the border of pixels that see nothing as a discontinuity too.
        max_incidence_deg: Drop pixels whose surface is seen at more than this angle from its
            normal (needs normals).
        dropout: Probability that any pixel is missing at random.
        min_depth: Nearest valid depth, metres.
        max_depth: Farthest valid depth, metres.
        quantize: Round depths to the frame's ``intrinsics.depth_scale``.
    """

    axial_a: float = 0.0012
    axial_b: float = 0.0019
    axial_z0: float = 0.4
    axial_angle: float = 0.0001
    lateral_px: float = 0.5
    edge_jump: float = 0.02
    edge_band: int = 1
    edge_at_invalid: bool = True
    max_incidence_deg: float = 78.0
    dropout: float = 0.005
    min_depth: float = 0.1
    max_depth: float = 6.0
    quantize: bool = True

    def sigma(self, depth: np.ndarray, incidence: np.ndarray | None = None) -> np.ndarray:
        """Axial standard deviation (metres) at ``depth`` metres and ``incidence`` radians."""
        z = np.asarray(depth, dtype=np.float64)
        out = self.axial_a + self.axial_b * (z - self.axial_z0) ** 2
        if incidence is not None:
            theta = np.clip(np.asarray(incidence, dtype=np.float64), 0.0, np.pi / 2 - 1e-3)
            out = out + self.axial_angle / np.sqrt(np.maximum(z, 1e-6)) * (
                theta**2 / (np.pi / 2 - theta) ** 2
            )
        return out

    def apply(
        self,
        frame: RGBDFrame,
        rng: np.random.Generator | int | None = None,
        normals: np.ndarray | None = None,
    ) -> RGBDFrame:
        """A noisy copy of ``frame``; the input frame is left untouched.

        Args:
            frame: The frame with exact depth (metres, NaN where nothing was hit).
            rng: A numpy Generator, or a seed for one (the same seed gives the same noise).
            normals: Optional ``(H, W, 3)`` surface normals, world frame when
                ``frame.camera_pose`` is set (as :class:`real2sim.rgbd_renderer.Rendered` gives
                them), else camera frame; zeros where no surface. Enables the incidence-angle
                noise and the grazing-angle dropout.

        Returns:
            A new frame: the same colour, intrinsics and pose, noisy depth with NaN where missing.
        """
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        exact = np.asarray(frame.depth, dtype=np.float64)
        h, w = exact.shape
        valid = np.isfinite(exact) & (exact > 0)
        edges = discontinuities(exact, self.edge_jump, self.edge_band, self.edge_at_invalid)
        missing = ~valid | edges

        incidence = None
        if normals is not None:
            incidence = incidence_angles(frame, normals)
            with np.errstate(invalid="ignore"):
                missing |= valid & (incidence > np.deg2rad(self.max_incidence_deg))
            incidence = np.nan_to_num(incidence, nan=0.0)

        # Lateral noise: read a displaced neighbour's depth (and its incidence).
        depth = np.where(valid, exact, np.nan)
        if self.lateral_px > 0:
            rows, cols = np.mgrid[0:h, 0:w]
            dv = np.rint(rng.normal(0.0, self.lateral_px, (h, w))).astype(np.int64)
            du = np.rint(rng.normal(0.0, self.lateral_px, (h, w))).astype(np.int64)
            src_r = np.clip(rows + dv, 0, h - 1)
            src_c = np.clip(cols + du, 0, w - 1)
            depth = depth[src_r, src_c]
            if incidence is not None:
                incidence = incidence[src_r, src_c]

        noise = rng.standard_normal((h, w))
        with np.errstate(invalid="ignore"):
            depth = depth + noise * self.sigma(np.nan_to_num(depth, nan=1.0), incidence)
        missing |= rng.random((h, w)) < self.dropout
        with np.errstate(invalid="ignore"):
            missing |= ~np.isfinite(depth) | (depth < self.min_depth) | (depth > self.max_depth)
        if self.quantize:
            scale = float(frame.intrinsics.depth_scale)
            depth = np.rint(depth / scale) * scale
            missing |= depth <= 0
        depth[missing] = np.nan
        return replace(
            frame,
            rgb=frame.rgb.copy(),
            depth=depth.astype(np.float32),
            camera_pose=None if frame.camera_pose is None else frame.camera_pose.copy(),
            name=f"{frame.name} + depth noise",
        )


def discontinuities(
    depth: np.ndarray, jump: float, band: int = 1, at_invalid: bool = True
) -> np.ndarray:
    """Pixels within ``band`` pixels of a depth discontinuity, on both sides of it.

    Args:
        depth: ``(H, W)`` depth in metres, NaN (or <= 0) where invalid.
        jump: Depth difference between 4-neighbours (metres) that counts as a discontinuity.
        band: Pixels marked on each side (0 marks nothing).
        at_invalid: Also mark valid pixels next to invalid ones.

    Returns:
        ``(H, W)`` bool mask of valid pixels near a discontinuity.
    """
    depth = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    if band <= 0:
        return np.zeros(depth.shape, dtype=bool)
    d = np.where(valid, depth, np.nan)
    edge = np.zeros(depth.shape, dtype=bool)
    for axis in (0, 1):
        a = d.take(range(0, d.shape[axis] - 1), axis=axis)
        b = d.take(range(1, d.shape[axis]), axis=axis)
        with np.errstate(invalid="ignore"):
            step = np.abs(a - b) > jump
        if at_invalid:
            step |= np.isfinite(a) != np.isfinite(b)
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis] = slice(0, -1)
        hi[axis] = slice(1, None)
        edge[tuple(lo)] |= step
        edge[tuple(hi)] |= step
    if band > 1:
        edge = ndimage.binary_dilation(edge, iterations=band - 1)
    return edge & valid


def incidence_angles(frame: RGBDFrame, normals: np.ndarray) -> np.ndarray:
    """Angle (radians) between each pixel's surface normal and the ray back to the camera.

    Args:
        frame: The frame (its intrinsics give the rays; its pose, if any, rotates them to world).
        normals: ``(H, W, 3)`` normals, world frame if ``frame.camera_pose`` is set, else camera
            frame; zero vectors give NaN.

    Returns:
        ``(H, W)`` angles in [0, pi]; pi / 2 and more means the surface faces away.
    """
    rays = frame.intrinsics.pixel_rays()
    if frame.camera_pose is not None:
        rays = rays @ np.asarray(frame.camera_pose, dtype=np.float64)[:3, :3].T
    normals = np.asarray(normals, dtype=np.float64)
    if normals.shape != rays.shape:
        raise ValueError(f"normals: expected shape {rays.shape}, got {normals.shape}")
    n_len = np.linalg.norm(normals, axis=-1)
    n_len = np.where(n_len > 0, n_len, np.nan)
    with np.errstate(invalid="ignore"):
        cos = -(normals * rays).sum(-1) / (np.linalg.norm(rays, axis=-1) * n_len)
    return np.arccos(np.clip(cos, -1.0, 1.0))
