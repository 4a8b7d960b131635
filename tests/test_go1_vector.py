"""The native vector env: one call steps N robots, same task as the single env."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import gym_legged  # noqa: F401
from gym_legged.go1.vector import Go1LocomotionVectorEnv


def test_make_vec_returns_the_native_vector_env():
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=4)
    assert isinstance(envs.unwrapped, Go1LocomotionVectorEnv)
    obs, info = envs.reset(seed=0)
    assert obs["robot_io"].shape == (4, 42) and obs["goal"].shape == (4, 3)
    assert obs["robot_io"].dtype == np.float32
    assert info["dynamics"].shape == (4, 11)
    obs, reward, term, trunc, info = envs.step(np.zeros((4, 12), dtype=np.float32))
    assert reward.shape == term.shape == trunc.shape == (4,)
    assert info["foot_contacts"].shape == (4, 4) and info["base_lin_vel"].shape == (4, 3)
    assert envs.observation_space.contains(obs)
    envs.close()


@pytest.mark.parametrize("threads", [1, 2])
def test_vector_env_matches_the_single_env_step_for_step(threads):
    # Without randomization and with a fixed command nothing random touches the physics,
    # so every robot of the batch must follow the single env: exactly in the contacts and
    # falls, and to the solver's warm start (rollout starts it cold each control step) in
    # the continuous values. Both reward terms that are off by default are switched on.
    kw = {"fixed_command": (0.4, 0.0, 0.2), "reward_scales": {"orientation": -1.0, "termination": -2.0}}
    n = 3
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=n, num_threads=threads, **kw)
    single = gym.make("Go1Locomotion-v0", **kw)
    vobs, _ = envs.reset(seed=0)
    sobs, _ = single.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(100):
        a = rng.uniform(-0.4, 0.4, size=(n, 12)).astype(np.float32)
        a[:] = a[0]
        vobs, vrew, vterm, _, vinfo = envs.step(a)
        sobs, srew, sterm, _, sinfo = single.step(a[0])
        for i in range(n):
            np.testing.assert_allclose(vobs["robot_io"][i], sobs["robot_io"], atol=1e-3)
            np.testing.assert_array_equal(vobs["robot_io"][i], vobs["robot_io"][0])  # robots agree exactly
            assert vrew[i] == pytest.approx(srew, rel=1e-3, abs=1e-6)
            assert vterm[i] == sterm
            np.testing.assert_array_equal(vinfo["foot_contacts"][i], sinfo["foot_contacts"])
            for name, value in sinfo["reward_terms"].items():
                assert vinfo["reward_terms"][name][i] == pytest.approx(value, rel=1e-3, abs=1e-6), name
        np.testing.assert_allclose(vinfo["base_lin_vel"][0], sinfo["base_lin_vel"], atol=1e-3)


def test_a_coarser_physics_step_in_both_envs():
    # physics_dt 0.004: five physics steps per control step, the vector env still the
    # single env's physics, and the latency drawn in steps of 4 ms.
    kw = {"fixed_command": (0.4, 0.0, 0.0), "physics_dt": 0.004, "action_latency_range": (0.006, 0.006)}
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=2, **kw)
    single = gym.make("Go1Locomotion-v0", **kw)
    assert envs.unwrapped.models[0].opt.timestep == single.unwrapped.model.opt.timestep == 0.004
    assert envs.unwrapped.frame_skip == single.unwrapped.frame_skip == 5 and single.unwrapped.dt == pytest.approx(0.02)
    _, vinfo = envs.reset(seed=0)
    _, sinfo = single.reset(seed=0)
    assert vinfo["dynamics"][0, -1] == sinfo["dynamics"][-1] == np.float32(0.008)  # round(1.5) = 2 steps of 4 ms
    fine = gym.make("Go1Locomotion-v0", **{**kw, "physics_dt": 0.002})
    assert fine.reset(seed=0)[1]["dynamics"][-1] == np.float32(0.006)
    rng = np.random.default_rng(0)
    moved = []
    for _ in range(50):
        a = np.repeat(rng.uniform(-0.3, 0.3, size=(1, 12)).astype(np.float32), 2, axis=0)
        vobs, _, vterm, _, _ = envs.step(a)
        sobs, _, sterm, _, _ = single.step(a[0])
        fobs, *_ = fine.step(a[0])
        np.testing.assert_allclose(vobs["robot_io"][0], sobs["robot_io"], atol=1e-3)
        assert vterm[0] == sterm
        moved.append(np.abs(sobs["robot_io"] - fobs["robot_io"]).max())
    assert max(moved) > 1e-3  # the coarser step is other physics, not the default's under another name
    with pytest.raises(ValueError, match=r"physics_dt must divide the control period \(0.02 s\)"):
        gym.make_vec("Go1Locomotion-v0", num_envs=2, physics_dt=0.003)


def test_each_robot_draws_its_own_dynamics():
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=4, randomization="dataset")
    _, info = envs.reset(seed=0)
    dyn = info["dynamics"]
    assert len({tuple(row) for row in dyn}) == 4
    u = envs.unwrapped
    floor = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor") for m in u.models]
    np.testing.assert_allclose([m.geom_friction[f, 0] for m, f in zip(u.models, floor)], dyn[:, 0], rtol=1e-6)


def test_seeded_vector_rollouts_are_deterministic():
    def run(seed):
        envs = gym.make_vec("Go1Locomotion-v0", num_envs=3, randomization="dataset")
        obs, _ = envs.reset(seed=seed)
        rng = np.random.default_rng(1)
        out = []
        for _ in range(80):
            obs, r, *_ = envs.step(rng.uniform(-0.3, 0.3, size=(3, 12)))
            out.append(np.concatenate([obs["robot_io"].ravel(), r]))
        return np.array(out)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_next_step_autoreset_after_a_fall():
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=2)
    envs.reset(seed=0)
    u = envs.unwrapped
    qpos = u.models[1].key_qpos[0].copy()
    qpos[2] = 0.055
    qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # robot 1 upside down
    u.set_state(1, qpos)
    zero = np.zeros((2, 12), dtype=np.float32)
    obs, reward, term, trunc, info = envs.step(zero)
    assert term.tolist() == [False, True]
    assert info["fall_reason"].tolist() == ["", "body_contact"] and info["is_success"].tolist() == [True, False]
    obs, reward, term, trunc, info = envs.step(zero)  # robot 1 restarts now
    assert reward[1] == 0.0 and not term[1] and not trunc[1]
    assert all(v[1] == 0.0 for v in info["reward_terms"].values())
    assert obs["robot_io"][1, 3:6] == pytest.approx([0.0, 0.0, -1.0], abs=0.02)  # upright again
    obs, reward, term, trunc, info = envs.step(zero)
    assert not term.any() and reward[1] != 0.0


def test_truncation_at_max_episode_steps():
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=2, max_episode_steps=5)
    envs.reset(seed=0)
    zero = np.zeros((2, 12), dtype=np.float32)
    truncs = [envs.step(zero)[3].copy() for _ in range(7)]
    assert [t.all() for t in truncs] == [False, False, False, False, True, False, False]


def test_partial_reset_and_commands():
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=3)
    cmd = np.array([[0.3, 0.0, 0.0], [0.5, 0.0, 0.1], [0.0, 0.0, -0.4]])
    obs, _ = envs.reset(seed=0, options={"command": cmd})
    np.testing.assert_allclose(obs["goal"], cmd, rtol=1e-6)
    for _ in range(10):
        envs.step(np.zeros((3, 12)))
    obs, _ = envs.reset(options={"reset_mask": np.array([False, True, False]), "command": cmd[::-1]})
    np.testing.assert_allclose(obs["goal"][1], cmd[1], rtol=1e-6)
    envs.unwrapped.set_commands(np.zeros((3, 3)))
    *_, info = envs.step(np.zeros((3, 12)))
    np.testing.assert_array_equal(info["command"], np.zeros((3, 3)))


def test_vector_bad_input_is_a_clear_error():
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=2)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(2, 12\)"):
        envs.step(np.zeros(12))
    with pytest.raises(ValueError, match="NaN or inf"):
        envs.step(np.full((2, 12), np.nan))
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        Go1LocomotionVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="terrain must be one of"):
        gym.make_vec("Go1Locomotion-v0", num_envs=2, terrain="mud")


def test_async_vector_env_over_the_single_env():
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=2, vectorization_mode="async")
    assert isinstance(envs, gym.vector.AsyncVectorEnv)
    obs, _ = envs.reset(seed=0)
    for _ in range(5):
        obs, reward, term, trunc, info = envs.step(np.zeros((2, 12), dtype=np.float32))
    assert obs["robot_io"].shape == (2, 42) and np.all(np.isfinite(reward))
    envs.close()
