"""numpy's BLAS on one thread where the experts run (``gym_legged.threads``)."""

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import datasets_scripts.rollout as rollout
from datasets_scripts.collect import make_plan
from datasets_scripts.staging import Manifest, Staging
from gym_legged.threads import blas_threads, one_blas_thread
from lerobot_diffuseloco.evaluation import run_trials


@pytest.fixture
def two_blas_threads():
    """BLAS on two threads around the test (whatever the machine's default), so one is a change.

    Yields the libraries' thread counts, which the code under test must restore: numpy's
    OpenBLAS on 2, and any other BLAS a test before loaded as it allows (another
    package's OpenBLAS, built for one thread, stays at 1).
    """
    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        assert max(before) == 2, before
        yield before


def test_one_blas_thread_limits_the_call_and_restores_the_callers_setting(two_blas_threads):
    @one_blas_thread
    def inside(x):
        return blas_threads(), x @ x

    threads, product = inside(np.eye(3))
    assert set(threads) == {1} and np.array_equal(product, np.eye(3))
    assert blas_threads() == two_blas_threads
    with pytest.raises(ZeroDivisionError):  # restored when the call raises, too
        one_blas_thread(lambda: 1 / 0)()
    assert blas_threads() == two_blas_threads


class _Recording:
    """A policy that stands still and records the BLAS threads it acts under."""

    def __init__(self):
        self.seen = []

    def reset(self, num_envs):
        self.n = num_envs

    def reset_envs(self, idx):
        pass

    def act(self, obs):
        self.seen.append(set(blas_threads()))
        return np.zeros((self.n, 12), np.float32)


def test_trials_run_their_policy_on_one_blas_thread(two_blas_threads):
    policy = _Recording()
    run_trials(policy, "forward_0.5", 2, seed=0, settle_steps=1, measure_steps=2)
    assert len(policy.seen) == 3 and all(s == {1} for s in policy.seen)
    assert blas_threads() == two_blas_threads


def test_the_collectors_experts_run_on_one_blas_thread(tmp_path, monkeypatch, two_blas_threads):
    plan = make_plan(steps=40, skills=["trot"], randomization=True, workers=1, episode_steps=40,
                     goal_interval=(0.5, 1.0), seed=0, robot="go1")  # fmt: skip
    staging = Staging(tmp_path / "ds")
    staging.create(Manifest(plan, "local/test", "test", "now"))
    staging.prepare()
    seen, make = [], rollout.make_expert

    def recording(*args, **kwargs):
        expert = make(*args, **kwargs)
        act = expert.act

        def act_and_record(obs):
            seen.append(set(blas_threads()))
            return act(obs)

        expert.act = act_and_record
        return expert

    monkeypatch.setattr(rollout, "make_expert", recording)
    result = rollout.ShardCollector(staging, plan, 0, num_envs=1).run()
    assert result.pairs_collected == 40 and result.episodes_committed == 1, result
    assert len(seen) >= 40 and all(s == {1} for s in seen)
    assert blas_threads() == two_blas_threads


def test_distillation_runs_on_one_blas_thread(tmp_path, monkeypatch, two_blas_threads):
    import gym_legged.go1.distill as distill_mod

    seen, real = [], distill_mod._round_data

    def recording(*args, **kwargs):  # after each round's rollout, before its updates
        seen.append(set(blas_threads()))
        return real(*args, **kwargs)

    monkeypatch.setattr(distill_mod, "_round_data", recording)
    tiny = {"num_envs": 2, "round_s": 0.1, "grad_steps": 2, "batch_size": 16, "hidden": 8}
    distill_mod.distill("turn_right", tmp_path / "w", tmp_path / "r", teacher=distill_mod.TEACHER_DIR /
                        "turn_right.npz", history=2, rounds=2, **tiny)  # fmt: skip
    assert seen and all(s == {1} for s in seen)
    assert blas_threads() == two_blas_threads
