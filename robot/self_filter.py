"""The arm out of a depth frame before it is segmented, as MoveIt's robot self filter does.

A camera that sees the arm sees the hand over the object it holds, and the segmenter, which
joins what touches, makes the hand, the fingers and the object one segment: registered on it,
the object was found 27 cm off its goal. The executor knows the arm's joints, so the arm's own
surface is rendered from them into the camera (its visual meshes, :func:`robot.cameras.
arm_meshes`); a pixel whose depth lies at or behind that surface (less :data:`ARM_PADDING`)
sees the arm, or nothing it could see past the arm, and is made invalid. :data:`EDGE_PIXELS`
widens the arm's outline by a couple of pixels, where depth sensors mix the arm with what lies
behind it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

from real2sim.frames import RGBDFrame
from real2sim.rgbd_renderer import render
from robot.cameras import arm_meshes

#: How far in front of the arm's modelled surface a measured point still counts as the arm (m):
#: the visual meshes are within millimetres of the real links, the sensor's noise at 1 m a few.
ARM_PADDING = 0.02
#: Pixels the arm's outline is widened by.
EDGE_PIXELS = 2


def without_arm(frame: RGBDFrame, link_poses: dict[str, np.ndarray]) -> RGBDFrame:
    """``frame`` with the pixels that see the arm at ``link_poses`` (world) made invalid.

    A frame without a camera pose is returned as it is (the arm cannot be placed in it).
    """
    meshes = arm_meshes(link_poses)
    if frame.camera_pose is None or not meshes:
        return frame
    arm = render(meshes, frame.intrinsics, frame.camera_pose).frame.depth
    nearest = np.where(np.isfinite(arm), arm, np.inf)
    if EDGE_PIXELS:
        nearest = ndimage.grey_erosion(nearest, size=2 * EDGE_PIXELS + 1)
    seen = np.isfinite(nearest) & ~(frame.depth < nearest - ARM_PADDING)  # NaN depth: dropped
    if not seen.any():
        return frame
    depth = frame.depth.copy()
    depth[seen] = np.nan
    return dataclasses.replace(frame, depth=depth)
