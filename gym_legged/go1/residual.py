"""RL residuals on top of the gait experts (trained with PPO over the native vector env).

A :class:`~gym_legged.go1.experts.GaitExpert` fixes the contact schedule (so the gait is
the one asked for) but tracks its command only roughly and loses its balance under
latency, pushes and soft actuators. A residual policy learns, per skill, a correction
added to the expert's action:

    action = clip(expert(obs) + scale * clip(mlp(features), -1, 1), -1, 1)

with ``scale`` the residual's own (``meta["residual_scale"]``, :data:`RESIDUAL_SCALE` by
default).

``features`` are what the expert sees (robot I/O, command) plus its internal state (each
leg's clock phase as sin/cos, its velocity estimate) and its own action. Training
(:mod:`gym_legged.go1.residual_train`, which needs torch and stable-baselines3): PPO over
an SB3 ``VecEnv`` on the Go1 vector env (one ``mujoco.rollout`` call per control step for
all robots), robots drawing their dynamics from the ``shifted`` ranges (wider than the
dataset's), their commands from the skill's range (redrawn every 1-4 s as in the
dataset), and a push every 2 s. Reward per control step (``residual_train.reward``):
relative tracking error on the skill's axis, off-axis velocity, agreement of the foot
contacts with the clock's schedule, roll/pitch rate, residual size and change, and a
fall penalty.

The trained residual ships as a small ``.npz`` (weights and the observation normalizer)
in ``gym_legged/go1/residuals/``; :class:`ResidualExpert` runs it in numpy, so an expert
needs neither torch nor stable-baselines3 at run time.

    .venv/bin/diffuseloco train-experts --skills trot pace turn_left turn_right
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from gym_legged.go1.experts import RESIDUAL_DIR, GaitExpert, trained_params
from gym_legged.go1.skills import check_skill
from gym_legged.policy import LocomotionPolicy

__all__ = [
    "GAMMA",
    "RESIDUAL_DIR",
    "RESIDUAL_SCALE",
    "TRACKING_WEIGHT",
    "ResidualExpert",
    "ResidualMLP",
    "features",
    "residual_path",
    "sb3_actor_layers",
    "schedule",
    "valid_scale",
]

#: The residual's default range in action units (the env's action scale makes one unit
#: 0.5 rad); each residual file records the one it was trained with.
RESIDUAL_SCALE = 0.3
#: PPO's default discount in training a residual: a horizon of about 1 s at 50 Hz; each
#: residual file trained since it became an option records its own.
GAMMA = 0.98
#: The default weight of the training reward's tracking terms against the rest; each
#: residual file trained since it became an option records its own.
TRACKING_WEIGHT = 1.0


def valid_scale(scale) -> bool:
    """Whether ``scale`` is a residual range in action units: a number in (0, 1]."""
    return isinstance(scale, (int, float)) and not isinstance(scale, bool) and 0.0 < scale <= 1.0


#: Width of :func:`features`.
FEATURES = 42 + 3 + 8 + 12 + 3


def features(expert: GaitExpert, obs: dict[str, np.ndarray], base_action: np.ndarray) -> np.ndarray:
    """The residual policy's input (N, FEATURES) after ``expert.act(obs)`` returned ``base_action``."""
    phase = 2.0 * np.pi * expert.leg_phase()
    return np.concatenate(
        [
            np.asarray(obs["robot_io"], dtype=np.float32),
            np.asarray(obs["goal"], dtype=np.float32),
            np.sin(phase),
            np.cos(phase),
            base_action,
            expert.v_est,
            expert.wz_est[:, None],
        ],
        axis=1,
    ).astype(np.float32)


def schedule(expert: GaitExpert) -> np.ndarray:
    """(N, 4) bool: the legs the expert's clock has in stance this step."""
    return expert.leg_phase() < expert.params.duty


def sb3_actor_layers(model) -> list:
    """The ``torch.nn.Linear`` layers of an SB3 ``PPO`` MlpPolicy's actor, input to output."""
    import torch

    layers = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    return [*layers, model.policy.action_net]


class ResidualMLP:
    """The trained residual in numpy: observation normalizer, tanh MLP, mean action."""

    def __init__(self, weights: list[np.ndarray], biases: list[np.ndarray], obs_mean: np.ndarray,
                 obs_var: np.ndarray, clip_obs: float, meta: dict | None = None) -> None:  # fmt: skip
        if len(weights) != len(biases) or not weights:
            raise ValueError("a residual needs as many weight matrices as bias vectors, at least one")
        if weights[0].shape[1] != FEATURES or weights[-1].shape[0] != 12:
            raise ValueError(
                f"residual weights have the wrong shape: input {weights[0].shape[1]} (expected {FEATURES}), "
                f"output {weights[-1].shape[0]} (expected 12); retrain it with this version"
            )
        self.weights = [np.asarray(w, dtype=np.float32) for w in weights]
        self.biases = [np.asarray(b, dtype=np.float32) for b in biases]
        self.obs_mean = np.asarray(obs_mean, dtype=np.float32)
        self.obs_var = np.asarray(obs_var, dtype=np.float32)
        self.obs_std = np.sqrt(self.obs_var + 1e-8)  # VecNormalize's epsilon
        self.clip_obs = float(clip_obs)
        self.meta = dict(meta or {})
        self.digest: str | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.clip((x - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs)
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            h = np.tanh(h @ w.T + b)
        return np.clip(h @ self.weights[-1].T + self.biases[-1], -1.0, 1.0)

    def save(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"w{i}": w for i, w in enumerate(self.weights)} | {f"b{i}": b for i, b in enumerate(self.biases)}
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, obs_mean=self.obs_mean, obs_var=self.obs_var, clip_obs=np.float32(self.clip_obs),
                 meta=np.array(json.dumps(self.meta)), **arrays)  # fmt: skip
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: Path) -> ResidualMLP:
        """Load a saved residual; ``digest`` is the file's sha256 (datasets record which residual made them)."""
        path = Path(path)
        try:
            with np.load(path) as z:
                n = sum(1 for k in z.files if k.startswith("w"))
                mlp = cls([z[f"w{i}"] for i in range(n)], [z[f"b{i}"] for i in range(n)], z["obs_mean"],
                          z["obs_var"], float(z["clip_obs"]), json.loads(str(z["meta"])))  # fmt: skip
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(
                f"{str(path)!r} is not a readable residual ({e}); retrain it with diffuseloco train-experts"
            ) from e
        mlp.digest = hashlib.sha256(path.read_bytes()).hexdigest()
        return mlp

    @classmethod
    def from_sb3(cls, model, vec_normalize, meta: dict | None = None) -> ResidualMLP:
        """Extract the deterministic actor of an SB3 ``PPO`` MlpPolicy and its ``VecNormalize`` stats."""
        layers = sb3_actor_layers(model)
        w = [m.weight.detach().cpu().numpy() for m in layers]
        b = [m.bias.detach().cpu().numpy() for m in layers]
        rms = vec_normalize.obs_rms
        return cls(w, b, rms.mean, rms.var, vec_normalize.clip_obs, meta)


class ResidualExpert(LocomotionPolicy):
    """A gait expert plus its trained residual (see the module docstring)."""

    def __init__(self, skill: str, residual: ResidualMLP, expert: GaitExpert | None = None) -> None:
        self.skill = check_skill(skill)
        self.name = f"expert:{skill}"
        self.expert = expert or GaitExpert(skill, trained_params(skill))
        trained_on = residual.meta.get("gait_params")
        if trained_on is not None:
            mine = dataclasses.asdict(self.expert.params)
            diff = sorted(k for k in mine if not np.allclose(mine[k], trained_on.get(k, np.nan)))
            if diff:
                raise ValueError(
                    f"the {skill} residual was trained on other gait parameters (differing: {diff}); retrain it "
                    f"(diffuseloco train-experts --skills {skill}) or restore the gait parameters it was trained on"
                )
        self.scale = residual.meta.get("residual_scale", RESIDUAL_SCALE)
        if not valid_scale(self.scale):
            raise ValueError(
                f"the {skill} residual has residual_scale {self.scale}, outside (0, 1] action units; retrain it "
                f"(diffuseloco train-experts --skills {skill})"
            )
        self.scale = float(self.scale)
        self.residual = residual
        self.reset(1)

    @property
    def params(self):
        """The underlying gait's :class:`~gym_legged.go1.experts.GaitParams`."""
        return self.expert.params

    def reset(self, num_envs: int) -> None:
        self.expert.reset(num_envs)

    def reset_envs(self, idx: np.ndarray) -> None:
        self.expert.reset_envs(idx)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        base = self.expert.act(obs)
        res = self.residual(features(self.expert, obs, base))
        return np.clip(base + self.scale * res, -1.0, 1.0).astype(np.float32)


def residual_path(skill: str, directory: Path = RESIDUAL_DIR) -> Path:
    return Path(directory) / f"{check_skill(skill)}.npz"
