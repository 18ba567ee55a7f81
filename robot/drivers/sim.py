"""The ``sim`` driver: ManiSkill's Panda in a PhysX CPU scene built from a scene directory.

The scene's table and objects are built with collision shapes only (no render materials, so it
runs with ``render_backend="none"`` and no Vulkan), through the same builder the arrangement env
uses: masses, friction, restitution and convex parts as the scene file says, static objects as
static bodies, every other object dynamic at its initial pose. The arm runs ManiSkill's
``pd_joint_pos`` controller, whose 8th action is the gripper (normalised over the finger range).
A trajectory is resampled to the control period and commanded sample by sample; a guarded
segment reads the net contact force on the hand and fingers after every control step and stops,
holding position, as soon as it passes the threshold.

The Panda's collision shapes get a contact offset of :data:`ROBOT_CONTACT_OFFSET` instead of
ManiSkill's 2 cm. PhysX creates a contact pair, and wakes a sleeping body, once two shapes come
within the sum of their offsets: with 2 cm on the fingers and 2 cm on an object, an open hand
coming down woke the object 4 cm before touching it, and an object resting in an unstable
equilibrium (the built-in Dominoes tin can lies on an edge of its 32-sided hull) then rolled away
from numerical noise before the fingers got around it. The object keeps its own offset (the same
physics as the arrangement search), so contacts are still generated 2 cm ahead of any link, far
more than a link moves in one physics step.

With a ``world`` (a :class:`~simify_scene.correspondence.SceneCorrespondence`), the driver
simulates the world's true scene (its meshes, poses and names) instead of the scene it is
started with, which must be the correspondence's found scene: a plan made in a reconstruction
is then executed in the world it was captured from. :meth:`SimDriver.object_pose` answers in
the found objects' names and frames (the paired true body's pose mapped by ``to_found``), as
the executor plans; :meth:`SimDriver.world_pose` reads the true bodies themselves.
"""

from __future__ import annotations

import itertools
import logging
import math
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import sapien
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.structs.pose import Pose

from robot.drivers.base import (
    Driver,
    DriverError,
    JointLimits,
    SegmentResult,
    Snapshot,
    check_segment,
    panda_limits,
    resample,
)
from robot.trajectory import GRIPPER_OPEN, PANDA_DOF, Segment
from simify_gym.sim.build import CopyLayout, SceneBuilder
from simify_scene.correspondence import SceneCorrespondence
from simify_scene.scene_format import SceneSpec, load_scene

log = logging.getLogger(__name__)

#: Links whose contacts a guarded segment measures (the Panda's hand and fingers).
GRIPPER_LINKS = (
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
    "panda_leftfinger_pad",
    "panda_rightfinger_pad",
)
DEFAULT_BASE_XY = (-0.615, 0.0)
#: Contact offset of every collision shape of the robot (m); see the module docstring.
ROBOT_CONTACT_OFFSET = 0.002


class _ArmEnv(BaseEnv):
    """A ManiSkill env holding the Panda and one scene; the driver steps it directly."""

    SUPPORTED_ROBOTS = ["panda"]

    def __init__(
        self,
        spec: SceneSpec,
        base_pose: np.ndarray,
        q_start: np.ndarray,
        camera: bool = False,
        **kwargs: Any,
    ):
        self.spec = spec
        self.base_pose = base_pose
        self.q_start = q_start  # (9,) arm and finger joints
        self.camera = camera
        self.objects: dict[str, Any] = {}
        super().__init__(robot_uids="panda", **kwargs)

    def _default_sensor_configs(self):
        return []

    def _default_human_render_camera_configs(self):
        if not self.camera:
            return []
        pose = sapien_utils.look_at(eye=[0.5, 0.8, 0.6], target=[0.0, 0.0, 0.1])
        return [CameraConfig("frames", pose=pose, width=512, height=384, fov=1.0, near=0.01)]

    def _load_agent(self, options: dict):
        base = sapien.Pose(p=self.base_pose[:3].tolist(), q=self.base_pose[3:].tolist())
        super()._load_agent(options, base)

    def _load_scene(self, options: dict):
        builder = SceneBuilder(self.scene, self.spec, CopyLayout.for_scene(self.spec))
        builder.build_support("", np.zeros(3))
        actors = builder.build_dynamic("", np.zeros(3))
        self.objects = {obj.name: actor for obj, actor in zip(self.spec.dynamic, actors)}
        for obj in self.spec.by_role("static"):
            self.objects[obj.name] = self.scene.actors[obj.name]

    def _initialize_episode(self, env_idx, options: dict):
        self.agent.robot.set_qpos(self.q_start[None])
        self.agent.robot.set_qvel(np.zeros((1, len(self.q_start))))
        for obj in self.spec.dynamic:
            actor = self.objects[obj.name]
            actor.set_pose(Pose.create_from_pq(obj.initial_pose.p, obj.initial_pose.q))
            actor.set_linear_velocity(np.zeros((1, 3)))
            actor.set_angular_velocity(np.zeros((1, 3)))

    def evaluate(self):
        return {}

    def _get_obs_extra(self, info: dict):
        return {}


class SimDriver(Driver):
    """Executes segments on ManiSkill's simulated Panda.

    Args:
        base_pose: Robot base pose ``[x, y, z, qw, qx, qy, qz]``; by default at
            ``(-0.615, 0)`` on the table top.
        sim_freq: Physics steps per second.
        control_freq: Control steps per second (the trajectory is resampled to this period).
        reach_tolerance: A segment has reached its end when every joint is this close (rad).
        settle_time: Longest wait for the arm to reach the end of a trajectory (s).
        start_tolerance: Largest distance between the arm and a trajectory's first sample
            (rad); a segment that starts farther away is refused (after a guarded stop the
            next trajectory may start a little off the planned contact point).
        gripper_time: How long a gripper command may take to settle once the fingers' target
            reached its width (s).
        gripper_speed: Speed of the fingers' target opening or closing (m/s): the Franka
            drivers' default.
        hold_time: How long the arm holds still after a guarded stop (s).
        record_every: Record an RGB frame every this many control steps; needs a renderer
            (none exists with ``render_backend="none"``: :meth:`frames` is then empty).
        render_backend: ManiSkill's render backend; ``"none"`` runs without Vulkan.
        sim_config: More ManiSkill ``sim_config`` entries.
        snapshot_every: Record a :class:`~robot.drivers.base.Snapshot` (every link's and
            object's pose, for :mod:`robot.execution_pictures`) this often (s of simulated
            time), besides one at the start and at the end of every segment; None: only those.
        robot_contact_offset: PhysX contact offset of the robot's collision shapes (m); None
            keeps ManiSkill's (``sim_config``'s ``contact_offset``, 2 cm).
        world: Simulate this correspondence's true scene instead of the started one (which
            must be its found scene); None: simulate the started scene.
    """

    name = "sim"

    def __init__(
        self,
        base_pose: np.ndarray | None = None,
        sim_freq: int = 200,
        control_freq: int = 50,
        reach_tolerance: float = 0.01,
        settle_time: float = 1.0,
        start_tolerance: float = 0.1,
        gripper_time: float = 1.0,
        gripper_speed: float = 0.05,
        hold_time: float = 0.1,
        record_every: int | None = None,
        render_backend: str = "none",
        sim_config: dict | None = None,
        snapshot_every: float | None = 0.2,
        robot_contact_offset: float | None = ROBOT_CONTACT_OFFSET,
        world: SceneCorrespondence | None = None,
    ):
        if sim_freq % control_freq:
            raise ValueError(f"sim_freq {sim_freq} must be a multiple of control_freq")
        self.base_pose = None if base_pose is None else np.asarray(base_pose, dtype=float)
        self.sim_freq = int(sim_freq)
        self.control_freq = int(control_freq)
        self.dt = 1.0 / control_freq
        self.reach_tolerance = float(reach_tolerance)
        self.settle_time = float(settle_time)
        self.start_tolerance = float(start_tolerance)
        self.gripper_time = float(gripper_time)
        if gripper_speed <= 0:
            raise ValueError(f"gripper_speed must be > 0, got {gripper_speed}")
        self.gripper_speed = float(gripper_speed)
        self.hold_time = float(hold_time)
        self.record_every = record_every
        self.render_backend = render_backend
        self.sim_config = dict(sim_config or {})
        self.snapshot_every = snapshot_every
        if robot_contact_offset is not None and robot_contact_offset <= 0:
            raise ValueError(f"robot_contact_offset must be > 0, got {robot_contact_offset}")
        self.robot_contact_offset = robot_contact_offset
        self.world = world
        self._world_scene: SceneSpec | None = None
        self._snapshots: list[Snapshot] = []
        self._links: list[Any] = []
        self.limits: JointLimits = panda_limits()
        self.env: _ArmEnv | None = None
        self.steps = 0  # control steps executed
        self.step_seconds = 0.0  # wall time spent in them
        self._frames: list[np.ndarray] = []
        self._gripper_target = GRIPPER_OPEN
        self._last_target = np.zeros(PANDA_DOF)
        self._grip_bodies: set[int] = set()
        self._robot_bodies: set[int] = set()

    # ------------------------------------------------------------------ lifecycle
    def start(
        self, scene: SceneSpec | str | Path, q_start: np.ndarray, gripper: float = GRIPPER_OPEN
    ) -> None:
        """Build the simulation and put the arm at ``q_start`` with the gripper at ``gripper``.

        With a ``world``, the simulation holds the world's true scene, and ``scene`` must be
        its found scene (the same object names).

        Raises:
            DriverError: A bad ``q_start``, or a ``scene`` whose objects are not the world's
                found objects.
        """
        self.close()
        spec = scene if isinstance(scene, SceneSpec) else load_scene(scene)
        spec = self._simulated(spec)
        q = np.asarray(q_start, dtype=float)
        if q.shape != (PANDA_DOF,) or not np.all(np.isfinite(q)):
            raise DriverError(f"q_start must be 7 finite joint positions, got {q!r}")
        base = self.base_pose
        if base is None:
            base = np.array([*DEFAULT_BASE_XY, spec.table.top_z, 1.0, 0.0, 0.0, 0.0])
        self._gripper_target = float(np.clip(gripper, 0.0, GRIPPER_OPEN))
        self._last_target = q.copy()
        q_full = np.concatenate([q, [self._gripper_target / 2] * 2])
        camera = self.record_every is not None and self.render_backend != "none"
        if self.record_every is not None and not camera:
            log.warning("sim driver: no renderer (render_backend='none'): frames() stays empty")
        sim_config = {
            "sim_freq": self.sim_freq,
            "control_freq": self.control_freq,
            "scene_config": {"gravity": list(spec.gravity)},
            **self.sim_config,
        }
        self.env = _ArmEnv(
            spec,
            base,
            q_full,
            camera=camera,
            obs_mode="none",
            reward_mode="none",
            control_mode="pd_joint_pos",
            sim_backend="physx_cpu",
            render_backend=self.render_backend,
            render_mode="rgb_array" if camera else None,
            sim_config=sim_config,
        )
        self.env.reset(seed=0)
        links = {link.name: link._objs[0] for link in self.env.agent.robot.get_links()}
        if self.robot_contact_offset is not None:
            for body in links.values():
                for shape in body.collision_shapes:
                    shape.set_contact_offset(self.robot_contact_offset)
        self._robot_bodies = {id(c) for c in links.values()}
        self._grip_bodies = {id(links[n]) for n in GRIPPER_LINKS if n in links}
        gripper_cfg = self.env.agent.controller.controllers["gripper"].config
        self._finger_range = (float(gripper_cfg.lower), float(gripper_cfg.upper))
        self._frames = []
        self._links = list(self.env.agent.robot.get_links())
        self._snapshots = []
        self._world_scene = spec
        self._snap("start")

    def _simulated(self, spec: SceneSpec) -> SceneSpec:
        """The scene to simulate: the world's truth for its found scene, else ``spec`` itself."""
        if self.world is None:
            return spec
        names = sorted(o.name for o in spec.objects)
        found = sorted(o.name for o in self.world.found.objects)
        if names != found:
            raise DriverError(
                f"the sim driver's world was found as objects {found}, but the scene started"
                f" ({spec.name!r}) has {names}: start it with the world's found scene"
            )
        return self.world.truth

    @property
    def world_scene(self) -> SceneSpec | None:
        """The scene the simulation runs: the world's truth, or the started scene (None before)."""
        if self.world is not None:
            return self.world.truth
        return self._world_scene

    def close(self) -> None:
        """Close the simulation."""
        if self.env is not None:
            self.env.close()
            self.env = None

    # ------------------------------------------------------------------ state
    def _require(self) -> _ArmEnv:
        if self.env is None:
            raise DriverError("the sim driver is not started: call start(scene, q_start) first")
        return self.env

    def qpos(self) -> np.ndarray:
        """``(7,)`` measured arm joint positions."""
        return self._require().agent.robot.get_qpos()[0, :PANDA_DOF].numpy().astype(float)

    def gripper_width(self) -> float:
        """Measured gripper opening (m): the sum of the two finger joints."""
        return float(self._require().agent.robot.get_qpos()[0, PANDA_DOF:].sum())

    def tcp_pose(self) -> np.ndarray:
        """Pose of ``panda_hand_tcp`` in the world frame ``[x, y, z, qw, qx, qy, qz]``."""
        pose = self._require().agent.tcp.pose
        return np.concatenate([pose.p[0].numpy(), pose.q[0].numpy()]).astype(float)

    def object_pose(self, name: str) -> np.ndarray:
        """Current pose of an object, read from the physics.

        With a ``world``, ``name`` is a found object's and the pose is its frame's: the paired
        true body's pose mapped by the correspondence (``world.to_found``).

        Raises:
            DriverError: With a world, a found object with no true body (or no found object).
            KeyError: Without one, no such object.
        """
        if self.world is None:
            return self.world_pose(name)
        if name not in self.world.pairs:
            found = {o.name for o in self.world.found.objects}
            why = "has no true body in the world" if name in found else "is no found object"
            raise DriverError(
                f"object {name!r} {why}; paired found objects: {sorted(self.world.pairs)}"
            )
        return self.world.to_found(name, self.world_pose(self.world.pairs[name]))

    def world_pose(self, name: str) -> np.ndarray:
        """Current pose of a simulated body (a true body's with a ``world``), from the physics."""
        env = self._require()
        if name not in env.objects:
            raise KeyError(f"no object {name!r} in the scene; objects: {sorted(env.objects)}")
        pose = env.objects[name].pose
        return np.concatenate([pose.p[0].numpy(), pose.q[0].numpy()]).astype(float)

    def link_poses(self) -> dict[str, np.ndarray]:
        """The arm's links' world poses now, ``name -> (7,)`` (a rendered camera draws them)."""
        self._require()
        return {link.name: link.pose.raw_pose[0].numpy().astype(float) for link in self._links}

    def contact_force(self) -> np.ndarray:
        """Net contact force (N, world frame) on the hand and fingers from everything else."""
        px = self._require().scene.px
        total = np.zeros(3)
        for sign, impulse, _ in self._grip_contacts():
            total += sign * impulse
        return total / px.timestep

    def touching(self) -> list[str]:
        """What pushes on the hand and fingers now: the bodies' names (objects, the table)."""
        names = {
            re.sub(r"^scene-\d+_", "", other.entity.name)  # ManiSkill's sub-scene prefix
            for _, impulse, other in self._grip_contacts()
            if np.linalg.norm(impulse) > 0
        }
        return sorted(names)

    def _grip_contacts(self):
        """``(sign, impulse, other body)`` of each contact of the hand or a finger with a body
        that is not the arm's; the impulse, times the sign, acts on the hand.
        """
        for contact in self._require().scene.px.get_contacts():
            b0, b1 = contact.bodies
            if id(b0) in self._grip_bodies and id(b1) not in self._robot_bodies:
                sign, other = 1.0, b1  # the impulse acts on the first body
            elif id(b1) in self._grip_bodies and id(b0) not in self._robot_bodies:
                sign, other = -1.0, b0
            else:
                continue
            yield sign, np.sum([p.impulse for p in contact.points], axis=0), other

    def snapshots(self) -> list[Snapshot]:
        """Snapshots so far: the start, every segment's end (labelled), and periodic ones.

        Their objects are the simulated bodies under their own names and poses
        (:meth:`world_pose`): with a ``world`` the true bodies, so draw them with
        :attr:`world_scene`.
        """
        return list(self._snapshots)

    def _snap(self, label: str) -> None:
        env = self._require()
        links = self.link_poses()
        objects = {n: self.world_pose(n) for n in env.objects}
        self._snapshots.append(Snapshot(label, self.steps * self.dt, links, objects))

    def frames(self) -> list[np.ndarray]:
        """Frames recorded so far (empty: no renderer exists with ``render_backend="none"``)."""
        return list(self._frames)

    # ------------------------------------------------------------------ execution
    def _step(self, q_target: np.ndarray) -> None:
        env = self._require()
        lo, hi = self._finger_range
        finger = np.clip(self._gripper_target / 2, lo, hi)
        action = np.concatenate([q_target, [2 * (finger - lo) / (hi - lo) - 1]])
        tic = time.perf_counter()
        env.step(action.astype(np.float32))
        self._last_target = np.asarray(q_target, dtype=float)
        self.step_seconds += time.perf_counter() - tic
        self.steps += 1
        every = None if self.snapshot_every is None else round(self.snapshot_every / self.dt)
        if every and self.steps % every == 0:
            self._snap("")
        if self.record_every and env.render_mode and self.steps % self.record_every == 0:
            image = env.render()
            self._frames.append(np.asarray(image[0].cpu().numpy(), dtype=np.uint8))

    def execute(self, segment: Segment) -> SegmentResult:
        """Run a segment's trajectory, then its gripper command (see :class:`Driver`)."""
        self._require()
        problems = check_segment(segment, self.limits)
        if problems:
            return self._result(segment, "error", 0.0, "; ".join(problems), 0.0, 0.0)
        try:
            result = self._execute(segment)
            self._snap(segment.name)
            return result
        except Exception as exc:  # a failed physics step must stop the arm
            try:
                self.hold()
            except Exception as again:  # report both faults
                exc = RuntimeError(f"{exc}; holding failed too: {again}")
            return self._result(segment, "error", 0.0, f"simulation failed: {exc}", 0.0, 0.0)

    def _execute(self, segment: Segment) -> SegmentResult:
        traj = segment.trajectory
        max_force, elapsed = 0.0, 0.0
        if traj is not None:
            gap = np.abs(np.asarray(traj.qpos[0]) - self.qpos())
            if gap.max() > self.start_tolerance:
                j = int(gap.argmax())
                reason = (
                    f"trajectory starts {gap[j]:.3f} rad from the arm at {self.limits.names[j]}"
                    f" (tolerance {self.start_tolerance} rad)"
                )
                return self._result(segment, "error", 0.0, reason, 0.0, 0.0)
            commands = resample(traj, self.dt)
            target = commands[-1]
            baseline = self.contact_force()
            # A hold (a gripper segment's) moves nothing, so it has no end to reach: the arm
            # may stand a little off it where a contact loads it (the held object pressed onto
            # its support at the end of the descent), and the fingers' command follows anyway.
            moving = float(np.ptp(np.asarray(traj.qpos), axis=0).max()) > 1e-9
            # The trajectory's samples, then its last sample held until the arm gets there.
            settling = int(round(self.settle_time / self.dt)) if moving else 0
            settle = itertools.repeat(target, settling)
            for k, q in enumerate(itertools.chain(commands, settle)):
                if (
                    k >= len(commands)
                    and np.abs(self.qpos() - target).max() <= self.reach_tolerance
                ):
                    break
                self._step(q)
                elapsed += self.dt
                force = float(np.linalg.norm(self.contact_force() - baseline))
                max_force = max(max_force, force)
                if segment.guarded and force > segment.force_threshold:
                    touched = _on(self.touching())  # before the hold lets go of them
                    self.hold()
                    progress = min(1.0, (k + 1) * self.dt / max(traj.duration, 1e-9))
                    reason = f"contact: {force:.1f} N > {segment.force_threshold:.1f} N ({touched})"
                    return self._result(segment, "stopped", max_force, reason, elapsed, progress)
            error = np.abs(self.qpos() - target)
            if moving and error.max() > self.reach_tolerance:
                self.hold()
                if segment.guarded:
                    # The position controller's stiffness capped the force below the
                    # threshold, but a guarded move held back has found its contact. The
                    # force on the hand may be small: a held box that slid a few millimetres
                    # in the fingers meets the table early and slides on (0.8 N).
                    reason = (
                        f"contact: blocked at {max_force:.1f} N"
                        f" (below the {segment.force_threshold:.1f} N threshold)"
                    )
                    return self._result(segment, "stopped", max_force, reason, elapsed, 1.0)
                j = int(error.argmax())
                reason = (
                    f"did not reach the end: {self.limits.names[j]} is {error[j]:.3f} rad off"
                    f" after {self.settle_time} s (blocked by a contact?)"
                )
                return self._result(segment, "error", max_force, reason, elapsed, 1.0)
        if segment.gripper is not None:
            elapsed += self._move_gripper(float(segment.gripper))
        reason = "guarded segment ended without contact" if segment.guarded else ""
        return self._result(segment, "reached", max_force, reason, elapsed, 1.0)

    def _move_gripper(self, width: float) -> float:
        """Move the fingers' target to ``width`` at :attr:`gripper_speed`, as the Franka Hand
        closes: on an object the fingers stop and the moving target squeezes them harder.

        A target set to ``width`` at once slams the fingers shut (0.7 m/s within two control
        steps): an impact that flings a can out of the hand instead of grasping it.
        """
        arm = self._last_target  # the arm keeps its last command while the fingers move
        commanded = self.gripper_width()
        step = self.gripper_speed * self.dt
        ramp = int(math.ceil(abs(width - commanded) / step))
        elapsed, previous = 0.0, commanded
        for k in range(ramp + int(round(self.gripper_time / self.dt))):
            commanded = float(np.clip(width, commanded - step, commanded + step))
            self._gripper_target = commanded
            self._step(arm)
            elapsed += self.dt
            now = self.gripper_width()
            if k >= ramp and k >= 2 and abs(now - previous) < 1e-5:
                break  # the fingers stopped (open, or on an object)
            previous = now
        return elapsed

    def hold(self, duration: float | None = None) -> None:
        """Command the measured joint positions for ``duration`` s (``hold_time`` by default)."""
        q = self.qpos()
        steps = int(round((self.hold_time if duration is None else duration) / self.dt))
        for _ in range(max(1, steps)):
            self._step(q)

    def _result(
        self,
        segment: Segment,
        status: str,
        max_force: float,
        reason: str,
        elapsed: float,
        progress: float,
    ) -> SegmentResult:
        return SegmentResult(
            segment=segment.name,
            status=status,
            qpos=self.qpos(),
            max_force=max_force,
            gripper=self.gripper_width(),
            reason=reason,
            time=elapsed,
            progress=progress,
        )

    @property
    def steps_per_second(self) -> float:
        """Control steps per wall-clock second so far (``sim_freq / control_freq`` physics each)."""
        return self.steps / self.step_seconds if self.step_seconds else 0.0


def _on(names: list[str]) -> str:
    """Where a guarded stop pushed, for its reason: ``"on the table, object_1"``."""
    return "on " + ", ".join(names) if names else "on nothing now"
