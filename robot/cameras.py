"""A simulated depth camera over a scene: what the executor's perception sees of the world.

:class:`SimCamera` ray-casts an RGB-D frame of a scene's table and objects, each object where a
pose source says it is now (a driver's ``object_pose``, or ``world_pose`` for the true bodies
of a :class:`~simify_scene.correspondence.SceneCorrespondence`), from a fixed camera
(:func:`scene_camera`, across the table from the arm), and applies a depth sensor's noise. The
arm is not drawn. Every object gets its own colour, as real objects differ in colour: the
project's segmenter splits touching objects by their colours
(:func:`real2sim.segmentation.geometric.split_by_color`).

The executor takes its looks through :class:`robot.camera_sources.Camera`;
:class:`robot.camera_sources.RenderedCamera` puts a :class:`SimCamera` behind that interface.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import trimesh

from real2sim.depth_noise import DepthNoise
from real2sim.frames import Intrinsics, RGBDFrame, look_at
from real2sim.rgbd_renderer import render
from real2sim.ycb_scenes import OBJECT_COLORS, TABLE_COLOR
from simify_scene.geometry import pose_to_matrix
from simify_scene.scene_format import SceneSpec

#: A D435-like colour-aligned depth camera at 640 x 480 (about 69 x 54 degrees).
D435_INTRINSICS = Intrinsics(fx=615.0, fy=615.0, cx=320.0, cy=240.0, width=640, height=480)
#: The Panda as the rendered camera draws it (white and grey, as the arm is).
ARM_COLOR = (0.86, 0.87, 0.88)
CAMERA_HEIGHT = 0.55  # m above the table top
CAMERA_STANDOFF = 0.45  # m beyond the farthest pick or place, horizontally, away from the arm
#: The depth sensor's noise (Nguyen et al.'s model, see :mod:`real2sim.depth_noise`).
SENSOR_NOISE = DepthNoise()
#: Object colours by position in the scene (saturated, far from the table's grey-brown and from
#: each other, so the segmenter's colour split has something to work with).
OBJECT_PALETTE = (
    (0.85, 0.20, 0.15),
    (0.15, 0.45, 0.85),
    (0.95, 0.80, 0.10),
    (0.25, 0.70, 0.30),
    (0.60, 0.30, 0.75),
    (0.95, 0.50, 0.10),
    (0.15, 0.75, 0.75),
    (0.85, 0.30, 0.60),
)


def scene_camera(targets: np.ndarray, base_pose: np.ndarray, table_z: float) -> np.ndarray:
    """A fixed camera across the table from the arm, looking at the picks and places.

    Args:
        targets: ``(N, 3)`` world points the camera must see (the objects' picks and goals).
        base_pose: ``(7,)`` the robot base: the camera stands on the far side of the targets,
            where the arm does not come between it and the objects.
        table_z: Height of the table top.

    Returns:
        ``(4, 4)`` world_from_camera, OpenCV axes.
    """
    targets = np.asarray(targets, dtype=np.float64)
    centre = targets.mean(axis=0)
    away = centre[:2] - np.asarray(base_pose[:2], dtype=np.float64)
    away = away / max(float(np.linalg.norm(away)), 1e-9)
    reach = float(np.max((targets[:, :2] - centre[:2]) @ away))
    eye = np.array([*(centre[:2] + away * (max(reach, 0.0) + CAMERA_STANDOFF)), 0.0])
    eye[2] = table_z + CAMERA_HEIGHT
    return look_at(eye, [centre[0], centre[1], table_z + 0.05])


def default_camera_pose(
    scene: SceneSpec, goals: dict[str, np.ndarray], base_pose: np.ndarray
) -> np.ndarray:
    """The rendered camera's default pose: :func:`scene_camera` over every pick and goal.

    Args:
        scene: The plan's scene (its movable objects' initial poses are the picks).
        goals: The goal pose ``(7,)`` of each planned object.
        base_pose: ``(7,)`` where the arm stands.

    Returns:
        ``(4, 4)`` world_from_camera, OpenCV axes.
    """
    targets = [o.initial_pose.as_array()[:3] for o in scene.movable]
    targets += [np.asarray(g, dtype=np.float64)[:3] for g in goals.values()]
    return scene_camera(np.array(targets), base_pose, scene.table.top_z)


def object_colors(scene: SceneSpec) -> list[tuple[float, float, float]]:
    """One colour per object of ``scene``: a YCB scan's own, else the palette's by position."""
    return [
        OBJECT_COLORS.get(obj.name, OBJECT_PALETTE[k % len(OBJECT_PALETTE)])
        for k, obj in enumerate(scene.objects)
    ]


class SimCamera:
    """A fixed RGB-D camera over a scene whose objects stand where ``poses`` says.

    Args:
        scene: The scene drawn (its table and every object's visual mesh).
        poses: The current pose ``[x, y, z, qw, qx, qy, qz]`` of an object of ``scene``.
        camera_pose: ``(4, 4)`` world_from_camera, OpenCV axes (see :func:`scene_camera`).
        intrinsics: The camera (default a D435 at 640 x 480).
        depth_noise: The sensor's noise; None for exact depth.
        seed: Seed of the depth noise; every capture draws fresh noise from it.
        arm: The arm's links' world poses now (``link name -> (7,)``, e.g. the sim driver's
            ``link_poses``): the Panda is drawn too, over what it hides (the hand over the
            object it holds), as a real camera sees it; None: no arm.
    """

    def __init__(
        self,
        scene: SceneSpec,
        poses: Callable[[str], np.ndarray],
        camera_pose: np.ndarray,
        intrinsics: Intrinsics = D435_INTRINSICS,
        depth_noise: DepthNoise | None = SENSOR_NOISE,
        seed: int = 0,
        arm: Callable[[], dict[str, np.ndarray]] | None = None,
    ):
        self.scene = scene
        self.poses = poses
        self.arm = arm
        self.camera_pose = np.asarray(camera_pose, dtype=np.float64)
        self.intrinsics = intrinsics
        self.depth_noise = depth_noise
        self.rng = np.random.default_rng(seed)
        self.colors = [TABLE_COLOR, *object_colors(scene)]

    def capture(self) -> tuple[RGBDFrame, np.ndarray]:
        """A frame of the scene as it is now, and the renderer's instance image.

        Returns:
            The (noisy) frame, with ``camera_pose`` set so ``frame.points_world`` works, and
            ``(H, W)`` int ids: -1 nothing (or the arm), 0 the table, ``k``
            ``scene.objects[k - 1]``.
        """
        now = {o.name: np.asarray(self.poses(o.name), dtype=np.float64) for o in self.scene.objects}
        meshes = [table_mesh(self.scene, now)]
        for obj in self.scene.objects:
            meshes.append(obj.visual.copy().apply_transform(pose_to_matrix(now[obj.name])))
        links = arm_meshes(self.arm()) if self.arm is not None else []
        colors = [*self.colors, *[ARM_COLOR] * len(links)]
        rendered = render([*meshes, *links], self.intrinsics, self.camera_pose, colors=colors)
        frame = rendered.frame
        if self.depth_noise is not None:
            frame = self.depth_noise.apply(frame, self.rng, rendered.normals)
        instance = rendered.instance
        if links:
            instance = np.where(instance >= len(meshes), -1, instance)  # the arm is no object
        return frame, instance


def arm_meshes(link_poses: dict[str, np.ndarray]) -> list[trimesh.Trimesh]:
    """The Panda's visual meshes at ``link_poses`` (world frame), one per link drawn."""
    out = []
    for name, pose in link_poses.items():
        mesh = _link_mesh(name)
        if mesh is not None:
            out.append(mesh.copy().apply_transform(pose_to_matrix(np.asarray(pose, float))))
    return out


@functools.cache
def _link_mesh(name: str) -> trimesh.Trimesh | None:
    """One link's visual parts as one mesh, link frame (None: a link with no visual)."""
    from robot.execution_pictures import panda_parts

    parts = panda_parts().get(name, ())
    if not parts:
        return None
    return trimesh.util.concatenate(
        [trimesh.Trimesh(p.vertices, p.faces, process=False) for p in parts]
    )


def table_mesh(scene: SceneSpec, poses: dict[str, np.ndarray]) -> trimesh.Trimesh:
    """The table top as a 2 cm slab: its own size, or 1.8 m around the objects (a plane)."""
    centre, size = np.zeros(2), np.array([1.8, 1.8])
    if scene.table.size is not None:
        size = np.asarray(scene.table.size[:2], dtype=np.float64)
    else:
        centre = np.mean([p[:2] for p in poses.values()], axis=0)
    box = trimesh.creation.box((size[0], size[1], 0.02))
    box.apply_translation([centre[0], centre[1], scene.table.top_z - 0.01])
    return box
