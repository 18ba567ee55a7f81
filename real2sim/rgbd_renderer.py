"""A CPU ray-casting RGB-D renderer (open3d RaycastingScene): ground truth for tests, benchmarks.

No GPU, no Vulkan: every pixel's ray is cast against the scene's triangle meshes, which gives exact
depth, the id of the mesh each pixel sees, and a Lambert-shaded colour image.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d
import trimesh

from real2sim.frames import Intrinsics, RGBDFrame

#: Instance id of pixels that see no mesh.
BACKGROUND = -1


@dataclass
class Rendered:
    """A rendered view.

    Attributes:
        frame: The RGB-D frame (exact depth, NaN where the ray hit nothing).
        instance: ``(H, W)`` int index into the rendered meshes, :data:`BACKGROUND` for none.
        normals: ``(H, W, 3)`` world-frame surface normal of each hit (zeros where none).
    """

    frame: RGBDFrame
    instance: np.ndarray
    normals: np.ndarray


def _tensor_mesh(mesh: trimesh.Trimesh) -> o3d.t.geometry.TriangleMesh:
    out = o3d.t.geometry.TriangleMesh()
    out.vertex.positions = o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32))
    out.triangle.indices = o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.int32))
    return out


def render(
    meshes: Sequence[trimesh.Trimesh],
    intrinsics: Intrinsics,
    camera_pose: np.ndarray,
    colors: Sequence[Sequence[float]] | None = None,
    light_direction: Sequence[float] = (0.3, -0.2, 1.0),
    ambient: float = 0.35,
) -> Rendered:
    """Render world-frame meshes from a camera.

    Args:
        meshes: Triangle meshes in world coordinates (metres).
        intrinsics: The camera's intrinsics.
        camera_pose: ``(4, 4)`` world_from_camera pose, OpenCV axes (see ``frames.look_at``).
        colors: One RGB colour in [0, 1] per mesh (default: a fixed palette).
        light_direction: World direction towards a distant light.
        ambient: Ambient share of the shading, in [0, 1].

    Returns:
        The frame with ``camera_pose`` set, the per-pixel mesh index and the hit normals.
    """
    if not meshes:
        raise ValueError("render: no meshes to render")
    camera_pose = np.asarray(camera_pose, dtype=np.float64)
    scene = o3d.t.geometry.RaycastingScene()
    for mesh in meshes:
        scene.add_triangles(_tensor_mesh(mesh))  # ids are assigned 0, 1, ... in order
    h, w = intrinsics.height, intrinsics.width
    directions = intrinsics.pixel_rays().reshape(-1, 3) @ camera_pose[:3, :3].T
    origins = np.broadcast_to(camera_pose[:3, 3], directions.shape)
    rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    # The directions have a camera-frame z of 1, so the ray parameter is the depth.
    depth = hit["t_hit"].numpy().reshape(h, w).astype(np.float32)
    depth[~np.isfinite(depth)] = np.nan
    ids = hit["geometry_ids"].numpy().reshape(h, w).astype(np.int64)
    instance = np.where(np.isfinite(depth), ids, BACKGROUND)
    normals = hit["primitive_normals"].numpy().reshape(h, w, 3).astype(np.float64)
    # Face normals point outwards; flip those seen from behind (open meshes, insides of bowls).
    view = directions.reshape(h, w, 3)
    normals *= np.where((normals * view).sum(-1, keepdims=True) > 0, -1.0, 1.0)
    normals[instance == BACKGROUND] = 0.0

    palette = np.asarray(colors if colors is not None else _palette(len(meshes)), dtype=np.float64)
    if palette.shape != (len(meshes), 3):
        raise ValueError(f"render: need one RGB colour per mesh, got shape {palette.shape}")
    light = np.asarray(light_direction, dtype=np.float64)
    light /= np.linalg.norm(light)
    shade = ambient + (1.0 - ambient) * np.clip(normals @ light, 0.0, 1.0)
    rgb = palette[np.clip(instance, 0, None)] * shade[..., None]
    rgb[instance == BACKGROUND] = 0.0
    frame = RGBDFrame(
        rgb=np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8),
        depth=depth,
        intrinsics=intrinsics,
        camera_pose=camera_pose,
        name="rendered",
    )
    return Rendered(frame=frame, instance=instance, normals=normals)


def _palette(n: int) -> np.ndarray:
    """Distinct, saturated colours; the first (usually the table) is a light grey-brown."""
    base = np.array(
        [
            [0.72, 0.66, 0.58],
            [0.85, 0.25, 0.20],
            [0.20, 0.55, 0.85],
            [0.95, 0.75, 0.15],
            [0.30, 0.70, 0.35],
            [0.60, 0.35, 0.75],
            [0.95, 0.50, 0.10],
            [0.20, 0.75, 0.75],
        ]
    )
    return base[np.arange(n) % len(base)]
