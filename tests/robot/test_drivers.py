"""The drivers: simulated Panda, dry run, and the Franka driver against a fake arm."""

import sys

import numpy as np
import pytest
import trimesh

from robot.drivers import DRIVERS, DriverError, DriverUnavailable, make_driver, resample
from robot.drivers.base import check_segment, panda_limits
from robot.drivers.dry_run import load_trajectories, validate_file
from robot.drivers.franka import FakeFranka, FrankaDriver
from robot.timing import hold
from robot.trajectory import Segment, TimedTrajectory
from simify_scene.scene_format import FORMAT
from simify_scene.scene_writer import write_scene_dir

# ManiSkill's Panda "rest" keyframe: the TCP hangs 17 cm above the world origin, hand down.
REST = np.array([0.0, np.pi / 8, 0.0, -5 * np.pi / 8, 0.0, 3 * np.pi / 4, np.pi / 4])
# IK of the rest TCP pose moved 20 cm straight down (z = -3 cm, below the table top):
# a descent towards it meets the 5 cm box at the origin on the way.
BELOW_TABLE = np.array([0.0, 0.81225237, 0.0, -1.88068281, 0.0, 2.69293521, 0.78539805])
BOX = 0.05
# The rest TCP pose lowered to 8.45 cm: the open fingertips hang 2.5 cm above the box top, their
# inner faces 1.5 cm out from its sides; 2.9 cm from the box, touching nothing.
ABOVE_BOX = np.array([0.0, 0.55236578, 0.0, -1.96652529, 0.0, 2.51889107, 0.78539816])


def smooth(q0, q1, duration, n=60) -> TimedTrajectory:
    """A rest-to-rest cubic from q0 to q1 with consistent velocities and accelerations."""
    t = np.linspace(0.0, duration, n)
    s = t / duration
    delta = np.asarray(q1) - np.asarray(q0)
    q = q0 + (3 * s**2 - 2 * s**3)[:, None] * delta
    v = ((6 * s - 6 * s**2) / duration)[:, None] * delta
    a = ((6 - 12 * s) / duration**2)[:, None] * delta
    return TimedTrajectory(t, q, v, a)


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    scene = {
        "format": FORMAT,
        "name": "one_box",
        "gravity": [0.0, 0.0, -9.81],
        "table": {"type": "plane", "top_z": 0.0, "friction": 0.6, "restitution": 0.0},
        "objects": [
            {
                "name": "box",
                "role": "movable",
                "visual_mesh": "box.obj",
                "mass": 0.1,
                "friction": 0.5,
                "restitution": 0.0,
                "initial_pose": {"p": [0.0, 0.0, BOX / 2], "q": [1.0, 0.0, 0.0, 0.0]},
            },
            {
                "name": "block",
                "role": "static",
                "visual_mesh": "block.obj",
                "density": 500.0,
                "friction": 0.5,
                "restitution": 0.0,
                "initial_pose": {"p": [0.2, 0.3, 0.05], "q": [1.0, 0.0, 0.0, 0.0]},
            },
        ],
        "task": {
            "name": "stacking",
            "free_dofs": ["z"],
            "bounds": {"z": [0.0, 0.3]},
            "fixed": {"x": 0.0, "y": 0.0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0},
            "params": {},
            "score_range": [0.0, 0.1],
        },
        "placement_noise": {"position_std": 0.01, "rotation_std": 0.02},
        "provenance": {"generator": "test_drivers"},
    }
    meshes = {
        "box.obj": trimesh.creation.box((BOX, BOX, BOX)),
        "block.obj": trimesh.creation.box((0.1, 0.1, 0.1)),
    }
    return write_scene_dir(tmp_path_factory.mktemp("scene") / "one_box", scene, meshes)


@pytest.fixture
def sim(box_scene):
    driver = make_driver("sim")
    driver.start(box_scene, REST)
    yield driver
    driver.close()


# ---------------------------------------------------------------------------- sim
def test_sim_follows_a_joint_trajectory_to_its_end(sim):
    target = REST + np.array([0.3, -0.2, 0.1, 0.2, 0.0, 0.1, 0.0])
    result = sim.execute(Segment("approach", smooth(REST, target, 1.5)))
    assert result.status == "reached", result.reason
    assert np.abs(result.qpos - target).max() < 0.01
    assert np.allclose(sim.qpos(), result.qpos)
    assert result.max_force < 1.0  # nothing touched
    box = sim.object_pose("box")
    assert np.allclose(box[:3], [0.0, 0.0, BOX / 2], atol=1e-3)  # from the physics, untouched
    assert sim.steps > 0 and sim.steps_per_second > 0
    assert sim.frames() == []  # render_backend="none": no renderer, no frames

    back = sim.execute(Segment("retreat", smooth(target, REST, 1.0), gripper=0.0))
    assert back.status == "reached"
    assert back.gripper < 0.002  # closed on nothing

    far = smooth(REST + 0.5, REST, 1.0)  # starts half a radian away from the arm
    refused = sim.execute(Segment("approach", far))
    assert refused.status == "error" and "starts" in refused.reason
    assert np.allclose(sim.object_pose("block")[:3], [0.2, 0.3, 0.05])  # a static object
    with pytest.raises(KeyError, match="box"):
        sim.object_pose("nothing")


def test_sim_guarded_descent_stops_at_contact(sim):
    closed = sim.execute(Segment("grasp", None, gripper=0.0))  # fingertips meet the box top
    assert closed.status == "reached" and closed.gripper < 0.002
    threshold = 10.0
    descent = Segment(
        "descent", smooth(REST, BELOW_TABLE, 4.0), guarded=True, force_threshold=threshold
    )
    z0 = sim.tcp_pose()[2]
    result = sim.execute(descent)
    assert result.status == "stopped", result.reason
    assert result.max_force > threshold
    assert result.reason.endswith("(on box)")  # what the fingers pressed on, by name
    assert result.progress < 0.8  # well before the end of the trajectory
    z = sim.tcp_pose()[2]
    assert BOX < z < BOX + 0.02  # the fingertips rest on the box top
    assert z0 - z > 0.08
    assert abs(sim.object_pose("box")[2] - BOX / 2) < 2e-3  # pressed on, not pushed into
    held = sim.qpos()
    sim.hold(0.5)  # holds position after the stop
    assert np.abs(sim.qpos() - held).max() < 2e-3


def test_sim_fingers_close_at_the_hand_speed(sim):
    """Not slammed shut: a target set closed at once moved the fingers 1.4 cm in one control
    step (0.7 m/s), and the impact flung a can out of the hand (Stacking, end to end)."""
    closed = sim.execute(Segment("grasp", None, gripper=0.0))
    assert closed.status == "reached" and closed.gripper < 0.002
    assert closed.time >= 0.08 / sim.gripper_speed - sim.dt  # open (8 cm) to shut at 5 cm/s
    opened = sim.execute(Segment("release", None, gripper=0.08))
    assert opened.gripper > 0.078 and opened.time >= 0.08 / sim.gripper_speed - sim.dt


def test_sim_hold_pressed_off_its_target_still_opens_the_hand(sim):
    """A release's hold, where a contact keeps the arm a little off it (a held object pressed
    onto its support at the end of the descent), is no motion blocked: the hand opens."""
    sim.execute(Segment("grasp", None, gripper=0.0))
    down = Segment("descent", smooth(REST, BELOW_TABLE, 4.0), guarded=True, force_threshold=10.0)
    q = sim.execute(down).qpos  # the fingertips on the box top
    pressed = q + 0.05 * (BELOW_TABLE - REST)  # 1 cm further down, into the box
    pushed = sim.execute(Segment("descent", smooth(q, pressed, 0.5)))
    assert pushed.status == "error" and "did not reach the end" in pushed.reason
    assert np.abs(sim.qpos() - pressed).max() > sim.reach_tolerance  # the box holds it off
    released = sim.execute(Segment("release", hold(pressed, 0.5, 0.01), gripper=0.08))
    assert released.status == "reached", released.reason
    assert released.gripper > 0.07


@pytest.mark.parametrize("offset", [None, "default"])
def test_sim_open_hand_near_a_resting_object_does_not_wake_it(box_scene, offset):
    """An open hand 2.9 cm from an object: no contact pair, the object stays asleep.

    With ManiSkill's 2 cm contact offset on the robot too (``None``), PhysX pairs the fingers
    with the box 4 cm apart and wakes it: what let the Dominoes tin can, balanced on an edge of
    its hull, roll out of the hand's way before the fingers got around it.
    """
    import sapien

    kwargs = {} if offset == "default" else {"robot_contact_offset": offset}
    driver = make_driver("sim", **kwargs)
    driver.start(box_scene, REST)
    try:
        result = driver.execute(Segment("approach", smooth(REST, ABOVE_BOX, 1.0)))
        assert result.status == "reached" and result.max_force < 1e-6, result.reason
        driver.hold(0.2)
        box = driver.env.objects["box"]._objs[0]
        body = box.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        robot = {id(link._objs[0]) for link in driver.env.agent.robot.get_links()}
        pairs = [
            c for c in driver.env.scene.px.get_contacts()
            if {id(b) for b in c.bodies} & robot and id(body) in {id(b) for b in c.bodies}
        ]  # fmt: skip
        asleep = body.is_sleeping
        if offset is None:
            assert pairs and not asleep  # the old behaviour: paired and woken 2.9 cm away
        else:
            assert not pairs and asleep
    finally:
        driver.close()


# ---------------------------------------------------------------------------- dry run
def test_dry_run_writes_validated_trajectories(tmp_path, box_scene):
    path = tmp_path / "out" / "trajectories.json"
    driver = make_driver("dry-run", path=path)
    driver.start(box_scene, REST)
    mid = REST + np.array([0.2, 0.1, 0.0, 0.1, 0.0, 0.0, 0.0])
    segments = [
        Segment("approach", smooth(REST, mid, 1.0)),
        Segment("grasp", None, gripper=0.0),
        Segment("descent", smooth(mid, REST, 1.0), guarded=True, force_threshold=5.0),
    ]
    results = driver.run(segments)
    assert [r.status for r in results] == ["reached"] * 3
    q_start, loaded = load_trajectories(path)
    assert np.allclose(q_start, REST)
    assert [s.name for s in loaded] == ["approach", "grasp", "descent"]
    assert loaded[2].guarded and loaded[2].force_threshold == 5.0 and loaded[1].gripper == 0.0
    assert np.allclose(loaded[0].trajectory.qpos, segments[0].trajectory.qpos)
    assert validate_file(path) == []
    assert np.allclose(driver.object_pose("box")[:3], [0.0, 0.0, BOX / 2])

    before = path.read_bytes()
    beyond = REST.copy()
    beyond[3] = -0.01  # panda_joint4's upper limit is -0.0698 rad
    bad = driver.execute(Segment("retreat", smooth(REST, beyond, 1.0)))
    assert bad.status == "error"
    assert "panda_joint4" in bad.reason and "upper limit" in bad.reason
    jump = driver.execute(Segment("retreat", smooth(mid, REST, 1.0)))  # not where descent ended
    assert jump.status == "error" and "starts" in jump.reason
    assert path.read_bytes() == before  # nothing written for a bad segment
    assert sorted(p.name for p in path.parent.iterdir()) == ["trajectories.json"]


def test_segment_checker_names_each_problem():
    nan = smooth(REST, REST + 0.1, 1.0)
    nan.qpos[5, 2] = np.nan
    assert "non-finite" in check_segment(Segment("lift", nan))[0]
    fast = smooth(REST, REST + 0.5, 0.1)  # 7.5 rad/s peak
    assert "velocity" in check_segment(Segment("lift", fast))[0]
    assert "unknown segment" in check_segment(Segment("dance", None))[0]
    assert "gripper" in check_segment(Segment("grasp", None, gripper=0.2))[0]
    limits = panda_limits()
    assert limits.upper[3] == pytest.approx(-0.0698) and limits.velocity[0] == pytest.approx(2.175)


# ---------------------------------------------------------------------------- franka
def no_collision(qs, segment):
    return np.zeros(len(qs), dtype=bool)


def fixed_tcp(q):
    return np.array([0.1, 0.0, 0.3])


def test_franka_without_pylibfranka_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pylibfranka", None)  # import fails even if installed
    with pytest.raises(DriverUnavailable, match=r"simify\[franka\]"):
        make_driver("franka", host="172.16.0.2", fk=fixed_tcp, collision_check=no_collision)


def test_fake_franka_receives_exactly_the_validated_commands():
    fake = FakeFranka(REST)
    driver = FrankaDriver(connection=fake, fk=fixed_tcp, collision_check=no_collision)
    driver.start(None, REST)
    target = REST + np.array([0.3, -0.2, 0.1, 0.2, 0.0, 0.1, 0.0])
    segment = Segment("approach", smooth(REST, target, 2.0), gripper=0.04)
    expected = driver.commands_for(segment, REST)
    result = driver.execute(segment)
    assert result.status == "reached", result.reason
    sent = np.array(fake.commands)
    assert np.array_equal(sent, expected)
    # 2 s at 1 kHz, and the moving average's window - 1 more (it smooths the jerk)
    extra = driver.window - 1
    assert extra == 4 and len(sent) == 2000 + extra
    assert np.allclose(sent[-1], target)
    # the planned trajectory, lagged by the filter's (window - 1) / 2 ms
    lagged = np.vstack([np.repeat(REST[None], extra // 2, 0), resample(segment.trajectory, 0.001)])
    assert np.abs(sent[: len(lagged)] - lagged).max() < 1e-5
    assert fake.finished == [False] * (1999 + extra) + [True]
    assert fake.gripper_commands == [0.04]

    def below_table(q):
        return np.array([0.3, 0.0, -0.5]) if q[0] > REST[0] + 0.35 else fixed_tcp(q)

    def hits(qs, segment):
        return qs[:, 1] < target[1] - 0.05

    beyond = target.copy()
    beyond[3] = -0.01  # above panda_joint4's upper limit
    outside = FrankaDriver(connection=fake, fk=below_table, collision_check=no_collision)
    colliding = FrankaDriver(connection=fake, fk=fixed_tcp, collision_check=hits)
    refused = {
        "limit": (driver, Segment("lift", smooth(target, beyond, 2.0))),
        "workspace": (
            outside,
            Segment("lift", smooth(target, target + [0.2, 0, 0, 0, 0, 0, 0], 2)),
        ),
        "collision": (
            colliding,
            Segment("lift", smooth(target, target - [0, 0.1, 0, 0, 0, 0, 0], 2)),
        ),
    }
    for what, (drv, seg) in refused.items():
        drv.start(None, target)
        outcome = drv.execute(seg)
        assert outcome.status == "error", what
        assert "refused before sending anything" in outcome.reason, what
        why = {"limit": "upper limit", "workspace": "workspace box", "collision": "in collision"}
        assert why[what] in outcome.reason, outcome.reason
        assert len(fake.commands) == 2000 + extra, what  # nothing more was sent
    assert "panda_joint4" in driver.execute(refused["limit"][1]).reason


def test_franka_refuses_a_trajectory_through_an_obstacle_of_the_planners_world():
    """With the executor's planner (its world holds the obstacles) nothing unchecked is sent."""
    from robot.planning import BoxObstacle, Obstacles, Planner

    planner = Planner()  # base at (-0.615, 0, 0): REST's TCP hangs 17 cm above the origin
    start = planner.fk(REST)
    low = planner.ik(planner.offset_pose(start, [0.0, 0.0, -0.13]), REST)  # TCP 4 cm up
    assert low is not None
    down = Segment("transfer", smooth(REST, low, 2.0))
    with pytest.raises(DriverError, match="nothing is sent unchecked"):
        FrankaDriver(connection=FakeFranka(REST)).start(None, REST)

    block = BoxObstacle("block", (0.12, 0.12, 0.06), (0.0, 0.0, 0.03, 1.0, 0.0, 0.0, 0.0))
    for world, expected in ((Obstacles(), "reached"), (Obstacles([block]), "error")):
        planner.set_obstacles(world)
        fake = FakeFranka(REST)
        driver = FrankaDriver(connection=fake)
        driver.use_planner(planner)
        driver.start(None, REST)
        result = driver.execute(down)
        assert result.status == expected, result.reason
        if expected == "error":
            assert "refused before sending anything" in result.reason
            assert "in collision" in result.reason and "block" in result.reason
            assert fake.commands == [] and fake.motions == 0
        else:
            assert len(fake.commands) == 2004 and np.allclose(fake.commands[-1], low)


def test_fake_franka_fault_mid_motion_stops_and_reports():
    fake = FakeFranka(REST, fail_at=500)
    driver = FrankaDriver(connection=fake, fk=fixed_tcp, collision_check=no_collision)
    driver.start(None, REST)
    target = REST + np.array([0.2, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    result = driver.execute(Segment("transfer", smooth(REST, target, 1.0)))
    assert result.status == "error"
    assert "'transfer'" in result.reason and "stage transfer" in result.reason
    assert "mid-motion at command 500/1004" in result.reason and "injected" in result.reason
    assert fake.stopped and len(fake.commands) == 500
    assert result.stage == "transfer" and 0.4 < result.progress < 0.6
    again = driver.execute(Segment("pre_place", smooth(result.qpos, target, 1.0)))
    assert again.status == "error" and again.reason.startswith("refused")
    assert len(fake.commands) == 500


def test_fake_franka_guarded_descent_stops_on_external_force():
    def force(q):  # contact once joint 2 has moved 0.1 rad down
        return np.array([0.0, 0.0, 15.0]) if q[1] > REST[1] + 0.1 else np.zeros(3)

    fake = FakeFranka(REST, force=force)
    driver = FrankaDriver(connection=fake, fk=fixed_tcp, collision_check=no_collision)
    driver.start(None, REST)
    segment = Segment("descent", smooth(REST, BELOW_TABLE, 4.0), guarded=True, force_threshold=10)
    result = driver.execute(segment)
    assert result.status == "stopped" and result.max_force >= 15.0
    assert result.progress < 0.5
    assert fake.finished[-1] and sum(fake.finished) == 1  # decelerated, then ended the motion
    steps = np.diff(np.array(fake.commands), axis=0)
    assert np.abs(steps[-1]).max() < 1e-6  # at rest at the end of the ramp


def test_registry_lists_valid_names():
    assert set(DRIVERS) == {"sim", "dry-run", "franka", "fake-franka"}
    with pytest.raises(ValueError, match="dry-run"):
        make_driver("simulator")
