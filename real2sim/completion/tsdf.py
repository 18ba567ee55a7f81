"""The ``tsdf`` baseline (the paper's TSDF-EA): fuse the object's masked depth, keep what was seen.

Each frame's depth, outside the object's mask set to invalid, is integrated into an open3d
``UniformTSDFVolume`` (open3d 0.20's ``ScalableTSDFVolume`` extracts nothing, see docs/design.md)
over a cube around the object's points; marching cubes gives the visible surface only. Unseen
surfaces, the bottom on the table above all, stay open: the mesh is not watertight.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import trimesh

from real2sim.completion.base import COMPLETERS, Completer, Completion, CompletionError
from real2sim.completion.evidence import clean_points, point_distances
from real2sim.frames import RGBDFrame
from real2sim.observations import ObjectObservation


@COMPLETERS.register("tsdf")
class TSDFCompleter(Completer):
    """Visible geometry only, by TSDF fusion of the object's masked depth.

    Args:
        voxel: Voxel size (m).
        truncation: Truncation distance, in voxels.
        padding: Margin (m) of the volume around the object's points.
        max_resolution: Largest number of voxels along the cube's side.
    """

    def __init__(
        self,
        voxel: float = 0.002,
        truncation: float = 4.0,
        padding: float = 0.03,
        max_resolution: int = 256,
    ):
        if not voxel > 0 or not truncation > 0:
            raise ValueError("tsdf: voxel and truncation must be positive")
        self.voxel = voxel
        self.truncation = truncation
        self.padding = padding
        self.max_resolution = max_resolution

    def complete(self, observation: ObjectObservation, frames: list[RGBDFrame]) -> Completion:
        """Fuse the masked depth of ``frames`` and extract the visible surface."""
        what = observation.label
        if len(frames) != len(observation.masks):
            raise CompletionError(
                what, f"{len(observation.masks)} masks for {len(frames)} frames", "masks"
            )
        points = clean_points(observation.points)
        if len(points) < 10:
            raise CompletionError(what, f"only {len(points)} valid points", "points")
        lo, hi = points.min(0) - self.padding, points.max(0) + self.padding
        length = float((hi - lo).max())
        resolution = int(min(self.max_resolution, max(16, np.ceil(length / self.voxel))))
        voxel = length / resolution
        volume = o3d.pipelines.integration.UniformTSDFVolume(
            length=length,
            resolution=resolution,
            sdf_trunc=self.truncation * voxel,
            color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8,
            origin=lo.reshape(3, 1).astype(np.float64),
        )
        used = 0
        for frame, mask in zip(frames, observation.masks):
            if frame.camera_pose is None or not mask.any():
                continue
            depth = np.where(mask & frame.valid, frame.depth, 0.0).astype(np.float32)
            rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
                o3d.geometry.Image(np.ascontiguousarray(frame.rgb)),
                o3d.geometry.Image(depth),
                depth_scale=1.0,
                depth_trunc=10.0,
                convert_rgb_to_intensity=False,
            )
            k = frame.intrinsics
            intrinsic = o3d.camera.PinholeCameraIntrinsic(k.width, k.height, k.fx, k.fy, k.cx, k.cy)
            volume.integrate(rgbd, intrinsic, np.linalg.inv(frame.camera_pose))
            used += 1
        if used == 0:
            raise CompletionError(
                what, "no frame with a camera pose and a non-empty mask", "frames"
            )
        extracted = volume.extract_triangle_mesh()
        vertices = np.asarray(extracted.vertices)
        faces = np.asarray(extracted.triangles)
        if len(faces) == 0:
            raise CompletionError(what, "TSDF fusion extracted no surface", "depth")
        mesh = trimesh.Trimesh(vertices, faces, process=True)
        residual = float(np.median(point_distances(mesh, points)))
        notes = [
            f"tsdf: {used} frame(s), {resolution}^3 voxels of {voxel * 1000:.1f} mm, "
            f"{len(mesh.faces)} faces, watertight: {mesh.is_watertight}"
        ]
        return Completion(mesh=mesh, fit="tsdf", residual=residual, notes=notes, backend=self.name)
