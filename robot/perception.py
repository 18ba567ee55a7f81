"""What the executor perceives of an object's pose: the driver's, optionally with pose noise.

A real arm gets object poses from a pose estimate, which is off by about as much as the
placement noise a plan's expected score averages over (``plan.json``'s ``placement_noise``).
:class:`NoisyPoses` models that: each time a pose is perceived it is perturbed by Gaussian noise
— a position offset with ``position_std`` per axis (m) and a world-frame rotation vector with
``rotation_std`` per axis (rad), applied as the optimiser applies its placement noise
(:func:`simify_scene.geometry.perturb_poses`) — from a seeded generator, so a run replays
exactly. The driver, and the simulation behind it, keep the true poses.

:class:`RegisteredPoses` runs the real pipeline's pose estimate instead: a depth frame from a
camera (:class:`robot.camera_sources.Camera`: a RealSense, saved captures, or the rendered
camera with a depth sensor's noise), and ICP of each object's mesh onto its points. The points
of an object are the renderer's (its instance ids: exact masks, a rendered camera only) or the
project's segmenter's (:func:`assign_segments`: what a real camera gives). Its error is
whatever the registration's is (in simulation the executor measures it against the driver's
poses: ``ObjectOutcome.perception_error``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import trimesh

from real2sim.frames import Real2SimError, RGBDFrame
from real2sim.registration import register
from real2sim.segmentation import make_segmenter
from robot.camera_sources import Camera, RenderedCamera
from robot.cameras import SimCamera
from robot.segment_assignment import MIN_POINTS, assign_segments, distance_to, floating
from robot.self_filter import without_arm
from simify_scene.geometry import (
    matrix_to_pose,
    parse_noise_stds,
    perturb_poses,
    pose_to_matrix,
    transform_points,
)
from simify_scene.scene_format import ObjectSpec, SceneSpec

# A fit from the last estimate is searched for again from every side down when it leaves more
# than 2 % of the points out (1 cm away), or when its inliers lie farther from the mesh on
# average than the sensor's depth noise (1.2-1.9 mm over 0.5-1 m): a local minimum (a tape roll
# shifted by a centimetre fitted 99.8 % of its points at 2.9 mm RMS; the true pose, 1.2 mm).
REFIT_BELOW = 0.98
REFIT_RMSE = 0.002
#: Where an object's pixels come from: the renderer's instance ids, or the segmenter's masks.
MASKS = ("renderer", "segmenter")
TABLE_CLEARANCE = 0.002  # m: points lower above the table top cannot be told from it
#: The executor's looks with an object in the hand (in the air, held: not fallen).
HOLDING = ("lift", "place")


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


def nearest_equivalent(
    mesh: trimesh.Trimesh, pose: np.ndarray, reference: np.ndarray, seed: int = 0
) -> np.ndarray:
    """``(7,)`` the pose nearest ``reference`` that puts ``mesh`` where ``pose`` puts it.

    A registration of a symmetric object may land on any of its twins (a cube's quarter turns,
    a can's every turn about its axis): ICP from ``reference`` onto the surface at ``pose``
    finds the twin nearest it, so a difference between the two is one of where the object is,
    not of which frame the registration chose.
    """
    points, _ = trimesh.sample.sample_surface(mesh, 2000, seed=seed)
    at = pose_to_matrix(np.asarray(pose, dtype=float))
    world = points @ at[:3, :3].T + at[:3, 3]
    start = pose_to_matrix(np.asarray(reference, dtype=float))
    fit = register(mesh, world, initial=start, yaw_starts=1, seed=seed)
    return matrix_to_pose(fit.transform)


def pose_surface_error(mesh: trimesh.Trimesh, estimate: np.ndarray, truth: np.ndarray) -> float:
    """ADD-S: mean distance from the mesh's points at ``estimate`` to its surface at ``truth``.

    Symmetric shapes score 0 for any pose that looks the same (a box turned half a turn),
    which a grasp or a placement cannot tell apart either (Hinterstoisser et al., 2012).
    """
    points = np.asarray(trimesh.sample.sample_surface(mesh, 1000, seed=0)[0])
    at_estimate = transform_points(np.asarray(estimate, dtype=np.float64), points)
    moved = mesh.copy().apply_transform(pose_to_matrix(np.asarray(truth, dtype=np.float64)))
    return float(distance_to(moved)(at_estimate).mean())


class RegisteredPoses:
    """Poses as the real pipeline estimates them: a depth frame of the scene, registered by ICP.

    Each :meth:`look` captures a frame with the camera (a :class:`~robot.camera_sources.Camera`:
    a real one, saved captures, or a :class:`~robot.camera_sources.RenderedCamera` of the world
    as it truly is, which may be another scene than the executor's, with the depth sensor's
    noise and no arm drawn), and then each object's pose is found by registering its complete
    mesh onto its points (:func:`real2sim.registration.register`), starting from where the
    object was last estimated to be: the scene's pose at first, then where the executor says
    it should be (:meth:`expect`: the goal once placed, the hand's carry after a lift); where
    that fits badly (fewer than :data:`REFIT_BELOW` of the points, or an RMS above
    :data:`REFIT_RMSE`: the object fell over, or ICP found a local minimum), from each of its
    sides down at the points' centre as well, and the best fit wins. An object seen by fewer
    than :data:`MIN_POINTS` points keeps its last estimate (:meth:`seen` says which).

    The points of an object are, with ``masks="renderer"``, its pixels in the renderer's
    instance image (exact masks; the camera must then be a rendered one drawing the executor's
    own scene), and with ``masks="segmenter"`` the segments that the project's segmenter
    (``make_segmenter("geometric")``) finds in the frame, given to the objects by
    :func:`assign_segments` from where each was last estimated. A frame the segmenter cannot
    use leaves every object at its last estimate.

    Args:
        scene: The executor's scene (its meshes are registered, its names are asked for).
        camera: The camera the frames come from (a bare :class:`~robot.cameras.SimCamera` is
            put behind :class:`~robot.camera_sources.RenderedCamera`).
        masks: ``"renderer"`` or ``"segmenter"`` (:data:`MASKS`).
        seed: Seed of the registration's sampling.

    Attributes:
        arm: The arm's link poses now (``name -> (7,)``, world; e.g. from the planner's
            kinematics at the arm's joints); each frame has the pixels that see the arm made
            invalid before it is segmented (:func:`robot.self_filter.without_arm`). None: the
            frames are used as they come.
        frames: Frames captured so far.
        looks: Per estimate: ``name``, ``look`` (the frame's number, from 1), ``purpose`` (what
            the look was for, as :meth:`look` was told), ``points`` (points registered),
            ``fitness`` and ``rmse`` (the registration's inlier RMS distance, m; both NaN where
            too few points were seen to register), ``segments`` (how many the segmenter found,
            0 where it failed; None with the renderer's masks), ``source`` (``"renderer"``, or
            how the segments were given: ``"segment"``, ``"split"``, ``"refound"``, ``""`` for
            none) and ``reason`` (why the segmenter gave nothing; empty otherwise).

    Raises:
        ValueError: An unknown ``masks``, or the renderer's masks of a camera that renders
            nothing, or of another scene than ``scene`` (its instance ids number the camera's
            objects, not these).
    """

    def __init__(
        self, scene: SceneSpec, camera: Camera | SimCamera, masks: str = "renderer", seed: int = 0
    ):
        if masks not in MASKS:
            raise ValueError(f"unknown masks {masks!r}; valid: {', '.join(MASKS)}")
        if isinstance(camera, SimCamera):
            camera = RenderedCamera.wrap(camera)
        if masks == "renderer":
            if not isinstance(camera, RenderedCamera):
                raise ValueError(
                    f"the renderer's masks come with rendered frames only, not {camera!r}'s:"
                    " use masks='segmenter'"
                )
            if not same_scene(camera.scene, scene):
                raise ValueError(
                    "the renderer's masks number the camera's objects (scene"
                    f" {camera.scene.name!r}), not the executor's (scene {scene.name!r}):"
                    " use masks='segmenter'"
                )
        self.scene, self.camera, self.masks = scene, camera, masks
        self.seed = int(seed)
        self.arm: Callable[[], dict[str, np.ndarray]] | None = None
        self.segmenter = make_segmenter("geometric") if masks == "segmenter" else None
        self.frames = 0
        self.looks: list[dict[str, Any]] = []
        self._purpose = ""
        self._prior = {o.name: o.initial_pose.as_array() for o in scene.objects}
        self._frame = None
        self._points: dict[str, np.ndarray] = {}
        self._sources: dict[str, str] = {}
        self._segments: int | None = None
        self._reason = ""
        self._estimates: dict[str, np.ndarray] = {}

    def look(self, purpose: str = "") -> None:
        """Take a new frame: the next poses are estimated from it.

        Args:
            purpose: What the look is for (e.g. ``"pick"``), recorded with its estimates.

        Raises:
            CameraError: The camera gave no frame (the estimates stay those of the last one).
        """
        frame = self.camera.capture()
        if self.arm is not None:
            frame = without_arm(frame, self.arm())
        self.frames += 1
        self._frame, self._estimates, self._purpose = frame, {}, purpose
        if self.masks == "renderer" and isinstance(self.camera, RenderedCamera):  # see __init__
            instance = self.camera.instance
            self._points = {
                o.name: frame.points_world(instance == k + 1)  # 0 is the table
                for k, o in enumerate(self.scene.objects)
            }
            self._sources = dict.fromkeys(self._points, "renderer")
        else:
            self._segment(frame)

    def _segment(self, frame: RGBDFrame) -> None:
        """The segmenter's segments of ``frame``, given to the objects (:func:`assign_segments`)."""
        self._segments, self._reason = 0, ""
        try:
            found = self.segmenter.segment([frame])
        except Real2SimError as exc:  # an unusable frame: every object keeps its estimate
            self._points, self._sources, self._reason = {}, {}, str(exc)
            return
        self._segments = len(found.objects)
        low = self.scene.table.top_z + TABLE_CLEARANCE
        clouds = [frame.points_world(o.masks[0]) for o in found.objects]
        clouds = [c[c[:, 2] > low] for c in clouds]
        aloft = self._assign(clouds)
        split = [n for n, source in self._sources.items() if source == "split"]
        if split:
            # A tower's segment is split by where its objects were believed to be; split it
            # again once each is registered on its share (a tape roll believed 1 cm off its
            # place on a box took a band of the box's top and fitted 5 mm off, ADD-S; split
            # again from there, 0.1 mm).
            for name in split:
                self._prior[name] = self._fit(name, self._points[name])[0]
            aloft = self._assign(clouds)
        for name, height in aloft.items():  # in the air and seen nowhere: it fell
            if len(self._points.get(name, ())) < MIN_POINTS:
                self._prior[name] = self._prior[name] - [0, 0, height, 0, 0, 0, 0]

    def _assign(self, clouds: list[np.ndarray]) -> dict[str, float]:
        """:func:`assign_segments` of ``clouds`` to the objects where they are believed to be;
        returns those believed in the air (:func:`floating`), none while one is in the hand.
        """
        placed = self._placed()
        held = self._purpose in HOLDING  # an object in the air there may be the one held
        aloft = {} if held else floating(placed, self.scene.table.top_z)
        self._points, self._sources = assign_segments(clouds, placed, aloft)
        return aloft

    def _placed(self) -> dict[str, trimesh.Trimesh]:
        """Every object's mesh where it is believed to be (its last estimate or expectation)."""
        return {
            o.name: o.visual.copy().apply_transform(pose_to_matrix(self._prior[o.name]))
            for o in self.scene.objects
        }

    def expect(self, name: str, pose: np.ndarray) -> None:
        """Where ``name`` should be now (e.g. its goal after a placement): the next start."""
        self._prior[name] = np.asarray(pose, dtype=np.float64).copy()

    def __call__(self, name: str) -> np.ndarray:
        """The estimated pose ``[x, y, z, qw, qx, qy, qz]`` of ``name`` in the last frame."""
        if self._frame is None:
            self.look()
        if name in self._estimates:
            return self._estimates[name].copy()
        self.scene.object(name)  # an unknown name is refused before anything is recorded
        points = self._points.get(name, np.empty((0, 3)))
        estimate, fitness, rmse = self._fit(name, points)
        self.looks.append(
            {
                "name": name,
                "look": self.frames,
                "purpose": self._purpose,
                "points": int(len(points)),
                "fitness": fitness,
                "rmse": rmse,
                "segments": self._segments,
                "source": self._sources.get(name, ""),
                "reason": self._reason,
            }
        )
        self._prior[name] = estimate
        self._estimates[name] = estimate
        return estimate.copy()

    def seen(self, name: str) -> bool:
        """Whether the last frame's estimate of ``name`` was registered (enough points)."""
        self(name)
        last = next(r for r in reversed(self.looks) if r["name"] == name)
        return bool(np.isfinite(last["fitness"]))

    def _fit(self, name: str, points: np.ndarray) -> tuple[np.ndarray, float, float]:
        """The pose registered on ``points``, its fitness and RMSE; too few: the prior, NaN."""
        prior = self._prior[name]
        if len(points) < MIN_POINTS:
            return prior.copy(), float("nan"), float("nan")
        obj = self.scene.object(name)
        fit = self._register(obj.visual, points, prior)
        pose = above_table(matrix_to_pose(fit.transform), obj, self.scene.table.top_z)
        return pose, fit.fitness, fit.inlier_rmse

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


def above_table(pose: np.ndarray, obj: ObjectSpec, table_z: float) -> np.ndarray:
    """``pose`` raised until ``obj`` is not inside the table, if it was.

    ICP slides a mesh along what its points do not pin down; a can seen mostly from the side
    came out 5 mm low, its top 5 mm under the real one, and the hand that descended to the
    grasp met the rim. No object rests inside the table.
    """
    lowest = float(transform_points(pose, obj.hull_vertices)[:, 2].min())
    if lowest >= table_z:
        return pose
    out = np.asarray(pose, dtype=np.float64).copy()
    out[2] += table_z - lowest
    return out


def same_scene(a: SceneSpec, b: SceneSpec) -> bool:
    """The same scene: one spec, or two loads of the same files (their content hash)."""
    return a is b or a.sha256 == b.sha256


def _fit_key(fit) -> tuple[float, float]:
    return round(fit.fitness, 2), -fit.inlier_rmse  # near-equal fitness: the tighter fit wins


def _rotation(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(angle, axis)[:3, :3]


#: The six orientations that put one of the mesh's faces (+-x, +-y, +-z) down.
_SIDES_DOWN = [_rotation((1, 0, 0), a) for a in (0.0, np.pi / 2, np.pi, -np.pi / 2)] + [
    _rotation((0, 1, 0), a) for a in (np.pi / 2, -np.pi / 2)
]
