"""The experts' gyro estimator: its window, its fit, the expert and the training env that run it."""

from __future__ import annotations

import numpy as np
import pytest

from gym_legged.go1.estimator import IO, GyroEstimator, estimator_path, fit_estimator
from gym_legged.go1.experts import GaitExpert, make_expert
from gym_legged.go1.residual import ResidualEnsemble, ResidualExpert, ResidualMLP, features, input_width


def _picker(window=3):
    """Estimator weights that return (newest reading's io[3], the one before's io[4], the goal's wz + 1)."""
    w = np.zeros((IO * window + 4, 3))
    w[3, 0] = 1.0
    w[IO + 4, 1] = 1.0
    w[IO * window + 2, 2] = 1.0
    w[-1, 2] = 1.0
    return w


def _obs(rng, n=2):
    obs = {"robot_io": rng.normal(size=(n, IO)).astype(np.float32), "goal": np.tile([0.0, 0.0, -0.3], (n, 1))}
    return obs


def _saved(tmp_path, skill="turn_right", window=3, name="e"):
    est = GyroEstimator(_picker(window), window, {"skill": skill})
    return GyroEstimator.load(est.save(tmp_path / name / f"{skill}.npz"))


def test_estimator_replaces_the_gyro_from_its_window_newest_first_and_restarts_robots_alone(tmp_path):
    rng = np.random.default_rng(0)
    est = _saved(tmp_path)
    assert est.window == 3 and len(est.digest) == 64 and est.meta["skill"] == "turn_right"
    a, b, c = (_obs(rng) for _ in range(3))
    raw = a["robot_io"].copy()
    out = est(a)
    np.testing.assert_array_equal(a["robot_io"], raw)  # the caller's observation is left as it was
    np.testing.assert_array_equal(out["robot_io"][:, 3:], raw[:, 3:])  # only the gyro is replaced
    # A fresh robot has its first reading in every slot.
    np.testing.assert_allclose(out["robot_io"][:, :3], np.stack([raw[:, 3], raw[:, 4], np.full(2, 0.7)], 1))
    out = est(b)
    np.testing.assert_allclose(out["robot_io"][:, :2], np.stack([b["robot_io"][:, 3], raw[:, 4]], 1), rtol=1e-6)
    est.reset_envs(np.array([0]))  # robot 0 starts again; robot 1 goes on
    out = est(c)
    np.testing.assert_allclose(out["robot_io"][:, 1], [c["robot_io"][0, 4], b["robot_io"][1, 4]], rtol=1e-6)
    # restart: robot 1 from this reading alone, robot 0's window untouched.
    d = _obs(rng)
    np.testing.assert_allclose(est.restart(d, np.array([1]))[:, 1], d["robot_io"][1, 4], rtol=1e-6)
    np.testing.assert_allclose(est(d)["robot_io"][0, 1], c["robot_io"][0, 4], rtol=1e-6)
    with pytest.raises(ValueError, match=r"estimator weights have shape \(10, 3\), expected \(130, 3\)"):
        GyroEstimator(np.zeros((10, 3)), 3)
    with pytest.raises(ValueError, match="window must be an integer from 1 to 50 control steps, got 0"):
        GyroEstimator(np.zeros((4, 3)), 0)
    (tmp_path / "bad.npz").write_bytes(b"not a file")
    with pytest.raises(ValueError, match="is not a readable gyro estimator.*diffuseloco fit-estimator"):
        GyroEstimator.load(tmp_path / "bad.npz")


def test_fitted_estimator_tracks_the_true_yaw_rate_better_than_the_noisy_gyro():
    import gymnasium as gym

    import gym_legged  # noqa: F401

    est = fit_estimator("turn_right", batches=1, num_envs=16, steps=100, window=1, progress=False)
    assert est.meta["samples"] > 1000 and est.meta["residual_sha256"] and est.meta["randomization"] == "shifted"
    # On robots it has not seen: shifted condition, the shipped expert at -0.3 rad/s.
    env = gym.make_vec("Go1Locomotion-v0", num_envs=16, randomization="shifted", vx_range=(0.0, 0.0),
                       vy_range=(0.0, 0.0), wz_range=(-0.3, -0.3))  # fmt: skip
    policy = make_expert("turn_right")
    obs, _ = env.reset(seed=7)
    policy.reset(16)
    est.reset(16)
    raw_err, est_err = [], []
    for t in range(100):
        obs, _, _, _, info = env.step(policy.act(obs))
        seen = est(obs)
        if t >= 20:
            raw_err.append(obs["robot_io"][:, :3] - info["base_ang_vel"])
            est_err.append(seen["robot_io"][:, :3] - info["base_ang_vel"])
    env.close()
    raw, fit = (np.sqrt(np.mean(np.square(e), axis=(0, 1))) for e in (raw_err, est_err))
    # The gyro's noise is uniform +-0.3 rad/s (rms 0.17); the estimate's yaw rate is within
    # about 0.07 (measured 0.065 in this set-up), roll and pitch rates somewhat better than raw.
    assert (raw > 0.15).all() and fit[2] < 0.6 * raw[2] and (fit[:2] < 0.9 * raw[:2]).all(), (raw, fit)
    with pytest.raises(ValueError, match="steps over 20"):
        fit_estimator("turn_right", steps=20)
    with pytest.raises(ValueError, match="unknown skill 'gallop'"):
        fit_estimator("gallop")


def _mlp(meta, seed=0):
    rng = np.random.default_rng(seed)
    width = input_width(1)
    w = [rng.normal(size=(16, width)) * 0.1, rng.normal(size=(12, 16)) * 0.1]
    b = [rng.normal(size=16) * 0.1, rng.normal(size=12) * 0.1]
    return ResidualMLP(w, b, rng.normal(size=width), rng.uniform(0.5, 2.0, width), 10.0, meta)


def test_expert_runs_its_residual_on_the_estimator_it_was_trained_with(tmp_path, monkeypatch):
    est = _saved(tmp_path)
    mlp = _mlp({"estimator": est.record()})
    policy = ResidualExpert("turn_right", mlp, estimator=est)
    twin, twin_est = GaitExpert("turn_right", policy.params), _saved(tmp_path, name="twin")
    policy.reset(2)
    twin.reset(2)
    twin_est.reset(2)
    rng = np.random.default_rng(1)
    for _ in range(3):
        obs = _obs(rng)
        seen = twin_est(obs)  # generator and residual both see the estimate
        base = twin.act(seen)
        expected = np.clip(base + 0.3 * mlp(features(twin, seen, base)), -1, 1)
        np.testing.assert_allclose(policy.act(obs), expected, atol=1e-5)
    # The shipped estimator is used when none is given; it must be the one trained with.
    monkeypatch.setattr("gym_legged.go1.residual.estimator_path", lambda skill: tmp_path / "e" / f"{skill}.npz")
    assert ResidualExpert("turn_right", mlp).estimator.digest == est.digest
    other = GyroEstimator(_picker() * 2, 3, {"skill": "turn_right"})
    other = GyroEstimator.load(other.save(tmp_path / "o" / "turn_right.npz"))
    with pytest.raises(ValueError, match=r"trained with the gyro estimator sha256 .*not this one.*--estimator DIR"):
        ResidualExpert("turn_right", mlp, estimator=other)
    with pytest.raises(ValueError, match="trained without a gyro estimator"):
        ResidualExpert("turn_right", _mlp({}), estimator=est)
    monkeypatch.setattr("gym_legged.go1.residual.estimator_path", lambda skill: tmp_path / "none" / f"{skill}.npz")
    with pytest.raises(ValueError, match="does not exist; pass the estimator it was trained with"):
        ResidualExpert("turn_right", mlp)
    with pytest.raises(ValueError, match="members differ in 'estimator'"):
        ResidualEnsemble([mlp, _mlp({}, seed=1)])
    assert estimator_path("turn_right").name == "turn_right.npz"


def test_train_env_feeds_the_estimate_and_restarts_it_for_finished_robots_only(tmp_path):
    from gym_legged.go1.residual_train import ResidualTrainEnv

    est, twin = _saved(tmp_path), _saved(tmp_path, name="twin")
    env = ResidualTrainEnv("turn_right", num_envs=2, episode_s=0.1, num_threads=1, estimator=est)  # 5-step episodes
    raw = []
    step, reset = env.env.step, env.env.reset

    def recording_step(a):
        out = step(a)
        raw.append(out[0])
        return out

    def recording_reset(**kw):
        out = reset(**kw)
        raw.append(out[0])
        return out

    env.env.step, env.env.reset = recording_step, recording_reset
    x = env.reset()
    np.testing.assert_allclose(x[:, :3], twin(raw[-1])["robot_io"][:, :3], rtol=1e-5)
    for _ in range(4):
        x, _, done, _ = env.step(np.zeros((2, 12), dtype=np.float32))
        assert not done.any()
        np.testing.assert_allclose(x[:, :3], twin(raw[-1])["robot_io"][:, :3], rtol=1e-5)
        np.testing.assert_allclose(x[:, 3:IO], raw[-1]["robot_io"][:, 3:], rtol=1e-6)  # the rest as read
    x, _, done, infos = env.step(np.zeros((2, 12), dtype=np.float32))
    assert done.all()  # both robots end their episode together and start again
    last, first = raw[-2], raw[-1]
    np.testing.assert_allclose(infos[0]["terminal_observation"][:3], twin(last)["robot_io"][0, :3], rtol=1e-5)
    fresh = GyroEstimator.load(tmp_path / "twin" / "turn_right.npz")
    np.testing.assert_allclose(x[:, :3], fresh(first)["robot_io"][:, :3], rtol=1e-5)  # no past for either
    env.close()


def test_training_on_an_estimator_records_it_and_a_resumed_run_keeps_it(tmp_path):
    from gym_legged.go1.residual_train import train

    est = _saved(tmp_path)
    path = tmp_path / "e" / "turn_right.npz"
    work, out = tmp_path / "work", tmp_path / "out"
    train("turn_right", work, out_dir=out, steps=128, num_envs=4, threads=1, estimator=path)
    mlp = ResidualMLP.load(out / "turn_right.npz")
    assert mlp.meta["estimator"] == {"sha256": est.digest, "window": 3, "file": "turn_right.npz"}
    assert ResidualExpert("turn_right", mlp, estimator=est).estimator is est
    train("turn_right", work, out_dir=out, steps=256, num_envs=4, threads=1)  # resumed: the estimator kept
    assert ResidualMLP.load(out / "turn_right.npz").meta["estimator"]["sha256"] == est.digest
    _saved(tmp_path, name="other")
    with pytest.raises(ValueError, match="was trained with the estimator .*resume with --estimator"):
        train("turn_right", work, out_dir=out, steps=384, num_envs=4, threads=1,
              estimator=tmp_path / "other" / "turn_right.npz")  # fmt: skip
    GyroEstimator(_picker() * 2, 3, {"skill": "turn_right"}).save(path)
    with pytest.raises(ValueError, match="has changed since .* was trained on it"):
        train("turn_right", work, out_dir=out, steps=384, num_envs=4, threads=1)
    GyroEstimator(_picker(), 3, {"skill": "turn_left"}).save(tmp_path / "left" / "turn_right.npz")
    with pytest.raises(ValueError, match="was fitted for turn_left, not turn_right"):
        train("turn_right", tmp_path / "w2", out_dir=out, steps=128, estimator=tmp_path / "left" / "turn_right.npz")
    assert not (tmp_path / "w2").exists()  # refused before anything was written
    train("turn_right", tmp_path / "w3", out_dir=tmp_path / "o3", steps=128, num_envs=4, threads=1)
    with pytest.raises(ValueError, match="was trained without an estimator"):
        train("turn_right", tmp_path / "w3", out_dir=tmp_path / "o3", steps=256, num_envs=4, threads=1,
              estimator=tmp_path / "other" / "turn_right.npz")  # fmt: skip


def test_cli_fits_an_estimator_and_trains_on_it(tmp_path, capsys):
    from lerobot_diffuseloco.cli import main

    assert main(["fit-estimator", "--skills", "turn_right", "--batches", "1", "--robots", "4", "--steps", "30",
                 "--window", "2", "--out", str(tmp_path / "est")]) == 0  # fmt: skip
    assert "turn_right: 40 samples, window 2 ->" in capsys.readouterr().out
    est = GyroEstimator.load(tmp_path / "est" / "turn_right.npz")
    assert est.window == 2 and est.meta["batches"] == 1 and est.meta["num_envs"] == 4
    args = ["train-experts", "--skills", "turn_right", "--steps", "128", "--robots-rl", "4", "--threads", "1",
            "--work-dir", str(tmp_path / "work"), "--residual-dir", str(tmp_path / "out")]  # fmt: skip
    assert main([*args, "--estimator", str(tmp_path / "est")]) == 0
    assert ResidualMLP.load(tmp_path / "out" / "turn_right.npz").meta["estimator"]["sha256"] == est.digest
    assert main([*args, "--estimator", str(tmp_path)]) == 2
    assert f"--estimator {tmp_path}: no turn_right.npz there; fit one with diffuseloco fit-estimator" in (
        capsys.readouterr().err
    )
    # The estimator a trained residual depends on is not overwritten.
    assert main(["fit-estimator", "--skills", "turn_right", "--steps", "30", "--out", str(tmp_path / "est"),
                 "--residual-dir", str(tmp_path / "out")]) == 2  # fmt: skip
    assert "is the estimator the turn_right residual in" in capsys.readouterr().err
    assert GyroEstimator.load(tmp_path / "est" / "turn_right.npz").digest == est.digest
    assert main(["fit-estimator", "--skills", "gallop"]) == 2
    assert "unknown skill 'gallop'" in capsys.readouterr().err


def test_dataset_manifest_names_the_estimator_an_expert_runs_with(tmp_path, monkeypatch):
    from datasets_scripts.lerobot_io import expert_description

    est = _saved(tmp_path)
    expert = ResidualExpert("turn_right", _mlp({"estimator": est.record()}), estimator=est)
    monkeypatch.setattr("gym_legged.go1.experts.make_expert", lambda skill, residual_file=None: expert)
    entry = expert_description(["turn_right"])["turn_right"]
    assert entry["estimator"] == {"sha256": est.digest, "window": 3}
    assert entry["residual"]["sha256"] is None  # a residual built in memory has no file
