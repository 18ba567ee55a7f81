"""optim.RayEvaluator on a local Ray cluster started here (two workers on loopback), the noise
streams it relies on, and ``simify optimize --workers`` / ``--ray-address``."""

import functools
import json
import os
import signal
import socket
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import ray

from optim.evaluators import LocalEvaluator
from optim.ray_evaluator import GymMake, RayEvaluator, WorkerStartError
from optim.ray_session import RayUnavailableError, import_ray, init_ray
from optim.run import run
from simify.cli import main
from simify_gym.env import rollout_normals
from tests.optim.test_run import HillClimber, strip_timing

# The toy env below goes to the workers by value: tests/ is not importable there.
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


class IndexedEnv:
    """A batched one-step env whose noise is keyed by (seed, global rollout index).

    reward = sum(action) + N(0, 1) drawn from ``default_rng([seed, index])``; it honours the
    ``rollout_offset`` reset option like ``ArrangementEnv``, so any split of a population gives
    the same rewards. ``kill_at``: the process SIGKILLs itself the first time (``marker`` does
    not exist yet) it steps at that rollout index. ``fail``: the constructor raises.
    """

    def __init__(self, num_envs=4, dim=3, sleep=0.0, kill_at=None, marker=None, fail=False):
        if fail:
            raise ValueError("toy env cannot be built: no such scene /nowhere")
        self.num_envs, self.dim, self.sleep = num_envs, dim, sleep
        self.kill_at, self.marker = kill_at, marker
        self.action_space = gym.spaces.Box(-1.0, 1.0, (num_envs, dim), np.float32)
        self.seed, self.next = 0, 0

    def reset(self, seed=None, options=None):
        self.seed = seed
        self.next = (options or {}).get("rollout_offset", 0)
        return None, {}

    def step(self, actions):
        if self.next == self.kill_at and not os.path.exists(self.marker):
            Path(self.marker).touch()
            os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(self.sleep)
        index = self.next + np.arange(self.num_envs)
        noise = [np.random.default_rng([self.seed, int(i)]).normal() for i in index]
        self.next += self.num_envs
        done = np.ones(self.num_envs, dtype=bool)
        return None, np.asarray(actions).sum(axis=1) + noise, done, ~done, {}

    def close(self):
        pass


def local(env, seed, *batches):
    evaluator = LocalEvaluator(env)
    evaluator.reset(seed)
    return [evaluator.evaluate(b) for b in batches]


@pytest.fixture(scope="module")
def cluster():
    """One local Ray instance for the module: 2 CPUs, loopback only."""
    assert not ray.is_initialized()
    init_ray(num_cpus=2)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def test_local_ray_binds_to_loopback(cluster):
    assert cluster.startswith("127.0.0.1:")
    assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}


# ---------------------------------------------------------------- noise streams
def test_rollout_noise_does_not_depend_on_the_split():
    whole = rollout_normals(7, 0, 10, 18)
    np.testing.assert_array_equal(whole[3:8], rollout_normals(7, 3, 5, 18))
    assert abs(whole.mean()) < 0.3 and 0.8 < whole.std() < 1.2
    assert not np.array_equal(whole, rollout_normals(8, 0, 10, 18))

    def goals(num_envs, actions, offset=None):
        env = gym.make("Simify-Stacking", num_envs=num_envs, placement_noise=0.01).unwrapped
        options = None if offset is None else {"rollout_offset": offset}
        env.reset(seed=5, options=options)
        out = [env.step(a)[4]["goal_poses"].numpy() for a in actions]
        env.close()
        return np.concatenate(out)

    actions = np.random.default_rng(0).uniform(-1, 1, (6, 12))  # Stacking: 3 objects x 4
    one = goals(6, [actions])
    np.testing.assert_array_equal(one, goals(3, [actions[:3], actions[3:]]))
    np.testing.assert_array_equal(one[3:], goals(3, [actions[3:]], offset=3))


# ---------------------------------------------------------------- the evaluator
def test_ray_equals_local_and_survives_a_killed_worker(cluster, tmp_path):
    """8 chunks of 4 over 2 workers; worker-side, rollout 12 SIGKILLs its process once."""
    marker = tmp_path / "killed"
    factory = functools.partial(IndexedEnv, sleep=0.05, kill_at=12, marker=str(marker))
    actions = np.random.default_rng(1).uniform(-1, 1, (30, 3))  # 30: the last chunk is padded
    want, want_next = local(IndexedEnv(num_envs=4), 9, actions, actions[:5])
    # Without the option the split would matter; one env of all 30 rows draws the same noise.
    np.testing.assert_array_equal(want, local(IndexedEnv(num_envs=30), 9, actions)[0])
    with RayEvaluator(factory, 2) as evaluator:
        pids = evaluator.worker_pids()
        assert evaluator.num_envs == 4 and evaluator.dim == 3 and len(set(pids)) == 2
        evaluator.reset(9)
        got = evaluator.evaluate(actions)
        np.testing.assert_array_equal(got, want)  # complete, in order, nothing lost
        assert marker.exists() and evaluator.failures == 1
        np.testing.assert_array_equal(evaluator.evaluate(actions[:5]), want_next)
        # A restarted worker is a fresh Python process: slow to start on a loaded machine.
        assert evaluator.wait_for_workers(timeout=180) == 2 and evaluator.rejoins == 1
        assert evaluator.progress()["workers"] == "2/2"
        assert len(set(pids) - set(evaluator.worker_pids())) == 1  # one restarted process
        evaluator.reset(9)
        np.testing.assert_array_equal(evaluator.evaluate(actions), want)


def test_a_worker_whose_env_cannot_be_built_fails_the_start(cluster):
    start = time.perf_counter()
    with pytest.raises(WorkerStartError, match="Ray worker 0 failed to start") as info:
        RayEvaluator(functools.partial(IndexedEnv, fail=True), 2)
    assert "no such scene /nowhere" in str(info.value)
    assert time.perf_counter() - start < 90  # fails, not hangs (worker processes start slowly)


def test_run_on_ray_resumes_like_a_local_run(cluster, tmp_path, capsys):
    """A run killed after 2 generations resumes on new workers; all equals the local run."""
    kwargs = dict(seed=5, validation_candidates=4, validation_repeats=8)
    full = run(LocalEvaluator(IndexedEnv()), HillClimber(3, 8, seed=11), 4, tmp_path / "local",
               progress=False, **kwargs)  # fmt: skip
    with RayEvaluator(IndexedEnv, 2) as evaluator:
        run(evaluator, HillClimber(3, 8, seed=11), 2, tmp_path / "ray", progress=True, **kwargs)
    assert "workers=2/2" in capsys.readouterr().err  # the progress bar shows the pool
    with RayEvaluator(IndexedEnv, 2) as evaluator:
        resumed = run(evaluator, HillClimber(3, 8, seed=11), 4, tmp_path / "ray", resume=True,
                      progress=False, **kwargs)  # fmt: skip
    assert strip_timing(resumed.history) == strip_timing(full.history)
    np.testing.assert_array_equal(resumed.best_action, full.best_action)
    for a, b in zip(resumed.validation.rewards, full.validation.rewards, strict=True):
        np.testing.assert_array_equal(a, b)
    summary = json.loads((tmp_path / "ray" / "run.json").read_text())
    assert summary["evaluator"]["kind"] == "ray" and summary["evaluator"]["workers"] == 2


def test_real_env_on_ray_matches_the_local_env(cluster, tower):
    """Same chunks: bit for bit; one env of all 8 copies: equal within the slots' physics."""
    kwargs = {"placement_noise": 0.003, "sim_backend": "cpu"}
    env4 = gym.make("Simify-Stacking", num_envs=4, **kwargs).unwrapped
    env8 = gym.make("Simify-Stacking", num_envs=8, **kwargs).unwrapped
    actions = env8.encode(tower(8))
    want4 = local(env4, 3, actions)[0]
    want8 = local(env8, 3, actions)[0]
    env4.close()
    env8.close()
    factory = GymMake("Simify-Stacking", {"num_envs": 4, **kwargs}, modules=("simify_gym",))
    with RayEvaluator(factory, 2) as evaluator:
        evaluator.reset(3)
        got = evaluator.evaluate(actions)
    np.testing.assert_array_equal(got, want4)
    np.testing.assert_allclose(got, want8, atol=0.004)
    assert np.ptp(got) > 0  # the noise differs between rollouts


# ---------------------------------------------------------------- the CLI
def test_cli_optimize_on_two_workers_then_resume_on_the_cluster_address(cluster, tmp_path):
    out = tmp_path / "run"
    args = ["optimize", "Simify-Cantilever", "--num-envs", "8", "--validation-candidates", "2"]
    args += ["--validation-repeats", "4", "--out", str(out), "--quiet"]
    assert main([*args, "--generations", "1", "--workers", "2"]) == 0
    summary = json.loads((out / "run.json").read_text())
    assert summary["evaluator"]["workers"] == 2
    assert summary["evaluator"]["num_envs_per_worker"] == 4
    assert summary["timings"]["optimization_rollouts"] == 8
    # The driver "was killed" after generation 1: resume on the cluster by its address;
    # --workers defaults to its CPUs.
    assert main([*args, "--generations", "2", "--resume", "--ray-address", cluster]) == 0
    summary = json.loads((out / "run.json").read_text())
    assert summary["resumed_from_generation"] == 1 and summary["generations"] == 2
    assert summary["evaluator"]["workers"] == 2
    plan = json.loads((out / "plan.json").read_text())
    assert plan["optimizer"]["rollouts"] == 2 * 8 + 2 * 4


@pytest.fixture
def silent_port():
    """A TCP port that accepts connections and never answers."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    yield server.getsockname()[1]
    server.close()


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("kind", ["refused", "silent"])
def test_bad_ray_address_fails_clearly_within_seconds(kind, silent_port, tmp_path, capsys):
    port = silent_port if kind == "silent" else _free_port()
    argv = ["optimize", "Simify-Cantilever", "--num-envs", "8", "--generations", "1"]
    argv += ["--out", str(tmp_path / "x"), "--quiet", "--ray-address", f"127.0.0.1:{port}"]
    start = time.perf_counter()
    assert main(argv) == 2
    assert time.perf_counter() - start < 15  # ray.init alone would retry for minutes
    err = capsys.readouterr().err
    assert f"no Ray cluster at 127.0.0.1:{port}" in err
    assert ("refused" in err) if kind == "refused" else ("does not answer like a Ray GCS" in err)
    assert not (tmp_path / "x").exists()


def test_missing_ray_names_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # "import ray" now fails
    with pytest.raises(RayUnavailableError, match=r'pip install -e "\.\[ray\]"'):
        import_ray()
    argv = ["optimize", "Simify-Cantilever", "--workers", "2", "--out", str(tmp_path / "x")]
    assert main(argv) == 2
    assert '".[ray]"' in capsys.readouterr().err
