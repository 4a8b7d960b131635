"""The native vector env: N Go1 robots stepped in one call of MuJoCo's multithreaded rollout."""

from __future__ import annotations

import copy
import os
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from mujoco import rollout

from gym_legged.go1 import model as go1_model
from gym_legged.go1 import task as go1_task
from gym_legged.go1.go1_locomotion import (
    SimHandles,
    format_observation,
    make_config,
    observation_space,
    reset_sim,
)

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


class Go1LocomotionVectorEnv(VectorEnv):
    """``gymnasium.make_vec("Go1Locomotion-v0", num_envs=N)``: N robots, one ``step`` call.

    Same task, keywords, observations, rewards and ``info`` entries as
    :class:`~gym_legged.go1.go1_locomotion.Go1LocomotionEnv`, batched along a first axis
    of size N. Each robot owns its ``MjModel`` (so each draws its own dynamics); the
    physics of all N robots over one control period is a single call of MuJoCo's
    ``mujoco.rollout`` on a persistent pool of ``num_threads`` C threads, and commands,
    observations, rewards and falls are computed for all N robots at once with numpy.
    The robots' physics states live in one (N, nstate) array between steps.

    The same physics as the single env, with one difference: ``rollout`` starts the
    constraint solver cold at each control step, where ``mj_step`` warm-starts it from
    the previous step; trajectories agree to about 1e-5 over seconds (tested).

    Episodes end per robot (terminated on a fall, truncated after ``max_episode_steps``)
    and restart with Gymnasium's default ``NEXT_STEP`` autoreset: the step after a robot's
    episode ended returns its reset observation, reward 0 and no termination, and ignores
    its action.

    Extra keywords:
        num_envs: number of robots.
        num_threads: physics threads (default: ``min(num_envs, os.cpu_count())``).
        max_episode_steps: truncation length (the registered 1000 by default).

    ``reset(options={"command": (N, 3) array})`` sets first commands; ``{"reset_mask":
    (N,) bool}`` resets only those robots (Gymnasium's partial reset).

    ``exact_robot_io`` is the last observation's robot I/O without the sensor noise, the
    privilege of simulation that a teacher of :mod:`gym_legged.go1.distill` acts on.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int, num_threads: int | None = None, max_episode_steps: int = 1000,
                 **kwargs: Any) -> None:  # fmt: skip
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if kwargs.pop("render_mode", None) is not None:
            raise ValueError(
                "the vector env does not render; render with gymnasium.make('Go1Locomotion-v0', render_mode=...)"
            )
        threads = min(num_envs, os.cpu_count() or 1) if num_threads is None else num_threads
        if not isinstance(threads, int) or threads < 1:
            raise ValueError(f"num_threads must be a positive integer, got {num_threads!r}")
        if not isinstance(max_episode_steps, int) or max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        self.config = cfg = make_config(dict(kwargs))
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        base = go1_model.build_spec(cfg.terrain, step_height=cfg.step_height, ramp_angle=cfg.ramp_angle,
                                    physics_dt=cfg.physics_dt).compile()  # fmt: skip
        self.models = [base] + [copy.deepcopy(base) for _ in range(num_envs - 1)]
        self._datas = [mujoco.MjData(m) for m in self.models]  # used to reset, then the state array rules
        self.handles = [SimHandles(m) for m in self.models]
        self.task = go1_task.Go1Task(cfg, num_envs)
        self.single_observation_space = observation_space(cfg)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(12,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, num_envs)
        nstate = mujoco.mj_stateSize(base, _STATE)
        self._state = np.zeros((num_envs, nstate))
        self._qpos_slice = slice(1, 1 + base.nq)  # FULLPHYSICS state: time, qpos, qvel, ...
        self._qvel_slice = slice(1 + base.nq, 1 + base.nq + base.nv)
        self._sensordata = np.zeros((num_envs, base.nsensordata))
        self.frame_skip = cfg.frame_skip
        self._out_state = np.zeros((num_envs, self.frame_skip, nstate))
        self._out_sensordata = np.zeros((num_envs, self.frame_skip, base.nsensordata))
        self._substep = np.arange(self.frame_skip)
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._dynamics = [None] * num_envs
        self._np_random, self._np_random_seed = seeding.np_random()
        self.num_threads = threads
        self._scratch = [mujoco.MjData(base) for _ in range(threads)]
        self._rollout = rollout.Rollout(nthread=threads)
        self._all = np.ones(num_envs, dtype=bool)

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is not None:
            if not isinstance(seed, int):
                raise ValueError(
                    f"seed must be an int for this vector env (one generator drives all robots), got {seed!r}"
                )
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        options = dict(options or {})
        unknown = set(options) - {"command", "reset_mask"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid: ['command', 'reset_mask']")
        mask = options.get("reset_mask")
        mask = self._all if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},), got {mask.shape}")
        command = options.get("command")
        if command is not None:
            command = np.asarray(command, dtype=float)
            if command.shape != (self.num_envs, 3) or not np.all(np.isfinite(command)):
                raise ValueError(
                    f"options['command'] must be a finite ({self.num_envs}, 3) array, got shape {command.shape}"
                )
            command = command[mask]
        idx = np.flatnonzero(mask)
        self._reset_envs(idx, command)
        self._autoreset[idx] = False
        obs = self._observe(self.task.measure(self._sim_state()))
        dyn = np.stack([d.as_array() for d in self._dynamics])
        return obs, {"dynamics": dyn, "_dynamics": mask.copy(), "command": self.task.command.astype(np.float32)}

    def step(self, actions):
        task = self.task
        a = task.validate_action(actions)
        targets = task.targets(a)
        due = task.pushes_due()
        if len(due):
            v = self.config.randomization.push_velocity
            kicks = self._np_random.uniform(-v, v, size=(len(due), 2))
            self._state[due, self._qvel_slice.start : self._qvel_slice.start + 2] += kicks
        # Control per physics substep: the previous target during each robot's latency.
        delayed = self._substep < task.latency[:, None]  # (N, substeps)
        control = np.where(delayed[..., None], task.last_target[:, None, :], targets[:, None, :])
        self._rollout.rollout(self.models, self._scratch, self._state, control, nstep=self.frame_skip,
                              state=self._out_state, sensordata=self._out_sensordata, skip_checks=True)  # fmt: skip
        self._state[:] = self._out_state[:, -1]
        self._sensordata[:] = self._out_sensordata[:, -1]
        s = self._sim_state()
        m = task.measure(s)
        fell, reason = task.falls(s, m)
        reward, terms = task.rewards(s, m, a, fell)
        command = task.command.copy()
        task.advance(m, a, targets, self._np_random)
        self._elapsed += 1
        terminated = fell.copy()
        truncated = self._elapsed >= self.max_episode_steps
        restarted = np.flatnonzero(self._autoreset)
        if len(restarted):
            # NEXT_STEP autoreset: robots whose episode ended last step start a new one now.
            self._reset_envs(restarted, None)
            m = task.measure(s)
            reward[restarted] = 0.0
            terminated[restarted] = False
            truncated[restarted] = False
            for t in terms.values():
                t[restarted] = 0.0
        self._autoreset = terminated | truncated
        fell_now = terminated
        reasons = np.array([go1_task.FALL_REASONS[r] if f else "" for r, f in zip(reason, fell_now)], dtype=object)
        all_ = self._all
        info = {
            "base_lin_vel": m["base_lin_vel"].copy(), "_base_lin_vel": all_,
            "base_ang_vel": m["base_ang_vel"].copy(), "_base_ang_vel": all_,
            "foot_contacts": m["foot_contacts"], "_foot_contacts": all_,
            "base_height": np.broadcast_to(m["base_height"], (self.num_envs,)).copy(), "_base_height": all_,
            "command": command, "_command": all_,
            "fell": fell_now, "_fell": all_,
            "fall_reason": reasons, "_fall_reason": all_,
            "is_success": ~fell_now, "_is_success": all_,
            "reward_terms": terms, "_reward_terms": all_,
        }  # fmt: skip
        return self._observe(m), reward, terminated, truncated, info

    @property
    def exact_robot_io(self) -> np.ndarray:
        """(N, 42) float32: the last observation's robot I/O without the sensor noise.

        Simulation's privilege, for training a student on a teacher that sees exact
        sensors (:mod:`gym_legged.go1.distill`); the observation itself stays noisy.
        """
        return self.task.exact_robot_io.copy()

    def set_commands(self, commands, mask=None) -> None:
        """Replace the commands of all robots (or of ``mask``), as an (N, 3) array."""
        cmd = np.asarray(commands, dtype=float)
        if cmd.shape != (self.num_envs, 3) or not np.all(np.isfinite(cmd)):
            raise ValueError(f"commands must be a finite ({self.num_envs}, 3) array, got shape {cmd.shape}")
        idx = self._all if mask is None else np.asarray(mask, dtype=bool)
        self.task.set_command(idx, cmd[idx])

    @property
    def dynamics(self) -> list:
        """Each robot's current :class:`~gym_legged.go1.randomize.EpisodeDynamics`."""
        return list(self._dynamics)

    def set_state(self, index: int, qpos: np.ndarray, qvel: np.ndarray | None = None) -> None:
        """Put robot ``index`` in the configuration ``qpos`` (19,) with velocity ``qvel`` (18,)."""
        m, d = self.models[index], self._datas[index]
        mujoco.mj_setState(m, d, self._state[index], _STATE)
        d.qpos[:] = qpos
        d.qvel[:] = 0.0 if qvel is None else qvel
        mujoco.mj_forward(m, d)
        self._store(index)

    def close_extras(self, **kwargs: Any) -> None:
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None

    # ------------------------------------------------------------------ internals
    def _store(self, i: int) -> None:
        """Copy robot ``i``'s MjData into the batch arrays (after a reset or set_state)."""
        mujoco.mj_getState(self.models[i], self._datas[i], self._state[i], _STATE)
        self._sensordata[i] = self._datas[i].sensordata

    def _reset_envs(self, idx: np.ndarray, command: np.ndarray | None) -> None:
        rng = self._np_random
        for i in idx:
            self._dynamics[i] = self.config.randomization.sample(rng, self.config.physics_dt)
            reset_sim(self.models[i], self._datas[i], self.handles[i], self._dynamics[i], rng,
                      self.config.reset_noise_scale)  # fmt: skip
            self._store(i)
        self.task.reset(idx, rng, [self._dynamics[i] for i in idx], command=command)
        self._elapsed[idx] = 0

    def _sim_state(self) -> go1_task.SimState:
        return go1_task.SimState(self._sensordata, self._state[:, self._qpos_slice])

    def _observe(self, m):
        robot_io, goal = self.task.observe(m, self._np_random)
        return format_observation(self.config.obs_type, robot_io, goal)
