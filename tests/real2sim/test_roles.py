"""The default task blocks of real2sim: where a Stacking tower stands."""

import numpy as np
import trimesh

from real2sim.roles import TOWER_CLEARANCE, TOWER_RANGE, TaskObject, default_task


def standing(name: str, x: float, y: float, size) -> TaskObject:
    mesh = trimesh.creation.box(size)
    mesh.apply_translation([x, y, size[2] / 2])
    return TaskObject(name, "movable", mesh)


def test_a_tower_is_not_built_where_an_object_still_stands():
    # three objects in a row: their centre is the middle one's place
    row = [standing("box", -0.14, 0.0, (0.05, 0.09, 0.17)),
           standing("can", 0.0, 0.05, (0.068, 0.068, 0.1)),
           standing("tin", 0.14, 0.0, (0.1, 0.06, 0.08))]  # fmt: skip
    block = default_task("stacking", row)
    spot = np.array([block["fixed"]["x"], block["fixed"]["y"]])
    centre = np.mean([o.mesh.bounds.mean(axis=0)[:2] for o in row], axis=0)
    tower = 0.17 / 2  # the box may lie on its side
    for o in row:
        disc = np.linalg.norm(o.mesh.extents[:2]) / 2
        gap = np.linalg.norm(spot - o.mesh.bounds.mean(axis=0)[:2]) - tower - disc
        assert gap >= TOWER_CLEARANCE - 1e-3, o.name
    assert 0.05 < np.linalg.norm(spot - centre) <= TOWER_RANGE
    assert block["free_dofs"] == ["z", "roll", "pitch"] and block["fixed"]["yaw"] == 0.0


def test_where_nothing_is_free_the_tower_stands_at_the_centre():
    # objects everywhere around: no free spot within range, so the tower keeps the centre
    crowd = [standing(f"o{i}", x, y, (0.1, 0.1, 0.1))
             for i, (x, y) in enumerate((x, y) for x in np.arange(-0.4, 0.41, 0.15)
                                        for y in np.arange(-0.4, 0.41, 0.15))]  # fmt: skip
    block = default_task("stacking", crowd)
    centre = np.mean([o.mesh.bounds.mean(axis=0)[:2] for o in crowd], axis=0)
    assert np.allclose([block["fixed"]["x"], block["fixed"]["y"]], centre, atol=1e-4)
