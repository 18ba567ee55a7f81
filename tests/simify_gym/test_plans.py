"""plan.json (make, write, load, scene check, replay as an action) and CPU-only rendering."""

import copy
import json
import os
import shutil

import gymnasium as gym
import jsonschema
import numpy as np
import pytest
from matplotlib import image as mpimg

import simify_gym
from simify.arrangement_plot import render_arrangement
from simify_gym import load_scene
from simify_gym.builtin import builtin_scene_dir
from simify_gym.plans import make_plan, plan_to_action
from simify_scene.geometry import quat_angle
from simify_scene.plan_format import (
    DEFAULT_DROP_GAP,
    PlanError,
    check_plan_scene,
    load_plan,
    schema,
    validate_plan,
    write_plan,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
assert simify_gym.ENV_IDS  # importing simify_gym registers the env ids


@pytest.fixture(scope="module")
def env():
    e = gym.make("Simify-Stacking", num_envs=1, sim_backend="cpu").unwrapped
    yield e
    e.close()


@pytest.fixture(scope="module")
def action(env):
    return np.random.default_rng(7).uniform(-0.9, 0.9, (1, env.codec.dim))


def plan_for(env, action, **overrides):
    kwargs = dict(
        env_id="Simify-Stacking",
        scene_path=None,
        reward_mean=0.31,
        reward_std=0.02,
        task_score_mean=67.5,
        task_score_std=4.0,
        rollouts=16,
        optimizer={
            "name": "cmaes",
            "settings": {"sigma0": 0.3, "elite": np.int64(4)},
            "generations": 10,
            "popsize": 32,
            "rollouts": 320,
        },
        validation={"candidates": 4, "repeats": 4},
        seed=3,
        timings={"optimize_s": 12.5, "validate_s": 1.5, "total_s": 14.0},
    )
    kwargs.update(overrides)
    return make_plan(env, action, **kwargs)


@pytest.fixture()
def plan(env, action):
    return plan_for(env, action)


def assert_same_arrangement(a, b):
    np.testing.assert_array_equal(a.order, b.order)
    np.testing.assert_allclose(a.poses[..., :3], b.poses[..., :3], atol=1e-9)
    assert np.all(quat_angle(a.poses[..., 3:], b.poses[..., 3:]) < 1e-6)


# ---------------------------------------------------------------------------- plans
def test_make_write_load_round_trip(env, action, plan, tmp_path):
    path = write_plan(tmp_path / "plan.json", plan)
    assert os.listdir(tmp_path) == ["plan.json"]  # no temporary file left behind
    loaded = load_plan(path)
    assert loaded == json.loads(json.dumps(plan))
    jsonschema.Draft202012Validator(schema()).validate(loaded)
    jsonschema.Draft202012Validator.check_schema(schema())

    assert loaded["format"] == "simify-plan/1"
    assert loaded["scene"] == {
        "env_id": "Simify-Stacking",
        "path": None,
        "name": "stacking",
        "sha256": env.scene_spec.sha256,
    }
    decoded = env.decode(action)
    movable = [o.name for o in env.scene_spec.movable]
    assert loaded["order"] == [movable[i] for i in decoded.order[0]]
    assert [o["name"] for o in loaded["objects"]] == loaded["order"]
    first = decoded.order[0][0]
    np.testing.assert_allclose(loaded["objects"][0]["goal_pose"]["p"], decoded.poses[0, first, :3])
    assert loaded["placement_noise"] == {
        "position_std": env.placement_noise,
        "rotation_std": env.rotation_noise,
    }
    assert loaded["optimizer"]["settings"]["elite"] == 4
    assert loaded["height_mode"] == "absolute"

    replay = plan_to_action(loaded, env)
    assert replay.shape == (1, env.codec.dim)
    assert np.all(np.abs(replay) <= 1.0)
    assert_same_arrangement(env.decode(replay), decoded)


def test_scene_path_and_notes_are_kept(env, action, tmp_path):
    plan = plan_for(env, action, env_id=None, scene_path=tmp_path / "scene", notes="hello")
    loaded = load_plan(write_plan(tmp_path / "sub" / "plan.json", plan))
    assert loaded["scene"]["env_id"] is None
    assert loaded["scene"]["path"] == str(tmp_path / "scene")
    assert loaded["notes"] == "hello"


def test_make_plan_needs_one_arrangement(env, action):
    with pytest.raises(ValueError, match="one arrangement"):
        plan_for(env, np.repeat(action, 2, axis=0))


def test_make_plan_rejects_a_bad_optimizer_dict(env, action):
    with pytest.raises(PlanError) as err:
        plan_for(env, action, optimizer={"name": "cmaes"})
    assert err.value.field == "optimizer"
    assert "required" in err.value.reason


def test_drop_mode_takes_the_resolved_heights(env, action):
    drop = gym.make(
        "Simify-Stacking",
        num_envs=1,
        sim_backend="cpu",
        height_mode="drop",
        placement_noise=0.0,
        rotation_noise=0.0,
    ).unwrapped
    try:
        with pytest.raises(ValueError, match="goal_poses"):
            plan_for(drop, action)
        info = drop.step(action)[4]
        goals = info["goal_poses"][0].numpy()
        plan = plan_for(drop, action, goal_poses=goals)
        assert plan["height_mode"] == "drop"
        movable = [o.name for o in drop.scene_spec.movable]
        for obj in plan["objects"]:
            i = movable.index(obj["name"])
            assert obj["goal_pose"]["p"][2] == pytest.approx(float(goals[i, 2]))
        # A drop env replays the plan's own action (gaps, resolved under noise).
        np.testing.assert_allclose(plan_to_action(plan, drop)[0], np.clip(action[0], -1, 1))
        without = {k: v for k, v in plan.items() if k != "action"}
        with pytest.raises(PlanError) as err:
            plan_to_action(without, drop, plan_file="p.json")
        assert err.value.field == "action"
        other = copy.deepcopy(plan)
        other["order"] = other["order"][::-1]
        other["objects"] = other["objects"][::-1]
        with pytest.raises(PlanError, match="order"):
            plan_to_action(other, drop)
        with pytest.raises(ValueError, match="absolute"):
            plan_to_action({**plan, "height_mode": "absolute"}, drop)
        # The action's gaps are fractions of the plan's range: another range is refused, and
        # a plan from before the range was recorded was searched with the default.
        assert plan["drop_gap"] == list(DEFAULT_DROP_GAP)
        with pytest.raises(PlanError) as err:
            plan_to_action({**plan, "drop_gap": [0.002, 0.01]}, drop, plan_file="p.json")
        assert err.value.field == "drop_gap" and "0.01" in err.value.reason
        with pytest.raises(PlanError) as err:
            validate_plan({**plan, "drop_gap": [0.05, 0.002]}, "p.json")
        assert err.value.field == "drop_gap" and "low < high" in err.value.reason
        old = {k: v for k, v in plan.items() if k != "drop_gap"}
        validate_plan(old)
        np.testing.assert_allclose(plan_to_action(old, drop)[0], np.clip(action[0], -1, 1))
        # The absolute env replays the resolved heights.
        replayed = env.decode(plan_to_action(plan, env)).poses[0]
        np.testing.assert_allclose(replayed[:, 2], goals[:, 2], atol=1e-9)
    finally:
        drop.close()


def test_plan_to_action_refuses_unreachable_goals(env, plan):
    bad = copy.deepcopy(plan)
    bad["objects"][1]["goal_pose"]["p"][0] = 0.25  # x is fixed at 0 in the stacking task
    with pytest.raises(PlanError) as err:
        plan_to_action(bad, env, plan_file="p.json")
    assert err.value.field == "objects[1].goal_pose"
    assert "p.json" in str(err.value)
    action = plan_to_action(bad, env, strict=False)
    assert env.decode(action).poses[0, :, 0] == pytest.approx(0.0)


def test_load_plan_missing_file(tmp_path):
    path = tmp_path / "nope.json"
    with pytest.raises(PlanError, match="does not exist") as err:
        load_plan(path)
    assert str(path) in str(err.value)


def test_load_plan_broken_json(plan, tmp_path):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan)[:-10])
    with pytest.raises(PlanError, match="not valid JSON") as err:
        load_plan(path)
    assert err.value.file == str(path)
    assert "line 1" in err.value.reason


@pytest.mark.parametrize(
    "edit, field, reason",
    [
        (lambda p: p["expected"].pop("rollouts"), "expected", "'rollouts' is a required"),
        (lambda p: p.pop("seed"), "-", "'seed' is a required"),
        (lambda p: p["scene"].pop("sha256"), "scene", "'sha256' is a required"),
        (lambda p: p["objects"][0]["goal_pose"]["q"].pop(), "objects[0].goal_pose.q", "short"),
        (lambda p: p["expected"].update(reward_std=-1.0), "expected.reward_std", "minimum"),
        (lambda p: p.update(format="simify-plan/0"), "format", "simify-plan/1"),
        (lambda p: p["order"].reverse(), "order", "placement order"),
        (lambda p: p["objects"][2]["goal_pose"].update(q=[2.0, 0, 0, 0]), "objects[2]", "unit"),
        (lambda p: p["timings"].update(total_s=float("nan")), "timings.total_s", "finite"),
    ],
)
def test_load_plan_names_file_and_field(plan, tmp_path, edit, field, reason):
    broken = copy.deepcopy(plan)
    edit(broken)
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(broken))
    with pytest.raises(PlanError) as err:
        load_plan(path)
    assert err.value.file == str(path)
    assert err.value.field.startswith(field)
    assert reason in err.value.reason
    assert str(err.value).startswith(f"{path}: {err.value.field}: ")


def test_check_plan_scene_refuses_a_changed_scene(env, plan, tmp_path):
    check_plan_scene(plan, env.scene_spec, "plan.json")  # the scene it was made for
    scene_dir = tmp_path / "stacking"
    shutil.copytree(builtin_scene_dir("stacking"), scene_dir)
    check_plan_scene(plan, load_scene(scene_dir), "plan.json")  # same bytes, same hash

    scene_file = scene_dir / "scene.json"
    data = json.loads(scene_file.read_text())
    data["objects"][0]["mass"] = 0.5
    scene_file.write_text(json.dumps(data, indent=2))
    changed = load_scene(scene_dir)
    with pytest.raises(PlanError) as err:
        check_plan_scene(plan, changed, "plan.json")
    message = str(err.value)
    assert err.value.file == "plan.json"
    assert err.value.field == "scene.sha256"
    assert plan["scene"]["sha256"][:12] in message
    assert changed.sha256[:12] in message
    assert "refusing" in message


def test_check_plan_scene_refuses_other_objects(env, plan):
    other = copy.deepcopy(plan)
    other["objects"][0]["name"] = "teapot"
    other["order"][0] = "teapot"
    with pytest.raises(PlanError, match="teapot") as err:
        check_plan_scene(other, env.scene_spec, "plan.json")
    assert err.value.field == "objects"


def test_failed_write_keeps_the_good_plan(plan, tmp_path, monkeypatch):
    path = write_plan(tmp_path / "plan.json", plan)
    good = path.read_bytes()

    bad = copy.deepcopy(plan)
    bad["expected"]["rollouts"] = 0
    with pytest.raises(PlanError) as err:
        write_plan(path, bad)
    assert err.value.field == "expected.rollouts"
    assert str(path) in str(err.value)
    assert path.read_bytes() == good

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        write_plan(path, plan_with_seed(plan, 99))
    monkeypatch.undo()
    assert path.read_bytes() == good
    assert os.listdir(tmp_path) == ["plan.json"]


def plan_with_seed(plan, seed):
    out = copy.deepcopy(plan)
    out["seed"] = seed
    return out


# ---------------------------------------------------------------------------- rendering
def read_png(path):
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    return mpimg.imread(path)


def test_render_final_poses(env, action, tmp_path):
    info = env.step(action)[4]
    final = info["final_poses"][0]
    out = render_arrangement(env.scene_spec, final, tmp_path / "final.png", title="final")
    assert out == tmp_path / "final.png"
    pixels = read_png(out)
    assert pixels.shape[:2] == (500, 600)
    assert pixels[..., :3].var() > 0

    initial = np.array([o.initial_pose.as_array() for o in env.scene_spec.dynamic])
    other = render_arrangement(env.scene_spec, initial, tmp_path / "initial.png", view=(35, 30))
    assert not np.array_equal(read_png(other), pixels)
    assert sorted(os.listdir(tmp_path)) == ["final.png", "initial.png"]  # no temp files


def test_render_other_scenes_and_a_plane_table(tmp_path):
    for name in ("cantilever", "dominoes"):
        spec = load_scene(builtin_scene_dir(name))
        poses = np.array([o.initial_pose.as_array() for o in spec.dynamic])
        assert read_png(render_arrangement(spec, poses, tmp_path / f"{name}.png")).var() > 0

    scene_dir = tmp_path / "plane"
    shutil.copytree(builtin_scene_dir("stacking"), scene_dir)
    data = json.loads((scene_dir / "scene.json").read_text())
    data["table"] = {"type": "plane", "top_z": 0.0, "friction": 0.6, "restitution": 0.0}
    (scene_dir / "scene.json").write_text(json.dumps(data))
    spec = load_scene(scene_dir)
    poses = np.array([o.initial_pose.as_array() for o in spec.dynamic])
    assert read_png(render_arrangement(spec, poses, tmp_path / "plane.png")).var() > 0


def test_render_rejects_wrong_shapes(env, tmp_path):
    with pytest.raises(ValueError, match="expected"):
        render_arrangement(env.scene_spec, np.zeros((2, 7)), tmp_path / "x.png")
    with pytest.raises(ValueError, match="NaN"):
        render_arrangement(env.scene_spec, np.full((3, 7), np.nan), tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_render_can_hide_fallen_bodies(tmp_path):
    import matplotlib.image as mpimg
    import numpy as np

    from simify.arrangement_plot import render_arrangement
    from simify_gym.builtin import builtin_scene_dir
    from simify_scene.scene_format import load_scene

    scene = load_scene(builtin_scene_dir("stacking"))
    poses = np.array([o.initial_pose.as_array() for o in scene.dynamic])
    shown = render_arrangement(scene, poses, tmp_path / "all.png")
    hidden = render_arrangement(scene, poses, tmp_path / "some.png", hidden=[True, False, False])
    assert not np.array_equal(mpimg.imread(shown), mpimg.imread(hidden))
