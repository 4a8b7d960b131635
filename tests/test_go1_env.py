"""Go1Locomotion-v0: the Gymnasium contract, physics checks, randomization, bad input."""

import dataclasses
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gym_legged  # noqa: F401
from gym_legged.go1 import constants as c
from gym_legged.go1.randomize import PRESETS, DomainRandomization, EpisodeDynamics
from gym_legged.go1.task import FALL_REASONS, REWARD_SCALES

ENV_IDS = ["Go1Locomotion-v0", "gym_legged/Go1Locomotion-v0"]
ZERO = np.zeros(12, dtype=np.float32)


def make(**kwargs):
    return gym.make("Go1Locomotion-v0", **kwargs)


def settle(env, seconds=1.0):
    for _ in range(int(seconds / c.CONTROL_DT)):
        out = env.step(ZERO)
    return out


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"obs_type": "lerobot"},
        {"obs_type": "flat", "randomization": "dataset"},
        {"terrain": "step"},
        {"terrain": "ramp", "randomization": "shifted"},
    ],  # fmt: skip
)
def test_check_env_passes_without_warnings(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_is_a_mujoco_env_with_model_data_dt():
    wrapped = make()
    assert wrapped.spec.max_episode_steps == 1000 and wrapped._max_episode_steps == 1000  # TimeLimit
    env = wrapped.unwrapped
    assert isinstance(env, gym.envs.mujoco.MujocoEnv)
    assert isinstance(env.model, mujoco.MjModel) and isinstance(env.data, mujoco.MjData)
    assert env.dt == pytest.approx(0.02)
    assert env.frame_skip * env.model.opt.timestep == pytest.approx(0.02)


def test_module_prefixed_id_imports_the_package():
    assert gym.make("gym_legged:Go1Locomotion-v0").unwrapped.__class__.__name__ == "Go1LocomotionEnv"


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    trace = [obs["robot_io"].copy()]
    for a in actions:
        obs, reward, term, trunc, info = env.step(a)
        trace.append(np.concatenate([obs["robot_io"], obs["goal"], [reward]]))
        if term or trunc:
            break
    return trace


def test_seeded_determinism_under_full_randomization():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.3, 0.3, size=(300, 12)).astype(np.float32)
    kw = {"randomization": "dataset", "push_interval": 1.0, "command_resample_interval": (0.5, 1.0)}
    a = rollout(make(**kw), 7, actions)
    b = rollout(make(**kw), 7, actions)
    other = rollout(make(**kw), 8, actions)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not all(np.array_equal(x, y) for x, y in zip(a, other))


def test_no_nan_or_inf_over_long_random_rollouts():
    env = make(randomization="shifted", reset_noise_scale=0.1)
    env.reset(seed=1)
    env.action_space.seed(1)
    falls = 0
    for _ in range(3000):
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs["robot_io"])) and np.all(np.isfinite(obs["goal"]))
        assert np.isfinite(reward)
        assert np.all(np.isfinite(info["base_lin_vel"])) and np.all(np.isfinite(info["base_ang_vel"]))
        assert env.observation_space.contains(obs)
        if term or trunc:
            falls += term
            env.reset()
    assert falls > 0  # random actions do knock it over: the episodes really ended and restarted


def test_randomization_draws_stay_inside_their_ranges():
    rand = PRESETS["dataset"]
    rng = np.random.default_rng(0)
    draws = [rand.sample(rng) for _ in range(500)]
    arr = np.stack([d.as_array() for d in draws])
    names = EpisodeDynamics.NAMES
    ranges = {
        "friction": rand.friction_range, "added_mass": rand.added_mass_range, "com_offset_x": rand.com_offset_range,
        "com_offset_y": rand.com_offset_range, "com_offset_z": rand.com_offset_range,
        "kp_factor": rand.kp_factor_range, "kd_factor": rand.kd_factor_range,
        "motor_strength": rand.motor_strength_range, "joint_friction": rand.joint_friction_range,
        "joint_damping": rand.joint_damping_range, "action_latency": rand.action_latency_range,
    }  # fmt: skip
    for j, name in enumerate(names):
        lo, hi = ranges[name]
        assert np.all(arr[:, j] >= lo - 1e-6) and np.all(arr[:, j] <= hi + 1e-6), name
        assert arr[:, j].std() > 0.2 * (hi - lo) / np.sqrt(12), f"{name} is not spread over its range"


def test_randomization_really_changes_the_simulated_model():
    env = make(randomization="dataset")
    _, info = env.reset(seed=3)
    u = env.unwrapped
    d = u.dynamics
    np.testing.assert_allclose(info["dynamics"], d.as_array())
    floor = mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    foot = mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_GEOM, "FR_foot")
    trunk = mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    assert u.model.geom_friction[floor, 0] == pytest.approx(d.friction)
    assert u.model.geom_friction[foot, 0] == pytest.approx(d.friction)
    nominal = make().unwrapped
    nominal.reset(seed=3)
    assert u.model.body_mass[trunk] == pytest.approx(nominal.model.body_mass[trunk] + d.added_mass)
    np.testing.assert_allclose(u.model.body_ipos[trunk], nominal.model.body_ipos[trunk] + d.com_offset)
    np.testing.assert_allclose(u.model.actuator_gainprm[:, 0], c.KP * d.kp_factor)
    np.testing.assert_allclose(u.model.actuator_biasprm[:, 2], -c.KD * d.kd_factor)
    np.testing.assert_allclose(u.model.actuator_forcerange[2], np.array([-35.55, 35.55]) * d.motor_strength)
    np.testing.assert_allclose(u.model.dof_damping[6:], d.joint_damping)
    np.testing.assert_allclose(u.model.dof_frictionloss[6:], d.joint_friction)
    # A new episode draws again.
    env.reset()
    assert not np.array_equal(u.dynamics.as_array(), d.as_array())


def test_friction_changes_the_physics():
    actions = np.tile(np.array([0.0, 0.6, -0.6] * 4, dtype=np.float32), (60, 1))
    actions[::2] *= -1  # stamp the feet back and forth
    low = rollout(make(friction_range=(0.1, 0.1)), 0, actions)
    high = rollout(make(friction_range=(2.0, 2.0)), 0, actions)
    assert np.abs(np.array(low[-1][:30]) - np.array(high[-1][:30])).max() > 1e-3


def test_action_latency_delays_the_response():
    def knee_after_one_step(latency):
        env = make(action_latency_range=(latency, latency))
        env.reset(seed=0)
        settle(env, 0.5)
        a = ZERO.copy()
        a[2] = -1.0  # bend the FR knee
        obs, *_ = env.step(a)
        return obs["robot_io"][6 + 2]

    assert knee_after_one_step(0.0) < knee_after_one_step(0.016) - 0.01


def test_pushes_kick_the_base():
    env = make(push_interval=2.0, push_velocity=1.0)
    env.reset(seed=0)
    speeds = []
    for _ in range(110):
        *_, info = env.step(ZERO)
        speeds.append(np.linalg.norm(info["base_lin_vel"][:2]))
    assert max(speeds[60:99]) < 0.1  # settled, standing still until the first push at t = 2 s
    assert max(speeds[99:]) > 0.3


def test_sensor_noise_affects_observations_not_measurements():
    exact, noisy = make(), make(sensor_noise_scale=1.0)
    o1, _ = exact.reset(seed=0)
    o2, _ = noisy.reset(seed=0)
    for _ in range(20):
        o1, _, _, _, i1 = exact.step(ZERO)
        o2, _, _, _, i2 = noisy.step(ZERO)
    diff = np.abs(o1["robot_io"] - o2["robot_io"])
    assert diff[18:30].max() > 0.05  # joint velocity noise of +-1.5 rad/s
    np.testing.assert_array_equal(o1["robot_io"][30:], o2["robot_io"][30:])  # previous action: exact
    np.testing.assert_allclose(i1["base_lin_vel"], i2["base_lin_vel"])


def test_per_sensor_noise_scales():
    # Zero actions: the physics is the same in every env, so the exact env's readings are the truth.
    exact = make()
    quiet_gyro = make(sensor_noise_scale=1.0, ang_vel_noise_scale=0.0)
    loud_joints = make(sensor_noise_scale=1.0, joint_vel_noise_scale=2.0, gravity_noise_scale=0.0)
    envs = (exact, quiet_gyro, loud_joints)
    obs = [e.reset(seed=0)[0]["robot_io"] for e in envs]
    worst = np.zeros((3, 42))
    for _ in range(50):
        obs = [e.step(ZERO)[0]["robot_io"] for e in envs]
        worst = np.maximum(worst, np.abs(np.array(obs) - obs[0]))
    np.testing.assert_array_equal(worst[1, 0:3], 0.0)  # the gyro exact ...
    assert worst[1, 6:18].max() > 0.005 and 1.0 < worst[1, 18:30].max() <= 1.5 + 1e-5  # ... the rest as before
    np.testing.assert_array_equal(worst[2, 3:6], 0.0)  # gravity exact
    assert 1.5 + 1e-5 < worst[2, 18:30].max() <= 3.0 + 1e-5  # twice the joint velocities' +-1.5 rad/s
    with pytest.raises(ValueError, match="ang_vel_noise_scale must be a finite number >= 0"):
        make(ang_vel_noise_scale=-1.0)


def test_reward_terms_add_up_to_the_reward():
    env = make(randomization="dataset", reward_scales={"orientation": -1.0, "termination": -5.0})
    env.reset(seed=0)
    env.action_space.seed(0)
    seen = set()
    for _ in range(200):
        _, reward, term, trunc, info = env.step(env.action_space.sample() * 0.5)
        terms = info["reward_terms"]
        assert sum(terms.values()) == pytest.approx(reward, rel=1e-9, abs=1e-12)
        seen.update(k for k, v in terms.items() if v != 0)
        if term or trunc:
            env.reset()
    assert set(terms) == set(REWARD_SCALES)  # both extra terms switched on
    assert {"tracking_lin_vel", "tracking_ang_vel", "torques", "action_rate"} <= seen


def test_zero_scale_switches_a_term_off():
    env = make(reward_scales={"feet_air_time": 0.0})
    env.reset(seed=0)
    *_, info = env.step(ZERO)
    assert "feet_air_time" not in info["reward_terms"]


def test_tracking_reward_peaks_at_the_command():
    env = make(fixed_command=(0.0, 0.0, 0.0))
    env.reset(seed=0)
    *_, info = settle(env, 1.0)
    assert info["reward_terms"]["tracking_lin_vel"] == pytest.approx(1.0 * c.CONTROL_DT, rel=0.02)


def test_all_four_feet_touch_the_ground_when_standing():
    env = make()
    env.reset(seed=0)
    _, _, term, _, info = settle(env, 1.0)
    assert not term and not info["fell"] and info["fall_reason"] == ""
    assert info["foot_contacts"].tolist() == [True, True, True, True]
    assert 0.2 < info["base_height"] < 0.3
    assert np.linalg.norm(info["base_lin_vel"]) < 0.05


def _place(env, z, quat):
    u = env.unwrapped
    u.data.qpos[2] = z
    u.data.qpos[3:7] = quat
    mujoco.mj_forward(u.model, u.data)


def test_a_flipped_robot_is_reported_fallen():
    env = make()
    env.reset(seed=0)
    _place(env, 0.055, [0.0, 1.0, 0.0, 0.0])  # upside down, back on the ground
    _, _, term, _, info = env.step(ZERO)
    assert term and info["fell"] and not info["is_success"]
    assert info["fall_reason"] == "body_contact"


def test_tilt_and_low_base_are_falls():
    env = make()
    env.reset(seed=0)
    roll = 1.2
    _place(env, 1.0, [np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0])  # rolled, in the air
    _, _, term, _, info = env.step(ZERO)
    assert term and info["fall_reason"] == "tilt"
    env = make(min_base_height=0.35)  # standing at 0.24 m is "too low" now
    env.reset(seed=0)
    _, _, term, _, info = settle(env, 0.3)
    assert term and info["fall_reason"] == "base_low"
    assert set(FALL_REASONS) == {"body_contact", "tilt", "base_low"}


@pytest.mark.parametrize("terrain,x", [("flat", 0.0), ("step", 1.5), ("ramp", 1.8), ("ramp", 3.5)])
def test_each_terrain_loads_and_the_robot_stands_on_it(terrain, x):
    env = make(terrain=terrain)
    env.reset(seed=0)
    u = env.unwrapped
    ground = float(np.asarray(gym_legged.go1.model.terrain_height(u.config, x, 0.0)))
    u.data.qpos[0] = x
    u.data.qpos[2] += ground
    mujoco.mj_forward(u.model, u.data)
    _, _, term, _, info = settle(env, 1.0)
    assert not term, info["fall_reason"]
    assert info["foot_contacts"].sum() >= 3
    assert 0.2 < info["base_height"] < 0.3
    if terrain != "flat":
        assert ground > 0.04  # really standing on the obstacle


def test_goals_resample_inside_an_episode_and_fixed_mode_holds():
    env = make(command_resample_interval=(0.2, 0.2))
    obs, _ = env.reset(seed=0)
    goals = [obs["goal"].copy()]
    for _ in range(30):
        obs, *_ = env.step(ZERO)
        goals.append(obs["goal"].copy())
    assert len({tuple(g) for g in goals}) >= 3
    lo = np.array([0.0, 0.0, -0.6]) - 1e-6
    hi = np.array([0.8, 0.0, 0.6]) + 1e-6
    assert all(np.all(g >= lo) and np.all(g <= hi) for g in goals)
    env = make(fixed_command=(0.5, 0.0, 0.1), command_resample_interval=(0.2, 0.2))
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, *_ = env.step(ZERO)
        np.testing.assert_allclose(obs["goal"], [0.5, 0.0, 0.1], rtol=1e-6)


def test_reset_option_and_set_command():
    env = make()
    obs, info = env.reset(seed=0, options={"command": (0.3, 0.0, -0.2)})
    np.testing.assert_allclose(obs["goal"], [0.3, 0.0, -0.2], rtol=1e-6)
    env.unwrapped.set_command((0.6, 0.0, 0.0))
    *_, info = env.step(ZERO)
    np.testing.assert_allclose(info["command"], [0.6, 0.0, 0.0])


def test_observation_layouts_carry_the_same_arrays():
    d = make().reset(seed=0)[0]
    lr = make(obs_type="lerobot").reset(seed=0)[0]
    flat = make(obs_type="flat").reset(seed=0)[0]
    np.testing.assert_array_equal(d["robot_io"], lr["agent_pos"])
    np.testing.assert_array_equal(d["goal"], lr["environment_state"])
    np.testing.assert_array_equal(np.concatenate([d["robot_io"], d["goal"]]), flat)


def test_previous_action_is_in_the_observation():
    env = make()
    env.reset(seed=0)
    a = np.linspace(-0.5, 0.5, 12, dtype=np.float32)
    obs, *_ = env.step(a)
    np.testing.assert_allclose(obs["robot_io"][30:42], a, rtol=1e-6)
    obs, *_ = env.step(np.full(12, 3.0, dtype=np.float32))  # clipped to 1
    np.testing.assert_allclose(obs["robot_io"][30:42], 1.0)


def test_rgb_array_render_headless():
    env = make(render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # a real picture, not a blank buffer
    env.close()


# ----------------------------------------------------------------------- bad input
@pytest.mark.parametrize("action", [np.zeros(11), np.zeros((2, 12)), np.zeros(13)])
def test_wrong_action_shape_is_a_clear_error(action):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(12,\).*got shape"):
        env.step(action)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_action_is_a_clear_error(bad):
    env = make()
    env.reset(seed=0)
    a = np.zeros(12)
    a[4] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(a)


def test_unknown_terrain_lists_the_allowed_ones():
    with pytest.raises(ValueError, match=r"terrain must be one of \['flat', 'ramp', 'step'\], got 'stairs'"):
        make(terrain="stairs")


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"joint_damping_range": (-0.1, 0.1)}, "joint_damping_range must be non-negative"),
        ({"friction_range": (-0.5, 1.0)}, "friction_range must be positive"),
        ({"kp_factor_range": (1.2, 0.8)}, "kp_factor_range must be finite with low <= high"),
        ({"action_latency_range": (0.0, 0.5)}, "action_latency_range may not exceed one control period"),
        ({"command_resample_interval": (-1.0, 2.0)}, "command_resample_interval must be finite, non-negative"),
        ({"vx_range": (0.0, 5.0)}, r"vx_range must lie within \[-1.5, 1.5\]"),
        ({"push_velocity": -1.0}, "push_velocity must be a finite number >= 0"),
        ({"obs_type": "image"}, r"obs_type must be one of \['dict', 'lerobot', 'flat'\]"),
        (
            {"randomization": "extreme"},
            r"randomization must be one of \['dataset', 'friction_only', 'none', 'shifted', 'wide'\]",
        ),
        ({"reward_scales": {"speed": 1.0}}, r"reward_scales has unknown terms \['speed'\]; valid terms"),
        ({"fixed_command": (0.5, 0.0)}, "fixed_command must be three numbers"),
    ],
)
def test_bad_keywords_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make(**kwargs)


def test_unknown_keyword_lists_the_valid_ones():
    with pytest.raises(TypeError, match=r"unknown keyword\(s\) \['frction_range'\].*friction_range"):
        make(frction_range=(0.5, 1.0))


def test_presets_are_valid_and_distinct():
    assert set(PRESETS) == {"none", "dataset", "friction_only", "shifted", "wide"}
    assert PRESETS["none"] == DomainRandomization()
    fo = PRESETS["friction_only"]
    assert fo.friction_range == PRESETS["dataset"].friction_range and fo.added_mass_range == (0.0, 0.0)
    for field in ("friction_range", "added_mass_range", "kp_factor_range", "action_latency_range"):
        lo_d, hi_d = getattr(PRESETS["dataset"], field)
        lo_s, hi_s = getattr(PRESETS["shifted"], field)
        assert lo_s <= lo_d and hi_s >= hi_d and (hi_s - lo_s) > (hi_d - lo_d), field
    shifted, wide = dataclasses.asdict(PRESETS["shifted"]), dataclasses.asdict(PRESETS["wide"])
    wider = {k for k in shifted if k.endswith("_range") and wide[k] != shifted[k]}
    assert wider == {"added_mass_range", "kp_factor_range", "kd_factor_range", "action_latency_range"}
    for field in wider:  # strictly wider where it differs, the same elsewhere
        assert wide[field][0] <= shifted[field][0] and wide[field][1] > shifted[field][1], field
    assert {k: v for k, v in wide.items() if k not in wider} == {k: v for k, v in shifted.items() if k not in wider}
