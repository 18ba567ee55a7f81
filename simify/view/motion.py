"""An execution's motion, as far as its folder records it: the arm's poses and the objects'.

The arm's joints come from the timed trajectory where the folder has one
(``trajectories.json``), else from ``execution.json``'s keyframes (the joints at the end of
every segment). The objects' poses are
not written by the executor; they are derived here: where the scene puts them until their
grasp, carried rigidly by the hand from the grasp to the release, then at their goal moved by
the release offset the report measured (the goal itself where it has none).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simify.view.arm import TCP_LINK, panda
from simify.view.execution_reader import ExecutionView, Keyframe
from simify_scene.geometry import pose_to_matrix

#: Arm samples per second shown from a dense trajectory.
SAMPLES_PER_S = 20.0


@dataclass(frozen=True)
class Motion:
    """``times (T,)`` (s), ``qpos (T, 7)``, ``gripper (T,)`` and ``links[name] (T, 4, 4)``."""

    times: np.ndarray
    qpos: np.ndarray
    gripper: np.ndarray
    links: dict[str, np.ndarray]
    dense: bool


def arm_motion(view: ExecutionView) -> Motion | None:
    """The arm's samples and link poses; None where nothing records its joints."""
    if view.trajectory is not None and len(view.trajectory.times) > 1:
        traj = view.trajectory
        keep = shown_samples(traj.times)
        times, qpos, grip, dense = traj.times[keep], traj.qpos[keep], traj.gripper[keep], True
    else:
        frames = [k for k in view.keyframes if k.qpos is not None]
        if not frames:
            return None
        times = np.array([k.time for k in frames])
        qpos = np.stack([k.qpos for k in frames])
        grip = np.array([np.nan if k.gripper is None else k.gripper for k in frames])
        dense = False
    drawn = {m.link for m in panda().meshes} | {TCP_LINK}
    return Motion(times, qpos, grip, links_over_time(qpos, grip, view.base_pose, drawn), dense)


def shown_samples(times: np.ndarray) -> np.ndarray:
    """Indices of a dense trajectory's samples shown, :data:`SAMPLES_PER_S` a second, the
    first and the last among them.
    """
    step = max(1, int(round(1.0 / (SAMPLES_PER_S * max(np.diff(times).mean(), 1e-6)))))
    return np.unique(np.r_[np.arange(0, len(times), step), len(times) - 1])


def links_over_time(
    qpos: np.ndarray, gripper: np.ndarray, base_pose: np.ndarray, names
) -> dict[str, np.ndarray]:
    """``links[name]`` ``(T, 4, 4)``: the world poses of the links ``names`` at each of the
    ``(T, 7)`` joint samples, the hand opened to ``gripper`` ``(T,)`` (NaN: the model's).
    """
    arm, base = panda(), pose_to_matrix(base_pose)
    per_sample = [
        arm.link_matrices(q, None if np.isnan(g) else g, base) for q, g in zip(qpos, gripper)
    ]
    return {name: np.stack([s[name] for s in per_sample]) for name in names}


def handled_interval(keyframes: list[Keyframe], name: str) -> tuple[float, float] | None:
    """From the end of ``name``'s grasp to the end of its release; None if never grasped."""
    grasp = next((k.time for k in keyframes if k.name == name and k.segment == "grasp"), None)
    if grasp is None:
        return None
    release = [k.time for k in keyframes if k.name == name and k.segment == "release"]
    handled = [k.time for k in keyframes if k.name == name]
    return grasp, (release[-1] if release else handled[-1])


def object_motion(
    view: ExecutionView, motion: Motion | None, name: str, start: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``name``'s derived poses: ``times (T,)`` and ``(T, 4, 4)``, from ``start`` ``(7,)``."""
    initial = pose_to_matrix(start)
    times, poses = [0.0], [initial]
    interval = handled_interval(view.keyframes, name)
    outcome = next((o for o in view.outcomes if o.name == name), None)
    if interval is None:
        return np.array(times), np.stack(poses)
    grasp, release = interval
    if motion is not None:
        tcp = motion.links[TCP_LINK]
        in_hand = np.linalg.inv(tcp[int(np.argmin(np.abs(motion.times - grasp)))]) @ initial
        for t, hand in zip(motion.times, tcp):
            if grasp <= t <= release:
                times.append(float(t))
                poses.append(hand @ in_hand)
    if outcome is not None and outcome.goal is not None and outcome.stage == "done":
        placed = pose_to_matrix(outcome.goal)
        if outcome.release_offset is not None:
            placed[:3, 3] += outcome.release_offset
        times.append(release + 1e-3)
        poses.append(placed)
    return np.array(times), np.stack(poses)


def look_time(view: ExecutionView, name: str, purpose: str) -> float:
    """When a look of ``purpose`` (``pick``, ``lift``, ``release``) at ``name`` was taken."""
    own = [k for k in view.keyframes if k.name == name]
    if not own:
        return 0.0
    if purpose == "pick":
        before = [k.time for k in view.keyframes if k.time < own[0].time]
        return before[-1] if before else 0.0
    segment = {"lift": "lift", "release": "release"}.get(purpose)
    return next((k.time for k in own if k.segment == segment), own[-1].time)
