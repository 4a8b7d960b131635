"""Training the residual experts (:mod:`gym_legged.go1.residual`): PPO from stable-baselines3.

:class:`ResidualTrainEnv` is an SB3 ``VecEnv`` over the native Go1 vector env: N robots
under one skill's gait expert, whose action is the residual. :func:`train` runs PPO on it
with checkpoints (resumable) and writes the shipped ``.npz``.

    .venv/bin/diffuseloco train-experts --skills trot pace turn_left turn_right
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from gym_legged.go1.constants import PHYSICS_DT
from gym_legged.go1.estimator import GyroEstimator
from gym_legged.go1.experts import PRIVILEGED_VELOCITY, RESIDUAL_DIR, GaitExpert, trained_params
from gym_legged.go1.residual import (
    CONTACT_WEIGHT,
    FEATURES,
    GAMMA,
    HISTORY,
    RESIDUAL_SCALE,
    SENSORS,
    TRACKING_WEIGHT,
    ResidualMLP,
    SensorHistory,
    features,
    input_width,
    residual_input,
    residual_path,
    sb3_actor_layers,
    schedule,
    valid_history,
    valid_scale,
)
from gym_legged.go1.skills import SKILL_COMMAND_RANGES, check_skill
from gym_legged.go1.task import check_physics_dt
from gym_legged.threads import keeps_torch_threads

__all__ = ["ResidualTrainEnv", "reward", "train"]


def reward(skill: str, command: np.ndarray, info: dict, stance: np.ndarray, residual: np.ndarray,
           last_residual: np.ndarray, fell: np.ndarray,
           tracking_weight: float = TRACKING_WEIGHT, contact_weight: float = CONTACT_WEIGHT) -> np.ndarray:  # fmt: skip
    """Per-robot reward of one control step (see the module docstring).

    ``tracking_weight`` multiplies the tracking terms (on the skill's axis) against the rest;
    ``contact_weight`` is the reward of all four feet agreeing with the clock's schedule.
    """
    v, w = info["base_lin_vel"], info["base_ang_vel"]
    if skill.startswith("turn"):
        c, y = command[:, 2], w[:, 2]
        off = (v[:, 0] - command[:, 0]) ** 2 / 0.01 + (v[:, 1] - command[:, 1]) ** 2 / 0.01
    else:
        c, y = command[:, 0], v[:, 0]
        off = (v[:, 1] - command[:, 1]) ** 2 / 0.01 + (w[:, 2] - command[:, 2]) ** 2 / 0.04
    rel = np.abs(c - y) / np.maximum(np.abs(c), 1e-3)
    r = tracking_weight * (np.exp(-((rel / 0.25) ** 2)) + 0.5 * np.exp(-((rel / 0.75) ** 2))) + 0.5 * np.exp(-off)
    r += contact_weight * (info["foot_contacts"] == stance).mean(1)
    r -= 0.05 * (w[:, :2] ** 2).sum(1)
    r -= 0.02 * (residual**2).sum(1) + 0.05 * ((residual - last_residual) ** 2).sum(1)
    return (r - 10.0 * fell).astype(np.float32)


#: The per-robot arrays of a GaitExpert's state (each with the robots along the first axis).
_EXPERT_STATE = ("phase", "v_est", "wz_est", "speed_err", "prev_feet", "prev_stance", "prev_mid_stance",
                 "swing_start")  # fmt: skip


class ResidualTrainEnv(VecEnv):
    """SB3 ``VecEnv``: N Go1 robots under one skill's gait expert; the action is the residual.

    Episodes last ``episode_s`` seconds; commands are drawn from the skill's range and
    redrawn every ``command_interval`` seconds (uniform; the dataset's 1-4 s). A robot that
    falls or times out is reset on the spot (SB3's convention: the returned observation is
    the new episode's, the last one is in ``info["terminal_observation"]``). Pushes (of the
    preset's strength) come every ``push_interval`` seconds (``None``: the preset's), by
    default more often than in the evaluation (5 s), so that recovering from one is a
    frequent lesson, not a rare one. The observation is :func:`residual_input` with a
    sensor history of ``history`` steps. ``sensor_noise_scale`` replaces the preset's
    sensor noise (0: exact readings); ``privileged_velocity`` runs the generator on the
    true base velocity (:data:`~gym_legged.go1.experts.PRIVILEGED_VELOCITY`): both make
    a teacher for :mod:`~gym_legged.go1.distill`. ``velocity_noise`` (m/s, with
    ``privileged_velocity``) adds an error to that velocity, on each planar axis: a
    stationary Ornstein-Uhlenbeck process of that rms and a correlation time of
    :data:`VELOCITY_NOISE_TAU`, drawn per robot from the env's seed, so that the teacher
    does not lean on a precision that a student's sensors cannot give. ``physics_dt``
    is the env's physics timestep (0.004 trains on half the physics steps of the
    evaluation's 0.002).
    """

    def __init__(self, skill: str, num_envs: int = 128, randomization: str = "shifted", episode_s: float = 10.0,
                 seed: int = 0, num_threads: int | None = None, command_interval: tuple[float, float] = (1.0, 4.0),
                 push_interval: float | None = 2.0, residual_scale: float = RESIDUAL_SCALE,
                 tracking_weight: float = TRACKING_WEIGHT, contact_weight: float = CONTACT_WEIGHT,
                 history: int = HISTORY, estimator: GyroEstimator | None = None,
                 sensor_noise_scale: float | None = None, privileged_velocity: bool = False,
                 velocity_noise: float | None = None, physics_dt: float = PHYSICS_DT) -> None:  # fmt: skip
        import gymnasium as gym
        from gymnasium import spaces

        import gym_legged  # noqa: F401

        self.skill = check_skill(skill)
        vx, vy, wz = SKILL_COMMAND_RANGES[skill]
        self.steps = round(episode_s / 0.02)
        self.sensor_noise_scale = _check_noise(sensor_noise_scale)
        noise = {} if self.sensor_noise_scale is None else {"sensor_noise_scale": self.sensor_noise_scale}
        self.env = gym.make_vec("Go1Locomotion-v0", num_envs=num_envs, num_threads=num_threads,
                                randomization=randomization, vx_range=vx, vy_range=vy, wz_range=wz,
                                command_resample_interval=command_interval, max_episode_steps=self.steps,
                                push_interval=push_interval, physics_dt=physics_dt, **noise)  # fmt: skip
        self.privileged_velocity = bool(privileged_velocity)
        self.velocity_noise = _check_velocity_noise(velocity_noise, self.privileged_velocity)
        self._vel_rng = None
        self._vel_err = np.zeros((num_envs, 3))
        self.expert = GaitExpert(skill, trained_params(skill), privileged=self.privileged_velocity)
        self.residual_scale = _check_scale(residual_scale)
        if not (isinstance(tracking_weight, (int, float)) and tracking_weight > 0):
            raise ValueError(
                f"tracking_weight must be a positive number, got {tracking_weight!r}; the default is {TRACKING_WEIGHT}"
            )
        self.tracking_weight = float(tracking_weight)
        if not (isinstance(contact_weight, (int, float)) and contact_weight >= 0):
            raise ValueError(
                f"contact_weight must be a number >= 0, got {contact_weight!r}; the default is {CONTACT_WEIGHT}"
            )
        self.contact_weight = float(contact_weight)
        self.history = SensorHistory(_check_history(history))
        self.estimator = estimator
        obs_space = spaces.Box(-np.inf, np.inf, shape=(input_width(history),), dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, shape=(12,), dtype=np.float32)
        self.render_mode = None
        super().__init__(num_envs, obs_space, act_space)
        self.seed_base = seed
        self._actions = np.zeros((num_envs, 12), dtype=np.float32)
        self._last_res = np.zeros((num_envs, 12), dtype=np.float32)
        self._obs = None
        self._feat = None
        self._base = None
        self.episode_returns = np.zeros(num_envs)
        self.completed: list[dict[str, float]] = []

    def _refresh(self, obs) -> np.ndarray:
        self._obs = obs if self.estimator is None else self.estimator(obs)
        self._base = self.expert.act(self._obs)
        self._feat = residual_input(self.expert, self.history, self._obs, self._base)
        return self._feat

    def _with_velocity(self, obs: dict, info: dict | None) -> dict:
        """``obs`` with the true base velocity a privileged generator reads (zeros: just reset)."""
        if not self.privileged_velocity:
            return obs
        vel = np.zeros((self.num_envs, 3)) if info is None else np.asarray(info["base_lin_vel"], dtype=np.float64)
        if self.velocity_noise and info is not None:
            rho = np.exp(-0.02 / VELOCITY_NOISE_TAU)  # per control step
            kick = self._vel_rng.standard_normal((self.num_envs, 2))
            self._vel_err[:, :2] = rho * self._vel_err[:, :2] + np.sqrt(1.0 - rho**2) * self.velocity_noise * kick
            vel = vel + self._vel_err
        return {**obs, PRIVILEGED_VELOCITY: vel}

    def reset(self):
        obs, _ = self.env.reset(seed=self.seed_base)
        if self.velocity_noise:  # the error process starts in its stationary law
            self._vel_rng = np.random.default_rng([self.seed_base, 1])
            self._vel_err[:, :2] = self.velocity_noise * self._vel_rng.standard_normal((self.num_envs, 2))
        obs = self._with_velocity(obs, None)
        self.seed_base += 1
        self.expert.reset(self.num_envs)
        self.history.reset(self.num_envs)
        if self.estimator is not None:
            self.estimator.reset(self.num_envs)
        self._last_res[:] = 0.0
        return self._refresh(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.clip(np.asarray(actions, dtype=np.float32), -1.0, 1.0)

    def step_wait(self):
        res = self._actions
        stance = schedule(self.expert)  # the clock of the step these actions belong to
        command = self._obs["goal"].astype(np.float64)
        action = np.clip(self._base + self.residual_scale * res, -1.0, 1.0)
        obs, _, term, trunc, info = self.env.step(action)
        obs = self._with_velocity(obs, info)
        rew = reward(
            self.skill, command, info, stance, res, self._last_res, term, self.tracking_weight, self.contact_weight
        )
        self._last_res = res.copy()
        done = term | trunc
        self.episode_returns += rew
        feat = self._refresh(obs)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            idx = np.flatnonzero(done)
            for i in idx:
                infos[i]["terminal_observation"] = feat[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
                self.completed.append({"return": float(self.episode_returns[i]), "fell": bool(term[i])})
            self.episode_returns[idx] = 0.0
            self._last_res[idx] = 0.0
            # Reset the finished robots on the spot; the expert's clock for the others must
            # not advance twice, so their state is put back after the second act().
            fresh, _ = self.env.reset(options={"reset_mask": done})
            fresh = self._with_velocity(fresh, None)
            merged = {k: np.where(done[:, None], fresh[k], self._obs[k]) for k in obs}
            if self.estimator is not None:
                merged["robot_io"][idx, :3] = self.estimator.restart(fresh, idx)
            keep = {k: getattr(self.expert, k).copy() for k in _EXPERT_STATE}
            base = self._base.copy()
            self.expert.reset_envs(idx)
            fresh_base = self.expert.act(merged)
            for k, v in keep.items():
                arr = getattr(self.expert, k)
                arr[~done] = v[~done]
            base[idx] = fresh_base[idx]
            self._obs, self._base = merged, base
            feat = feat.copy()
            feat[:, :FEATURES] = features(self.expert, merged, base)
            feat[idx, FEATURES:] = self.history.restart(merged["robot_io"], idx)
            self._feat = feat
        return feat, rew, done, infos

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self, method_name)(*args, **kwargs)] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._indices(indices))

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices


#: PPO's rollout length per robot: a run's steps are whole rollouts of N_STEPS x its robots.
N_STEPS = 32

#: The entries of a run's recipe (``recipe.json`` in its work folder) that a resumed run
#: keeps, with the value a checkpoint written before the entry existed was trained at.
RECIPE_DEFAULTS = {"residual_scale": RESIDUAL_SCALE, "gamma": GAMMA, "tracking_weight": TRACKING_WEIGHT,
                   "contact_weight": CONTACT_WEIGHT, "history": HISTORY, "estimator": None,
                   "estimator_path": None, "sensor_noise_scale": None, "privileged_velocity": False,
                   "velocity_noise": None, "physics_dt": PHYSICS_DT}  # fmt: skip
#: The recipe's entries that are recorded only when they differ from their default (so the
#: files of a run without them are those made before the options existed); a resumed run
#: must be given the checkpoint's.
_BY_ABSENCE = ("sensor_noise_scale", "privileged_velocity", "velocity_noise", "physics_dt")
#: The correlation time (s) of ``velocity_noise``'s error: about that of the leg
#: odometry's error, which the generator filters over a few steps.
VELOCITY_NOISE_TAU = 0.2


def _check_history(history) -> int:
    if not valid_history(history):
        raise ValueError(
            f"history must be an integer from 1 to 50 control steps, got {history!r}; the default is {HISTORY}"
        )
    return int(history)


def _check_scale(scale) -> float:
    if not valid_scale(scale):
        raise ValueError(f"residual_scale must be in (0, 1] action units, got {scale!r}")
    return float(scale)


def _check_noise(scale) -> float | None:
    if scale is None:
        return None
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0.0 <= scale <= 10.0:
        raise ValueError(f"sensor_noise_scale must be a number from 0 (exact readings) to 10, or None (the "
                         f"randomization preset's), got {scale!r}")  # fmt: skip
    return float(scale)


def _check_velocity_noise(noise, privileged: bool) -> float | None:
    if noise is None:
        return None
    if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not 0.0 <= noise <= 1.0:
        raise ValueError(f"velocity_noise must be a number from 0 to 1 m/s, or None (none), got {noise!r}")
    if noise == 0:
        return None
    if not privileged:
        raise ValueError("velocity_noise is an error on the true velocity a privileged teacher sees; give "
                         "privileged_velocity=True (--privileged-velocity) with it")  # fmt: skip
    return float(noise)


def _set_actor_trainable(model, trainable: bool) -> None:
    for layer in sb3_actor_layers(model):
        layer.requires_grad_(trainable)
    model.policy.log_std.requires_grad_(trainable)


def _warm_start(model, venv, mlp: ResidualMLP, residual_scale: float, history: int) -> None:
    """Copy a residual's actor and normalizer into a fresh PPO model and its VecNormalize.

    A residual trained at another ``residual_scale`` has its output layer rescaled by
    old / new, so that the new run starts from the same corrections (those that were
    clipped at the old range now reach further).

    A residual with a shorter sensor history than this run's (one without any, say) gets
    the older readings as new inputs, with zero weights: the run starts from the same
    corrections and learns what the older readings add. Their normalizer starts from that
    of this step's readings.
    """
    import torch

    old, new = int(mlp.meta.get("history", HISTORY)), history  # train() refused old > new
    weights, mean, var = list(mlp.weights), mlp.obs_mean, mlp.obs_var
    if new > old:  # the new inputs are the oldest readings: the block just after the features
        pad = SENSORS * (new - old)
        weights[0] = np.insert(weights[0], [FEATURES] * pad, 0.0, axis=1)
        mean = np.insert(mean, [FEATURES] * pad, np.tile(mean[:SENSORS], new - old))
        var = np.insert(var, [FEATURES] * pad, np.tile(var[:SENSORS], new - old))
    layers = sb3_actor_layers(model)  # built with the residual's widths (train()), its inputs padded above
    assert [tuple(m.weight.shape) for m in layers] == [w.shape for w in weights]
    ratio = float(mlp.meta.get("residual_scale", RESIDUAL_SCALE)) / residual_scale
    with torch.no_grad():
        for i, (m, w, b) in enumerate(zip(layers, weights, mlp.biases)):
            k = ratio if i == len(layers) - 1 else 1.0
            m.weight.copy_(torch.as_tensor(w * k))
            m.bias.copy_(torch.as_tensor(b * k))
    venv.obs_rms.mean = mean.astype(np.float64)
    venv.obs_rms.var = var.astype(np.float64)
    venv.obs_rms.count = float(mlp.meta.get("steps", 1e6))


@keeps_torch_threads  # its rollouts on one torch thread, its updates on more; the caller's count restored after
def train(skill: str, work_dir: Path, out_dir: Path = RESIDUAL_DIR, steps: int = 4_000_000, num_envs: int = 128,
          seed: int = 0, randomization: str = "shifted", threads: int | None = None,
          checkpoint_every: int = 200_000, device: str = "cpu", push_interval: float | None = 2.0,
          init_from: Path | None = None, critic_warmup: int = 131_072,
          residual_scale: float = RESIDUAL_SCALE, gamma: float = GAMMA,
          tracking_weight: float = TRACKING_WEIGHT, contact_weight: float = CONTACT_WEIGHT,
          history: int = HISTORY, estimator: Path | None = None, sensor_noise_scale: float | None = None,
          privileged_velocity: bool = False, velocity_noise: float | None = None,
          physics_dt: float = PHYSICS_DT, label: str | None = None,
          update_threads: int | None = None) -> dict:  # fmt: skip
    """Train (or resume) ``skill``'s residual with PPO; writes ``out_dir/<skill>.npz``.

    Checkpoints (SB3 model and normalizer) go to ``work_dir/<skill>/`` every
    ``checkpoint_every`` env steps; a run started again with the same ``work_dir``
    resumes from the last one, and a larger ``steps`` extends a finished run. Larger scale
    is a matter of arguments: more robots per step (``num_envs``), physics ``threads`` (all
    cores by default), and ``device="cuda"`` for PPO's network updates.

    ``update_threads``: torch threads of PPO's updates (default: as many as the physics
    threads, all cores unless ``threads`` is given), while the policy's forward passes
    during the rollouts run on ``threads`` torch threads (default 1). The physics threads
    sit idle during an update; on the 2-core machine a 1 M-step run took 303 s with its
    updates on 2 threads against 331 s on 1, to the same bits (docs/experts.md). Not part
    of the recipe.

    ``init_from`` (a residual ``.npz``, e.g. the shipped one) warm-starts a new run: the
    actor (its hidden widths too: a distilled student's are wider) and the observation
    normalizer start from it, the critic from scratch, and the
    actor is held fixed for the first ``critic_warmup`` env steps so that the untrained
    critic's advantages do not undo it. ``steps`` then counts this run's steps only; the
    written residual's ``meta`` records both (``steps`` in all, ``init_from``). Ignored
    when resuming from a checkpoint (which already holds the warm start).

    ``residual_scale``: the residual's range in action units (recorded in the written
    file, which the expert then applies); a resumed run keeps its checkpoint's, and so its
    ``gamma``, ``tracking_weight`` and ``contact_weight`` (the reward's, :func:`reward`)
    and ``history`` (the sensor history the residual sees, :class:`SensorHistory`).

    ``estimator``: a :class:`~gym_legged.go1.estimator.GyroEstimator` file; generator and
    residual are then trained on its estimate of the gyro, and the written residual
    records its sha256 (the expert runs it with the skill's shipped estimator, which must
    be that one). A resumed run keeps its checkpoint's estimator and checks the file's
    sha256.

    ``sensor_noise_scale``: a factor on the sensor noise of the training robots in place
    of the preset's (0: exact readings, a teacher for :mod:`~gym_legged.go1.distill`);
    ``None``, the default, keeps the preset's. A resumed run must be given its checkpoint's.

    ``privileged_velocity``: the generator takes the simulator's true base velocity in place
    of its estimate (a teacher, which only :mod:`~gym_legged.go1.distill` and the
    evaluation can feed; the file records ``meta["privileged_velocity"]``). A resumed run
    must be given its checkpoint's. A warm start may come from either kind.

    ``velocity_noise``: with ``privileged_velocity``, an error of this rms (m/s) on the
    velocity the training robots' generator and residual see (:class:`ResidualTrainEnv`);
    distillation and the evaluation feed the teacher the velocity as it is. Recorded when
    set; a resumed run must be given its checkpoint's.

    ``physics_dt``: the training robots' physics timestep (s; the env's ``physics_dt``).
    The default, 0.002, is the env's and the evaluation's; 0.004 (MuJoCo Playground's Go1
    rate) halves the physics steps per env step, and the residual then meets the finer
    physics only when it is evaluated or distilled (:mod:`~gym_legged.go1.distill` runs at
    the env's default). Recorded when not the default; a resumed run must be given its
    checkpoint's.

    ``label`` names the run on the progress bar (default: the skill).
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize
    from tqdm import tqdm

    check_skill(skill)
    if steps < 1 or num_envs < 1:
        raise ValueError(f"steps and num_envs must be positive, got {steps=} {num_envs=}")
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma (PPO's discount) must be in (0, 1), got {gamma!r}; the default is {GAMMA}")
    _check_history(history)
    sensor_noise_scale = _check_noise(sensor_noise_scale)
    if not isinstance(privileged_velocity, bool):
        raise ValueError(f"privileged_velocity must be True or False, got {privileged_velocity!r}")
    velocity_noise = _check_velocity_noise(velocity_noise, privileged_velocity)
    physics_dt = check_physics_dt(physics_dt)
    if update_threads is not None and (isinstance(update_threads, bool) or not isinstance(update_threads, int)
                                       or update_threads < 1):  # fmt: skip
        raise ValueError(f"update_threads (--update-threads) must be a positive integer, got {update_threads!r}")
    rollout_threads, update_threads = threads or 1, update_threads or threads or os.cpu_count() or 1
    torch.set_num_threads(rollout_threads)
    ckpt = Path(work_dir) / skill
    model_file, norm_file, log_file = ckpt / "model.zip", ckpt / "vecnormalize.pkl", ckpt / "log.jsonl"
    init_file = ckpt / "init_from.json"  # the warm start's record, so that a resumed run still knows it
    recipe_file = ckpt / "recipe.json"  # what a resumed run must keep
    resuming = model_file.exists() and norm_file.exists()
    saved = json.loads(recipe_file.read_text()) if resuming and recipe_file.exists() else {}
    est_record, est_path = saved.get("estimator"), saved.get("estimator_path")
    if est_record is not None and estimator is not None and Path(estimator) != Path(est_path):
        raise ValueError(
            f"{ckpt} was trained with the estimator {est_path!r}, not {str(estimator)!r}; resume with "
            f"--estimator {Path(est_path).parent} or start a new --work-dir"
        )
    if resuming and est_record is None and estimator is not None:
        raise ValueError(f"{ckpt} was trained without an estimator; resume without --estimator or start a new "
                         f"--work-dir")  # fmt: skip
    est = None
    if est_record is not None or (not resuming and estimator is not None):
        est = GyroEstimator.load(est_path if est_record else estimator)  # read before anything is written
        if est_record is not None and est.digest != est_record["sha256"]:
            raise ValueError(
                f"{est_path!r} has changed since {ckpt} was trained on it (sha256 {est.digest[:8]}... "
                f"against {est_record['sha256'][:8]}...); restore it or start a new --work-dir"
            )
        if est.meta.get("skill", skill) != skill:
            raise ValueError(
                f"the estimator {str(estimator or est_path)!r} was fitted for {est.meta['skill']}, not {skill}"
            )
    # the warm start is read before anything is written: an unreadable file leaves no trace
    init_mlp = ResidualMLP.load(init_from) if init_from is not None and not resuming else None
    if init_mlp is not None and init_mlp.meta.get("history", HISTORY) > history:
        raise ValueError(
            f"cannot warm-start from a residual with a sensor history of {init_mlp.meta['history']} steps into a "
            f"run with {history}; use --history {init_mlp.meta['history']} or more"
        )
    ckpt.mkdir(parents=True, exist_ok=True)
    recipe = {"residual_scale": residual_scale, "gamma": gamma, "tracking_weight": tracking_weight,
              "contact_weight": contact_weight, "history": history,
              "estimator": None if est is None else est.record(estimator),
              "estimator_path": None if est is None else str(estimator),
              "sensor_noise_scale": sensor_noise_scale, "privileged_velocity": privileged_velocity,
              "velocity_noise": velocity_noise, "physics_dt": physics_dt}  # fmt: skip
    for key in _BY_ABSENCE:
        was = saved.get(key, RECIPE_DEFAULTS[key])
        if resuming and was != recipe[key]:
            raise ValueError(f"{ckpt} was trained with {key} {was!r}, not {recipe[key]!r}; resume with the same "
                             f"(default {RECIPE_DEFAULTS[key]!r}) or start a new --work-dir")  # fmt: skip
    if resuming:  # the checkpoint's recipe; an entry older checkpoints lack was trained at its default
        recipe = {k: saved.get(k, default) for k, default in RECIPE_DEFAULTS.items()}
    for key in _BY_ABSENCE:  # the default is recorded by its absence, as before the option
        if recipe[key] == RECIPE_DEFAULTS[key]:
            del recipe[key]
    gamma = recipe["gamma"]
    env = ResidualTrainEnv(skill, num_envs=num_envs, randomization=randomization, seed=seed, num_threads=threads,
                           push_interval=push_interval, residual_scale=recipe["residual_scale"],
                           tracking_weight=recipe["tracking_weight"], contact_weight=recipe["contact_weight"],
                           history=recipe["history"], estimator=est,
                           sensor_noise_scale=recipe.get("sensor_noise_scale"),
                           privileged_velocity=recipe.get("privileged_velocity", False),
                           velocity_noise=recipe.get("velocity_noise"),
                           physics_dt=recipe.get("physics_dt", PHYSICS_DT))  # fmt: skip
    recipe["residual_scale"] = residual_scale = env.residual_scale
    if resuming:
        venv = VecNormalize.load(str(norm_file), env)
        venv.training = True
        model = PPO.load(str(model_file), env=venv, device=device)
        done_steps = model.num_timesteps
        env.seed_base = seed + done_steps  # a resumed run draws new robots, not the first run's again
    else:
        venv = VecNormalize(env, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=gamma)
        # the actor takes the warm start's hidden widths (a distilled student's are 256), else 128 x 2
        pi = [128, 128] if init_mlp is None else [int(w.shape[0]) for w in init_mlp.weights[:-1]]
        model = PPO("MlpPolicy", venv, n_steps=N_STEPS, batch_size=min(1024, N_STEPS * num_envs), n_epochs=5,
                    learning_rate=3e-4, gamma=gamma, gae_lambda=0.95, clip_range=0.2, ent_coef=0.0,
                    max_grad_norm=1.0, seed=seed, device=device,
                    policy_kwargs={"net_arch": {"pi": pi, "vf": [256, 256]}, "log_std_init": -1.0,
                                   "activation_fn": torch.nn.Tanh})  # fmt: skip
        done_steps = 0
        recipe_file.write_text(json.dumps(recipe))
        init_file.unlink(missing_ok=True)  # a record left by an earlier run of this folder
        if init_mlp is not None:
            _warm_start(model, venv, init_mlp, residual_scale, env.history.length)
            init_file.write_text(json.dumps({"sha256": init_mlp.digest, "steps": int(init_mlp.meta.get("steps", 0)),
                                             "path": str(init_from)}))  # fmt: skip
    init = json.loads(init_file.read_text()) if init_file.exists() else None
    remaining = steps - done_steps
    start = time.perf_counter()

    def save() -> None:
        for f, writer in ((model_file, model.save), (norm_file, venv.save)):
            tmp = f.with_name(f.stem + ".tmp" + f.suffix)
            writer(str(tmp))
            tmp.replace(f)

    class Progress(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.bar = tqdm(total=steps, initial=done_steps, desc=f"residual {label or skill}", unit="step",
                            unit_scale=True)  # fmt: skip
            self.last_ckpt = done_steps

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            torch.set_num_threads(rollout_threads)
            if init is not None:
                _set_actor_trainable(self.model, self.model.num_timesteps >= critic_warmup)

        def _on_rollout_end(self) -> None:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            recent = env.completed[-256:]
            if recent:
                fell = float(np.mean([e["fell"] for e in recent]))
                ret = float(np.mean([e["return"] for e in recent]))
                self.bar.set_postfix(ret=f"{ret:.0f}", fell=f"{fell:.2f}")
                if self.model.num_timesteps - self.last_ckpt >= checkpoint_every:
                    with log_file.open("a") as f:
                        f.write(json.dumps({"steps": int(self.model.num_timesteps), "return": ret, "fell": fell,
                                            "wall_s": time.perf_counter() - start}) + "\n")  # fmt: skip
            if self.model.num_timesteps - self.last_ckpt >= checkpoint_every:
                save()
                self.last_ckpt = self.model.num_timesteps
            torch.set_num_threads(update_threads)  # PPO's update follows: the physics threads are idle

    if remaining > 0:
        cb = Progress()
        model.learn(remaining, callback=cb, reset_num_timesteps=False)
        cb.bar.close()
        save()
    seconds = time.perf_counter() - start
    total = int(model.num_timesteps) + (init["steps"] if init else 0)
    meta = {"skill": skill, "steps": total, "num_envs": num_envs, "randomization": randomization,
            "seed": seed, **recipe, "push_interval": push_interval,
            "gait_params": dataclasses.asdict(env.expert.params)}  # fmt: skip
    if init:
        meta["init_from"] = init
    path = ResidualMLP.from_sb3(model, venv, meta).save(residual_path(skill, out_dir))
    env.close()
    return {"skill": skill, "steps": int(model.num_timesteps), "seconds_this_run": seconds, "out": str(path)}
