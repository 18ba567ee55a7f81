"""Build a scene's bodies into a ManiSkill scene: the table, static objects, dynamic bodies and
a parking shelf per copy where unplaced objects wait out of reach.

On the CPU, N copies are built side by side in one PhysX scene on a grid spaced so they never
touch; on the GPU each ManiSkill sub-scene holds one copy and ManiSkill keeps them apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import sapien
import sapien.physx as physx

from simify_scene.errors import SimulationBuildError
from simify_scene.scene_format import ObjectSpec, SceneSpec

PARK_DROP = 2.0  # the parking shelf lies this far below the table top (m)
PARK_GAP = 0.15  # free space between parked objects (m)
FALL_DEPTH = 0.3  # a body this far below the table top has fallen off (m)


@dataclass(frozen=True)
class CopyLayout:
    """Where things go in one copy's frame, and how far apart copies sit.

    Attributes:
        radius: Everything of the task lies within this distance of the origin in (x, y).
        spacing: Distance between neighbouring copies on the CPU grid.
        parking: ``(B, 7)`` pose of each dynamic body (``scene.dynamic`` order) off the table:
            where a movable object waits to be placed and where a fallen body is put away.
        shelf_centre: Centre of the parking shelf (a static box) or None on a plane table.
        shelf_size: Full extents of the parking shelf.
        fall_z: A body below this height has fallen off the table.

    """

    radius: float
    spacing: float
    parking: np.ndarray
    shelf_centre: tuple[float, float, float] | None
    shelf_size: tuple[float, float, float]
    fall_z: float

    @staticmethod
    def for_scene(scene: SceneSpec) -> CopyLayout:
        """Lay out one copy of ``scene``."""
        table = scene.table
        reach = [0.5]
        if table.type == "box":
            reach.append(max(table.size[0], table.size[1]) / 2 * math.sqrt(2))
        for obj in scene.objects:
            size = float(np.linalg.norm(obj.visual.extents))
            reach.append(float(np.linalg.norm(obj.initial_pose.p[:2])) + size)
        for dof in ("x", "y"):
            if dof in scene.task.bounds:
                reach.append(max(abs(v) for v in scene.task.bounds[dof]) + 0.3)
        radius = max(reach)
        dynamic = scene.dynamic
        sizes = [float(np.max(o.visual.extents)) for o in dynamic]
        length = sum(sizes) + PARK_GAP * (len(sizes) + 1)
        y = radius + 1.0
        if table.type == "box":
            shelf_top = table.top_z - PARK_DROP
            shelf_size = (length, max(sizes) + 2 * PARK_GAP, 0.1)
            shelf_centre = (0.0, y, shelf_top - 0.05)
        else:
            shelf_top = table.top_z
            shelf_size = (length, max(sizes), 0.1)
            shelf_centre = None
        parking = np.zeros((len(dynamic), 7))
        x = -length / 2 + PARK_GAP
        for i, (obj, size) in enumerate(zip(dynamic, sizes)):
            bottom = float(obj.hull_vertices[:, 2].min())
            parking[i] = [x + size / 2, y, shelf_top - bottom + 0.002, 1.0, 0.0, 0.0, 0.0]
            x += size + PARK_GAP
        spacing = 2 * (y + shelf_size[1]) + 1.0
        return CopyLayout(
            radius, spacing, parking, shelf_centre, shelf_size, table.top_z - FALL_DEPTH
        )

    def offsets(self, num_copies: int) -> np.ndarray:
        """``(num_copies, 3)`` origins of copies on a square grid."""
        side = int(math.ceil(math.sqrt(num_copies)))
        idx = np.arange(num_copies)
        return np.stack([idx % side, idx // side, np.zeros(num_copies)], -1) * self.spacing


def _material(friction: float, restitution: float) -> physx.PhysxMaterial:
    return physx.PhysxMaterial(
        static_friction=friction, dynamic_friction=friction, restitution=restitution
    )


def add_collision(builder, obj: ObjectSpec, density: float) -> None:
    """Add an object's convex collision parts (its collision mesh, else its visual mesh's
    hull) with its friction and restitution to a SAPIEN actor builder.
    """
    mat = _material(obj.friction, obj.restitution)
    if obj.collision_mesh is not None:
        builder.add_multiple_convex_collisions_from_file(
            str(obj.collision_mesh), material=mat, density=density
        )
    else:
        builder.add_convex_collision_from_file(str(obj.visual_mesh), material=mat, density=density)


def _pose(p, q=(1.0, 0.0, 0.0, 0.0)) -> sapien.Pose:
    return sapien.Pose(p=np.asarray(p, dtype=np.float32), q=np.asarray(q, dtype=np.float32))


class SceneBuilder:
    """Builds bodies of one scene into a ManiSkill scene.

    Args:
        ms_scene: The ``ManiSkillScene`` being loaded.
        scene: The validated scene.
        layout: The copy layout.

    """

    def __init__(self, ms_scene, scene: SceneSpec, layout: CopyLayout):
        self.ms_scene = ms_scene
        self.scene = scene
        self.layout = layout

    def build_support(self, tag: str, offset: np.ndarray) -> None:
        """The table, the static objects and the parking shelf of one copy."""
        table = self.scene.table
        mat = _material(table.friction, table.restitution)
        if table.type == "box":
            half = np.asarray(table.size) / 2
            builder = self.ms_scene.create_actor_builder()
            builder.add_box_collision(half_size=half, material=mat)
            builder.initial_pose = _pose(offset + [0.0, 0.0, table.top_z - half[2]])
            builder.build_static(f"table{tag}")
        elif tag in ("", "-0"):
            # An infinite plane is shared by all copies: build it once.
            builder = self.ms_scene.create_actor_builder()
            builder.add_plane_collision(
                _pose([0.0, 0.0, table.top_z], [0.7071068, 0.0, -0.7071068, 0.0]), material=mat
            )
            builder.initial_pose = _pose([0.0, 0.0, 0.0])
            builder.build_static("table")
        if self.layout.shelf_centre is not None:
            builder = self.ms_scene.create_actor_builder()
            builder.add_box_collision(
                half_size=np.asarray(self.layout.shelf_size) / 2, material=mat
            )
            builder.initial_pose = _pose(offset + np.asarray(self.layout.shelf_centre))
            builder.build_static(f"parking{tag}")
        for obj in self.scene.by_role("static"):
            builder = self.ms_scene.create_actor_builder()
            add_collision(builder, obj, density=1000.0)
            builder.initial_pose = _pose(offset + obj.initial_pose.p, obj.initial_pose.q)
            actor = builder.build_static(f"{obj.name}{tag}")
            self._check_shapes(actor, obj)

    def build_dynamic(self, tag: str, offset: np.ndarray) -> list:
        """The dynamic bodies of one copy (``scene.dynamic`` order), movable ones parked."""
        actors = []
        for i, obj in enumerate(self.scene.dynamic):
            builder = self.ms_scene.create_actor_builder()
            density = obj.resolved_mass / obj.collision_volume
            add_collision(builder, obj, density=density)
            if obj.role == "movable":
                park = self.layout.parking[i]
                builder.initial_pose = _pose(offset + park[:3], park[3:])
            else:
                builder.initial_pose = _pose(offset + obj.initial_pose.p, obj.initial_pose.q)
            actor = builder.build(f"{obj.name}{tag}")
            self._check_shapes(actor, obj)
            for entity in actor._objs:
                body = entity.find_component_by_type(physx.PhysxRigidDynamicComponent)
                scale = obj.resolved_mass / body.mass
                body.mass = obj.resolved_mass
                body.inertia = np.asarray(body.inertia) * scale
                if obj.center_of_mass is not None:
                    body.cmass_local_pose = _pose(obj.center_of_mass, body.cmass_local_pose.q)
            actors.append(actor)
        return actors

    def _check_shapes(self, actor, obj: ObjectSpec) -> None:
        # SAPIEN drops shapes that fail to cook without a word: count what was built.
        for entity in actor._objs:
            body = entity.find_component_by_type(physx.PhysxRigidBaseComponent)
            built = len(body.collision_shapes) if body is not None else 0
            if built != len(obj.convex_parts):
                source = obj.collision_mesh or obj.visual_mesh
                raise SimulationBuildError(
                    f"{self.scene.scene_file}: object {obj.name!r}: {len(obj.convex_parts)} convex"
                    f" part(s) in {source.name}, but PhysX cooked {built}; the mesh is likely"
                    " degenerate or too thin to cook"
                )
