"""What the executor perceives of an object's pose: the driver's, optionally with pose noise.

A real arm gets object poses from a pose estimate, which is off by about as much as the
placement noise a plan's expected score averages over (``plan.json``'s ``placement_noise``).
:class:`NoisyPoses` models that: each time a pose is perceived it is perturbed by Gaussian noise
— a position offset with ``position_std`` per axis (m) and a world-frame rotation vector with
``rotation_std`` per axis (rad), applied as the optimiser applies its placement noise
(:func:`simify_scene.geometry.perturb_poses`) — from a seeded generator, so a run replays
exactly. The driver, and the simulation behind it, keep the true poses.

:class:`RegisteredPoses` runs the real pipeline's pose estimate instead: a depth frame of the
simulated scene from a fixed camera, with a depth sensor's noise, and ICP of each object's mesh
onto its points. Its error is whatever the registration's is (the executor measures it against
the driver's poses: ``ObjectOutcome.perception_error``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import open3d as o3d
import trimesh

from real2sim.depth_noise import DepthNoise
from real2sim.frames import Intrinsics, RGBDFrame, look_at
from real2sim.registration import register
from real2sim.rgbd_renderer import render
from simify_scene.geometry import (
    matrix_to_pose,
    parse_noise_stds,
    perturb_poses,
    pose_to_matrix,
    transform_points,
)
from simify_scene.scene_format import SceneSpec


def plan_noise(plan: dict[str, Any]) -> tuple[float, float]:
    """The plan's placement noise ``(position_std m, rotation_std rad)``."""
    noise = plan["placement_noise"]
    return float(noise["position_std"]), float(noise["rotation_std"])


def parse_perception_noise(text: str | None, plan: dict[str, Any]) -> tuple[float, float] | None:
    """``--perception-noise``: None/``off`` (off), ``plan`` or ``POS_STD,ROT_STD`` (m, rad)."""
    if text is None or text.strip().lower() in ("", "off", "none"):
        return None
    if text.strip().lower() == "plan":
        return plan_noise(plan)
    return parse_noise_stds(text, "--perception-noise", "'plan' or POS_STD,ROT_STD")


class NoisyPoses:
    """A pose source: ``source(name)``'s pose plus Gaussian pose-estimate noise, seeded.

    Args:
        source: The true pose of an object, ``[x, y, z, qw, qx, qy, qz]`` (a driver's
            ``object_pose``).
        position_std: Std of the position error per axis (m).
        rotation_std: Std of the rotation error per axis (rad, a world-frame rotation vector).
        seed: Seed of the noise; every call draws fresh noise from it.
    """

    def __init__(
        self,
        source: Callable[[str], np.ndarray],
        position_std: float,
        rotation_std: float,
        seed: int = 0,
    ):
        self.source = source
        self.position_std = float(position_std)
        self.rotation_std = float(rotation_std)
        self.rng = np.random.default_rng(seed)

    def __call__(self, name: str) -> np.ndarray:
        """The perceived pose ``[x, y, z, qw, qx, qy, qz]`` of ``name`` (fresh noise)."""
        noise = self.rng.standard_normal(6)
        noise[:3] *= self.position_std
        noise[3:] *= self.rotation_std
        pose = perturb_poses(self.source(name), noise)
        pose[3:] /= np.linalg.norm(pose[3:])
        return pose


#: A D435-like colour-aligned depth camera at 640 x 480 (about 69 x 54 degrees).
D435_INTRINSICS = Intrinsics(fx=615.0, fy=615.0, cx=320.0, cy=240.0, width=640, height=480)
CAMERA_HEIGHT = 0.55  # m above the table top
CAMERA_STANDOFF = 0.45  # m beyond the farthest pick or place, horizontally, away from the arm
#: The depth sensor's noise (Nguyen et al.'s model, see :mod:`real2sim.depth_noise`).
SENSOR_NOISE = DepthNoise()
MIN_POINTS = 50  # an object seen by fewer pixels keeps its last estimate
# A fit from the last estimate is searched for again from every side down when it leaves more
# than 2 % of the points out (1 cm away), or when its inliers lie farther from the mesh on
# average than the sensor's depth noise (1.2-1.9 mm over 0.5-1 m): a local minimum (a tape roll
# shifted by a centimetre fitted 99.8 % of its points at 2.9 mm RMS; the true pose, 1.2 mm).
REFIT_BELOW = 0.98
REFIT_RMSE = 0.002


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


def pose_surface_error(mesh: trimesh.Trimesh, estimate: np.ndarray, truth: np.ndarray) -> float:
    """ADD-S: mean distance from the mesh's points at ``estimate`` to its surface at ``truth``.

    Symmetric shapes score 0 for any pose that looks the same (a box turned half a turn),
    which a grasp or a placement cannot tell apart either (Hinterstoisser et al., 2012).
    """
    points = np.asarray(trimesh.sample.sample_surface(mesh, 1000, seed=0)[0])
    at_estimate = transform_points(np.asarray(estimate, dtype=np.float64), points)
    surface = o3d.t.geometry.RaycastingScene()
    moved = mesh.copy().apply_transform(pose_to_matrix(np.asarray(truth, dtype=np.float64)))
    surface.add_triangles(
        o3d.core.Tensor(np.asarray(moved.vertices, dtype=np.float32)),
        o3d.core.Tensor(np.asarray(moved.faces, dtype=np.uint32)),
    )
    distance = surface.compute_distance(o3d.core.Tensor(at_estimate.astype(np.float32)))
    return float(distance.numpy().mean())


class RegisteredPoses:
    """Poses as the real pipeline estimates them: a depth frame of the scene, registered by ICP.

    Each :meth:`look` ray-casts a depth frame of the scene as it truly is (the objects at the
    ``source``'s poses and the table; the arm is not drawn) from a fixed camera, applies the
    depth sensor's noise (:class:`real2sim.depth_noise.DepthNoise`), and then each object's
    pose is found by registering its complete mesh onto its pixels' points
    (:func:`real2sim.registration.register`, as ``examples/execute_real.py`` does with a real
    frame), starting from where the object was last estimated to be: the scene's pose at first,
    the goal once the executor has placed it (:meth:`expect`); where that fits badly (fewer
    than :data:`REFIT_BELOW` of the points, or an RMS above :data:`REFIT_RMSE`: the object fell
    over, or ICP found a local minimum), from each of its sides down at the points' centre as
    well, and the best fit wins. The pixels of each object are
    known from the renderer (in a real frame a segmenter finds them). An object seen by fewer
    than :data:`MIN_POINTS` pixels keeps its last estimate.

    Args:
        scene: The scene (its meshes and table).
        source: The true pose of an object (a driver's ``object_pose``).
        camera_pose: ``(4, 4)`` world_from_camera, OpenCV axes (see :func:`scene_camera`).
        intrinsics: The camera (default a D435 at 640 x 480).
        depth_noise: The sensor's noise; None for exact depth.
        seed: Seed of the depth noise and of the registration's sampling.

    Attributes:
        looks: Per estimate: ``name``, ``points`` (pixels seen) and ``fitness`` (NaN where
            too few pixels were seen to register).
    """

    def __init__(
        self,
        scene: SceneSpec,
        source: Callable[[str], np.ndarray],
        camera_pose: np.ndarray,
        intrinsics: Intrinsics = D435_INTRINSICS,
        depth_noise: DepthNoise | None = SENSOR_NOISE,
        seed: int = 0,
    ):
        self.scene = scene
        self.source = source
        self.camera_pose = np.asarray(camera_pose, dtype=np.float64)
        self.intrinsics = intrinsics
        self.depth_noise = depth_noise
        self.seed = int(seed)
        self.rng = np.random.default_rng(seed)
        self.looks: list[dict[str, Any]] = []
        self._prior = {o.name: o.initial_pose.as_array() for o in scene.objects}
        self._frame: RGBDFrame | None = None
        self._instance: np.ndarray | None = None
        self._estimates: dict[str, np.ndarray] = {}

    def look(self) -> None:
        """Take a new frame: the next poses are estimated from it."""
        truth = {o.name: self.source(o.name) for o in self.scene.objects}
        meshes = [_table_mesh(self.scene, truth)]
        for obj in self.scene.objects:
            meshes.append(obj.visual.copy().apply_transform(pose_to_matrix(truth[obj.name])))
        rendered = render(meshes, self.intrinsics, self.camera_pose)
        frame = rendered.frame
        if self.depth_noise is not None:
            frame = self.depth_noise.apply(frame, self.rng, rendered.normals)
        self._frame, self._instance = frame, rendered.instance
        self._estimates = {}

    def expect(self, name: str, pose: np.ndarray) -> None:
        """Where ``name`` should be now (e.g. its goal after a placement): the next start."""
        self._prior[name] = np.asarray(pose, dtype=np.float64).copy()

    def __call__(self, name: str) -> np.ndarray:
        """The estimated pose ``[x, y, z, qw, qx, qy, qz]`` of ``name`` in the last frame."""
        if self._frame is None:
            self.look()
        if name in self._estimates:
            return self._estimates[name].copy()
        obj = self.scene.object(name)
        index = 1 + [o.name for o in self.scene.objects].index(name)  # 0 is the table
        points = self._frame.points_world(self._instance == index)
        prior = self._prior[name]
        estimate, fitness = prior.copy(), float("nan")
        if len(points) >= MIN_POINTS:
            fit = self._register(obj.visual, points, prior)
            estimate, fitness = matrix_to_pose(fit.transform), fit.fitness
        self.looks.append({"name": name, "points": int(len(points)), "fitness": fitness})
        self._prior[name] = estimate
        self._estimates[name] = estimate
        return estimate.copy()

    def _register(self, mesh: trimesh.Trimesh, points: np.ndarray, prior: np.ndarray):
        """ICP from the last estimate; if it fits badly, from every side down (a fallen object)."""
        best = register(mesh, points, initial=pose_to_matrix(prior), yaw_starts=4, seed=self.seed)
        if best.fitness >= REFIT_BELOW and best.inlier_rmse <= REFIT_RMSE:
            return best
        centre = points.mean(axis=0)
        for side in _SIDES_DOWN:
            start = np.eye(4)
            start[:3, :3] = side
            start[:3, 3] = centre - side @ np.asarray(mesh.bounds.mean(axis=0))
            fit = register(mesh, points, initial=start, yaw_starts=4, seed=self.seed)
            if _fit_key(fit) > _fit_key(best):
                best = fit
        return best


def _fit_key(fit) -> tuple[float, float]:
    return round(fit.fitness, 2), -fit.inlier_rmse  # near-equal fitness: the tighter fit wins


def _rotation(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(angle, axis)[:3, :3]


#: The six orientations that put one of the mesh's faces (+-x, +-y, +-z) down.
_SIDES_DOWN = [_rotation((1, 0, 0), a) for a in (0.0, np.pi / 2, np.pi, -np.pi / 2)] + [
    _rotation((0, 1, 0), a) for a in (np.pi / 2, -np.pi / 2)
]


def _table_mesh(scene: SceneSpec, poses: dict[str, np.ndarray]) -> trimesh.Trimesh:
    """The table top as a 2 cm slab: its own size, or 1.8 m around the objects (a plane)."""
    centre, size = np.zeros(2), np.array([1.8, 1.8])
    if scene.table.size is not None:
        size = np.asarray(scene.table.size[:2], dtype=np.float64)
    else:
        centre = np.mean([p[:2] for p in poses.values()], axis=0)
    box = trimesh.creation.box((size[0], size[1], 0.02))
    box.apply_translation([centre[0], centre[1], scene.table.top_z - 0.01])
    return box
