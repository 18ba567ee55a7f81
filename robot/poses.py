"""Arithmetic on ``[x, y, z, qw, qx, qy, qz]`` poses: composition, interpolation, offsets."""

from __future__ import annotations

import numpy as np
from transforms3d.quaternions import qmult, quat2mat


def compose(a, b) -> np.ndarray:
    """Pose product ``a * b`` of two ``[x, y, z, qw, qx, qy, qz]`` poses."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.concatenate([a[:3] + quat2mat(a[3:]) @ b[:3], qmult(a[3:], b[3:])])


def interpolate_pose(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """The pose a fraction ``t`` from ``a`` to ``b``: position lerp, orientation slerp.

    Args:
        a: ``(7,)`` the pose at ``t = 0``.
        b: ``(7,)`` the pose at ``t = 1``.
        t: Fraction of the way, in [0, 1].

    Returns:
        ``(7,)`` the pose, its quaternion normalised.
    """
    qa, qb = a[3:] / np.linalg.norm(a[3:]), b[3:] / np.linalg.norm(b[3:])
    dot = float(np.dot(qa, qb))
    if dot < 0:
        qb, dot = -qb, -dot
    if dot > 0.9995:  # nearly equal: slerp's sin(th) denominator is unstable, lerp is exact enough
        q = qa + t * (qb - qa)
    else:
        th = np.arccos(dot)
        q = (np.sin((1 - t) * th) * qa + np.sin(t * th) * qb) / np.sin(th)
    return np.concatenate([a[:3] + t * (b[:3] - a[:3]), q / np.linalg.norm(q)])


def offset_pose(pose, offset, *, local: bool = False) -> np.ndarray:
    """``pose`` moved by ``offset`` ``(3,)``: world axes, or the pose's own if ``local``."""
    pose = np.asarray(pose, dtype=float).copy()
    d = np.asarray(offset, dtype=float)
    pose[:3] += quat2mat(pose[3:]) @ d if local else d
    return pose
