"""Pictures of an execution, rendered on the CPU: no GPU, no Vulkan.

The ``sim`` driver records :class:`~robot.drivers.base.Snapshot` s (the pose of every Panda link
and every object) at the end of each segment and every few tenths of a second of simulated
time. Here each snapshot is drawn by ray casting (open3d's ``RaycastingScene``) the table, the
objects' visual meshes and the Panda's own visual meshes, which ship with mani-skill beside
``panda_v2.urdf`` (glTF, with their white and black materials), posed with the recorded link
poses. :func:`write_pictures` writes one PNG per key instant of each object (approach, grasp,
lift, transfer, release), a grid of them all and an animated GIF of the whole execution.
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh
from PIL import Image, ImageDraw
from transforms3d.euler import euler2mat

from robot.drivers.base import Snapshot
from robot.timing import panda_asset
from simify_scene.geometry import pose_to_matrix
from simify_scene.scene_format import SceneSpec

#: Segments whose end is a key instant of an object's pick-and-place, and their captions.
KEY_SEGMENTS = {
    "approach": "approach",
    "grasp": "grasp",
    "lift": "lift",
    "transfer": "transfer",
    "release": "release",
}
_PALETTE = (
    (0.12, 0.47, 0.71),
    (1.0, 0.5, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.09, 0.75, 0.81),
)
_TABLE = (0.85, 0.78, 0.66)
_BACKGROUND = (0.93, 0.94, 0.96)
_AMBIENT = 0.35


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking from ``eye`` at ``target`` (world frame, z up).

    Attributes:
        eye: ``(3,)`` camera position (m).
        target: ``(3,)`` point at the image centre (m).
        width: Image width (px).
        height: Image height (px).
        fov: Vertical field of view (degrees).
    """

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    width: int = 480
    height: int = 360
    fov: float = 50.0

    def rays(self) -> np.ndarray:
        """``(H, W, 6)`` ray origins and unit directions, one per pixel."""
        eye, target = np.asarray(self.eye, float), np.asarray(self.target, float)
        forward = (target - eye) / np.linalg.norm(target - eye)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        half = math.tan(math.radians(self.fov) / 2)
        u = (np.arange(self.width) + 0.5) / self.width * 2 - 1
        v = (np.arange(self.height) + 0.5) / self.height * 2 - 1
        aspect = self.width / self.height
        d = (
            forward[None, None]
            + (u[None, :, None] * half * aspect) * right[None, None]
            - (v[:, None, None] * half) * up[None, None]
        )
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return np.concatenate([np.broadcast_to(eye, d.shape), d], axis=-1)


@dataclass(frozen=True)
class Part:
    """A mesh in its own frame with one colour."""

    vertices: np.ndarray
    faces: np.ndarray
    colour: tuple[float, float, float]


@functools.cache
def panda_parts() -> dict[str, tuple[Part, ...]]:
    """The Panda's visual meshes per link, in the link frame (URDF visual origins applied)."""
    urdf = panda_asset("panda_v2.urdf")
    parts: dict[str, tuple[Part, ...]] = {}
    for link in ET.parse(urdf).getroot().iter("link"):
        visual = link.find("visual")
        mesh = None if visual is None else visual.find("geometry/mesh")
        if mesh is None:
            continue
        origin = visual.find("origin")
        offset = np.eye(4)
        if origin is not None:
            rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
            offset[:3, :3] = euler2mat(*rpy, axes="sxyz")
            offset[:3, 3] = [float(v) for v in origin.get("xyz", "0 0 0").split()]
        loaded = trimesh.load(urdf.parent / mesh.get("filename"))
        geometries = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
        parts[link.get("name")] = tuple(
            _simplified(np.asarray(g.vertices, float) @ offset[:3, :3].T + offset[:3, 3],
                        np.asarray(g.faces, np.int32), _colour(g))
            for g in geometries
        )  # fmt: skip
    return parts


def _simplified(vertices: np.ndarray, faces: np.ndarray, colour, voxel: float = 0.005) -> Part:
    """A part with its vertices clustered on a ``voxel`` grid: a third of the faces, same look.

    (Ray casting spends most of its time building its BVH, which grows with the faces; quadric
    decimation of these open glTF shells leaves holes, vertex clustering does not.)
    """
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces)
    )
    mesh = mesh.simplify_vertex_clustering(voxel)
    return Part(np.asarray(mesh.vertices), np.asarray(mesh.triangles, np.int32), colour)


def _colour(mesh: trimesh.Trimesh) -> tuple[float, float, float]:
    """A glTF part's base colour (the Panda's white shells and black joints), else grey."""
    material = getattr(mesh.visual, "material", None)
    factor = getattr(material, "baseColorFactor", None)
    if factor is not None:
        rgb = np.asarray(factor[:3], float)
        return tuple(float(c) for c in (rgb / 255.0 if rgb.max() > 1 else rgb))
    return (0.8, 0.8, 0.8)


def scene_parts(scene: SceneSpec, snapshot: Snapshot, *, arm: bool = True) -> list[Part]:
    """Everything a snapshot shows, in the world frame: table, objects and (``arm``) the Panda."""
    out = [_table(scene, snapshot)]
    for i, obj in enumerate(scene.objects):
        pose = snapshot.objects.get(obj.name, obj.initial_pose.as_array())
        m = pose_to_matrix(pose)
        verts = np.asarray(obj.visual.vertices, float) @ m[:3, :3].T + m[:3, 3]
        out.append(Part(verts, np.asarray(obj.visual.faces, np.int32), _PALETTE[i % 8]))
    if arm:
        for name, pose in snapshot.links.items():
            m = pose_to_matrix(pose)
            for part in panda_parts().get(name, ()):
                out.append(Part(part.vertices @ m[:3, :3].T + m[:3, 3], part.faces, part.colour))
    return out


def _table(scene: SceneSpec, snapshot: Snapshot) -> Part:
    """The table top as a slab around everything in the snapshot."""
    points = [p[:2] for p in snapshot.objects.values()] + [p[:2] for p in snapshot.links.values()]
    centre = np.mean(points, axis=0) if points else np.zeros(2)
    half = np.array([0.9, 0.9])
    if scene.table.size is not None:  # a box table: its own extent
        half = np.asarray(scene.table.size[:2], float) / 2
        centre = np.zeros(2)
    box = trimesh.creation.box((2 * half[0], 2 * half[1], 0.02))
    box.apply_translation([centre[0], centre[1], scene.table.top_z - 0.01])
    return Part(np.asarray(box.vertices, float), np.asarray(box.faces, np.int32), _TABLE)


def render(parts: Sequence[Part], camera: Camera) -> np.ndarray:
    """Ray-cast coloured meshes: ``(H, W, 3)`` uint8, Lambert-shaded under a headlight."""
    rc = o3d.t.geometry.RaycastingScene()
    colours = []
    for part in parts:
        rc.add_triangles(
            o3d.core.Tensor(part.vertices.astype(np.float32)),
            o3d.core.Tensor(part.faces.astype(np.uint32)),
        )
        colours.append(part.colour)
    rays = camera.rays()
    hit = rc.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6).astype(np.float32)))
    ids = hit["geometry_ids"].numpy().astype(np.int64)
    normals = hit["primitive_normals"].numpy()
    found = np.isfinite(hit["t_hit"].numpy())
    directions = rays.reshape(-1, 6)[:, 3:]
    # light from above the camera: faces towards it bright, grazing ones dark (two-sided)
    light = -directions + np.array([0.0, 0.0, 0.6])
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    lambert = np.abs(np.sum(normals * light, axis=1))
    palette = np.asarray(colours + [_BACKGROUND], float)
    rgb = palette[np.where(found, ids, len(colours))]
    shade = np.where(found, _AMBIENT + (1 - _AMBIENT) * lambert, 1.0)
    image = np.clip(rgb * shade[:, None], 0.0, 1.0)
    return (image.reshape(camera.height, camera.width, 3) * 255).astype(np.uint8)


def frame_camera(
    scene: SceneSpec,
    snapshots: Sequence[Snapshot],
    base_pose: np.ndarray,
    width: int = 480,
    height: int = 360,
    fov: float = 45.0,
) -> Camera:
    """A camera beside the robot that sees its base, every object and every link position.

    It looks from the robot's left (perpendicular to the line from the base to the objects, so
    the arm does not hide them), 35 degrees down, at the centre of the objects' bounding boxes
    and the links' origins, from just far enough for all of them to lie inside the image with
    a 15 % margin. Objects that fell off the table are left out.
    """
    corners = []
    for obj in scene.objects:
        low, high = obj.visual.bounds
        box = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1])
                        for z in (low[2], high[2])])  # fmt: skip
        for snap in snapshots[:: max(1, len(snapshots) // 20)] + [snapshots[-1]]:
            pose = snap.objects.get(obj.name)
            if pose is not None and pose[2] > scene.table.top_z - 0.05:
                m = pose_to_matrix(pose)
                corners.append(box @ m[:3, :3].T + m[:3, 3])
    objects = np.vstack(corners) if corners else np.zeros((0, 3))
    links = np.array([p[:3] for s in snapshots for p in s.links.values()]).reshape(-1, 3)
    points = np.vstack([objects, links, np.asarray(base_pose[:3])[None]])
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    reach = (objects[:, :2].mean(axis=0) if len(objects) else centre[:2]) - base_pose[:2]
    side = np.array([-reach[1], reach[0]]) / max(float(np.linalg.norm(reach)), 1e-9)
    elevation = math.radians(35.0)
    back = np.array([*(side * math.cos(elevation)), math.sin(elevation)])  # eye - centre
    forward = -back
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan_v = math.tan(math.radians(fov) / 2) / 1.15
    tan_h = tan_v * width / height
    offsets = points - centre
    # a point at offset o lies d + o.forward in front of the eye: inside the image when
    # |o.right| <= (d + o.forward) tan_h, and likewise up
    need = -(offsets @ forward) + np.maximum(
        np.abs(offsets @ right) / tan_h, np.abs(offsets @ up) / tan_v
    )
    distance = max(float(need.max()), 0.3) + 0.1  # clear of the nearest points too
    return Camera(tuple(centre + distance * back), tuple(centre), width, height, fov)


def key_snapshots(snapshots: Sequence[Snapshot], names: Sequence[str]) -> list[tuple[str, int]]:
    """Captions and indices of the key snapshots: the start, each object's key segments, the end.

    Args:
        snapshots: In recording order; segment ends have ``label`` set to the segment's name.
        names: The objects in the order they were executed (each begins with an approach).
    """
    keys = [("start", 0)] if snapshots else []
    obj = -1
    for i, snap in enumerate(snapshots):
        if snap.label == "approach":
            obj += 1
        if snap.label in KEY_SEGMENTS and 0 <= obj < len(names):
            keys.append((f"{names[obj]}: {KEY_SEGMENTS[snap.label]}", i))
    if len(snapshots) > 1:
        keys.append(("end", len(snapshots) - 1))
    return keys


def write_pictures(
    folder: str | Path,
    scene: SceneSpec,
    snapshots: Sequence[Snapshot],
    names: Sequence[str],
    base_pose: np.ndarray,
    *,
    gif: bool = True,
    gif_frames: int = 24,
) -> list[Path]:
    """Write the key frames (PNG), a grid of them (``execution.png``) and ``execution.gif``.

    Args:
        folder: Where to write (created).
        scene: The scene executed.
        snapshots: The sim driver's :meth:`~robot.drivers.sim.SimDriver.snapshots`.
        names: The objects in the order they were executed.
        base_pose: The robot base pose (frames the camera).
        gif: Also write an animation of (at most ``gif_frames``) snapshots.
        gif_frames: Frames of the animation.

    Returns:
        The files written (none without snapshots).
    """
    if not snapshots:
        return []
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    camera = frame_camera(scene, snapshots, base_pose)
    written, tiles = [], []
    for k, (caption, i) in enumerate(key_snapshots(snapshots, names)):
        image = _captioned(render(scene_parts(scene, snapshots[i]), camera), caption)
        slug = caption.replace(": ", "_").replace(" ", "_")
        path = folder / f"{k:02d}_{slug}.png"
        image.save(path)
        written.append(path)
        tiles.append(image)
    grid = folder / "execution.png"
    _grid(tiles).save(grid)
    written.append(grid)
    if gif and len(snapshots) > 1:
        small = Camera(camera.eye, camera.target, 320, 240, camera.fov)
        pick = np.unique(np.linspace(0, len(snapshots) - 1, gif_frames).round().astype(int))
        frames = [Image.fromarray(render(scene_parts(scene, snapshots[i]), small)) for i in pick]
        path = folder / "execution.gif"
        frames[0].save(path, save_all=True, append_images=frames[1:], duration=150, loop=0)
        written.append(path)
    return written


def _captioned(image: np.ndarray, caption: str) -> Image.Image:
    out = Image.fromarray(image)
    ImageDraw.Draw(out).text((8, 6), caption, fill=(20, 20, 20))
    return out


def _grid(tiles: Sequence[Image.Image], columns: int = 4) -> Image.Image:
    w, h = tiles[0].size
    rows = -(-len(tiles) // columns)
    sheet = Image.new("RGB", (columns * w, rows * h), (255, 255, 255))
    for k, tile in enumerate(tiles):
        sheet.paste(tile, ((k % columns) * w, (k // columns) * h))
    return sheet
