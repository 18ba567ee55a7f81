"""``GpuBodies`` on a fake GPU scene (``fake_gpu_scene.py``), and the backend defaults.

The fake keeps ManiSkill's GPU buffer contract (its own ``_gpu_apply_all`` / ``_gpu_fetch_all``
and ``Actor`` views, a buffer that is stale after a step) over real CPU PhysX copies, so these
tests run the GPU backend's code through the whole rollout without a GPU.
"""

import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy import stats

import simify_gym  # noqa: F401  (registers the env ids)
from simify.envs import processes
from simify_gym import Arrangement, EnvConfig
from simify_gym.env import (
    ENVS_PER_WORKER,
    gpu_memory_config,
    resolve_backend,
    resolve_max_copies,
    resolve_workers,
)
from simify_gym.sim.bodies import GpuBodies
from tests.conftest import SIDE_X, TOWER_HEIGHT
from tests.simify_gym.fake_gpu_scene import (
    STALE_ACCESS,
    STALE_APPLY,
    UNAPPLIED_STEP,
    FakeGpuScene,
    fake_gpu_bodies,
)

DOUBLE_APPLY = "Once _gpu_apply_all is called, you must call _gpu_fetch_all"


def make(env_id="Simify-Stacking", n=4, bodies="fake-gpu", **kwargs):
    """An unwrapped CPU-built env whose rollout runs through ``GpuBodies`` (or ``CpuBodies``)."""
    if bodies == "fake-gpu":
        kwargs["bodies_factory"] = fake_gpu_bodies
    return gym.make(env_id, num_envs=n, sim_backend="cpu", **kwargs).unwrapped


def direct(n=2):
    """``(env, fake scene, GpuBodies)`` over an env's ``n`` CPU copies, outside any rollout."""
    env = make(n=n, bodies="cpu")
    scene = FakeGpuScene(env.scene, env._actors, env._offsets)
    return env, scene, GpuBodies(scene, scene.batched_actors)


def all_bodies(copies, b):
    copies = np.asarray(copies)
    return np.repeat(copies, b), np.tile(np.arange(b), copies.size)


# ---------------------------------------------------------------- the fake's contract


def test_the_fake_raises_where_the_gpu_buffer_order_is_broken():
    env, scene, _ = direct()
    actor = scene.batched_actors[0]
    # The old GpuBodies.teleport: write, apply; write again, apply again -> ManiSkill asserts.
    actor.pose = actor.pose.raw_pose.clone()
    scene._gpu_apply_all()
    actor.set_linear_velocity(torch.zeros(3))
    with pytest.raises(AssertionError, match=DOUBLE_APPLY):
        scene._gpu_apply_all()
    scene.px.step()
    with pytest.raises(AssertionError, match=re.escape(STALE_ACCESS)):
        actor.pose  # noqa: B018  (a stale read)
    with pytest.raises(AssertionError, match=re.escape(STALE_APPLY)):
        scene.px.gpu_apply_rigid_dynamic_data()
    scene._gpu_fetch_all()
    actor.set_angular_velocity(torch.ones(3))
    with pytest.raises(AssertionError, match=re.escape(UNAPPLIED_STEP)):
        scene.px.step()
    env.close()


def test_the_fake_buffer_is_stale_until_fetched_and_masks_select_sub_scenes():
    env = make(n=3, bodies="cpu")
    scene = FakeGpuScene(env.scene, env._actors, env._offsets, strict=False)
    actor = scene.batched_actors[0]
    # ManiSkill's partial-reset mask: the setter writes sub-scene 1 only.
    scene._reset_mask[:] = False
    scene._reset_mask[1] = True
    lifted = actor.pose.raw_pose[1:2].clone()
    lifted[:, 2] += 0.3
    actor.pose = lifted
    scene._reset_mask[:] = True
    scene._gpu_apply_all()
    scene.px.step()
    stale = actor.pose.raw_pose.clone()
    np.testing.assert_array_equal(stale[1].numpy(), lifted[0].numpy())  # no fetch: old data
    scene._gpu_fetch_all()
    fresh = actor.pose.raw_pose
    assert fresh[1, 2] < lifted[0, 2]  # it fell one step, for real
    body = env._actors[1][0]._bodies[0]  # the CPU body behind sub-scene 1
    np.testing.assert_allclose(body.entity.pose.p - env._offsets[1], fresh[1, :3], atol=1e-6)
    env.close()


# ---------------------------------------------------------------- GpuBodies itself


def test_teleport_twice_then_step_applies_both_once():
    env, scene, bodies = direct()
    b = bodies.num_bodies
    start = bodies.read()[0]
    first = start[0, 0] + [0.0, 0.0, 0.01, 0, 0, 0, 0]
    second = start[1, 1] + [0.0, 0.0, 0.02, 0, 0, 0, 0]
    bodies.teleport([0], [0], first[None])
    bodies.teleport([1], [1], second[None])
    scene.px.calls.clear()
    bodies.step(1)
    assert scene.px.calls == ["apply", "step"]  # one apply for both writes
    poses, lin, _ = bodies.read()
    assert scene.px.calls == ["apply", "step", "fetch"]  # one fetch for the read
    drop = 9.81 / env.sim_freq**2 * 1.01  # one step of free fall at most
    for got, want in ((poses[0, 0], first), (poses[1, 1], second)):
        np.testing.assert_allclose(got[:2], want[:2], atol=1e-5)
        assert want[2] - drop <= got[2] <= want[2] + 1e-5
    assert poses.shape == (2, b, 7) and lin.shape == (2, b, 3)
    env.close()


def test_finished_copies_do_not_move():
    """Copy 0 is put to sleep in mid-air and stays there; copy 1, awake, falls."""
    env, scene, bodies = direct()
    b = bodies.num_bodies
    lifted = env._episodes.initial.copy()
    lifted[:, 2] += 0.05
    bodies.begin_episodes()
    bodies.teleport(*all_bodies([0, 1], b), np.tile(lifted, (2, 1)))
    bodies.sleep(np.array([0]))
    for _ in range(3):
        bodies.step(10)
        poses, lin, ang = bodies.read()
        np.testing.assert_allclose(poses[0], lifted, atol=1e-6)
        assert not lin[0].any() and not ang[0].any()
    assert (poses[1, :, 2] < lifted[:, 2] - 0.01).all()
    # The CPU bodies behind copy 0 never got further than one step below their pose.
    drop = 9.81 / env.sim_freq**2 * 1.01
    z = np.array([a._bodies[0].entity.pose.p[2] for a in env._actors[0]]) - env._offsets[0, 2]
    assert (z >= lifted[:, 2] - drop).all()
    # A teleport thaws a body: it falls again.
    bodies.teleport([0], [0], lifted[:1])
    bodies.step(10)
    assert bodies.read()[0][0, 0, 2] < lifted[0, 2] - 0.01
    env.close()


def test_after_a_rollout_finished_copies_stay_at_their_final_poses(tower):
    """A copy whose episode timed out mid-fall is frozen where its final poses were taken."""
    env = make(n=2, placement_noise=0.0, rotation_noise=0.0, settle={"max_time": 0.1})
    env.reset(seed=0)
    arrangement = tower(2)
    poses = np.array(arrangement.poses)
    poses[0, 1, 2] = 0.45  # copy 0's bottle, placed last, is still falling when time is up
    _, _, _, _, info = env.step(env.encode(Arrangement(arrangement.order, poses)))
    final = info["final_poses"].numpy()
    assert not info["settled"][0] and final[0, 1, 2] > 0.35  # in mid-air
    env._bodies.step(30)
    np.testing.assert_allclose(env._bodies.read()[0], final, atol=1e-6)
    env.close()


# ---------------------------------------------------------------- the env's rollout


def test_rollout_through_gpu_bodies_builds_the_tower(tower):
    env = make(n=4, placement_noise=0.0, rotation_noise=0.0)
    assert isinstance(env._bodies, GpuBodies)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.encode(tower(4)))
    np.testing.assert_allclose(reward.numpy(), TOWER_HEIGHT, atol=0.004)
    assert info["settled"].all() and not info["failed"].any()
    calls = env._bodies.scene.px.calls
    assert calls.count("apply") <= calls.count("step")  # at most one apply per physics step
    env.close()


def test_rewards_noise_and_flags_agree_with_cpu_bodies(tower):
    n = 48
    results = {}
    for kind in ("cpu", "fake-gpu"):
        env = make(n=n, bodies=kind, placement_noise=0.01)
        env.reset(seed=4)
        arrangement = tower(n)
        poses = np.array(arrangement.poses)
        poses[::4, 0, 2] -= 0.06  # the box starts 6 cm deep inside the tape: rejected
        _, reward, _, _, info = env.step(env.encode(Arrangement(arrangement.order, poses)))
        results[kind] = (reward.numpy(), {k: v.numpy() for k, v in info.items()})
        env.close()
    (r_cpu, i_cpu), (r_gpu, i_gpu) = results["cpu"], results["fake-gpu"]
    np.testing.assert_array_equal(i_cpu["goal_poses"], i_gpu["goal_poses"])  # the same noise
    np.testing.assert_array_equal(i_cpu["rejected"], i_gpu["rejected"])
    assert i_cpu["rejected"][::4].all()
    assert abs(i_cpu["settled"].mean() - i_gpu["settled"].mean()) <= 0.1
    ok = ~i_cpu["rejected"]
    assert stats.ks_2samp(r_cpu[ok], r_gpu[ok]).pvalue > 0.001
    assert abs(r_cpu[ok].mean() - r_gpu[ok].mean()) < 0.03


def test_same_batch_in_a_fresh_env_gives_the_same_result_on_the_fake():
    rng = np.random.default_rng(7)
    runs = []
    for _ in range(2):
        env = make("Simify-Dominoes", n=8, placement_noise=0.01)
        env.reset(seed=3)
        actions = rng.uniform(-1, 1, (8, env.codec.dim)) if not runs else runs[0][0]
        _, reward, _, _, info = env.step(actions)
        runs.append((actions, reward.numpy(), info["final_poses"].numpy()))
        env.close()
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])


def test_refilled_copies_on_the_fake_finish_every_rollout(tower):
    env = make(n=12, max_copies=4, placement_noise=0.0, rotation_noise=0.0)
    assert env.num_copies == 4
    env.reset(seed=0)
    arrangement = tower(12)
    poses = np.array(arrangement.poses)
    poses[::2, 1] = [0.0, 0.0, 0.14 + 0.035 + 0.003, *SIDE_X]  # every other bottle lies down
    _, reward, *_ = env.step(env.encode(Arrangement(arrangement.order, poses)))
    np.testing.assert_allclose(reward[1::2].numpy(), TOWER_HEIGHT, atol=0.004)
    np.testing.assert_allclose(reward[::2].numpy(), 0.14 + 0.07, atol=0.006)
    env.close()


def test_bodies_factory_needs_the_cpu_backend_in_one_process():
    with pytest.raises(ValueError, match="bodies_factory"):
        make(n=2, num_workers=2)


# ---------------------------------------------------------------- backend and process defaults


@pytest.fixture
def cuda(monkeypatch):
    """Make ``resolve_backend`` see (or not see) a CUDA device."""

    def set_available(available: bool) -> None:
        monkeypatch.setattr(torch.cuda, "is_available", lambda: available)

    return set_available


def test_processes_default_to_one_where_auto_picks_the_gpu(cuda, monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 6)
    cuda(True)
    assert resolve_backend("auto") == "gpu"
    # --processes left out: the env decides where it is built; on the GPU that is one process.
    assert processes(None, "auto") is None
    assert resolve_workers(resolve_backend("auto"), None) == 1
    assert processes(None, "auto", default=1) == 1  # a Ray worker's env
    assert processes(1, "gpu") == 1
    for backend in ("auto", "gpu"):
        with pytest.raises(SystemExit, match="--processes 3 is for the CPU backend"):
            processes(3, backend)
    with pytest.raises(ValueError, match="num_workers > 1 is for the CPU backend only"):
        resolve_workers("gpu", 3)
    assert processes(3, "cpu") == 3
    cuda(False)
    assert resolve_backend("auto") == "cpu"
    assert processes(3, "auto") == 3
    assert resolve_workers(resolve_backend("auto"), processes(None, "auto")) == 6
    assert resolve_workers("cpu", 2) == 2
    # left out, a small batch runs in one process: a worker costs more to start than it saves
    assert resolve_workers("cpu", None, batch_size=32) == 1
    assert resolve_workers("cpu", None, batch_size=2 * ENVS_PER_WORKER) == 2
    assert resolve_workers("cpu", None, batch_size=1024) == 6
    assert resolve_workers("cpu", 2, batch_size=32) == 2  # asked for: as asked


def test_max_copies_default_is_the_whole_batch_on_the_gpu_only():
    assert EnvConfig().max_copies is None and EnvConfig(num_workers=None).num_workers is None
    assert resolve_max_copies("gpu", 1024, None) == 1024
    assert resolve_max_copies("cpu", 1024, None) == 128
    assert resolve_max_copies("gpu", 1024, 128) == 128  # an explicit cap is kept
    assert resolve_max_copies("cpu", 1024, 64) == 64
    env = make(n=200, bodies="cpu")
    assert (env.max_copies, env.num_copies) == (128, 128)  # the CPU's behaviour is unchanged
    assert "gpu_memory_config" not in env._sim_config()
    env.close()
    # One sub-scene per rollout: PhysX's contact buffers grow past ManiSkill's defaults.
    assert gpu_memory_config(4096) == {
        "max_rigid_contact_count": 2**19,
        "max_rigid_patch_count": 2**18,
    }
    assert gpu_memory_config(16384)["max_rigid_contact_count"] == 2**21


def test_optimize_leaves_processes_to_the_env_when_left_out(cuda, monkeypatch, tmp_path):
    """``simify optimize`` without --processes on a CUDA machine: one process, no failure."""
    from simify import cli
    from simify.commands import optimize

    seen = {}

    class Built(Exception):
        pass

    def fake_make_env(env_id, scene, **kwargs):
        seen.update(kwargs)
        raise Built

    cuda(True)
    monkeypatch.setattr(optimize, "make_env", fake_make_env)
    with pytest.raises(Built):
        cli.main(["optimize", "Simify-Stacking", "--out", str(tmp_path), "--quiet"])
    assert seen["sim_backend"] == "auto" and seen["num_workers"] is None
    assert resolve_workers(resolve_backend(seen["sim_backend"]), seen["num_workers"]) == 1


@pytest.mark.skipif(torch.cuda.is_available(), reason="the no-GPU path")
def test_gpu_check_without_a_gpu_says_so_and_exits_2():
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "gpu_check.py"
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2
    assert "no CUDA GPU is visible" in done.stderr and "Traceback" not in done.stderr
