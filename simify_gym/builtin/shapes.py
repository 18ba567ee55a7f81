"""Procedural meshes of household objects with realistic sizes, and their convex decomposition.

Every mesh is centred on its bounding box (the object frame's origin) with z up, so a pose's
position is the middle of the object and an identity rotation stands it upright.
"""

from __future__ import annotations

import coacd
import numpy as np
import trimesh

SECTIONS = 32  # facets around a surface of revolution: smooth enough to roll, cheap to collide


def centred(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh moved so that its bounding box is centred on the origin."""
    mesh = mesh.copy()
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return mesh


def box(size: tuple[float, float, float]) -> trimesh.Trimesh:
    """A box of full extents ``size`` (m)."""
    return centred(trimesh.creation.box(extents=size))


def cylinder(radius: float, height: float) -> trimesh.Trimesh:
    """A closed cylinder along z."""
    return centred(trimesh.creation.cylinder(radius=radius, height=height, sections=SECTIONS))


def tape_roll(outer_radius: float, inner_radius: float, width: float) -> trimesh.Trimesh:
    """A roll of tape: a thick annulus (hollow cylinder) along z."""
    return centred(
        trimesh.creation.annulus(
            r_min=inner_radius, r_max=outer_radius, height=width, sections=SECTIONS
        )
    )


def bottle(
    radius: float,
    height: float,
    neck_radius: float,
    neck_length: float,
    shoulder_length: float,
    lip: float = 0.002,
) -> trimesh.Trimesh:
    """A bottle as a surface of revolution: body, rounded shoulder, neck with a lip at the top.

    Args:
        radius: Body radius (m).
        height: Total height (m).
        neck_radius: Radius of the neck (m).
        neck_length: Length of the straight neck (m).
        shoulder_length: Height over which the body narrows into the neck (m).
        lip: How far the lip at the mouth sticks out past the neck (m).

    """
    body = height - neck_length - shoulder_length
    t = np.linspace(0.0, np.pi / 2, 8)[1:]
    shoulder = [
        (neck_radius + (radius - neck_radius) * np.cos(a), body + shoulder_length * np.sin(a))
        for a in t
    ]
    profile = (
        [(0.0, 0.0), (radius * 0.97, 0.0), (radius, 0.004), (radius, body)]
        + shoulder
        + [
            (neck_radius, height - 0.012),
            (neck_radius + lip, height - 0.010),
            (neck_radius + lip, height),
            (0.0, height),
        ]
    )
    return centred(trimesh.creation.revolve(np.array(profile), sections=SECTIONS))


def annulus_sectors(
    outer_radius: float, inner_radius: float, width: float, parts: int = 8, arc_points: int = 4
) -> list[trimesh.Trimesh]:
    """Exact convex decomposition of a thick annulus into equal sectors.

    CoACD needs 12 parts before the hole of a tape roll stays round (with 8 its parts are
    uneven and shrink the hole from 3.8 to 3.2 cm, so a 3.5 cm bottle no longer passes), and
    the roll's contacts then dominate the cost of a stacking rollout. Equal sectors keep the
    hole at ``inner_radius * cos(pi / parts)`` with fewer parts.
    """
    out = []
    for i in range(parts):
        angles = np.linspace(2 * np.pi * i / parts, 2 * np.pi * (i + 1) / parts, arc_points + 1)
        points = [
            (r * np.cos(a), r * np.sin(a), z)
            for r in (inner_radius, outer_radius)
            for a in angles
            for z in (-width / 2, width / 2)
        ]
        out.append(trimesh.Trimesh(np.array(points)).convex_hull)
    return out


def convex_parts(mesh: trimesh.Trimesh, max_parts: int = 12, threshold: float = 0.04) -> list:
    """Convex decomposition by CoACD (seeded, so the result is repeatable).

    Returns:
        The parts as ``trimesh.Trimesh`` hulls.

    """
    result = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
        threshold=threshold,
        max_convex_hull=max_parts,
        seed=0,
    )
    return [trimesh.Trimesh(v, f).convex_hull for v, f in result]
