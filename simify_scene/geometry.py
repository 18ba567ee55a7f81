"""Batched rigid-body maths over numpy arrays; quaternions are wxyz, Euler angles extrinsic xyz."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def euler_to_quat(rpy: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (about the fixed x, y, z axes) to wxyz quaternions, shape (..., 4)."""
    rpy = np.asarray(rpy, dtype=np.float64)
    flat = Rotation.from_euler("xyz", rpy.reshape(-1, 3)).as_quat(scalar_first=True)
    return _canonical(flat).reshape(*rpy.shape[:-1], 4)


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """Wxyz quaternions to roll, pitch, yaw (extrinsic xyz), shape (..., 3)."""
    q = np.asarray(q, dtype=np.float64)
    flat = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_euler("xyz")
    return flat.reshape(*q.shape[:-1], 3)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Wxyz quaternions (need not be normalised) to rotation matrices, shape (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of wxyz quaternions (rotation b first, then a)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def small_rotation_quat(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis times angle, rad) to wxyz quaternions, shape (..., 4)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    flat = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat(scalar_first=True)
    return flat.reshape(*rotvec.shape[:-1], 4)


def perturb_poses(poses: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Poses moved by noise: the placement noise of the search, a pose estimate's error.

    Args:
        poses: ``(..., 7)`` as ``[x, y, z, qw, qx, qy, qz]``.
        noise: ``(..., 6)``: position offsets (m), then world-frame rotation vectors (rad),
            applied as ``small_rotation_quat(rotvec) * q``.

    Returns:
        ``(..., 7)`` float64 new poses.
    """
    out = np.array(poses, dtype=np.float64)
    noise = np.asarray(noise, dtype=np.float64)
    out[..., :3] += noise[..., :3]
    out[..., 3:] = quat_multiply(small_rotation_quat(noise[..., 3:]), out[..., 3:])
    return out


def parse_noise_stds(text: str, flag: str, forms: str = "POS_STD,ROT_STD") -> tuple[float, float]:
    """A command line's ``POS_STD,ROT_STD``: pose-noise stds per axis (m, rad), both >= 0.

    Args:
        text: The flag's value.
        flag: The flag, for the error (e.g. ``"--placement-noise"``).
        forms: What the flag accepts, for the error.

    Raises:
        ValueError: Not two numbers, or a negative one; the message names ``flag``.
    """
    try:
        pos, rot = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{flag} must be {forms} (m, rad), got {text!r}") from None
    if not (pos >= 0 and rot >= 0):
        raise ValueError(f"{flag} stds must be >= 0, got {text!r}")
    return pos, rot


def transform_points(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Move object-frame points by poses.

    Args:
        poses: ``(..., 7)`` as ``[x, y, z, qw, qx, qy, qz]``.
        points: ``(..., V, 3)`` points in the object frame, broadcastable against ``poses``.

    Returns:
        ``(..., V, 3)`` world points.

    """
    rot = quat_to_matrix(poses[..., 3:])
    # matmul broadcasts like the einsum it replaces ("...ij,...vj->...vi") at a fraction of its cost
    return np.asarray(points) @ np.swapaxes(rot, -1, -2) + poses[..., None, :3]


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """A pose ``[x, y, z, qw, qx, qy, qz]`` to a ``(4, 4)`` homogeneous transform."""
    pose = np.asarray(pose, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = quat_to_matrix(pose[3:])
    out[:3, 3] = pose[:3]
    return out


def invert_rigid(matrix: np.ndarray) -> np.ndarray:
    """Inverse of a rigid ``(4, 4)`` transform (a rotation's inverse is its transpose)."""
    out = np.eye(4)
    out[:3, :3] = matrix[:3, :3].T
    out[:3, 3] = -matrix[:3, :3].T @ matrix[:3, 3]
    return out


def matrix_to_pose(matrix: np.ndarray) -> np.ndarray:
    """A ``(4, 4)`` homogeneous transform to a pose ``[x, y, z, qw, qx, qy, qz]`` (``qw >= 0``)."""
    matrix = np.asarray(matrix, dtype=np.float64)
    quat = Rotation.from_matrix(matrix[:3, :3]).as_quat(scalar_first=True)
    return np.concatenate([matrix[:3, 3], _canonical(quat)])


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) between the rotations of two wxyz quaternion arrays."""
    dot = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def _canonical(q: np.ndarray) -> np.ndarray:
    # q and -q are the same rotation; keep w >= 0 so equal rotations compare equal.
    return np.where(q[..., :1] < 0, -q, q)
