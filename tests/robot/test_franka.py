"""The Franka driver's motion safety, and the fake Franka that checks commands as libfranka does."""

import numpy as np
import pytest

from robot.collision_world import TCP_BOX
from robot.drivers import make_driver
from robot.drivers.base import PANDA_JERK_LIMITS, command_stream_problems, panda_limits, resample
from robot.drivers.command_stream import CommandStream
from robot.drivers.fake_franka import REFLEX_FORCE, SimFranka
from robot.drivers.franka import CollisionBehavior, FakeFranka, FrankaDriver
from robot.drivers.franka_monitor import (
    ACCELERATION_JUMP,
    POSITION,
    REFLEX,
    START_POSE,
    VELOCITY,
    VELOCITY_JUMP,
    CommandMonitor,
    FrankaError,
)
from robot.drivers.sim import SimDriver
from robot.drivers.space_checks import check_indices, max_sweep, reach
from robot.executor import Executor
from robot.trajectory import Segment, TimedTrajectory
from tests.robot.test_drivers import BELOW_TABLE, REST, box_scene, smooth  # noqa: F401
from tests.robot.test_executor import GOAL, plan_for
from tests.robot.test_executor import box_scene as table_scene

DT = 0.001
LIMITS = panda_limits()
JERK = np.asarray(PANDA_JERK_LIMITS)


def no_collision(qs, segment):
    return np.zeros(len(qs), dtype=bool)


def fixed_tcp(q):
    return np.array([0.1, 0.0, 0.3])


def driver_for(fake, **kwargs):
    options = {"fk": fixed_tcp, "collision_check": no_collision, **kwargs}
    driver = FrankaDriver(connection=fake, **options)
    driver.start(None, fake.q)
    return driver


def joint_move(q0, joint, delta, times, vel=None):
    """Samples moving one joint by ``delta`` at ``times``, velocities ``vel`` (zero default)."""
    n = len(times)
    q = np.tile(q0, (n, 1))
    q[:, joint] += delta
    v = np.zeros((n, 7)) if vel is None else vel
    return TimedTrajectory(np.asarray(times, float), q, v, np.zeros((n, 7)))


@pytest.fixture(scope="module")
def planned():
    """A trajectory planned and timed by the project at full speed (a 1.2 s reach)."""
    from robot.pick_planning import READY
    from robot.planning import Planner
    from robot.timing import time_path

    planner = Planner()
    goal = READY + np.array([1.2, 0.5, -0.6, 0.8, 0.7, -0.5, 1.0])
    path = planner.plan_to_qpos(READY, goal)
    assert isinstance(path, np.ndarray), path
    return READY, time_path(path, planner.limits, speed=1.0)


# ---------------------------------------------------------------------------- driver checks
def _position_segment():
    # samples within panda_joint4's upper limit (-0.0698), the middle one on it moving out:
    # the interpolated commands pass it between samples
    q0 = REST.copy()
    vel = np.zeros((3, 7))
    vel[1, 3] = 0.5
    delta = np.array([0.0, -0.0698 - q0[3], 0.0])[:, None] * np.eye(7)[3]
    traj = TimedTrajectory(np.array([0.0, 1.0, 2.0]), q0 + delta, vel, np.zeros((3, 7)))
    return {}, Segment("lift", traj), "panda_joint4 = "


def _jitter():
    times = np.arange(101) * DT
    q = np.tile(REST, (len(times), 1))
    q[1:-1, 1] += 1.5e-6 * (-1.0) ** np.arange(len(times) - 2)
    return TimedTrajectory(times, q, np.zeros_like(q), np.zeros_like(q))


REFUSALS = {
    "position": _position_segment,
    # sample velocities 0, finite difference 1.5 rad/s: the quintic between them peaks at
    # 1.875 * 1.5 = 2.81 > 2.175 rad/s (more than a 10 % slow-down can mend), with
    # accelerations under 14.5 rad/s^2
    "velocity": lambda: (
        {},
        Segment("lift", joint_move(REST, 0, np.array([0.0, 0.9]), [0.0, 0.6])),
        "panda_joint1 velocity",
    ),
    # 6 * 0.1 / 0.25^2 = 9.6 rad/s^2 on panda_joint2 (limit 7.5) at 0.6 rad/s
    "acceleration": lambda: (
        {},
        Segment("lift", smooth(REST, REST + 0.1 * np.eye(7)[1], 0.25)),
        "panda_joint2 acceleration",
    ),
    # samples every millisecond jittering by 1.5 urad: accelerations of 6 rad/s^2 (limit 7.5)
    # flipping sign every command, 12000 rad/s^3, without the moving average (the default
    # window accepts it: see test_the_smoothing_holds_the_jerk)
    "jerk": lambda: ({"smoothing_window": 1}, Segment("lift", _jitter()), "panda_joint2 jerk"),
    "workspace": lambda: (
        {"fk": lambda q: np.array([0.1 + q[0], 0.0, 0.3])},
        Segment("lift", smooth(REST, REST + 0.8 * np.eye(7)[0], 2.0)),
        "leaves the workspace box",
    ),
    # a guard at 45 N under the default 60 N reflex: the reflex would stop the arm first
    "guard": lambda: (
        {},
        Segment(
            "descent",
            smooth(REST, REST + 0.05 * np.eye(7)[1], 1.0),
            guarded=True,
            force_threshold=45.0,
        ),
        "the reflex would stop the arm first",
    ),
    "collision": lambda: (
        {"collision_check": lambda qs, s: qs[:, 0] > 0.4},
        Segment("lift", smooth(REST, REST + 0.5 * np.eye(7)[0], 2.0)),
        "would be in collision",
    ),
}


@pytest.mark.parametrize("kind", list(REFUSALS))
def test_driver_refuses_each_limit_before_sending(kind):
    kwargs, segment, why = REFUSALS[kind]()
    fake = FakeFranka(REST)
    driver = driver_for(fake, **kwargs)
    result = driver.execute(segment)
    assert result.status == "error", kind
    assert "refused before sending anything" in result.reason
    assert why in result.reason, result.reason
    assert fake.commands == [] and fake.motions == 0
    if kind != "workspace":  # the trajectory itself passes the segment check
        from robot.drivers.base import check_segment

        assert check_segment(segment) == []


def test_start_sets_the_reflex_above_the_guards():
    fake = FakeFranka(REST)
    driver_for(fake, reflex_force=80.0)
    behavior = fake.collision_behavior
    assert behavior.force[:3] == (80.0, 80.0, 80.0)  # libfranka's examples' 20 N, x 4
    assert np.allclose(behavior.torque, 4.0 * np.array([20, 20, 18, 18, 16, 14, 12]))
    move = smooth(REST, REST + 0.05 * np.eye(7)[1], 1.0)
    segment = Segment("descent", move, guarded=True, force_threshold=50.0)
    assert driver_for(FakeFranka(REST), reflex_force=80.0).execute(segment).status == "reached"


def test_the_smoothing_holds_the_jerk():
    segment = REFUSALS["jerk"]()[1]
    fake = FakeFranka(REST)
    result = driver_for(fake).execute(segment)
    assert result.status == "reached", result.reason
    sent = np.array(fake.commands)
    previous = np.repeat(REST[None], 3, 0)
    assert command_stream_problems("lift", sent, previous, LIMITS, JERK, DT) == []


def test_collision_checks_hold_the_sweep_bound():
    """A 5 mrad band of joint 1 (6 mm of arm at 1.23 m) that a check every 10 ms steps over."""
    segment = Segment("transfer", smooth(REST, REST + 0.9 * np.eye(7)[0], 1.0))
    fake = FakeFranka(REST)
    window = driver_for(fake).window
    commands = CommandStream.plan(segment.trajectory, REST, DT, window).commands
    fast = int(np.argmax(np.abs(np.diff(commands[:, 0]))) // 10 * 10)
    centre = 0.5 * (commands[fast, 0] + commands[fast + 10, 0])
    assert commands[fast + 10, 0] - commands[fast, 0] > 0.012  # 1.35 rad/s: 13.5 mrad a stride

    def band(qs, seg):
        return np.abs(qs[:, 0] - centre) < 0.0025

    assert not band(commands[::10], segment).any()  # every 10th command misses it
    radii = reach()
    index = check_indices(commands, REST, radii, 0.005, 10)
    assert max_sweep(commands, REST, radii, index) <= 0.005
    assert len(index) < len(commands) / 3  # far fewer checks than commands
    result = driver_for(fake, collision_check=band).execute(segment)
    assert result.status == "error" and "would be in collision" in result.reason
    assert fake.commands == []


def test_a_still_arm_opens_its_hand_where_it_touches_but_does_not_move_into_contact():
    """A release at the end of a descent that met its support: the arm is already there."""
    touching = lambda qs, seg: np.ones(len(qs), dtype=bool)  # noqa: E731  (every pose collides)
    still = Segment("release", smooth(REST, REST, 0.2), gripper=0.08)
    fake = FakeFranka(REST)
    result = driver_for(fake, collision_check=touching).execute(still)
    assert result.ok, result.reason
    assert fake.gripper_commands == [0.08]
    moving = Segment("retreat", smooth(REST, REST + 0.05 * np.eye(7)[0], 0.5))
    result = driver_for(fake, collision_check=touching).execute(moving)
    assert result.status == "error" and "would be in collision" in result.reason


def test_a_retreat_and_an_approach_may_touch_with_their_fingers_but_not_with_the_hand():
    """The look after a release puts the object between the fingers into the planner's world:
    the retreat may start with finger contacts, and an approach end with them, not the hand's.
    """
    from robot.motion import plan_retreat
    from robot.planning import BoxObstacle, Obstacles, Planner

    planner = Planner()
    out = plan_retreat(planner, REST, 0.1, speed=0.5, dt=0.01)
    back = Segment("retreat", out)
    # the same line the other way: an approach that ends with the fingers around the box
    into = TimedTrajectory(out.times, out.qpos[::-1], -out.qvel[::-1], out.qacc[::-1])
    x, y, z = planner.fk(REST)[:3]
    # 3 cm tall around the TCP: between the fingers; 16 cm: up to the hand as well
    for height, expected in ((0.03, "reached"), (0.16, "error")):
        held = BoxObstacle("held", (0.12, 0.12, height), (x, y, z, 1.0, 0.0, 0.0, 0.0))
        planner.set_obstacles(Obstacles([held]))
        touching = planner.collisions(REST)
        assert any("finger" in pair for pair in touching)
        assert any("panda_hand" in pair for pair in touching) == (expected == "error")
        for segment, start in ((back, REST), (Segment("approach", into), into.qpos[0])):
            fake = FakeFranka(start)
            driver = FrankaDriver(connection=fake)
            driver.use_planner(planner)
            driver.start(None, start)
            result = driver.execute(segment)
            assert result.status == expected, (segment.name, result.reason)
            assert expected == "reached" or fake.commands == []
            if expected == "error" and segment.name == "retreat":
                assert "panda_hand-held" in result.reason  # refused for its hand
    # the retreat is refused for its hand; the approach for its fingers meeting the tall box
    # 9 cm above the end, out of their allowance
    assert "command 70" in result.reason and "panda_leftfinger-held" in result.reason


def test_the_planner_keeps_every_link_under_a_ceiling():
    """A cell's roof: with ``ceiling=`` the Franka driver's planner plans every link under it."""
    from robot.planning import Planner

    planner = Planner()
    upright = np.array([0.0, 0.0, 0.0, -0.0698, 0.0, 3.0, 0.0])  # the arm straight up
    assert planner.fk(upright)[2] > 0.9 and planner.collisions(upright) == []
    FrankaDriver(connection=FakeFranka(REST), planner=planner)  # no ceiling by default
    assert planner.collisions(upright) == [TCP_BOX]  # only its TCP, above the workspace
    FrankaDriver(connection=FakeFranka(REST), planner=planner, ceiling=0.9)
    assert "workspace_ceiling" in " ".join(planner.collisions(upright))
    assert planner.collisions(REST) == []
    assert not isinstance(planner.plan_to_qpos(REST, upright), np.ndarray)


def test_the_planner_keeps_the_tcp_inside_the_workspace_box_less_its_margins():
    """The driver refuses a TCP within 5 mm of its workspace box's walls; its planner keeps
    the TCP 1 cm farther in, so a plan is not refused at the wall."""
    from robot.drivers.franka import DEFAULT_WORKSPACE, PLANNER_SLACK
    from robot.planning import Planner

    planner = Planner()
    raised = REST + np.array([0.0, -0.3, 0.0, 0.3, 0.0, 0.0, 0.0])
    low, high = (np.asarray(c, float) for c in DEFAULT_WORKSPACE)
    top = planner.fk(raised)[2] + 0.01  # the raised TCP 1 cm under the top: inside the box
    assert planner.fk(REST)[2] < top - 0.05
    high[2] = top
    assert planner.collisions(raised) == []  # no box before a Franka driver is given it
    driver = FrankaDriver(connection=FakeFranka(REST), planner=planner, workspace=(low, high))
    assert planner.collisions(raised) == [TCP_BOX] and planner.collisions(REST) == []
    assert 0.01 < driver.sweep_tolerance + PLANNER_SLACK  # what keeps it out
    refused = planner.plan_to_qpos(REST, raised)
    assert not isinstance(refused, np.ndarray) and TCP_BOX in str(refused)
    below = REST + np.array([0.0, -0.1, 0.0, 0.1, 0.0, 0.0, 0.0])  # lower: planned
    assert isinstance(planner.plan_to_qpos(REST, below), np.ndarray)


def test_the_held_object_is_collision_checked_while_carried():
    """A block the arm passes over but a carried 10 cm box hanging under the hand hits."""
    import trimesh

    from robot.drivers.space_checks import Carried
    from robot.planning import BoxObstacle, Obstacles, Planner

    planner = Planner()  # base at (-0.615, 0, 0): REST's TCP hangs 17 cm above the origin
    middle = REST + 0.2 * np.eye(7)[0]
    x, y, z = planner.fk(middle)[:3]
    block = BoxObstacle("block", (0.1, 0.1, 0.06), (x, y, z - 0.09, 1.0, 0.0, 0.0, 0.0))
    planner.set_obstacles(Obstacles([block]))
    segment = Segment("transfer", smooth(REST, REST + 0.4 * np.eye(7)[0], 2.0))
    box = Carried("box", (trimesh.creation.box((0.05, 0.05, 0.1)),),
                  np.array([0.0, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0]), REST, 0.11)  # fmt: skip
    for carried, expected in ((None, "reached"), (box, "error")):
        fake = FakeFranka(REST)
        driver = FrankaDriver(connection=fake)
        driver.use_planner(planner)
        driver.start(None, REST)
        driver.carry(carried)
        result = driver.execute(segment)
        assert result.status == expected, result.reason
    assert "holding box" in result.reason and "block-held_object" in result.reason
    assert fake.commands == []
    assert planner.world._held is None  # the planner's world is left as it was


# ---------------------------------------------------------------------------- resampling
def test_resampled_plan_is_acceleration_continuous(planned):
    q0, traj = planned
    stream, commands = driver_for(FakeFranka(q0)).plan_stream(Segment("transfer", traj), q0)
    # toppra's switch from full acceleration to full deceleration between two samples makes
    # any interpolation overshoot the limit: the driver slows the segment a little
    assert 1.0 < stream.stretch < 1.06
    assert len(commands) == pytest.approx(traj.duration * stream.stretch / DT, abs=10)
    rest = np.repeat(q0[None], 3, 0)
    path = np.vstack([rest, commands, np.repeat(commands[-1:], 3, 0)])
    acc = np.diff(path, 2, axis=0) / DT**2
    assert np.all(np.abs(np.diff(acc, axis=0)) <= JERK * DT)  # jumps under jerk limit * period
    assert np.all(np.abs(acc) <= LIMITS.acceleration)
    assert command_stream_problems("transfer", commands, rest, LIMITS, JERK, DT) == []
    assert np.abs(commands[-1] - traj.qpos[-1]).max() < 1e-12
    # the cubic resampling the sim driver uses is rejected at this speed
    cubic = resample(traj, DT)
    assert command_stream_problems("transfer", cubic, rest, LIMITS, JERK, DT) != []


def test_braking_after_a_guarded_stop_at_full_speed_holds_the_limits(planned):
    q0, traj = planned
    fake = FakeFranka(q0)
    driver = driver_for(fake)
    peak = int(np.argmax(np.abs(traj.qvel).sum(axis=1) / LIMITS.velocity.sum()))
    trigger = int(traj.times[peak] / DT)
    fake.force = lambda q: np.array([0.0, 0.0, 15.0 if len(fake.commands) >= trigger else 0.0])
    result = driver.execute(Segment("transfer", traj, guarded=True, force_threshold=10.0))
    assert result.status == "stopped", result.reason
    sent = np.array(fake.commands)
    assert trigger <= len(sent) < trigger + 400 and fake.finished[-1]
    rest = np.repeat(q0[None], 3, 0)
    assert command_stream_problems("transfer", sent, rest, LIMITS, JERK, DT) == []
    monitor = CommandMonitor()  # libfranka's checks accept every command
    monitor.begin(q0)
    for i, q in enumerate(sent):
        monitor.receive(q, finished=i == len(sent) - 1)
    # what the driver sent before: a 0.1 s linear ramp from the commanded velocity
    velocity = (sent[trigger - 1] - sent[trigger - 2]) / DT
    assert np.abs(velocity).max() > 1.5  # at speed
    t = DT * np.arange(1, 101)[:, None]
    old = sent[trigger - 1] + velocity * (t - t**2 / 0.2)
    assert command_stream_problems("transfer", old, sent[trigger - 4 : trigger - 1], LIMITS,
                                   JERK, DT) != []  # fmt: skip


# ---------------------------------------------------------------------------- the fake arm
#: The fake arm starts at ManiSkill's rest pose with the hand turned near joint 7's limit.
Q0 = REST.copy()
Q0[6] = 2.85


@pytest.fixture(scope="module")
def fake(box_scene):  # noqa: F811
    sim = SimDriver(control_freq=200)
    sim.start(box_scene, Q0)
    arm = SimFranka(sim)
    arm.reset()
    yield arm
    arm.close()


def integrate(q0, acc):
    """Commands whose finite-difference accelerations are exactly ``acc`` (N, 7), from rest."""
    vel = np.cumsum(acc, axis=0) * DT
    return q0 + np.cumsum(vel, axis=0) * DT


def one_joint(profile, joint=6, n=600):
    acc = np.zeros((n, 7))
    acc[:, joint] = [profile(k) for k in range(n)]
    return acc


def ramp(target, slope):
    """An acceleration reaching ``target`` at ``slope`` rad/s^3 (under the jerk limit)."""
    return lambda k: np.sign(target) * min(abs(target), slope * (k + 1) * DT)


def _stream(kind, q0):
    if kind == "position":  # 3 rad/s^2 towards joint 7's upper limit, 2.8973
        return integrate(q0, one_joint(ramp(3.0, 5000.0))), False
    if kind == "velocity":  # 18 rad/s^2 for 0.15 s: past 2.61 rad/s
        return integrate(q0, one_joint(ramp(-18.0, 5000.0), n=300)), False
    if kind == "acceleration":  # to 22 rad/s^2 (limit 20) at 8000 rad/s^3 (limit 10000)
        return integrate(q0, one_joint(ramp(-22.0, 8000.0), n=10)), False
    if kind == "jerk":  # 0 to 12 rad/s^2 in one command: 12000 rad/s^3
        return integrate(q0, one_joint(lambda k: -12.0 if k >= 5 else 0.0, n=10)), False
    if kind == "finish moving":  # ends the motion at 0.2 rad/s
        return integrate(q0, one_joint(ramp(-2.0, 2000.0), n=100)), True
    assert kind == "start pose"
    return (q0 + 0.01 * np.eye(7)[0])[None], False


REJECTED = {
    "position": (POSITION,),
    "velocity": (VELOCITY,),
    "acceleration": (VELOCITY_JUMP,),
    "jerk": (ACCELERATION_JUMP,),
    "finish moving": (VELOCITY_JUMP, ACCELERATION_JUMP),
    "start pose": (START_POSE,),
}


@pytest.mark.parametrize("kind", list(REJECTED))
def test_fake_rejects_what_libfranka_rejects(fake, kind):
    fake.recover()
    fake.idle(0.1)
    q0 = fake.read_state().q_d
    commands, finish = _stream(kind, q0)
    fake.begin_motion()
    with pytest.raises(FrankaError) as caught:
        for i, q in enumerate(commands):
            fake.send_joint_positions(q, finished=finish and i == len(commands) - 1)
    assert caught.value.errors == REJECTED[kind], str(caught.value)
    assert caught.value.exception == "ControlException"
    with pytest.raises(FrankaError, match="automatic_error_recovery"):
        fake.begin_motion()  # no motion until the fault is cleared
    state = fake.read_state()
    assert np.allclose(state.q_d, state.q)  # the arm holds where it stopped
    assert np.all(state.q_d <= LIMITS.upper + 1e-4) and np.all(state.q_d >= LIMITS.lower - 1e-4)


def test_fake_rejects_commands_outside_a_motion(fake):
    fake.recover()
    with pytest.raises(FrankaError) as caught:
        fake.send_joint_positions(fake.read_state().q_d)
    assert caught.value.errors == ("command_outside_motion",)
    assert caught.value.exception == "InvalidOperationException"


@pytest.mark.parametrize("reflex", [None, 40.0])
def test_fake_accepts_a_driver_stream_and_stops_with_a_reflex_in_contact(fake, reflex):
    """Fingers closed, the hand lowered onto the box: past the reflex force (libfranka's
    examples' 20 N until set otherwise), ``cartesian_reflex``.
    """
    fake.recover()
    if reflex is not None:
        fake.set_collision_behavior(CollisionBehavior.scaled(reflex))
    try:
        force = _press_until_the_reflex(fake)
    finally:
        fake.reflex_force = np.asarray(REFLEX_FORCE)
    assert force > (reflex or 20.0)


def _press_until_the_reflex(fake) -> float:
    """The largest force along an axis when the reflex stopped a press on the box."""
    fake.idle(0.1)
    assert fake.gripper.move(0.08, 0.1)
    assert not fake.gripper.grasp(0.05, 0.1, 20.0)  # nothing 5 cm wide between the fingers
    assert fake.gripper.read_once().width < 0.002 and not fake.gripper.read_once().is_grasped
    assert fake.gripper.move(0.0, 0.1)  # the fingers closed, to press on the box top
    q0 = fake.read_state().q_d
    low = q0.copy()
    low[[1, 3, 5]] = BELOW_TABLE[[1, 3, 5]]  # the TCP 20 cm straight down, through the box
    stream = CommandStream.plan(smooth(q0, low, 4.0), q0, DT, 5)
    fake.begin_motion()
    with pytest.raises(FrankaError, match="setCollisionBehavior during a motion"):
        fake.set_collision_behavior(CollisionBehavior.scaled(80.0))
    accepted = len(fake.commands)
    with pytest.raises(FrankaError) as caught:
        for i, q in enumerate(stream.commands):
            fake.send_joint_positions(q, finished=i == len(stream.commands) - 1)
    assert caught.value.errors == (REFLEX,), str(caught.value)
    assert len(fake.commands) - accepted > 500  # the stream itself was fine until the contact
    assert np.allclose(fake.read_state().q_d, fake.read_state().q)
    return float(np.abs(fake.read_state().external_force).max())


# ---------------------------------------------------------------------------- the executor
def test_executor_places_a_box_with_the_fake_franka(tmp_path):
    scene = table_scene(tmp_path)
    driver = make_driver("fake-franka")
    carried = []
    carry = driver.carry
    driver.carry = lambda c: (carried.append(None if c is None else c.name), carry(c))
    ends, execute = [], driver.execute

    def recorded(segment):
        result = execute(segment)
        ends.append((np.asarray(result.qpos), driver.connection.read_state().commanded))
        return result

    driver.execute = recorded
    report = Executor(scene, driver, log=None).run(plan_for(scene, GOAL))
    (outcome,) = report.objects
    assert outcome.ok and outcome.stage == "done", outcome.reason
    assert outcome.position_error < 0.01
    statuses = {s["segment"]: s["status"] for s in outcome.segments}
    assert statuses["descent"] in ("stopped", "reached") and statuses["retreat"] == "reached"
    assert driver.connection.errors == []  # the fake took every command
    assert "box" in carried and carried[-1] is None  # found after the grasp, dropped at release
    assert len(driver.connection.commands) > 5000
    assert report.executed_score == pytest.approx(50.0, abs=1.0)
    # each segment ends where the robot's reference stands, which the next must start from
    # (the simulated arm lags it by a few mrad, as a real one does by less)
    assert ends and all(np.allclose(q, commanded, atol=1e-9) for q, commanded in ends)


def test_the_transfer_is_checked_with_the_object_where_it_sits_in_the_hand_after_the_lift(
    tmp_path,
):
    """Found in the hand at the grasp, the held object is found again before the transfer:
    the fingers may have turned it since (here by 20 degrees), and the transfer carries it so."""
    from simify_scene.geometry import pose_to_matrix
    from tests.robot.test_executor import turn_in_the_hand

    scene = table_scene(tmp_path)
    driver = make_driver("fake-franka")
    holds, carry, execute = [], driver.carry, driver.execute
    driver.carry = lambda c: (holds.append(None if c is None else c.pose_in_tcp), carry(c))

    def turning(segment):
        result = execute(segment)
        if segment.name == "grasp":
            turn_in_the_hand(driver.sim, "box", 20.0)
        return result

    driver.execute = turning
    Executor(scene, driver, log=None).run(plan_for(scene, GOAL))
    # the empty hand at the start, the box found at the grasp and again before the transfer,
    # the empty hand after the release
    assert [h is None for h in holds] == [True, False, False, True]
    grasped, lifted = holds[1:3]
    turn = pose_to_matrix(grasped)[:3, :3].T @ pose_to_matrix(lifted)[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(turn) - 1) / 2, -1, 1)))
    assert 12.0 < angle < 24.0


def test_cli_rehearses_on_the_fake_franka_through_the_sim_camera(tmp_path, capsys):
    import json

    from simify.cli import main
    from tests.robot.test_executor import full_plan

    plan = full_plan(table_scene(tmp_path), GOAL, tmp_path / "plan.json")
    run = ["execute", str(plan), "--driver", "fake-franka", "--no-pictures"]
    assert main([*run, "--out", str(tmp_path / "refused")]) == 2  # a real arm's rule: looks only
    assert "fake-franka driver rehearses a real arm" in capsys.readouterr().err
    out = tmp_path / "run"
    assert main([*run, "--camera", "sim", "--out", str(out)]) == 0
    report = json.loads((out / "execution.json").read_text())
    (box,) = report["objects"]
    assert report["driver"] == "fake-franka" and report["checks"] == "looks"
    assert box["ok"] and box["look_count"] >= 3
    assert report["score_from"] == "driver"  # the simulation's truth, not the last look
