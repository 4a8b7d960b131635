"""``Go1Locomotion-v0``: velocity-command-conditioned locomotion for the Unitree Go1."""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from gym_legged.go1 import constants as c
from gym_legged.go1 import model as go1_model
from gym_legged.go1 import task as go1_task
from gym_legged.go1.randomize import DomainRandomization, ModelRandomizer, resolve

FRAME_SKIP = round(c.CONTROL_DT / c.PHYSICS_DT)  # the default's; an env's own is config.frame_skip


def make_config(kwargs: dict[str, Any]) -> go1_task.Go1Config:
    """A :class:`~gym_legged.go1.task.Go1Config` from env keywords (randomization ranges
    may be given one by one; they override the ``randomization`` preset)."""
    rand_keys = DomainRandomization.fields_as_keywords()
    rand = resolve(kwargs.pop("randomization", "none"), {k: kwargs.pop(k) for k in rand_keys if k in kwargs})
    known = set(go1_task.Go1Config.keywords())
    unknown = set(kwargs) - known
    if unknown:
        valid = sorted((known - {"randomization"}) | set(rand_keys) | {"randomization"})
        raise TypeError(f"unknown keyword(s) {sorted(unknown)} for Go1Locomotion; valid keywords: {valid}")
    if kwargs.get("reward_scales") is None:
        kwargs.pop("reward_scales", None)
    return go1_task.Go1Config(randomization=rand, **kwargs)


def observation_space(config: go1_task.Go1Config) -> spaces.Space:
    """The observation space for ``config.obs_type`` (see the env docstring)."""
    limits = np.array(go1_task.COMMAND_LIMITS, dtype=np.float32)
    goal = spaces.Box(-limits, limits, dtype=np.float32)
    robot_io = spaces.Box(go1_task.ROBOT_IO_LOW, go1_task.ROBOT_IO_HIGH, dtype=np.float32)
    if config.obs_type == "dict":
        return spaces.Dict({"robot_io": robot_io, "goal": goal})
    if config.obs_type == "lerobot":
        return spaces.Dict({"agent_pos": robot_io, "environment_state": goal})
    return spaces.Box(np.concatenate([robot_io.low, goal.low]), np.concatenate([robot_io.high, goal.high]),
                      dtype=np.float32)  # fmt: skip


def format_observation(obs_type: str, robot_io: np.ndarray, goal: np.ndarray):
    if obs_type == "dict":
        return {"robot_io": robot_io, "goal": goal}
    if obs_type == "lerobot":
        return {"agent_pos": robot_io, "environment_state": goal}
    return np.concatenate([robot_io, goal], axis=-1)


class SimHandles:
    """Ids looked up by name in one compiled model, and its randomizer."""

    def __init__(self, model: mujoco.MjModel) -> None:
        geom = mujoco.mjtObj.mjOBJ_GEOM
        ground = [i for i in range(model.ngeom) if model.geom_conaffinity[i] and not model.geom_contype[i]]
        self.ground_geoms = np.array(ground, dtype=np.int64)
        self.foot_geoms = np.array([mujoco.mj_name2id(model, geom, g) for g in c.FOOT_GEOMS])
        self.trunk = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, c.TRUNK)
        for name in go1_model.CONTACT_GEOMS:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"{name}_contact") < 0:
                raise RuntimeError(f"model lacks the contact sensor {name}_contact")
        self.randomizer = ModelRandomizer(model, self.ground_geoms, self.foot_geoms, self.trunk)
        key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "home")
        self.home_qpos = model.key_qpos[key].copy()


def reset_sim(model, data, handles: SimHandles, dynamics, rng: np.random.Generator, noise_scale: float) -> None:
    """Apply ``dynamics`` to ``model`` and put ``data`` in the standing pose."""
    handles.randomizer.apply(dynamics)
    mujoco.mj_resetData(model, data)
    mujoco.mj_setConst(model, data)
    data.qpos[:] = handles.home_qpos
    if noise_scale > 0:
        data.qpos[7:] += rng.uniform(-noise_scale, noise_scale, size=12)
    data.ctrl[:] = c.DEFAULT_POSE
    mujoco.mj_forward(model, data)


def step_sim(model, data, target: np.ndarray, last_target: np.ndarray, latency: int, frame_skip: int) -> None:
    """One control period of ``frame_skip`` physics steps: the previous target for ``latency``
    of them, then ``target``."""
    if latency > 0:
        data.ctrl[:] = last_target
        mujoco.mj_step(model, data, nstep=latency)
    data.ctrl[:] = target
    mujoco.mj_step(model, data, nstep=frame_skip - latency)


class Go1LocomotionEnv(MujocoEnv):
    r"""Velocity-command-conditioned locomotion for the Unitree Go1 (12 joints, 50 Hz).

    ## Description
    The robot is commanded a planar velocity ``g = (vx, vy, wz)`` (forward and lateral
    speed in m/s, yaw rate in rad/s, all in the body frame) and must track it. The policy
    sends joint position targets at 50 Hz; MuJoCo's position actuators track them as a PD
    loop (Kp 35 N m/rad, Kd 0.5 N m s/rad, torque limits 23.7 / 23.7 / 35.55 N m) at
    500 Hz physics (``physics_dt``). The model is Unitree's URDF built in code (:mod:`gym_legged.go1.model`,
    every number's source in :mod:`gym_legged.go1.constants`). The robot's I/O and the goal
    are kept apart in the observation, as DiffuseLoco embeds them separately.

    ## Action Space
    ``Box(-1, 1, (12,), float32)``. Joint target ``q* = q_default + 0.5 * a`` (rad), with
    ``q_default = (0, 0.9, -1.8)`` per leg. Entries outside [-1, 1] are clipped.

    | index | joint | range of q* (rad) |
    |---|---|---|
    | 0, 3, 6, 9 | FR, FL, RR, RL abduction (``*_hip_joint``, x axis) | -0.5 to 0.5 |
    | 1, 4, 7, 10 | FR, FL, RR, RL hip (``*_thigh_joint``, y axis) | 0.4 to 1.4 |
    | 2, 5, 8, 11 | FR, FL, RR, RL knee (``*_calf_joint``, y axis) | -2.3 to -1.3 |

    An action with a shape other than ``(12,)`` or a NaN / inf entry raises ``ValueError``.

    ## Observation Space
    With ``obs_type="dict"`` (default): ``{"robot_io": Box(42), "goal": Box(3)}``;
    ``obs_type="lerobot"``: the same arrays as ``{"agent_pos", "environment_state"}`` (the
    two keys LeRobot's ``lerobot-eval`` passes to a policy); ``obs_type="flat"``: one
    ``Box(45)``, robot I/O then goal. All float32, clipped to the bounds below.

    | index | robot_io entry | unit | bounds |
    |---|---|---|---|
    | 0-2 | base angular velocity, body frame (x, y, z) | rad/s | +-20 |
    | 3-5 | gravity direction in the body frame (unit vector) | 1 | +-1 |
    | 6-17 | joint positions minus ``q_default``, action order | rad | joint range |
    | 18-29 | joint velocities, action order | rad/s | +-60 |
    | 30-41 | previous action (the policy's last output, clipped) | 1 | +-1 |

    | index | goal entry | unit |
    |---|---|---|
    | 0 | commanded forward velocity ``vx`` | m/s |
    | 1 | commanded lateral velocity ``vy`` | m/s |
    | 2 | commanded yaw rate ``wz`` | rad/s |

    Names of every entry: ``gym_legged.go1.task.ROBOT_IO_NAMES`` and ``GOAL_NAMES``.
    Sensor noise (``sensor_noise_scale``, and per sensor ``*_noise_scale``) applies to entries
    0-29 of robot_io.

    ## Rewards
    A sum of named terms, each ``scale * term * 0.02`` (legged_gym's scales and form):
    ``tracking_lin_vel`` (1.0, ``exp(-|v*_xy - v_xy|^2 / 0.25)``), ``tracking_ang_vel``
    (0.5, same on yaw rate), ``lin_vel_z`` (-2.0), ``ang_vel_xy`` (-0.05), ``torques``
    (-1e-5), ``dof_acc`` (-2.5e-7), ``action_rate`` (-0.01), ``feet_air_time`` (1.0,
    each touchdown's air time minus 0.5 s, while the command is non-zero),
    ``collision`` (-1.0, thighs and calves touching the ground), ``orientation`` (0,
    squared roll/pitch gravity components) and ``termination`` (0, 1 on a fall).
    ``info["reward_terms"]`` holds each active term; they add up to the reward.

    ## Starting State
    The standing pose ``q_default`` at trunk height 0.29 m (feet just above the ground),
    zero velocity, plus uniform joint noise of ``reset_noise_scale`` rad. A new episode
    draws its dynamics from the randomization ranges and its first command.

    ## Goal sampling
    The command is drawn uniformly from ``vx_range`` x ``vy_range`` x ``wz_range`` at reset
    and again after an interval drawn uniformly from ``command_resample_interval`` (s),
    over and over (Algorithm 1, line 8). ``fixed_command`` holds one command for the whole
    episode (evaluation). ``reset(options={"command": (vx, vy, wz)})`` sets the first one.

    ## Episode End
    Terminated on a fall: trunk or hip touching the ground (``"body_contact"``), roll or
    pitch beyond ``max_tilt`` rad (``"tilt"``), or trunk less than ``min_base_height`` m
    above the ground under it (``"base_low"``). Truncated after 1000 steps (20 s) by the
    registered ``max_episode_steps``.

    ## Info
    ``base_lin_vel``, ``base_ang_vel`` (body frame, exact: sensor noise is not applied),
    ``foot_contacts`` (4 bools, FR FL RR RL), ``base_height`` (m above the terrain),
    ``command`` (the goal used for this step's reward), ``fell``, ``fall_reason`` (one of
    ``"body_contact"``, ``"tilt"``, ``"base_low"``, or ``""``), ``is_success`` (not fallen;
    LeRobot reads it at episode end), ``reward_terms``; after ``reset`` also ``dynamics``
    (the episode's draw, named by ``EpisodeDynamics.NAMES``).

    ## Arguments
    Every keyword works through ``gymnasium.make("Go1Locomotion-v0", **kwargs)``.

    | keyword | default | meaning |
    |---|---|---|
    | ``terrain`` | ``"flat"`` | ``"flat"``, ``"step"`` (box from x = 1 to 2 m), ``"ramp"`` (from x = 1 m to a platform) |
    | ``step_height`` | 0.05 | height of the step (m), at most 0.2 |
    | ``ramp_angle`` | 0.1 | slope of the ramp (rad), at most 0.35 |
    | ``vx_range`` | (0.0, 0.8) | forward command range (m/s) |
    | ``vy_range`` | (0.0, 0.0) | lateral command range (m/s) |
    | ``wz_range`` | (-0.6, 0.6) | yaw-rate command range (rad/s) |
    | ``fixed_command`` | None | ``(vx, vy, wz)`` held for the whole episode, no resampling |
    | ``command_resample_interval`` | (2.0, 6.0) | seconds between command draws, drawn uniformly |
    | ``randomization`` | ``"none"`` | preset of ranges: ``"none"``, ``"dataset"``, ``"friction_only"``, ``"shifted"``, ``"wide"`` (``gym_legged.go1.randomize.PRESETS``), or a ``DomainRandomization`` |
    | ``friction_range`` | preset | ground and foot friction coefficient |
    | ``added_mass_range`` | preset | kg added to the trunk |
    | ``com_offset_range`` | preset | trunk centre-of-mass offset per axis (m) |
    | ``kp_factor_range`` | preset | factor on Kp |
    | ``kd_factor_range`` | preset | factor on Kd |
    | ``motor_strength_range`` | preset | factor on the torque limits |
    | ``joint_friction_range`` | preset | joint dry friction (N m) |
    | ``joint_damping_range`` | preset | joint viscous damping (N m s/rad) |
    | ``action_latency_range`` | preset | action delay (s), at most 0.02 |
    | ``sensor_noise_scale`` | preset | multiplier on the noise of robot_io entries 0-29 |
    | ``ang_vel_noise_scale``, ``gravity_noise_scale``, ``joint_pos_noise_scale``, ``joint_vel_noise_scale`` | 1.0 | a further factor on one sensor's noise (robot_io 0-2, 3-5, 6-17, 18-29): 0 makes that sensor exact |
    | ``push_interval`` | preset | seconds between pushes, or None |
    | ``push_velocity`` | preset | largest planar velocity kick of a push (m/s) |
    | ``reward_scales`` | None | ``{term: scale}`` overriding the defaults above |
    | ``obs_type`` | ``"dict"`` | ``"dict"``, ``"lerobot"`` or ``"flat"`` |
    | ``reset_noise_scale`` | 0.0 | uniform joint-angle noise at reset (rad) |
    | ``max_tilt`` | 1.0 | roll / pitch (rad) beyond which the robot has fallen |
    | ``min_base_height`` | 0.12 | trunk height (m) under which the robot has fallen |
    | ``physics_dt`` | 0.002 | physics timestep (s), dividing the 0.02 s control period; 0.004 (MuJoCo Playground's Go1 rate) takes half the physics steps, for training |
    | ``render_mode`` | None | ``"rgb_array"`` or ``"depth_array"`` (offscreen; headless: set ``MUJOCO_GL=egl`` or ``osmesa``) |
    | ``width``, ``height`` | 480, 480 | render size (pixels) |
    | ``camera_name`` | ``"tracking"`` | a camera following the trunk |

    The randomization presets' values are listed in ``docs/environments/go1.md``. Bad
    values (an unknown terrain, a range with low > high, a negative range) raise
    ``ValueError`` naming the keyword and what it accepts.

    ## Version History
    * v0: initial release.
    """

    # Offscreen modes only (headless servers, CI); to watch live, open
    # mujoco.viewer.launch_passive(env.unwrapped.model, env.unwrapped.data).
    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 50}

    def __init__(
        self,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_name: str | None = "tracking",
        **kwargs: Any,
    ) -> None:
        self.config = make_config(dict(kwargs))
        cfg = self.config
        self._spec = go1_model.build_spec(cfg.terrain, step_height=cfg.step_height, ramp_angle=cfg.ramp_angle,
                                          physics_dt=cfg.physics_dt)  # fmt: skip
        # The model is built in code; MujocoEnv wants an existing path, so it gets the builder's.
        super().__init__(
            model_path=go1_model.__file__,
            frame_skip=cfg.frame_skip,
            observation_space=observation_space(cfg),
            render_mode=render_mode,
            width=width,
            height=height,
            camera_name=camera_name if render_mode is not None else None,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(12,), dtype=np.float32)
        self.handles = SimHandles(self.model)
        self.task = go1_task.SingleRobotTask(cfg)
        self._obs_type = cfg.obs_type
        self._dynamics = None

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = self._spec.compile()
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super(MujocoEnv, self).reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"command"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid: ['command']")
        command = None
        if options.get("command") is not None:
            command = np.asarray(options["command"], dtype=float).reshape(1, -1)
            if command.shape != (1, 3) or not np.all(np.abs(command) <= go1_task.COMMAND_LIMITS):
                raise ValueError(
                    f"options['command'] must be three numbers (vx, vy, wz) within +-{go1_task.COMMAND_LIMITS}, "
                    f"got {options['command']!r}"
                )
        self._dynamics = self.config.randomization.sample(self.np_random, self.config.physics_dt)
        reset_sim(self.model, self.data, self.handles, self._dynamics, self.np_random, self.config.reset_noise_scale)
        self.task.reset(np.array([0]), self.np_random, [self._dynamics], command=command)
        robot_io, goal = self.task.observe(self.task.measure(self._sim_state()), self.np_random)
        obs = format_observation(self._obs_type, robot_io[0], goal[0])
        return obs, {"dynamics": self._dynamics.as_array(), "command": goal[0].copy()}

    def step(self, action):
        task = self.task
        a = task.check_action(action)
        target = task.target_list(a)
        if task.push_steps is not None and len(task.pushes_due()):
            v = self.config.randomization.push_velocity
            self.data.qvel[0:2] += self.np_random.uniform(-v, v, size=2)
        step_sim(self.model, self.data, target, task.last_target_list, task.latency_steps, self.frame_skip)
        robot_io, goal, reward, fell, reason, info = task.step_one(
            self.data.sensordata, self.data.qpos, a, target, self.np_random
        )
        info["fell"] = fell
        info["fall_reason"] = go1_task.FALL_REASONS[reason] if fell else ""
        info["is_success"] = not fell
        return format_observation(self._obs_type, robot_io, goal), reward, fell, False, info

    def set_command(self, command) -> None:
        """Replace the current command (vx, vy, wz); resampling goes on as configured."""
        cmd = np.asarray(command, dtype=float)
        if cmd.shape != (3,) or not np.all(np.abs(cmd) <= go1_task.COMMAND_LIMITS):
            raise ValueError(
                f"command must be three numbers (vx, vy, wz) within +-{go1_task.COMMAND_LIMITS}, got {command!r}"
            )
        self.task.set_command(0, cmd)

    @property
    def dynamics(self):
        """This episode's :class:`~gym_legged.go1.randomize.EpisodeDynamics`."""
        return self._dynamics

    # ------------------------------------------------------------------ internals
    def _sim_state(self) -> go1_task.SimState:
        return go1_task.SimState(self.data.sensordata[None], self.data.qpos[None])
