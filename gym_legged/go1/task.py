"""The Go1 locomotion task, batched over N robots.

Commands, observations, rewards and falls are computed here on arrays with a leading
robot axis, so that :class:`~gym_legged.go1.go1_locomotion.Go1LocomotionEnv` (N = 1) and
:class:`~gym_legged.go1.vector.Go1LocomotionVectorEnv` (N robots, one call) share one
implementation. Nothing here touches MuJoCo: the envs read the simulator into
:class:`SimState` and hand it over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from gym_legged.go1 import constants as c
from gym_legged.go1.model import SENSOR_LAYOUT, TERRAINS, terrain_height
from gym_legged.go1.randomize import SENSOR_NOISE, DomainRandomization, EpisodeDynamics

OBS_TYPES = ("dict", "lerobot", "flat")
#: Names of the robot I/O vector's 42 entries, in order.
ROBOT_IO_NAMES: tuple[str, ...] = (
    tuple(f"base_ang_vel_{a}" for a in "xyz")
    + tuple(f"projected_gravity_{a}" for a in "xyz")
    + tuple(f"{j}_pos" for j in c.JOINT_NAMES)
    + tuple(f"{j}_vel" for j in c.JOINT_NAMES)
    + tuple(f"{j}_last_action" for j in c.JOINT_NAMES)
)
GOAL_NAMES: tuple[str, ...] = ("command_vx", "command_vy", "command_wz")
FALL_REASONS = ("body_contact", "tilt", "base_low")
#: Largest |vx| (m/s), |vy| (m/s), |wz| (rad/s) a command may take: the goal's bounds.
COMMAND_LIMITS = (1.5, 1.0, 1.5)

#: Reward terms and their default scales. [LEGGED_GYM] ``LeggedRobotCfg.rewards.scales``
#: (non-zero ones), tracking sigma 0.25. Each term is multiplied by its scale and by the
#: control period, as legged_gym does; ``info["reward_terms"]`` holds these products.
REWARD_SCALES: dict[str, float] = {
    "tracking_lin_vel": 1.0,
    "tracking_ang_vel": 0.5,
    "lin_vel_z": -2.0,
    "ang_vel_xy": -0.05,
    "torques": -1e-5,
    "dof_acc": -2.5e-7,
    "action_rate": -0.01,
    "feet_air_time": 1.0,
    "collision": -1.0,
    "orientation": 0.0,
    "termination": 0.0,
}
TRACKING_SIGMA = 0.25

# Observation bounds; observations are clipped into them (documented in the env).
#: Joint limits relative to the default pose (rad), in joint order.
JOINT_LO = np.array([c.JOINT_RANGE[j][0] for _ in c.LEGS for j in c.LEG_JOINTS]) - np.array(c.DEFAULT_POSE)
JOINT_HI = np.array([c.JOINT_RANGE[j][1] for _ in c.LEGS for j in c.LEG_JOINTS]) - np.array(c.DEFAULT_POSE)
MAX_ANG_VEL = 20.0  # rad/s
MAX_JOINT_VEL = 60.0  # rad/s, twice the fastest joint's rated speed
ROBOT_IO_LOW = np.concatenate([np.full(3, -MAX_ANG_VEL), np.full(3, -1.0), JOINT_LO, np.full(12, -MAX_JOINT_VEL),
                               np.full(12, -1.0)]).astype(np.float32)  # fmt: skip
ROBOT_IO_HIGH = np.concatenate([np.full(3, MAX_ANG_VEL), np.full(3, 1.0), JOINT_HI, np.full(12, MAX_JOINT_VEL),
                                np.full(12, 1.0)]).astype(np.float32)  # fmt: skip


def _pair(name: str, value, *, allow_negative: bool = True) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high) of numbers, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi or (not allow_negative and lo < 0):
        sign = "" if allow_negative else ", non-negative"
        raise ValueError(f"{name} must be finite{sign} with low <= high, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class Go1Config:
    """The validated settings shared by the single and the vector env (see the env's
    docstring for each). Built once per env; never mutated."""

    terrain: str = "flat"
    step_height: float = 0.05
    ramp_angle: float = 0.1
    vx_range: tuple[float, float] = (0.0, 0.8)
    vy_range: tuple[float, float] = (0.0, 0.0)
    wz_range: tuple[float, float] = (-0.6, 0.6)
    fixed_command: tuple[float, float, float] | None = None
    command_resample_interval: tuple[float, float] = (2.0, 6.0)
    randomization: DomainRandomization = field(default_factory=DomainRandomization)
    reward_scales: dict[str, float] = field(default_factory=lambda: dict(REWARD_SCALES))
    obs_type: str = "dict"
    reset_noise_scale: float = 0.0
    max_tilt: float = 1.0
    min_base_height: float = 0.12
    physics_dt: float = c.PHYSICS_DT

    def __post_init__(self) -> None:
        if self.terrain not in TERRAINS:
            raise ValueError(f"terrain must be one of {sorted(TERRAINS)}, got {self.terrain!r}")
        if not (0.0 <= self.step_height <= 0.2):
            raise ValueError(f"step_height must be in [0, 0.2] m, got {self.step_height!r}")
        if not (0.0 <= self.ramp_angle <= 0.35):
            raise ValueError(f"ramp_angle must be in [0, 0.35] rad, got {self.ramp_angle!r}")
        for name, limit in zip(("vx_range", "vy_range", "wz_range"), COMMAND_LIMITS):
            lo, hi = _pair(name, getattr(self, name))
            if lo < -limit or hi > limit:
                raise ValueError(f"{name} must lie within [-{limit}, {limit}], got {(lo, hi)!r}")
            object.__setattr__(self, name, (lo, hi))
        interval = _pair("command_resample_interval", self.command_resample_interval, allow_negative=False)
        if interval[0] < c.CONTROL_DT:
            raise ValueError(
                f"command_resample_interval must be at least one control period ({c.CONTROL_DT} s), got {interval!r}"
            )
        object.__setattr__(self, "command_resample_interval", interval)
        if self.fixed_command is not None:
            cmd = np.asarray(self.fixed_command, dtype=float)
            if cmd.shape != (3,) or not np.all(np.abs(cmd) <= COMMAND_LIMITS):
                raise ValueError(
                    f"fixed_command must be three numbers (vx, vy, wz) within +-{COMMAND_LIMITS}, "
                    f"got {self.fixed_command!r}"
                )
            object.__setattr__(self, "fixed_command", tuple(float(v) for v in cmd))
        unknown = set(self.reward_scales) - set(REWARD_SCALES)
        if unknown:
            raise ValueError(f"reward_scales has unknown terms {sorted(unknown)}; valid terms: {list(REWARD_SCALES)}")
        scales = dict(REWARD_SCALES)
        scales.update({k: float(v) for k, v in self.reward_scales.items()})
        object.__setattr__(self, "reward_scales", scales)
        if self.obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type must be one of {list(OBS_TYPES)}, got {self.obs_type!r}")
        for name in ("reset_noise_scale", "max_tilt", "min_base_height"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        object.__setattr__(self, "physics_dt", check_physics_dt(self.physics_dt))

    @property
    def frame_skip(self) -> int:
        """Physics steps per control step: the control period over ``physics_dt``."""
        return round(c.CONTROL_DT / self.physics_dt)

    @classmethod
    def keywords(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


def check_physics_dt(dt) -> float:
    """A physics timestep (s) as a float, if it divides the control period into 1 to 20 steps;
    else a ValueError naming the values it takes."""
    ok = isinstance(dt, (int, float)) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0
    substeps = round(c.CONTROL_DT / dt) if ok else 0
    if not (1 <= substeps <= 20 and abs(substeps * dt - c.CONTROL_DT) < 1e-9):
        raise ValueError(
            f"physics_dt must divide the control period ({c.CONTROL_DT} s) into 1 to 20 physics steps "
            f"(0.001, 0.002, 0.004, 0.005, 0.01, 0.02, ...), got {dt!r}; the default is {c.PHYSICS_DT}"
        )
    return float(dt)


@dataclass
class SimState:
    """What the task reads from N simulators after a control step (arrays of N rows).

    Sensor readings are MuJoCo's, evaluated at the start of the last physics substep
    (one physics step, 2 ms by default, before the end of the control period), as a
    robot's sensors lag its state.
    """

    sensordata: np.ndarray  # (N, 62), laid out as gym_legged.go1.model.SENSOR_LAYOUT
    qpos: np.ndarray  # (N, 19): base position (3), base quaternion wxyz (4), joints (12)


_S = SENSOR_LAYOUT
#: Quadratic penalty terms and the width of the vector each squares.
_PENALTY_WIDTH = {"lin_vel_z": 1, "ang_vel_xy": 2, "orientation": 2, "torques": 12, "dof_acc": 12, "action_rate": 12}
_SENSED = slice(0, 30)  # angular velocity, world z in base, joint positions, joint velocities
#: Maps sensordata[:, 0:30] to robot_io[0:30]: gravity = -(world z), joints minus default.
_SENSED_SIGN = np.concatenate([np.ones(3), -np.ones(3), np.ones(24)])
_SENSED_OFFSET = np.concatenate([np.zeros(6), np.array(c.DEFAULT_POSE), np.zeros(12)])


class Go1Task:
    """Task state and logic for ``n`` robots (commands, timers, last actions)."""

    def __init__(self, config: Go1Config, n: int) -> None:
        self.cfg = config
        self.n = n
        self.dt = c.CONTROL_DT
        self.default_pose = np.array(c.DEFAULT_POSE)
        active = {name: scale * self.dt for name, scale in config.reward_scales.items() if scale != 0.0}
        self._order = tuple(active)
        self._quadratic_names = tuple(n for n in active if n in _PENALTY_WIDTH)
        self._quadratic = tuple(getattr(self, f"_penalty_{n}") for n in self._quadratic_names)
        widths = [_PENALTY_WIDTH[n] for n in self._quadratic_names]
        self._quadratic_weights = np.zeros((sum(widths), len(widths)))
        start = 0
        for j, (name, w) in enumerate(zip(self._quadratic_names, widths)):
            self._quadratic_weights[start : start + w, j] = active[name]
            start += w
        self._other = {n: (getattr(self, f"_reward_{n}"), active[n]) for n in active if n not in _PENALTY_WIDTH}
        rand = config.randomization
        self.noise = (
            np.concatenate([np.full(width, SENSOR_NOISE[k] * getattr(rand, f"{k}_noise_scale"))
                            for k, width in (("ang_vel", 3), ("gravity", 3), ("joint_pos", 12), ("joint_vel", 12))])
            * rand.sensor_noise_scale
        )  # fmt: skip
        self.noisy = bool(self.noise.any())
        self._sin_tilt = math.sin(min(config.max_tilt, math.pi / 2))
        self._tan_tilt = math.tan(min(config.max_tilt, math.pi / 2 - 1e-6))
        self.push_steps = None if rand.push_interval is None else max(1, round(rand.push_interval / self.dt))
        self.command = np.zeros((n, 3))
        self.last_action = np.zeros((n, 12))
        self.last_target = np.tile(self.default_pose, (n, 1))
        self.last_joint_vel = np.zeros((n, 12))
        self.feet_air_time = np.zeros((n, 4))
        self.last_contacts = np.zeros((n, 4), dtype=bool)
        self.resample_in = np.zeros(n, dtype=np.int64)
        self.push_in = np.zeros(n, dtype=np.int64)
        self.latency = np.zeros(n, dtype=np.int64)

    # ------------------------------------------------------------------ commands
    def sample_commands(self, rng: np.random.Generator, k: int) -> np.ndarray:
        cfg = self.cfg
        if cfg.fixed_command is not None:
            return np.tile(np.array(cfg.fixed_command), (k, 1))
        lo = np.array([cfg.vx_range[0], cfg.vy_range[0], cfg.wz_range[0]])
        hi = np.array([cfg.vx_range[1], cfg.vy_range[1], cfg.wz_range[1]])
        return rng.uniform(lo, hi, size=(k, 3))

    def _interval_steps(self, rng: np.random.Generator, k: int) -> np.ndarray:
        lo, hi = self.cfg.command_resample_interval
        return np.maximum(1, np.round(rng.uniform(lo, hi, size=k) / self.dt)).astype(np.int64)

    def reset(self, idx: np.ndarray, rng: np.random.Generator, dynamics: list[EpisodeDynamics],
              command: np.ndarray | None = None) -> None:  # fmt: skip
        """Reset the task state of robots ``idx`` (after their simulators were reset)."""
        k = len(idx)
        self.command[idx] = self.sample_commands(rng, k) if command is None else command
        self.last_action[idx] = 0.0
        self.last_target[idx] = self.default_pose
        self.last_joint_vel[idx] = 0.0
        self.feet_air_time[idx] = 0.0
        self.last_contacts[idx] = True
        self.resample_in[idx] = self._interval_steps(rng, k)
        self.push_in[idx] = -1 if self.push_steps is None else self.push_steps
        self.latency[idx] = [d.latency_steps for d in dynamics]

    def set_command(self, idx, command: np.ndarray) -> None:
        """Set the command of robots ``idx``; resampling goes on as configured."""
        self.command[idx] = command

    # ------------------------------------------------------------------ actions
    def validate_action(self, action) -> np.ndarray:
        """The action as a float64 (N, 12) array clipped to [-1, 1]; ValueError if malformed."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.n, 12) and not (self.n == 1 and a.shape == (12,)):
            expected = "(12,)" if self.n == 1 else f"({self.n}, 12)"
            raise ValueError(
                f"action must have shape {expected}: 12 joint targets in the order {c.JOINT_NAMES[0]}, "
                f"{c.JOINT_NAMES[1]}, ..., {c.JOINT_NAMES[-1]}; got shape {a.shape}"
            )
        if not np.isfinite(a).all():
            raise ValueError("action contains NaN or inf; every entry must be a finite number in [-1, 1]")
        return np.minimum(np.maximum(a.reshape(self.n, 12), -1.0), 1.0)

    def targets(self, action: np.ndarray) -> np.ndarray:
        """Joint position targets (N, 12) for clipped actions (N, 12)."""
        return self.default_pose + c.ACTION_SCALE * action

    # ------------------------------------------------------------------ step
    def pushes_due(self) -> np.ndarray:
        """Indices of robots to push before this step's physics."""
        if self.push_steps is None:
            return np.empty(0, dtype=np.int64)
        self.push_in -= 1
        due = np.flatnonzero(self.push_in == 0)
        self.push_in[due] = self.push_steps
        return due

    def measure(self, s: SimState) -> dict[str, np.ndarray]:
        """Sensed robot_io[0:30], base velocities (body frame), contacts, base height."""
        sd = s.sensordata
        return {
            "sensed": sd[:, _SENSED] * _SENSED_SIGN - _SENSED_OFFSET,
            "base_lin_vel": sd[:, _S["base_lin_vel"]],
            "base_ang_vel": sd[:, _S["base_ang_vel"]],
            "foot_contacts": sd[:, _S["foot_contacts"]] > 0,
            "body_contact": (sd[:, _S["body_contacts"]] > 0).any(1),
            "limb_contacts": (sd[:, _S["limb_contacts"]] > 0).sum(1),
            "base_height": s.qpos[:, 2] - terrain_height(self.cfg, s.qpos[:, 0], s.qpos[:, 1]),
        }

    def observe(self, m: dict[str, np.ndarray], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Robot I/O (N, 42) and goal (N, 3), float32, clipped to the observation bounds.

        Also keeps ``exact_robot_io``: this robot I/O without the sensor noise (what a
        teacher with exact sensors sees, :mod:`gym_legged.go1.distill`).
        """
        exact = np.concatenate([m["sensed"], self.last_action], axis=1)
        robot_io = exact.copy()
        if self.noisy:
            robot_io[:, :30] += rng.uniform(-1.0, 1.0, size=(len(exact), 30)) * self.noise
        for x in (exact, robot_io):
            np.minimum(np.maximum(x, ROBOT_IO_LOW, out=x), ROBOT_IO_HIGH, out=x)
        self.exact_robot_io = exact.astype(np.float32)
        return robot_io.astype(np.float32), self.command.astype(np.float32)

    def falls(self, s: SimState, m: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(fell (N,) bool, reason (N,) int index into FALL_REASONS, or -1)."""
        g = m["sensed"][:, 3:6]
        up = -g[:, 2]  # cos of the tilt; <= 0 when the robot lies on its side or back
        # |pitch| > t  <=>  |g_x| > sin t;  |roll| > t  <=>  |g_y| > tan(t) * up, or up <= 0.
        tilt = (np.abs(g[:, 0]) > self._sin_tilt) | (np.abs(g[:, 1]) > self._tan_tilt * up) | (up <= 0.0)
        low = m["base_height"] < self.cfg.min_base_height
        reason = np.where(m["body_contact"], 0, np.where(tilt, 1, np.where(low, 2, -1)))
        return reason >= 0, reason

    def rewards(self, s: SimState, m: dict[str, np.ndarray], action: np.ndarray,
                fell: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:  # fmt: skip
        """Total reward (N,) and the scaled terms (each ``scale * term * dt``), which add up to it.

        Quadratic penalties (``_penalty_<name>``: the term is the squared norm of what it
        returns) are squared, summed and weighted in one product; the other terms
        (``_reward_<name>``) are computed one by one.
        """
        terms = {}
        if self._quadratic:
            x = np.concatenate([f(s, m, action) for f in self._quadratic], axis=1)
            weighted = (x * x) @ self._quadratic_weights  # (N, number of quadratic terms)
            for j, name in enumerate(self._quadratic_names):
                terms[name] = weighted[:, j]
        for name, (term, weight) in self._other.items():
            terms[name] = term(s, m, action, fell) * weight
        total = sum(terms.values()) if terms else np.zeros(self.n)
        return total, {name: terms[name] for name in self._order}

    def advance(self, m: dict[str, np.ndarray], action: np.ndarray, target: np.ndarray,
                rng: np.random.Generator) -> None:  # fmt: skip
        """Update the per-robot state after a step: last action and target, command timers."""
        self.last_action[:] = action
        self.last_target[:] = target
        self.last_joint_vel[:] = m["sensed"][:, 18:30]
        if self.cfg.fixed_command is None:
            self.resample_in -= 1
            due = np.flatnonzero(self.resample_in <= 0)
            if len(due):
                self.command[due] = self.sample_commands(rng, len(due))
                self.resample_in[due] = self._interval_steps(rng, len(due))

    # ------------------------------------------------------------------ reward terms
    def _reward_tracking_lin_vel(self, s, m, action, fell):
        err = self.command[:, :2] - m["base_lin_vel"][:, :2]
        return np.exp((err * err).sum(1) * (-1.0 / TRACKING_SIGMA))

    def _reward_tracking_ang_vel(self, s, m, action, fell):
        err = self.command[:, 2] - m["base_ang_vel"][:, 2]
        return np.exp(err * err * (-1.0 / TRACKING_SIGMA))

    # Quadratic penalties: the term is the squared norm of the returned (N, width) array.
    def _penalty_lin_vel_z(self, s, m, action):
        return m["base_lin_vel"][:, 2:3]

    def _penalty_ang_vel_xy(self, s, m, action):
        return m["base_ang_vel"][:, :2]

    def _penalty_orientation(self, s, m, action):
        return m["sensed"][:, 3:5]

    def _penalty_torques(self, s, m, action):
        return s.sensordata[:, _S["torques"]]

    def _penalty_dof_acc(self, s, m, action):
        return (m["sensed"][:, 18:30] - self.last_joint_vel) * (1.0 / self.dt)

    def _penalty_action_rate(self, s, m, action):
        return action - self.last_action

    def _reward_feet_air_time(self, s, m, action, fell):
        # legged_gym: reward each touchdown by (air time - 0.5 s) while commanded to move;
        # this term also keeps the air-time bookkeeping, as there.
        contact = m["foot_contacts"]
        filt = contact | self.last_contacts
        self.last_contacts[:] = contact
        first = (self.feet_air_time > 0) & filt
        self.feet_air_time += self.dt
        rew = ((self.feet_air_time - 0.5) * first).sum(1)
        self.feet_air_time *= ~filt
        moving = (self.command * self.command).sum(1) > 0.01
        return rew * moving

    def _reward_collision(self, s, m, action, fell):
        return m["limb_contacts"].astype(float)

    def _reward_termination(self, s, m, action, fell):
        return fell.astype(float)


_clip = np._core.umath.clip  # the ufunc itself: np.clip's Python wrapper costs more than the work here


class SingleRobotTask(Go1Task):
    """:class:`Go1Task` for one robot, with the per-step work on Python floats.

    numpy's fixed cost per call (about a microsecond, several once ``mj_step`` has evicted
    the caches) dominates arrays of 1 x 12, and the single env must stay within 20 % of
    raw MuJoCo; so its step computes the batched methods' quantities on plain floats, in
    the same order of operations, and keeps the per-step state (last action, last joint
    velocities, last target, air times, command) in lists rather than the base arrays.
    ``tests/test_go1_vector.py`` checks that both give the same trajectories. Commands,
    resets and random draws are the base class's.
    """

    def __init__(self, config: Go1Config) -> None:
        super().__init__(config, 1)
        names = list(REWARD_SCALES)
        self._active = [(n, names.index(n), config.reward_scales[n] * self.dt) for n in self._order]
        self._default = list(c.DEFAULT_POSE)
        self._noise = self.noise.tolist()
        self._flat = config.terrain == "flat"
        self._min_height = config.min_base_height
        self._resample = config.fixed_command is None
        self._resample_in = 0
        self.latency_steps = 0
        self._cmd = [0.0, 0.0, 0.0]
        self._reset_lists()

    def _reset_lists(self) -> None:
        self._air = [0.0] * 4
        self._last_contacts = [True] * 4
        self._last_a = [0.0] * 12
        self._last_jv = [0.0] * 12
        self._last_target = list(c.DEFAULT_POSE)

    def reset(self, idx, rng, dynamics, command=None) -> None:
        super().reset(idx, rng, dynamics, command)
        self._reset_lists()
        self._resample_in = int(self.resample_in[0])
        self.latency_steps = int(self.latency[0])
        self._cmd = self.command[0].tolist()

    def set_command(self, idx, command: np.ndarray) -> None:
        super().set_command(idx, command)
        self._cmd = self.command[0].tolist()

    def check_action(self, action) -> list[float]:
        """The action as 12 floats clipped to [-1, 1]; ValueError if malformed."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (12,):
            self.validate_action(action)  # accepts (1, 12); otherwise raises the explanatory error
            a = a.reshape(12)
        values = a.tolist()
        if not all(map(math.isfinite, values)):
            self.validate_action(action)  # raises
        return [-1.0 if x < -1.0 else 1.0 if x > 1.0 else x for x in values]

    def target_list(self, a: list[float]) -> list[float]:
        scale = c.ACTION_SCALE
        return [d + scale * x for d, x in zip(self._default, a)]

    @property
    def last_target_list(self) -> list[float]:
        return self._last_target

    def step_one(self, sensordata: np.ndarray, qpos: np.ndarray, a: list[float], target: list[float],
                 rng: np.random.Generator) -> tuple:  # fmt: skip
        """Everything after the physics of one step.

        Args:
            sensordata: (62,) ``MjData.sensordata``; qpos: (19,) ``MjData.qpos``.
            a: the clipped action (12 floats); target: the joint targets it gave.
        Returns:
            ``(robot_io (42,), goal (3,), reward, fell, reason, info)``; ``info`` holds
            base_lin_vel, base_ang_vel, foot_contacts, base_height, command (the one this
            step was rewarded for) and reward_terms.
        """
        v = sensordata.tolist()
        cmd = self._cmd
        dt = self.dt
        wx, wy, wz, zx, zy, zz = v[0:6]
        jv = v[18:30]
        vx, vy, vz = v[30:33]
        feet = [v[45] > 0, v[46] > 0, v[47] > 0, v[48] > 0]
        height = qpos[2] if self._flat else qpos[2] - terrain_height(self.cfg, qpos[0], qpos[1])

        # Falls: gravity in the body frame is -(world z); see Go1Task.falls.
        up = zz
        if max(v[49:54]) > 0:
            reason = 0
        elif abs(zx) > self._sin_tilt or abs(zy) > self._tan_tilt * up or up <= 0.0:
            reason = 1
        elif height < self._min_height:
            reason = 2
        else:
            reason = -1
        fell = reason >= 0

        # Feet air time bookkeeping (legged_gym), then every term in REWARD_SCALES order.
        air_time = 0.0
        air, last = self._air, self._last_contacts
        for k in range(4):
            air[k] += dt
            if feet[k] or last[k]:
                if air[k] > dt:  # it was in the air before this step: a touchdown
                    air_time += air[k] - 0.5
                air[k] = 0.0
        self._last_contacts = feet
        ex, ey, e = cmd[0] - vx, cmd[1] - vy, cmd[2] - wz
        last_a, last_jv = self._last_a, self._last_jv
        raw = (
            math.exp((ex * ex + ey * ey) * (-1.0 / TRACKING_SIGMA)),  # tracking_lin_vel
            math.exp(e * e * (-1.0 / TRACKING_SIGMA)),  # tracking_ang_vel
            vz * vz,  # lin_vel_z
            wx * wx + wy * wy,  # ang_vel_xy
            sum([x * x for x in v[33:45]]),  # torques
            sum([((x - y) / dt) ** 2 for x, y in zip(jv, last_jv)]),  # dof_acc
            sum([(x - y) * (x - y) for x, y in zip(a, last_a)]),  # action_rate
            air_time if cmd[0] * cmd[0] + cmd[1] * cmd[1] + cmd[2] * cmd[2] > 0.01 else 0.0,  # feet_air_time
            float(sum([x > 0 for x in v[54:62]])),  # collision
            zx * zx + zy * zy,  # orientation
            1.0 if fell else 0.0,  # termination
        )
        terms = {name: raw[i] * weight for name, i, weight in self._active}
        measured = np.array((vx, vy, vz, wx, wy, wz, *cmd))
        info = {
            "base_lin_vel": measured[0:3],
            "base_ang_vel": measured[3:6],
            "foot_contacts": np.array(feet),
            "base_height": float(height),
            "command": measured[6:9],
            "reward_terms": terms,
        }

        # Advance: the state the next step starts from (kept in lists, not the base arrays).
        self._last_a, self._last_jv, self._last_target = a, jv, target
        if self._resample:
            self._resample_in -= 1
            if self._resample_in <= 0:
                self.command[0] = self.sample_commands(rng, 1)[0]
                self._resample_in = int(self._interval_steps(rng, 1)[0])
                self._cmd = self.command[0].tolist()

        d = self._default
        robot_io = [wx, wy, wz, -zx, -zy, -zz] + [v[6 + k] - d[k] for k in range(12)] + jv + a
        if self.noisy:
            noise = (rng.uniform(-1.0, 1.0, size=(1, 30))[0] * self._noise).tolist()
            robot_io[:30] = [x + n for x, n in zip(robot_io[:30], noise)]
        # Rounding to float32 is monotonic and the bounds are float32 numbers, so clipping
        # after it gives the batched code's clip-then-round bit for bit.
        obs = np.array(robot_io, dtype=np.float32)
        _clip(obs, ROBOT_IO_LOW, ROBOT_IO_HIGH, out=obs)
        return obs, self.command[0].astype(np.float32), sum(terms.values()), fell, reason, info
