"""The RL residual experts: the numpy residual, its training env and the PPO training run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gym_legged.go1.experts import RESIDUAL_DIR, GaitExpert, make_expert
from gym_legged.go1.residual import (
    FEATURES,
    SENSORS,
    ResidualEnsemble,
    ResidualExpert,
    ResidualMLP,
    SensorHistory,
    features,
    input_width,
    load_residual,
)
from gym_legged.go1.skills import SKILLS


def _tiny_mlp(meta=None, seed=0):
    rng = np.random.default_rng(seed)
    width = input_width((meta or {}).get("history", 1))
    w = [rng.normal(size=(16, width)) * 0.1, rng.normal(size=(12, 16)) * 0.1]
    b = [rng.normal(size=16) * 0.1, rng.normal(size=12) * 0.1]
    return ResidualMLP(w, b, rng.normal(size=width), rng.uniform(0.5, 2.0, width), 10.0, meta)


def _obs(n=3):
    obs = {"robot_io": np.zeros((n, 42), dtype=np.float32), "goal": np.tile([0.5, 0, 0], (n, 1)).astype(np.float32)}
    obs["robot_io"][:, 5] = -1.0
    return obs


@pytest.mark.parametrize("skill", SKILLS)
def test_every_skill_ships_a_residual_and_make_expert_uses_it(skill):
    assert (RESIDUAL_DIR / f"{skill}.npz").exists()
    expert = make_expert(skill)
    assert isinstance(expert, ResidualExpert) and expert.name == f"expert:{skill}"
    assert expert.residual.meta["skill"] == skill and expert.residual.meta["steps"] > 0
    assert isinstance(make_expert(skill, residual=False), GaitExpert)


def test_residual_round_trips_and_adds_a_bounded_correction(tmp_path):
    mlp = _tiny_mlp({"skill": "trot"})
    loaded = ResidualMLP.load(mlp.save(tmp_path / "r.npz"))
    assert mlp.digest is None and len(loaded.digest) == 64
    x = np.random.default_rng(1).normal(size=(5, FEATURES)).astype(np.float32)
    np.testing.assert_allclose(loaded(x), mlp(x), atol=1e-6)
    assert loaded.meta == {"skill": "trot"}
    assert np.all(np.abs(mlp(x * 100)) <= 1.0)
    # The expert's action is the gait's plus at most RESIDUAL_SCALE.
    policy, gait = ResidualExpert("trot", mlp), GaitExpert("trot", make_expert("trot", residual=False).params)
    policy.reset(3)
    gait.reset(3)
    for _ in range(5):
        a, base = policy.act(_obs()), gait.act(_obs())
        assert a.shape == (3, 12) and a.dtype == np.float32
        assert 0 < np.abs(a - base).max() <= 0.3 + 1e-6


def test_ensemble_averages_its_members_round_trips_and_records_them(tmp_path):
    meta = {"skill": "trot", "residual_scale": 0.3, "steps": 100}
    a = ResidualMLP.load(_tiny_mlp(meta, seed=1).save(tmp_path / "a.npz"))
    b = ResidualMLP.load(_tiny_mlp(meta | {"steps": 50, "gamma": 0.99}, seed=2).save(tmp_path / "b.npz"))
    ens = ResidualEnsemble([a, b], sources=["a.npz", "b.npz"])
    loaded = load_residual(ens.save(tmp_path / "e.npz"))
    assert isinstance(loaded, ResidualEnsemble) and len(loaded.digest) == 64
    assert loaded.digest not in (a.digest, b.digest)
    x = np.random.default_rng(3).normal(size=(5, FEATURES)).astype(np.float32)
    np.testing.assert_allclose(loaded(x), (a(x) + b(x)) / 2, atol=1e-6)
    assert not np.allclose(a(x), b(x))  # two different members, so the mean is not either one
    assert loaded.meta["skill"] == "trot" and loaded.meta["residual_scale"] == 0.3 and loaded.meta["steps"] == 150
    assert [(m["file"], m["sha256"], m["meta"]["steps"]) for m in loaded.meta["members"]] == [
        ("a.npz", a.digest, 100), ("b.npz", b.digest, 50)]  # fmt: skip
    assert [m.digest for m in loaded.members] == [a.digest, b.digest]
    assert isinstance(load_residual(tmp_path / "a.npz"), ResidualMLP)
    # The expert takes it like one residual: the gait's action plus scale times the mean.
    policy, gait = ResidualExpert("trot", loaded), GaitExpert("trot", make_expert("trot", residual=False).params)
    policy.reset(3)
    gait.reset(3)
    single = ResidualExpert("trot", a)
    single.reset(3)
    a_ens, a_one, base = policy.act(_obs()), single.act(_obs()), gait.act(_obs())
    assert 0 < np.abs(a_ens - base).max() <= 0.3 + 1e-6 and not np.allclose(a_ens, a_one)


def test_ensemble_errors_name_the_problem(tmp_path):
    a = _tiny_mlp({"skill": "trot"}, seed=1)
    path = ResidualEnsemble([a, _tiny_mlp({"skill": "trot"}, seed=2)]).save(tmp_path / "e.npz")
    with pytest.raises(ValueError, match="is an ensemble of 2 residuals, not a single one; load it with load_residual"):
        ResidualMLP.load(path)
    with pytest.raises(ValueError, match="an ensemble needs at least two ResidualMLP members, got 1"):
        ResidualEnsemble([a])
    for bad in ([1.0], [1.0, 0.0], [1.0, -2.0], [1.0, float("nan")], [True, 1.0]):
        with pytest.raises(ValueError, match=r"weights must be 2 positive numbers, one per member"):
            ResidualEnsemble([a, _tiny_mlp({"skill": "trot"}, seed=2)], weights=bad)
    with pytest.raises(ValueError, match="members differ in 'skill'"):
        ResidualEnsemble([a, _tiny_mlp({"skill": "pace"})])
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="is not a readable residual"):
        load_residual(tmp_path / "bad.npz")


def test_each_residual_applies_the_scale_it_was_trained_with():
    mlp = _tiny_mlp()
    mlp.weights[-1] *= 100.0  # saturated: every correction at the clip
    gait = GaitExpert("trot", make_expert("trot", residual=False).params)
    for scale, meta in ((0.3, {}), (0.3, {"residual_scale": 0.3}), (0.45, {"residual_scale": 0.45})):
        mlp.meta = meta
        policy = ResidualExpert("trot", mlp)
        policy.reset(3)
        gait.reset(3)
        a, base = policy.act(_obs()), gait.act(_obs())
        inside = np.abs(base) < 1.0 - scale  # not clipped at the action bounds
        np.testing.assert_allclose(np.abs(a - base)[inside], scale, atol=1e-5)


def test_residual_of_other_gait_parameters_or_shape_is_refused(tmp_path):
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="is not a readable residual .*; retrain it with diffuseloco train-experts"):
        ResidualMLP.load(tmp_path / "bad.npz")
    gait = make_expert("trot", residual=False).params
    other = dataclasses.replace(gait, period=gait.period + 0.05)
    with pytest.raises(ValueError, match=r"trained on other gait parameters \(differing: \['period'\]\); retrain"):
        ResidualExpert("trot", _tiny_mlp({"gait_params": dataclasses.asdict(other)}))
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match=f"residual_scale {bad}, outside"):
            ResidualExpert("trot", _tiny_mlp({"residual_scale": bad}))
    with pytest.raises(ValueError, match=f"input 10 \\(expected {FEATURES} for sensor history 1\\)"):
        ResidualMLP([np.zeros((12, 10))], [np.zeros(12)], np.zeros(10), np.ones(10), 10.0)
    with pytest.raises(ValueError, match=f"input {FEATURES} \\(expected {FEATURES + 2 * SENSORS} for sensor history 3"):
        ResidualMLP([np.zeros((12, FEATURES))], [np.zeros(12)], np.zeros(FEATURES), np.ones(FEATURES), 10.0,
                    {"history": 3})  # fmt: skip
    with pytest.raises(ValueError, match="has history 0, not an integer from 1 to 50"):
        _tiny_mlp({"history": 0})


def _readings(n, k):
    """robot_io of ``n`` robots whose sensor entries all read ``10 k + robot`` (the rest -1)."""
    ro = np.full((n, 42), -1.0, dtype=np.float32)
    ro[:, :SENSORS] = 10 * k + np.arange(n)[:, None]
    return ro


def test_a_residual_file_runs_on_the_gait_parameters_it_records(tmp_path):
    """make_expert(residual_file=F) rebuilds the generator F was trained on (a residual
    shipped before, from git, with the gait parameters of its day), not the shipped one."""
    shipped = make_expert("trot", residual=False).params
    other = dataclasses.replace(shipped, period=shipped.period + 0.05, offsets=(0.0, 0.5, 0.5, 0.0))
    mlp = _tiny_mlp({"skill": "trot", "gait_params": dataclasses.asdict(other)}, seed=5)
    path = mlp.save(tmp_path / "older.npz")
    expert = make_expert("trot", residual_file=path)
    assert expert.params == other and expert.params != shipped
    by_hand = ResidualExpert("trot", ResidualMLP.load(path), GaitExpert("trot", other))
    expert.reset(3)
    by_hand.reset(3)
    np.testing.assert_array_equal(expert.act(_obs()), by_hand.act(_obs()))
    with pytest.raises(ValueError, match=r"trained on other gait parameters \(differing: \['period'\]\)"):
        ResidualExpert("trot", ResidualMLP.load(path))  # the shipped generator still refuses it
    future = _tiny_mlp({"skill": "trot", "gait_params": dataclasses.asdict(other) | {"hop": 1.0}})
    with pytest.raises(ValueError, match=r"records gait parameters \['hop'\] that this version's gait does not have"):
        make_expert("trot", residual_file=future.save(tmp_path / "future.npz"))


def test_sensor_history_keeps_the_earlier_readings_oldest_first():
    h = SensorHistory(3)

    def seen(out):  # the reading in each slot, per robot
        return out.reshape(len(out), 2, SENSORS)[..., 0].tolist()

    assert seen(h(_readings(2, 0))) == [[0, 0], [1, 1]]  # no past yet: this step's, in every slot
    assert seen(h(_readings(2, 1))) == [[0, 0], [1, 1]]
    assert seen(h(_readings(2, 2))) == [[0, 10], [1, 11]]
    assert seen(h(_readings(2, 3))) == [[10, 20], [11, 21]]
    h.reset_envs(np.array([1]))
    assert seen(h(_readings(2, 4))) == [[20, 30], [41, 41]]
    # restart: robot 0 starts again at this step's readings, robot 1's history stays where it is
    assert seen(h.restart(_readings(2, 5), np.array([0]))) == [[50, 50]]
    assert seen(h(_readings(2, 6))) == [[50, 50], [41, 41]]
    assert SensorHistory(1)(_readings(2, 0)).shape == (2, 0)
    for bad in (0, 51, 2.5, True):
        with pytest.raises(ValueError, match="a sensor history length must be an integer from 1 to 50"):
            SensorHistory(bad)


def test_expert_with_a_sensor_history_feeds_the_residual_its_earlier_readings():
    mlp = _tiny_mlp({"history": 2}, seed=4)
    policy, twin = ResidualExpert("trot", mlp), GaitExpert("trot", make_expert("trot", residual=False).params)
    policy.reset(2)
    twin.reset(2)
    rng = np.random.default_rng(5)
    stream = [_obs(2) for _ in range(3)]
    for obs in stream:
        obs["robot_io"][:, :SENSORS] += rng.normal(scale=0.05, size=(2, SENSORS)).astype(np.float32)

    def expected(obs, before):
        base = twin.act(obs)
        return np.clip(base + 0.3 * mlp(np.concatenate([features(twin, obs, base), before], 1)), -1, 1)

    io = [o["robot_io"][:, :SENSORS] for o in stream]
    np.testing.assert_allclose(policy.act(stream[0]), expected(stream[0], io[0]), atol=1e-5)
    np.testing.assert_allclose(policy.act(stream[1]), expected(stream[1], io[0]), atol=1e-5)
    policy.reset_envs(np.array([0]))  # robot 0 starts again: no past; robot 1 goes on
    twin.reset_envs(np.array([0]))
    np.testing.assert_allclose(policy.act(stream[2]), expected(stream[2], np.stack([io[2][0], io[1][1]])),
                               atol=1e-5)  # fmt: skip
    assert ResidualEnsemble([mlp, _tiny_mlp()]).meta["history"] == 2  # the longer history: see the next test


def test_a_mixed_ensemble_averages_the_members_offsets_each_on_its_own_inputs(tmp_path):
    """A PPO residual (range 0.3, this step's readings) beside a student (range 0.6, 3 steps), weighted 1 : 3."""
    ppo = ResidualMLP.load(_tiny_mlp({"skill": "trot", "residual_scale": 0.3, "steps": 10}, seed=6).save(
        tmp_path / "ppo.npz"))  # fmt: skip
    student = ResidualMLP.load(_tiny_mlp({"skill": "trot", "residual_scale": 0.6, "history": 3}, seed=7).save(
        tmp_path / "student.npz"))  # fmt: skip
    ens = load_residual(ResidualEnsemble([ppo, student], weights=[1, 3]).save(tmp_path / "mix.npz"))
    assert ens.meta["residual_scale"] == 0.6 and ens.meta["history"] == 3 and ens.meta["weights"] == [0.25, 0.75]
    assert ens.mixed and ens.scales == [0.3, 0.6] and ens.histories == [1, 3]
    experts = [ResidualExpert("trot", r) for r in (ens, ppo, student)]
    gait = GaitExpert("trot", make_expert("trot", residual=False).params)
    for e in (*experts, gait):
        e.reset(2)
    rng = np.random.default_rng(8)
    for _ in range(4):  # the student's history fills: each member must see its own inputs
        obs = _obs(2)
        obs["robot_io"][:, :SENSORS] += rng.normal(scale=0.05, size=(2, SENSORS)).astype(np.float32)
        a_mix, a_ppo, a_student = (e.act(obs) for e in experts)
        base = gait.act(obs)
        # generator + the weighted mean of the offsets (no member at its clip here)
        assert np.abs(a_ppo).max() < 1 and np.abs(a_student).max() < 1
        np.testing.assert_allclose(a_mix, base + 0.25 * (a_ppo - base) + 0.75 * (a_student - base), atol=1e-5)
        assert not np.allclose(a_mix, a_student, atol=1e-3)
    # equal weights are the plain mean, and are not recorded
    same = ResidualEnsemble([ppo, _tiny_mlp({"skill": "trot", "residual_scale": 0.3}, seed=9)], weights=[2, 2])
    assert same.weights is None and "weights" not in same.meta and not same.mixed


def test_reward_ranks_tracking_above_standing_and_punishes_falls():
    from gym_legged.go1.residual_train import reward

    cmd = np.array([[0.5, 0.0, 0.0]] * 3)
    stance = np.array([[True, False, False, True]] * 3)
    info = {
        "base_lin_vel": np.array([[0.5, 0, 0], [0.0, 0, 0], [0.5, 0, 0]]),
        "base_ang_vel": np.zeros((3, 3)),
        "foot_contacts": np.array([[True, False, False, True], [True, False, False, True], [False, True, True, False]]),
    }
    zero = np.zeros((3, 12))
    r = reward("trot", cmd, info, stance, zero, zero, np.zeros(3, dtype=bool))
    assert r[0] > r[2] > r[1]  # tracking with the clock's contacts > tracking against them > standing
    fell = reward("trot", cmd, info, stance, zero, zero, np.array([True, False, False]))
    assert fell[0] < r[1] - 5.0
    # tracking_weight scales the tracking terms only: once more their value, 1 + 0.5 = 1.5
    # when tracking exactly (row 0), exp(-(1/0.25)^2) + 0.5 exp(-(1/0.75)^2) standing (row 1).
    heavy = reward("trot", cmd, info, stance, zero, zero, np.zeros(3, dtype=bool), tracking_weight=2.0)
    np.testing.assert_allclose(heavy[0] - r[0], 1.5, rtol=1e-6)
    np.testing.assert_allclose(heavy[1] - r[1], np.exp(-16.0) + 0.5 * np.exp(-16.0 / 9.0), rtol=1e-5)
    # contact_weight is the reward of all four feet on the schedule (rows 0 and 1), nothing
    # for feet all against it (row 2); the default is 0.3.
    held = reward("trot", cmd, info, stance, zero, zero, np.zeros(3, dtype=bool), contact_weight=1.5)
    np.testing.assert_allclose(held - r, [1.2, 1.2, 0.0], atol=1e-6)
    assert held[0] - held[2] > r[0] - r[2]  # a heavier weight widens the gap between gaits


def test_train_env_resets_finished_robots_without_advancing_the_others():
    from gym_legged.go1.residual_train import ResidualTrainEnv

    env = ResidualTrainEnv("trot", num_envs=3, episode_s=0.1, num_threads=1)  # 5-step episodes
    x = env.reset()
    assert x.shape == (3, FEATURES)
    step = env.expert.dt / env.expert.params.period
    for _ in range(2):
        env.step(np.zeros((3, 12), dtype=np.float32))
    # Restart robot 0 by hand: its episode now ends two steps after the others'.
    fresh, _ = env.env.reset(options={"reset_mask": np.array([True, False, False])})
    env.expert.reset_envs(np.array([0]))
    for _ in range(3):
        before = env.expert.phase.copy()
        x, rew, done, infos = env.step(np.zeros((3, 12), dtype=np.float32))
    assert done.tolist() == [False, True, True]
    np.testing.assert_allclose(env.expert.phase[0], (before[0] + step) % 1.0)  # one clock step, not two
    np.testing.assert_allclose(env.expert.phase[1:], step)  # fresh episodes, one act() in
    for i in (1, 2):
        assert infos[i]["TimeLimit.truncated"] and infos[i]["terminal_observation"].shape == (FEATURES,)
    assert "terminal_observation" not in infos[0]
    np.testing.assert_allclose(x, features(env.expert, env._obs, env._base))
    assert np.isfinite(rew).all() and len(env.completed) == 2
    env.close()


def test_train_env_with_a_sensor_history_restarts_it_for_finished_robots_only():
    from gym_legged.go1.residual_train import ResidualTrainEnv

    env = ResidualTrainEnv("trot", num_envs=2, episode_s=0.1, num_threads=1, history=3)  # 5-step episodes
    x = env.reset()
    assert x.shape == (2, FEATURES + 2 * SENSORS) and env.observation_space.shape == (input_width(3),)
    seen = [env._obs["robot_io"][:, :SENSORS].copy()]
    np.testing.assert_allclose(x[:, FEATURES:], np.tile(seen[0], 2))
    for _ in range(2):
        x, *_ = env.step(np.zeros((2, 12), dtype=np.float32))
        seen.append(env._obs["robot_io"][:, :SENSORS].copy())
    np.testing.assert_allclose(x[:, FEATURES:], np.concatenate([seen[0], seen[1]], 1))
    # Robot 0 restarted by hand: its episode now ends two steps after robot 1's.
    fresh, _ = env.env.reset(options={"reset_mask": np.array([True, False])})
    env.expert.reset_envs(np.array([0]))
    for _ in range(3):
        x, _, done, infos = env.step(np.zeros((2, 12), dtype=np.float32))
        seen.append(env._obs["robot_io"][:, :SENSORS].copy())
    assert done.tolist() == [False, True]
    # Robot 1's last observation saw its two readings before; its new episode, no past.
    np.testing.assert_allclose(infos[1]["terminal_observation"][FEATURES:], np.concatenate([seen[3][1], seen[4][1]]))
    np.testing.assert_allclose(x[1, FEATURES:], np.tile(seen[5][1], 2))
    np.testing.assert_allclose(x[0, FEATURES:], np.concatenate([seen[3][0], seen[4][0]]))  # robot 0 goes on
    np.testing.assert_allclose(x[:, :FEATURES], features(env.expert, env._obs, env._base))
    env.close()
    with pytest.raises(ValueError, match="history must be an integer from 1 to 50 control steps, got 0"):
        ResidualTrainEnv("trot", num_envs=2, num_threads=1, history=0)


def test_tiny_training_run_resumes_and_exports_the_sb3_actor(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from gym_legged.go1.residual_train import ResidualTrainEnv, train

    work, out = tmp_path / "work", tmp_path / "out"
    first = train("turn_left", work, out_dir=out, steps=256, num_envs=4, threads=1, checkpoint_every=128, gamma=0.99,
                  tracking_weight=2.0, contact_weight=1.0)  # fmt: skip
    assert first["steps"] == 256 and (work / "turn_left" / "model.zip").exists()
    second = train("turn_left", work, out_dir=out, steps=512, num_envs=4, threads=1, checkpoint_every=128)
    assert second["steps"] == 512  # resumed from 256, not restarted
    mlp = ResidualMLP.load(out / "turn_left.npz")
    assert mlp.meta["steps"] == 512 and mlp.meta["gait_params"]["period"] > 0
    # The resumed run keeps the discount it was started with, for PPO and the reward
    # normalizer, and its reward's weights.
    assert mlp.meta["gamma"] == 0.99 and mlp.meta["tracking_weight"] == 2.0 and mlp.meta["contact_weight"] == 1.0
    assert PPO.load(str(work / "turn_left" / "model.zip"), device="cpu").gamma == 0.99
    # The numpy actor is SB3's deterministic policy on the normalized features.
    env = ResidualTrainEnv("turn_left", num_envs=4, num_threads=1)
    venv = VecNormalize.load(str(work / "turn_left" / "vecnormalize.pkl"), env)
    model = PPO.load(str(work / "turn_left" / "model.zip"), device="cpu")
    x = env.reset()
    expected, _ = model.predict(venv.normalize_obs(x), deterministic=True)
    np.testing.assert_allclose(mlp(x), np.clip(expected, -1, 1), atol=1e-5)
    env.close()
    with pytest.raises(ValueError, match="steps and num_envs must be positive"):
        train("turn_left", work, out_dir=out, steps=0)
    with pytest.raises(ValueError, match=r"gamma \(PPO's discount\) must be in \(0, 1\), got 1.0"):
        train("turn_left", tmp_path / "w1", out_dir=out, steps=128, gamma=1.0)
    with pytest.raises(ValueError, match="tracking_weight must be a positive number, got 0"):
        train("turn_left", tmp_path / "w1", out_dir=out, steps=128, num_envs=4, threads=1, tracking_weight=0)
    with pytest.raises(ValueError, match="contact_weight must be a number >= 0, got -1"):
        train("turn_left", tmp_path / "w1", out_dir=out, steps=128, num_envs=4, threads=1, contact_weight=-1)
    with pytest.raises(ValueError, match="history must be an integer from 1 to 50 control steps, got 51"):
        train("turn_left", tmp_path / "w6", out_dir=out, steps=128, num_envs=4, threads=1, history=51)
    assert not (tmp_path / "w6").exists()
    with pytest.raises(ValueError, match="unknown skill 'gallop'"):
        train("gallop", work, out_dir=out)


def test_ppo_updates_run_on_update_threads_and_the_rollouts_on_threads(tmp_path, monkeypatch):
    import torch
    from stable_baselines3 import PPO

    from gym_legged.go1.residual_train import ResidualTrainEnv, train

    seen = {"update": [], "rollout": []}
    ppo_train, step_wait = PPO.train, ResidualTrainEnv.step_wait

    def recording_train(self):
        seen["update"].append(torch.get_num_threads())
        return ppo_train(self)

    def recording_step_wait(self):
        seen["rollout"].append(torch.get_num_threads())
        return step_wait(self)

    monkeypatch.setattr(PPO, "train", recording_train)
    monkeypatch.setattr(ResidualTrainEnv, "step_wait", recording_step_wait)
    before = torch.get_num_threads()
    try:
        train("turn_left", tmp_path / "w", out_dir=tmp_path / "o", steps=384, num_envs=4, threads=1,
              update_threads=2)  # fmt: skip
        assert seen["update"] == [2, 2, 2] and set(seen["rollout"]) == {1} and len(seen["rollout"]) == 96
        seen["update"].clear()
        train("turn_left", tmp_path / "w1", out_dir=tmp_path / "o", steps=128, num_envs=4, threads=1)
        assert seen["update"] == [1]  # by default as many as the physics threads
        with pytest.raises(ValueError, match=r"update_threads \(--update-threads\) must be a positive integer, got 0"):
            train("turn_left", tmp_path / "w2", out_dir=tmp_path / "o", steps=128, num_envs=4, update_threads=0)
        assert not (tmp_path / "w2").exists()
    finally:
        torch.set_num_threads(before)


def test_warm_start_copies_the_actor_holds_it_through_the_critic_warmup_and_records_it(tmp_path, shipped_single):
    from gym_legged.go1.residual_train import train

    shipped = shipped_single("turn_left")  # a warm start takes one residual
    src = ResidualMLP.load(shipped)
    work, out = tmp_path / "work", tmp_path / "out"
    train("turn_left", work, out_dir=out, steps=128, num_envs=4, threads=1, init_from=shipped, critic_warmup=10**9)
    held = ResidualMLP.load(out / "turn_left.npz")
    for a, b in zip(src.weights + src.biases, held.weights + held.biases):
        np.testing.assert_array_equal(a, b)  # the actor is the shipped one, untouched by the updates
    np.testing.assert_allclose(held.obs_mean, src.obs_mean, atol=0.05)  # the normalizer starts from it
    assert held.meta["steps"] == src.meta["steps"] + 128
    assert held.meta["init_from"]["sha256"] == src.digest
    # Resumed past the warm-up, the actor learns, and the record of the warm start is kept.
    train("turn_left", work, out_dir=out, steps=256, num_envs=4, threads=1, init_from=None, critic_warmup=128)
    moved = ResidualMLP.load(out / "turn_left.npz")
    assert moved.meta["steps"] == src.meta["steps"] + 256 and moved.meta["init_from"]["sha256"] == src.digest
    assert not np.array_equal(moved.weights[0], src.weights[0])
    # A warm start at another scale starts from the same corrections: the output layer
    # rescaled by old / new; a resumed run keeps its scale whatever it is asked for.
    train("turn_left", tmp_path / "w3", out_dir=tmp_path / "o3", steps=128, num_envs=4, threads=1,
          init_from=shipped, critic_warmup=10**9, residual_scale=0.45)  # fmt: skip
    wider = ResidualMLP.load(tmp_path / "o3" / "turn_left.npz")
    assert wider.meta["residual_scale"] == 0.45
    for i, (a, b) in enumerate(zip(src.weights + src.biases, wider.weights + wider.biases)):
        last = i in (len(src.weights) - 1, 2 * len(src.weights) - 1)
        np.testing.assert_allclose(b, a * (0.3 / 0.45 if last else 1.0), rtol=1e-6, atol=1e-7)
    train("turn_left", tmp_path / "w3", out_dir=tmp_path / "o3", steps=256, num_envs=4, threads=1)
    assert ResidualMLP.load(tmp_path / "o3" / "turn_left.npz").meta["residual_scale"] == 0.45
    with pytest.raises(ValueError, match="residual_scale must be in"):
        train("turn_left", tmp_path / "w4", out_dir=out, steps=128, num_envs=4, threads=1, residual_scale=2.0)
    # The actor takes the warm start's hidden widths (a distilled student's are 256): here
    # one layer of 16, copied and held as it is.
    narrow = tmp_path / "narrow.npz"
    _tiny_mlp().save(narrow)
    train("trot", tmp_path / "w9", out_dir=tmp_path / "o9", steps=128, num_envs=4, threads=1, init_from=narrow,
          critic_warmup=10**9)  # fmt: skip
    held = ResidualMLP.load(tmp_path / "o9" / "trot.npz")
    for a, b in zip(_tiny_mlp().weights + _tiny_mlp().biases, held.weights + held.biases):
        np.testing.assert_array_equal(a, b)
    # An ensemble is not one actor to start from: refused before anything is written.
    ens = ResidualEnsemble([_tiny_mlp(seed=1), _tiny_mlp(seed=2)]).save(tmp_path / "ens.npz")
    with pytest.raises(ValueError, match="is an ensemble of 2 residuals, not a single one"):
        train("trot", tmp_path / "w5", out_dir=out, steps=128, num_envs=4, threads=1, init_from=ens)
    assert not (tmp_path / "w5").exists()
    # A warm start into a longer sensor history: the older readings are new inputs with
    # zero weights (the same corrections to start), their normalizer this step's readings'.
    train("turn_left", tmp_path / "w7", out_dir=tmp_path / "o7", steps=128, num_envs=4, threads=1,
          init_from=shipped, critic_warmup=10**9, history=3)  # fmt: skip
    longer = ResidualMLP.load(tmp_path / "o7" / "turn_left.npz")
    assert longer.meta["history"] == 3 and longer.weights[0].shape[1] == FEATURES + 2 * SENSORS
    np.testing.assert_array_equal(longer.weights[0][:, :FEATURES], src.weights[0])
    np.testing.assert_array_equal(longer.weights[0][:, FEATURES:], 0.0)
    for a, b in zip(src.weights[1:] + src.biases, longer.weights[1:] + longer.biases):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(longer.obs_mean[FEATURES:], np.tile(src.obs_mean[:SENSORS], 2), atol=0.05)
    train("turn_left", tmp_path / "w7", out_dir=tmp_path / "o7", steps=256, num_envs=4, threads=1)
    assert ResidualMLP.load(tmp_path / "o7" / "turn_left.npz").meta["history"] == 3  # a resumed run keeps it
    with pytest.raises(ValueError, match="sensor history of 3 steps into a run with 2; use --history 3 or more"):
        train("turn_left", tmp_path / "w8", out_dir=out, steps=128, num_envs=4, threads=1,
              init_from=tmp_path / "o7" / "turn_left.npz", history=2)  # fmt: skip
    assert not (tmp_path / "w8").exists()  # refused before anything is written


def test_the_2026_12_15_expert_set_is_the_default_policys_data_experts():
    """``expert_set="2026-12-15"``: the four residuals whose collection trained the shipped
    default policy (its model card names them), each on the gait it records."""
    import hashlib

    from gym_legged.go1.experts import EXPERT_SETS, expert_set_files, gait_params
    from lerobot_diffuseloco.default_policy import DEFAULT_CHECKPOINT

    card = (DEFAULT_CHECKPOINT / "README.md").read_text()
    files = expert_set_files("2026-12-15")
    assert list(files) == list(SKILLS) and list(EXPERT_SETS) == ["shipped", "2026-12-15"]
    for skill, path in files.items():
        expert = make_expert(skill, expert_set="2026-12-15")
        assert expert.residual.digest == hashlib.sha256(path.read_bytes()).hexdigest()
        assert f"{skill} {expert.residual.digest[:8]}…" in card
        assert expert.params == gait_params(skill, expert.residual.meta["gait_params"], "", "")
    # The turns of that day ran on a slower clock than today's; the set keeps it.
    assert make_expert("turn_left", expert_set="2026-12-15").params.period > make_expert("turn_left").params.period
    assert make_expert("trot", expert_set="shipped").residual.digest == make_expert("trot").residual.digest
    with pytest.raises(ValueError, match=r"unknown expert set 'x'; valid sets: \['shipped', '2026-12-15'\]"):
        make_expert("trot", expert_set="x")
    with pytest.raises(ValueError, match="has none: drop the set"):
        make_expert("trot", residual=False, expert_set="2026-12-15")


def test_a_teacher_trains_on_exact_readings_and_keeps_them_when_resumed(tmp_path):
    from gym_legged.go1.residual_train import ResidualTrainEnv, train

    env = ResidualTrainEnv("turn_left", num_envs=4, num_threads=1, sensor_noise_scale=0)
    env.reset()
    for _ in range(3):
        env.step(np.zeros((4, 12), np.float32))
    # the robots' readings are the exact ones; the preset's noise by default
    np.testing.assert_array_equal(env._obs["robot_io"], env.env.unwrapped.exact_robot_io)
    env.close()
    noisy = ResidualTrainEnv("turn_left", num_envs=4, num_threads=1)
    noisy.reset()
    assert np.abs(noisy._obs["robot_io"] - noisy.env.unwrapped.exact_robot_io).max() > 0.01
    noisy.close()
    work, out = tmp_path / "work", tmp_path / "out"
    train("turn_left", work, out_dir=out, steps=128, num_envs=4, threads=1, sensor_noise_scale=0)
    assert ResidualMLP.load(out / "turn_left.npz").meta["sensor_noise_scale"] == 0.0
    with pytest.raises(ValueError, match="was trained with sensor_noise_scale 0.0, not None"):
        train("turn_left", work, out_dir=out, steps=256, num_envs=4, threads=1)
    train("turn_left", work, out_dir=out, steps=256, num_envs=4, threads=1, sensor_noise_scale=0)
    assert ResidualMLP.load(out / "turn_left.npz").meta["steps"] == 256
    # the preset's noise is recorded by its absence, as in every file made before the option
    train("turn_left", tmp_path / "w2", out_dir=tmp_path / "o2", steps=128, num_envs=4, threads=1)
    assert "sensor_noise_scale" not in ResidualMLP.load(tmp_path / "o2" / "turn_left.npz").meta
    with pytest.raises(ValueError, match=r"sensor_noise_scale must be a number from 0 \(exact readings\) to 10"):
        train("turn_left", tmp_path / "w3", out_dir=out, steps=128, num_envs=4, threads=1, sensor_noise_scale=-1)
    assert not (tmp_path / "w3").exists()


def test_a_privileged_teacher_trains_on_the_true_velocity(tmp_path):
    from gym_legged.go1.residual_train import ResidualTrainEnv, train

    env = ResidualTrainEnv("trot", num_envs=4, num_threads=1, privileged_velocity=True)
    infos = []
    step = env.env.step
    env.env.step = lambda action: (lambda out: (infos.append(out[-1]), out)[1])(step(action))
    env.reset()
    assert not env.expert.v_est.any()  # at rest after the reset
    for _ in range(3):
        env.step_async(np.zeros((4, 12), np.float32))
        env.step_wait()
        np.testing.assert_array_equal(env.expert.v_est, infos[-1]["base_lin_vel"][:, :2])
    assert np.abs(env.expert.v_est).max() > 1e-3
    env.close()
    work, out = tmp_path / "work", tmp_path / "out"
    train("trot", work, out_dir=out, steps=128, num_envs=4, threads=1, privileged_velocity=True)
    assert ResidualMLP.load(out / "trot.npz").meta["privileged_velocity"] is True
    with pytest.raises(ValueError, match="was trained with privileged_velocity True, not False"):
        train("trot", work, out_dir=out, steps=256, num_envs=4, threads=1)
    with pytest.raises(ValueError, match="privileged_velocity must be True or False, got 1"):
        train("trot", tmp_path / "w2", out_dir=out, steps=128, num_envs=4, threads=1, privileged_velocity=1)


def test_a_privileged_teacher_may_train_on_a_velocity_with_a_correlated_error(tmp_path):
    from gym_legged.go1.residual_train import VELOCITY_NOISE_TAU, ResidualTrainEnv, train

    def errors(seed):
        env = ResidualTrainEnv("trot", num_envs=64, num_threads=1, seed=seed, privileged_velocity=True,
                               velocity_noise=0.1)  # fmt: skip
        infos, step = [], env.env.step
        env.env.step = lambda action: (lambda out: (infos.append(out[-1]), out)[1])(step(action))
        env.reset()
        err = []
        for _ in range(60):
            env.step_async(np.zeros((64, 12), np.float32))
            env.step_wait()
            err.append(env.expert.v_est - infos[-1]["base_lin_vel"][:, :2])
        env.close()
        return np.array(err)  # (steps, robots, 2)

    err = errors(0)
    assert 0.085 < np.sqrt(np.mean(err**2)) < 0.115  # the stationary rms, on each planar axis
    assert 0.085 < np.sqrt(np.mean(err[..., 1] ** 2)) < 0.115
    lag1 = np.mean(err[1:] * err[:-1]) / np.mean(err**2)
    assert abs(lag1 - np.exp(-0.02 / VELOCITY_NOISE_TAU)) < 0.05  # correlated over VELOCITY_NOISE_TAU
    np.testing.assert_array_equal(err, errors(0))  # drawn from the env's seed
    assert not np.array_equal(err, errors(1))
    work, out = tmp_path / "work", tmp_path / "out"
    train("trot", work, out_dir=out, steps=128, num_envs=4, threads=1, privileged_velocity=True, velocity_noise=0.05)
    assert ResidualMLP.load(out / "trot.npz").meta["velocity_noise"] == 0.05
    with pytest.raises(ValueError, match="was trained with velocity_noise 0.05, not None"):
        train("trot", work, out_dir=out, steps=256, num_envs=4, threads=1, privileged_velocity=True)
    # none (or 0) is recorded by its absence; an error without the true velocity means nothing
    train("trot", tmp_path / "w2", out_dir=tmp_path / "o2", steps=128, num_envs=4, threads=1,
          privileged_velocity=True, velocity_noise=0)  # fmt: skip
    assert "velocity_noise" not in ResidualMLP.load(tmp_path / "o2" / "trot.npz").meta
    with pytest.raises(ValueError, match=r"give privileged_velocity=True \(--privileged-velocity\) with it"):
        train("trot", tmp_path / "w3", out_dir=out, steps=128, num_envs=4, threads=1, velocity_noise=0.05)
    with pytest.raises(ValueError, match="velocity_noise must be a number from 0 to 1 m/s"):
        train("trot", tmp_path / "w3", out_dir=out, steps=128, num_envs=4, threads=1, privileged_velocity=True,
              velocity_noise=-0.1)  # fmt: skip
    assert not (tmp_path / "w3").exists()


def test_train_on_a_coarser_physics_step(tmp_path):
    # physics_dt reaches the training robots, is recorded when not the default, and a
    # resumed run must keep it.
    from gym_legged.go1.residual_train import ResidualTrainEnv, train

    env = ResidualTrainEnv("trot", num_envs=2, num_threads=1, physics_dt=0.004)
    assert env.env.unwrapped.frame_skip == 5
    env.close()
    work, out = tmp_path / "work", tmp_path / "out"
    train("trot", work, out_dir=out, steps=128, num_envs=4, threads=1, physics_dt=0.004)
    assert ResidualMLP.load(out / "trot.npz").meta["physics_dt"] == 0.004
    with pytest.raises(ValueError, match="was trained with physics_dt 0.004, not 0.002"):
        train("trot", work, out_dir=out, steps=256, num_envs=4, threads=1)
    train("trot", tmp_path / "w2", out_dir=tmp_path / "o2", steps=128, num_envs=4, threads=1)
    assert "physics_dt" not in ResidualMLP.load(tmp_path / "o2" / "trot.npz").meta  # the default: by its absence
    with pytest.raises(ValueError, match=r"physics_dt must divide the control period"):
        train("trot", tmp_path / "w3", out_dir=out, steps=128, num_envs=4, threads=1, physics_dt=0.003)
    assert not (tmp_path / "w3").exists()
