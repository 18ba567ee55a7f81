"""The three built-in scenes of the paper's tasks: objects, table and task, as scene.json data.

Sizes and masses are those of the real household objects the paper uses. Each object is a
procedural mesh (see :mod:`simify_gym.builtin.shapes`); ``parts`` gives the convex collision
parts of a shape that is not convex: CoACD for a bottle's neck, exact sectors for a tape roll.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

from simify_gym.builtin import shapes
from simify_scene.geometry import quat_multiply

UPRIGHT = [1.0, 0.0, 0.0, 0.0]
TABLE = {"type": "box", "size": [1.4, 1.4, 0.05], "top_z": 0.0, "friction": 0.6, "restitution": 0.0}


def _axis_angle_quat(axis: str, angle: float) -> list[float]:
    half = angle / 2
    q = [math.cos(half), 0.0, 0.0, 0.0]
    q["xyz".index(axis) + 1] = math.sin(half)
    return q


def _can_on_its_side() -> list[float]:
    """A cylinder along z laid along y, with one of its facets (not an edge) facing down."""
    on_side = np.array(_axis_angle_quat("x", math.pi / 2))
    half_facet = np.array(_axis_angle_quat("z", math.pi / shapes.SECTIONS))
    return list(quat_multiply(on_side, half_facet))


@dataclass
class BuiltinObject:
    """One object of a built-in scene: its mesh, physics and placement on the table."""

    name: str
    role: str
    mesh: trimesh.Trimesh
    position: list[float]
    quat: list[float] = field(default_factory=lambda: list(UPRIGHT))
    mass: float | None = None
    friction: float = 0.5
    restitution: float = 0.0
    center_of_mass: list[float] | None = None
    parts: Callable[[trimesh.Trimesh], list[trimesh.Trimesh]] | None = None
    description: str = ""


@dataclass
class BuiltinScene:
    """A built-in scene: objects plus the task block of scene.json."""

    name: str
    objects: list[BuiltinObject]
    task: dict
    noise: dict = field(default_factory=lambda: {"position_std": 0.01, "rotation_std": 0.02})


def stacking() -> BuiltinScene:
    """Stack a camera box, a glass bottle and a roll of tape into the tallest tower.

    Free: order, z, roll, pitch; the stack stands at (x, y) = (0, 0) with yaw 0.
    """
    # 7 cm across: the Panda's hand opens 8 cm (every built-in object can be picked by it)
    box = shapes.box((0.12, 0.07, 0.09))
    glass = shapes.bottle(
        radius=0.035, height=0.22, neck_radius=0.013, neck_length=0.05, shoulder_length=0.05
    )
    tape = shapes.tape_roll(outer_radius=0.05, inner_radius=0.038, width=0.05)
    objects = [
        BuiltinObject(
            "camera_box",
            "movable",
            box,
            [-0.30, 0.30, 0.045],
            mass=0.35,
            friction=0.6,
            description="retail box of a compact camera, cardboard",
        ),
        BuiltinObject(
            "glass_bottle",
            "movable",
            glass,
            [-0.30, 0.0, 0.11],
            mass=0.45,
            friction=0.4,
            parts=shapes.convex_parts,
            description="empty glass bottle with a neck",
        ),
        BuiltinObject(
            "tape_roll",
            "movable",
            tape,
            [-0.30, -0.30, 0.025],
            mass=0.12,
            friction=0.7,
            parts=lambda _: shapes.annulus_sectors(0.05, 0.038, 0.05, parts=8),
            description="roll of packing tape",
        ),
    ]
    tallest = sum(float(o.mesh.extents.max()) for o in objects)
    task = {
        "name": "stacking",
        "free_dofs": ["z", "roll", "pitch"],
        "bounds": {
            "z": [0.0, 0.45],
            "roll": [-math.pi, math.pi],
            "pitch": [-math.pi / 2, math.pi / 2],
        },
        "fixed": {"x": 0.0, "y": 0.0, "yaw": 0.0},
        "params": {},
        "score_range": [0.0, round(tallest, 4)],
    }
    return BuiltinScene("stacking", objects, task)


def cantilever() -> BuiltinScene:
    """Build the longest structure out from a heavy support box without touching the table.

    Free: order, y, z, yaw; x is fixed at the support's centre. The structure grows along +y.
    """
    support = shapes.box((0.30, 0.30, 0.20))
    smoothie = shapes.bottle(
        radius=0.036, height=0.20, neck_radius=0.02, neck_length=0.025, shoulder_length=0.03
    )
    paper_box = shapes.box((0.33, 0.045, 0.045))
    objects = [
        BuiltinObject(
            "support_box",
            "static",
            support,
            [0.0, 0.0, 0.10],
            friction=1.2,
            description="weighed-down support box with high-friction tape on its edge",
        ),
        BuiltinObject(
            "smoothie_bottle",
            "movable",
            smoothie,
            [0.25, -0.30, 0.10],
            mass=0.95,
            friction=0.6,
            parts=shapes.convex_parts,
            description="full smoothie bottle, heavy",
        ),
        BuiltinObject(
            "baking_paper_box",
            "movable",
            paper_box,
            [0.25, -0.45, 0.0225],
            mass=0.15,
            friction=0.6,
            description="long box of baking paper",
        ),
    ]
    task = {
        "name": "cantilever",
        "free_dofs": ["y", "z", "yaw"],
        "bounds": {"y": [-0.10, 0.40], "z": [0.20, 0.45], "yaw": [-math.pi, math.pi]},
        "fixed": {"x": 0.0, "roll": 0.0, "pitch": 0.0},
        "params": {"support": "support_box", "edge": "+y", "touch_tolerance": 0.005},
        # Objects are placed one at a time and each must settle, so whatever comes first
        # rests on the support on its own: the box's centre stays over the support (reach at
        # most half its length), and a box laid on the bottle first reaches less. Half the
        # box's length is the most any arrangement can reach: 100 %.
        "score_range": [0.0, round(float(paper_box.extents.max()) / 2, 4)],
    }
    return BuiltinScene("cantilever", objects, task)


def _book_ramp() -> list[BuiltinObject]:
    """A static pile of books and one book leaning on it: a ramp down towards +x."""
    ramp_angle = math.atan2(0.10, 0.26)
    pile = shapes.box((0.20, 0.20, 0.10))
    book = shapes.box((0.28, 0.20, 0.03))
    # The leaning book rests with its upper end on the pile and its lower end on the table.
    book_centre = [
        0.10 + 0.13 * math.cos(ramp_angle) - 0.015 * math.sin(ramp_angle),
        0.0,
        0.10 - 0.13 * math.sin(ramp_angle) + 0.015 * math.cos(ramp_angle) - 0.002,
    ]
    return [
        BuiltinObject(
            "book_pile", "static", pile, [0.0, 0.0, 0.05], friction=0.5, description="pile of books"
        ),
        BuiltinObject(
            "ramp_book",
            "static",
            book,
            book_centre,
            _axis_angle_quat("y", ramp_angle),
            friction=0.5,
            description="book leaning on the pile: a ramp down towards +x",
        ),
    ]


def dominoes() -> BuiltinScene:
    """Knock over a full tea bottle with a tall bottle and a heavy tin can.

    Free: order, x, y, z of both movable objects inside a 70 x 10 x 70 cm box. A static pile
    of books with one leaning book makes a ramp down towards the target; the can lies on its
    side so that it can roll.
    """
    target = shapes.bottle(
        radius=0.03, height=0.20, neck_radius=0.015, neck_length=0.03, shoulder_length=0.03
    )
    tall = shapes.bottle(
        radius=0.035, height=0.28, neck_radius=0.014, neck_length=0.06, shoulder_length=0.05
    )
    can = shapes.cylinder(radius=0.037, height=0.11)  # a 400 g food can; fits the Panda's hand
    objects = [
        *_book_ramp(),
        BuiltinObject(
            "tea_bottle",
            "target",
            target,
            [0.56, 0.0, 0.10],
            mass=0.5,
            friction=0.5,
            # Full of tea: the centre of mass sits a little below half the height (8.5 cm
            # of 20 cm; the empty neck and shoulder hold no liquid).
            center_of_mass=[0.0, 0.0, -0.015],
            parts=shapes.convex_parts,
            description="full tea bottle, the target",
        ),
        BuiltinObject(
            "tall_bottle",
            "movable",
            tall,
            [0.30, 0.40, 0.14],
            mass=0.35,
            friction=0.5,
            parts=shapes.convex_parts,
            description="tall green bottle",
        ),
        BuiltinObject(
            "tin_can",
            "movable",
            can,
            [0.50, 0.40, 0.04],
            # On its side, turned half a facet about its own axis so that it rests on a face of
            # its 32-gon: turned by x alone it balanced on an edge and rolled away when woken.
            [round(float(v), 6) for v in _can_on_its_side()],
            mass=0.45,
            friction=0.6,
            description="heavy tin can lying on its side",
        ),
    ]
    task = {
        "name": "dominoes",
        "free_dofs": ["x", "y", "z"],
        "bounds": {"x": [0.0, 0.70], "y": [-0.05, 0.05], "z": [0.02, 0.70]},
        "fixed": {},
        "params": {},
        # A toppled target lies on its side: its centre of mass (8.5 cm up, 3 cm radius) moves
        # about 12 cm. Moving it 8 cm counts as knocking it over (100 %).
        "score_range": [0.0, 0.08],
    }
    return BuiltinScene("dominoes", objects, task)


BUILTIN_SCENES = {"stacking": stacking, "cantilever": cantilever, "dominoes": dominoes}
