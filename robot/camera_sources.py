"""Where the executor's looks come from: one :class:`Camera` interface, real or rendered.

A camera gives an RGB-D frame of the scene as it is now (:meth:`Camera.capture`), with
``camera_pose`` set in the world frame of the plan's scene (so ``frame.points_world`` works),
and releases what it holds on :meth:`Camera.close`. Three kinds:

* :class:`RealSenseCamera`: a live Intel RealSense (``pyrealsense2``, the optional extra
  ``realsense``), depth aligned to the colour image, intrinsics from the colour stream, the
  camera's pose from a ``camera_pose.json`` (``simify calibrate``).
* :class:`FolderCamera`: captures saved beforehand, one capture folder per look in the
  real2sim input format (:mod:`real2sim.inputs`), handed out in sorted order.
* :class:`RenderedCamera`: the simulated camera (:class:`robot.cameras.SimCamera`, with the
  depth sensor's noise) over a pose source, e.g. a simulation driver's world.

:func:`make_camera` builds one from the command line's ``--camera`` (``realsense``, ``sim`` or
a folder).
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from real2sim.depth_noise import DepthNoise
from real2sim.frames import Intrinsics, Real2SimError, RGBDFrame
from real2sim.inputs import load_input, read_camera_pose
from robot.cameras import D435_INTRINSICS, SENSOR_NOISE, SimCamera
from simify_scene.scene_format import SceneSpec

REALSENSE_HINT = "pip install 'simify[realsense]' (or pip install pyrealsense2)"
#: What ``--camera`` takes besides a folder of captures.
CAMERA_NAMES = ("realsense", "sim")
PoseSource = Callable[[str], np.ndarray]


class CameraError(RuntimeError):
    """A camera gave no frame (it ran out of captures, a capture is broken, the device failed)."""


class CameraUnavailable(CameraError):
    """A camera's optional dependency is missing; the message names the extra to install."""


@runtime_checkable
class Camera(Protocol):
    """What the executor needs of a camera."""

    def capture(self) -> RGBDFrame:
        """A frame of the scene now, ``camera_pose`` set (world frame).

        Raises:
            CameraError: No frame can be had.
        """

    def close(self) -> None:
        """Release the device (safe to call twice)."""


class RenderedCamera:
    """The simulated camera behind the :class:`Camera` interface.

    Each capture ray-casts the scene's objects where ``poses`` says they are now, with the depth
    sensor's noise (:class:`robot.cameras.SimCamera`), and keeps the renderer's instance ids
    (:attr:`instance`), which only a rendered frame has (``RegisteredPoses``'s renderer masks).

    Args:
        scene: The scene drawn.
        poses: The current pose ``[x, y, z, qw, qx, qy, qz]`` of each object of ``scene``.
        camera_pose: ``(4, 4)`` world_from_camera, OpenCV axes.
        intrinsics: The camera (default a D435 at 640 x 480).
        depth_noise: The sensor's noise; None for exact depth.
        seed: Seed of the depth noise.
        arm: The arm's link poses now (see :class:`~robot.cameras.SimCamera`); None: no arm.

    Attributes:
        renderer: The :class:`~robot.cameras.SimCamera` that draws the frames.
        instance: ``(H, W)`` ids of the last capture (-1 nothing, 0 the table, ``k`` object
            ``k - 1``), None before the first.
    """

    def __init__(
        self,
        scene: SceneSpec,
        poses: PoseSource,
        camera_pose: np.ndarray,
        intrinsics: Intrinsics = D435_INTRINSICS,
        depth_noise: DepthNoise | None = SENSOR_NOISE,
        seed: int = 0,
        arm: Callable[[], dict[str, np.ndarray]] | None = None,
    ):
        self.renderer = SimCamera(scene, poses, camera_pose, intrinsics, depth_noise, seed, arm)
        self.instance: np.ndarray | None = None

    @classmethod
    def wrap(cls, renderer: SimCamera) -> RenderedCamera:
        """A rendered camera over an existing :class:`~robot.cameras.SimCamera`."""
        camera = cls.__new__(cls)
        camera.renderer, camera.instance = renderer, None
        return camera

    @classmethod
    def of_world(
        cls, driver: Any, scene: SceneSpec, camera_pose: np.ndarray, **kwargs: Any
    ) -> RenderedCamera:
        """A rendered camera of what ``driver`` simulates (:func:`driver_world`), the arm
        drawn where the driver knows its links (``link_poses``: the sim and fake-franka
        drivers).
        """
        world, poses = driver_world(driver, scene)
        kwargs.setdefault("arm", getattr(driver, "link_poses", None))
        return cls(world, poses, camera_pose, **kwargs)

    @property
    def scene(self) -> SceneSpec:
        """The scene drawn (its objects number the instance ids)."""
        return self.renderer.scene

    def capture(self) -> RGBDFrame:
        """See :class:`Camera`."""
        frame, self.instance = self.renderer.capture()
        return frame

    def close(self) -> None:
        """See :class:`Camera` (nothing is held)."""

    def __repr__(self) -> str:
        return f"RenderedCamera(scene={self.scene.name!r})"


def driver_world(driver: Any, scene: SceneSpec) -> tuple[SceneSpec, PoseSource]:
    """The scene a driver simulates and how to read its bodies.

    A driver with ``world_pose`` (the sim driver) reads its simulated bodies: those of its
    ``world_scene`` (a reconstruction's true scene), else of ``scene``, the one it is started
    with. Any other driver answers for ``scene``'s objects at ``object_pose``.
    """
    if not hasattr(driver, "world_pose"):
        return scene, driver.object_pose
    world = getattr(driver, "world_scene", None)
    return (scene if world is None else world), driver.world_pose


class FolderCamera:
    """Captures saved beforehand: one capture folder per look, in sorted order.

    ``folder`` holds capture folders (``look_000/``, ``look_001/``, ...), each one view in the
    real2sim input format (``rgb.png``, ``depth.png`` or ``depth.npy``, ``intrinsics.json``,
    ``camera_pose.json``: :func:`real2sim.inputs.load_input`); a folder that is itself a
    capture is one look. The executor looks before every pick, after every lift and after every
    release, so a replay needs that many captures.

    Args:
        folder: The folder of captures.

    Raises:
        CameraError: ``folder`` is missing or holds no capture.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise CameraError(f"{self.folder}: no such folder of captures")
        if _is_capture(self.folder):
            self.captures = [self.folder]
        else:
            inside = (p for p in self.folder.iterdir() if p.is_dir())
            self.captures = sorted(p for p in inside if _is_capture(p))
        if not self.captures:
            raise CameraError(
                f"{self.folder}: no capture folders in it (each needs rgb.png, depth.png or"
                " depth.npy, intrinsics.json and camera_pose.json)"
            )
        self.taken = 0

    def capture(self) -> RGBDFrame:
        """The next capture (see :class:`Camera`).

        Raises:
            CameraError: Every capture was used, or the next one is unreadable, holds several
                views or no camera pose.
        """
        if self.taken >= len(self.captures):
            raise CameraError(
                f"{self.folder}: out of captures: all {len(self.captures)} were used (one per"
                " look: before every pick, after every lift and after every release)"
            )
        path = self.captures[self.taken]
        self.taken += 1
        try:
            frames = load_input(path)
        except Real2SimError as exc:
            raise CameraError(str(exc)) from exc
        if len(frames) != 1:
            raise CameraError(f"{path}: {len(frames)} views; a look is one view")
        if frames[0].camera_pose is None:
            raise CameraError(
                f"{path / 'camera_pose.json'}: missing: a look needs the camera's pose in the"
                " world frame"
            )
        return frames[0]

    def close(self) -> None:
        """See :class:`Camera` (nothing is held)."""

    def __repr__(self) -> str:
        return f"FolderCamera({str(self.folder)!r})"


def _is_capture(folder: Path) -> bool:
    """A capture folder: its own images, or ``view_*`` subfolders (real2sim's layouts)."""
    own = ("rgb.png", "rgb.jpg", "rgb.jpeg", "depth.png", "depth.npy")
    return any((folder / n).exists() for n in own) or any(folder.glob("view_*"))


def import_pyrealsense2() -> Any:
    """Import ``pyrealsense2`` or raise :class:`CameraUnavailable` naming the extra."""
    try:
        return importlib.import_module("pyrealsense2")
    except ImportError as exc:
        raise CameraUnavailable(
            f"the realsense camera needs the optional package pyrealsense2: {REALSENSE_HINT}"
        ) from exc


class RealSenseCamera:
    """A live Intel RealSense (D435 and kin): colour, and depth aligned to it.

    The streams start at construction (a missing device fails before the arm moves), and the
    first ``warmup`` frames are dropped while the auto-exposure settles. Each capture drops
    ``flush`` more, so that the look is of the scene now, not a frame buffered while the arm
    moved.

    Args:
        camera_pose: ``camera_pose.json`` (``{"world_from_camera": 4 x 4}``, the scene's world
            frame) or the ``(4, 4)`` matrix itself.
        width, height, fps: The streams' size and rate.
        warmup: Frames dropped after the start.
        flush: Frames dropped before each capture.

    Raises:
        CameraUnavailable: ``pyrealsense2`` is not installed.
        CameraError: The device did not start.
        Real2SimError: A missing or bad ``camera_pose.json``.
    """

    def __init__(
        self,
        camera_pose: str | os.PathLike | np.ndarray,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        warmup: int = 15,
        flush: int = 5,
    ):
        self._rs = rs = import_pyrealsense2()
        self.camera_pose = _camera_pose(camera_pose)
        self.flush = max(1, int(flush))
        self._pipeline: Any = None
        try:
            pipeline, config = rs.pipeline(), rs.config()
            config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
            config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
            profile = pipeline.start(config)
            self._pipeline = pipeline
            self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
            self._align = rs.align(rs.stream.color)
            for _ in range(warmup):
                pipeline.wait_for_frames()
        except RuntimeError as exc:  # pyrealsense2 reports device problems as RuntimeError
            self.close()
            raise CameraError(f"realsense: {exc}") from exc

    def capture(self) -> RGBDFrame:
        """See :class:`Camera`."""
        if self._pipeline is None:
            raise CameraError("realsense: the camera is closed")
        try:
            for _ in range(self.flush):
                frames = self._pipeline.wait_for_frames()
            aligned = self._align.process(frames)
            depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
            if not depth or not color:
                raise CameraError("realsense: a frame without depth or colour")
            k = color.profile.as_video_stream_profile().intrinsics
            raw = np.asanyarray(depth.get_data())
            rgb = np.asanyarray(color.get_data()).copy()
        except CameraError:
            raise
        except RuntimeError as exc:
            raise CameraError(f"realsense: {exc}") from exc
        intrinsics = Intrinsics(k.fx, k.fy, k.ppx, k.ppy, k.width, k.height, self.depth_scale)
        metres = raw.astype(np.float32) * np.float32(self.depth_scale)
        metres[raw == 0] = np.nan  # 0: no measurement
        return RGBDFrame(rgb, metres, intrinsics, self.camera_pose.copy(), "realsense")

    def close(self) -> None:
        """See :class:`Camera`."""
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            pipeline.stop()

    def __repr__(self) -> str:
        return "RealSenseCamera()"


def _camera_pose(pose: str | os.PathLike | np.ndarray) -> np.ndarray:
    if isinstance(pose, (str, os.PathLike)):
        return read_camera_pose(pose)
    return np.asarray(pose, dtype=np.float64).copy()


def make_camera(
    spec: str,
    *,
    camera_pose: str | os.PathLike | np.ndarray | None = None,
    driver: Any = None,
    scene: SceneSpec | None = None,
    seed: int = 0,
) -> Camera:
    """A camera from ``--camera``: ``"realsense"``, ``"sim"`` or a folder of captures.

    Args:
        spec: ``"realsense"``, ``"sim"`` or a folder path.
        camera_pose: The camera's pose, ``camera_pose.json`` or a ``(4, 4)`` matrix: needed
            by ``realsense`` and ``sim`` (e.g. :func:`robot.cameras.default_camera_pose`); a
            folder's captures carry their own.
        driver: For ``sim``: the driver whose world is drawn (:func:`driver_world`).
        scene: For ``sim``: the scene the driver is started with.
        seed: For ``sim``: seed of the depth noise.

    Raises:
        ValueError: A missing or superfluous argument.
        CameraError: Not a camera name and no such folder; a camera that does not start.
        CameraUnavailable: ``realsense`` without ``pyrealsense2``.
    """
    if spec in CAMERA_NAMES and camera_pose is None:
        raise ValueError(f"the {spec} camera needs its pose (camera_pose.json, world frame)")
    if spec == "realsense":
        return RealSenseCamera(camera_pose)
    if spec == "sim":
        if driver is None or scene is None:
            raise ValueError("the sim camera draws a driver's world: pass driver= and scene=")
        return RenderedCamera.of_world(driver, scene, _camera_pose(camera_pose), seed=seed)
    if camera_pose is not None:
        raise ValueError(f"{spec}: captures carry their own camera_pose.json; drop the pose")
    if not Path(spec).is_dir():
        raise CameraError(
            f"unknown camera {spec!r}: valid: {', '.join(CAMERA_NAMES)} or a folder of captures"
        )
    return FolderCamera(spec)
