"""Every built-in object must rest at its initial pose, even when nudged.

A body balanced on an edge stays put only while PhysX lets it sleep: the Dominoes can once lay
with a vertex row of its 32-gon pointing down and rolled off the table as soon as the arm woke
it. Here each dynamic body gets a small spin, and after 3 s it must not have moved.
"""

import numpy as np
import pytest
import sapien
from sapien import physx

from simify_gym.builtin import builtin_scene_dir
from simify_gym.sim.build import add_collision
from simify_scene.geometry import quat_angle
from simify_scene.scene_format import load_scene

NUDGE = 0.02  # rad/s about a random axis: far below anything an arm's approach imparts


def _initial_scene(spec):
    scene = sapien.Scene([physx.PhysxCpuSystem()])
    scene.set_timestep(1 / 100)
    table = spec.table
    half = np.array(table.size) / 2 if table.type == "box" else np.array([5.0, 5.0, 0.05])
    builder = scene.create_actor_builder()
    table_material = physx.PhysxMaterial(table.friction, table.friction, table.restitution)
    builder.add_box_collision(half_size=half, material=table_material)
    builder.set_initial_pose(sapien.Pose([0, 0, table.top_z - half[2]]))
    builder.build_static("table")
    bodies = {}
    for obj in spec.objects:
        builder = scene.create_actor_builder()
        add_collision(builder, obj, density=1000.0)  # the mass is set below
        builder.set_initial_pose(sapien.Pose(obj.initial_pose.p, obj.initial_pose.q))
        if obj.role == "static":
            builder.build_static(obj.name)
            continue
        entity = builder.build(obj.name)
        body = entity.find_component_by_type(physx.PhysxRigidDynamicComponent)
        body.mass = obj.resolved_mass
        bodies[obj.name] = body
    return scene, bodies


@pytest.mark.parametrize("name", ["stacking", "cantilever", "dominoes"])
def test_builtin_objects_rest_at_their_initial_poses_when_nudged(name):
    spec = load_scene(builtin_scene_dir(name))
    scene, bodies = _initial_scene(spec)
    rng = np.random.default_rng(0)
    start = {}
    for obj_name, body in bodies.items():
        axis = rng.normal(size=3)
        body.angular_velocity = NUDGE * axis / np.linalg.norm(axis)
        body.wake_up()
        start[obj_name] = body.entity.pose
    for _ in range(300):
        scene.step()
    for obj_name, body in bodies.items():
        before, after = start[obj_name], body.entity.pose
        moved = float(np.linalg.norm(np.asarray(after.p) - np.asarray(before.p)))
        turned = float(np.degrees(quat_angle(np.asarray(after.q), np.asarray(before.q))))
        assert moved < 0.005 and turned < 3.0, (
            f"{name}: {obj_name} moved {moved * 1000:.1f} mm and turned {turned:.1f} deg "
            "from its initial pose after a small nudge (does it rest on an edge?)"
        )
