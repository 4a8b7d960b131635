"""RL residuals on top of the gait experts (trained with PPO over the native vector env).

A :class:`~gym_legged.go1.experts.GaitExpert` fixes the contact schedule (so the gait is
the one asked for) but tracks its command only roughly and loses its balance under
latency, pushes and soft actuators. A residual policy learns, per skill, a correction
added to the expert's action:

    action = clip(expert(obs) + scale * clip(mlp(features), -1, 1), -1, 1)

with ``scale`` the residual's own (``meta["residual_scale"]``, :data:`RESIDUAL_SCALE` by
default).

``features`` are what the expert sees (robot I/O, command) plus its internal state (each
leg's clock phase as sin/cos, its velocity estimate) and its own action; a residual
trained with a sensor history (``meta["history"]`` = H > 1, ``train-experts --history``)
also sees the sensor readings of the H - 1 control steps before (:class:`SensorHistory`),
to filter the sensor noise with (for turn_right it did not: docs/experts.md). Training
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
needs neither torch nor stable-baselines3 at run time. A skill's file may instead hold a
:class:`ResidualEnsemble` (several residuals trained apart, their outputs averaged;
``diffuseloco ensemble-residuals`` writes one); :func:`load_residual` reads either.

    .venv/bin/diffuseloco train-experts --skills trot pace turn_left turn_right
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import numpy as np

from gym_legged.go1.estimator import GyroEstimator, estimator_path
from gym_legged.go1.experts import RESIDUAL_DIR, GaitExpert, trained_params
from gym_legged.go1.skills import check_skill
from gym_legged.policy import LocomotionPolicy

__all__ = [
    "CONTACT_WEIGHT",
    "GAMMA",
    "HISTORY",
    "RESIDUAL_DIR",
    "RESIDUAL_SCALE",
    "TRACKING_WEIGHT",
    "ResidualEnsemble",
    "ResidualExpert",
    "ResidualMLP",
    "SensorHistory",
    "features",
    "input_width",
    "load_residual",
    "residual_input",
    "residual_path",
    "sb3_actor_layers",
    "schedule",
    "valid_history",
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
#: The default weight of the training reward's contact term (the share of feet whose
#: contact agrees with the clock's schedule); a heavier one holds the gait when a wide
#: residual range would let the policy override the schedule. Each residual file trained
#: since it became an option records its own.
CONTACT_WEIGHT = 0.3


def valid_scale(scale) -> bool:
    """Whether ``scale`` is a residual range in action units: a number in (0, 1]."""
    return isinstance(scale, (int, float)) and not isinstance(scale, bool) and 0.0 < scale <= 1.0


def valid_weight(weight) -> bool:
    """Whether ``weight`` is a member's share of a :class:`ResidualEnsemble`: a finite number above 0."""
    return isinstance(weight, (int, float)) and not isinstance(weight, bool) and math.isfinite(weight) and weight > 0


#: Width of :func:`features`.
FEATURES = 42 + 3 + 8 + 12 + 3

#: The sensor readings a :class:`SensorHistory` keeps: robot_io entries 0-29 (gyro,
#: projected gravity, joint positions, joint velocities), the ones with sensor noise.
SENSORS = 30

#: The default sensor history length (1: this step's readings only); a file without
#: ``meta["history"]`` was trained with it.
HISTORY = 1


def valid_history(history) -> bool:
    """Whether ``history`` is a sensor history length: an integer from 1 (this step only) to 50 (1 s)."""
    return isinstance(history, (int, np.integer)) and not isinstance(history, bool) and 1 <= history <= 50


def input_width(history: int = HISTORY) -> int:
    """Width of :func:`residual_input` for a residual with sensor history ``history``."""
    return FEATURES + SENSORS * (history - 1)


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


class SensorHistory:
    """Per robot, the sensor readings (:data:`SENSORS`) of the last ``length - 1`` control steps.

    Calling it with this step's robot_io returns the earlier readings, oldest first, as
    (N, SENSORS * (length - 1)), then keeps this step's. A robot just reset (all of them
    after :meth:`reset`, those of :meth:`reset_envs`) has no past: its first call gives
    this step's readings in every slot, as if it had stood still. ``length = 1`` keeps
    nothing and returns (N, 0).
    """

    def __init__(self, length: int = HISTORY) -> None:
        if not valid_history(length):
            raise ValueError(f"a sensor history length must be an integer from 1 to 50, got {length!r}")
        self.length = int(length)
        self.reset(0)

    def reset(self, num_envs: int) -> None:
        self.buf = np.zeros((num_envs, self.length - 1, SENSORS), dtype=np.float32)
        self.fresh = np.ones(num_envs, dtype=bool)

    def reset_envs(self, idx: np.ndarray) -> None:
        self.fresh[idx] = True

    def __call__(self, robot_io: np.ndarray) -> np.ndarray:
        now = np.asarray(robot_io, dtype=np.float32)[:, :SENSORS]
        if len(now) != len(self.buf):
            self.reset(len(now))
        if self.fresh.any():
            self.buf[self.fresh] = now[self.fresh, None]
            self.fresh[:] = False
        out = self.buf.reshape(len(now), -1).copy()
        if self.length > 1:
            self.buf[:, :-1] = self.buf[:, 1:]
            self.buf[:, -1] = now
        return out

    def restart(self, robot_io: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Reset robots ``idx`` to this step's readings without moving the others' history on.

        Returns their rows of what a call would have returned (this step's readings in
        every slot); for a vector env that resets finished robots after the others' call.
        """
        now = np.asarray(robot_io, dtype=np.float32)[idx, :SENSORS]
        self.buf[idx] = now[:, None]
        self.fresh[idx] = False
        return self.buf[idx].reshape(len(now), -1).copy()


def residual_input(expert: GaitExpert, history: SensorHistory, obs: dict[str, np.ndarray],
                   base_action: np.ndarray) -> np.ndarray:  # fmt: skip
    """The residual's input (N, :func:`input_width`): :func:`features`, then ``history`` (which moves on)."""
    return np.concatenate([features(expert, obs, base_action), history(obs["robot_io"])], axis=1)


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
        history = (meta or {}).get("history", HISTORY)
        if not valid_history(history):
            raise ValueError(f"the residual's meta has history {history!r}, not an integer from 1 to 50; retrain it")
        if weights[0].shape[1] != input_width(history) or weights[-1].shape[0] != 12:
            raise ValueError(
                f"residual weights have the wrong shape: input {weights[0].shape[1]} (expected "
                f"{input_width(history)} for sensor history {history}), output {weights[-1].shape[0]} (expected 12); "
                f"retrain it with this version"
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

    def arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """The arrays of the saved file (keys prefixed by ``prefix``), all but ``meta``."""
        arrays = {f"w{i}": w for i, w in enumerate(self.weights)} | {f"b{i}": b for i, b in enumerate(self.biases)}
        arrays |= {"obs_mean": self.obs_mean, "obs_var": self.obs_var, "clip_obs": np.float32(self.clip_obs)}
        return {prefix + k: v for k, v in arrays.items()}

    @classmethod
    def from_arrays(cls, z, prefix: str = "", meta: dict | None = None) -> ResidualMLP:
        """The inverse of :meth:`arrays`: ``z`` maps the (prefixed) keys to arrays."""
        keys = [k[len(prefix) :] for k in z.keys() if k.startswith(prefix)]
        n = sum(1 for k in keys if k.startswith("w"))
        return cls([z[f"{prefix}w{i}"] for i in range(n)], [z[f"{prefix}b{i}"] for i in range(n)],
                   z[f"{prefix}obs_mean"], z[f"{prefix}obs_var"], float(z[f"{prefix}clip_obs"]), meta)  # fmt: skip

    def save(self, path: Path) -> Path:
        return _save_npz(path, self.arrays(), self.meta)

    @classmethod
    def load(cls, path: Path) -> ResidualMLP:
        """Load a saved residual; ``digest`` is the file's sha256 (datasets record which residual made them).

        An ensemble's file (:class:`ResidualEnsemble`) is refused: :func:`load_residual`
        reads both kinds.
        """
        path = Path(path)
        try:
            with np.load(path) as z:
                members = int(z["members"]) if "members" in z.files else 0
                mlp = None if members else cls.from_arrays(z, meta=json.loads(str(z["meta"])))
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(
                f"{str(path)!r} is not a readable residual ({e}); retrain it with diffuseloco train-experts"
            ) from e
        if members:
            raise ValueError(
                f"{str(path)!r} is an ensemble of {members} residuals, not a single one; load it with "
                f"load_residual, or write its members out with diffuseloco ensemble-residuals --unpack "
                f"{str(path)!r} --out DIR and use one of them (DIR/m<k>/<skill>.npz)"
            )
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


def _save_npz(path: Path, arrays: dict[str, np.ndarray], meta: dict, **extra) -> Path:
    """Write ``arrays`` and ``meta`` (as JSON) to ``path`` atomically (a temporary file, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, meta=np.array(json.dumps(meta)), **arrays, **extra)
    tmp.replace(path)
    return path


class ResidualEnsemble:
    """Several residuals of one skill, their actions averaged.

    Each member is a :class:`ResidualMLP` (its output clipped to [-1, 1] as always). The
    members must share the skill, the gait parameters, the gyro estimator and the kind of
    generator (privileged or not) they were trained on; they may differ in residual scale
    and sensor history (a PPO residual and a distilled student). The ensemble's range is
    the largest member's, ``S = max s_k``, and its history the longest, ``H = max h_k``; its
    output, for :class:`ResidualExpert`'s input of history H, is

        sum_k w_k (s_k / S) member_k(input cut to history h_k)

    so that the expert's action, generator + S * output, is the generator plus the
    weighted mean of the members' offsets ``s_k * member_k``, and stays in [-1, 1].
    ``weights`` default to equal (then, with one scale and one history, the plain mean of
    the outputs, as before weights existed). Averaging members trained apart smooths what
    each adds on its own to the sensor noise (see docs/experts.md). ``meta`` holds the
    shared entries, ``residual_scale`` S, ``history`` H, ``steps`` (the members' env steps,
    summed), ``weights`` (normalized to sum to 1; absent when equal) and ``members`` (each
    one's file name, sha256 and ``meta``).
    """

    #: The entries the members must agree on, and the ensemble's meta repeats (with the
    #: value a member's meta without the entry stands for).
    SHARED = {
        "skill": None,
        "gait_params": None,
        "estimator": None,
        "privileged_velocity": False,
    }

    def __init__(self, members, meta: dict | None = None, sources: list[str] | None = None,
                 weights: list[float] | None = None) -> None:  # fmt: skip
        members = list(members)
        if len(members) < 2 or not all(isinstance(m, ResidualMLP) for m in members):
            raise ValueError(f"an ensemble needs at least two ResidualMLP members, got {len(members)}")
        for key in self.SHARED:
            values = [m.meta.get(key, self.SHARED[key]) for m in members]
            if any(v != values[0] for v in values[1:]):
                raise ValueError(
                    f"the ensemble's members differ in {key!r} ({values}); every member must be trained for the "
                    f"same skill, with the same gyro estimator, on the same gait parameters and the same kind of "
                    f"generator (privileged or not)"
                )
        if weights is not None:
            weights = list(weights)
            if len(weights) != len(members) or not all(valid_weight(w) for w in weights):
                raise ValueError(f"an ensemble's weights must be {len(members)} positive numbers, one per member, "
                                 f"got {weights!r}")  # fmt: skip
            total = float(sum(weights))
            weights = [float(w) / total for w in weights]
            if all(w == weights[0] for w in weights):
                weights = None  # equal: the plain mean
        self.members = members
        self.scales = [float(m.meta.get("residual_scale", RESIDUAL_SCALE)) for m in members]
        self.histories = [int(m.meta.get("history", HISTORY)) for m in members]
        self.weights = weights
        first = members[0].meta
        self.meta = {k: first[k] for k in self.SHARED if k in first}
        self.meta["residual_scale"] = max(self.scales)
        self.meta["history"] = max(self.histories)
        self.meta["steps"] = int(sum(m.meta.get("steps", 0) for m in members))
        if weights is not None:
            self.meta["weights"] = weights
        sources = list(sources) if sources is not None else [None] * len(members)
        if len(sources) != len(members):
            raise ValueError(f"{len(sources)} sources for {len(members)} members")
        self.meta["members"] = [{"file": f, "sha256": m.digest, "meta": m.meta} for f, m in zip(sources, members)]
        self.meta |= {k: v for k, v in dict(meta or {}).items() if k not in ("residual_scale", "history", "weights")}
        self.digest: str | None = None

    @property
    def mixed(self) -> bool:
        """Whether the members differ in scale or history, or weigh differently."""
        return self.weights is not None or len(set(self.scales)) > 1 or len(set(self.histories)) > 1

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if not self.mixed:
            return np.mean([m(x) for m in self.members], axis=0)
        top, longest = self.meta["residual_scale"], self.meta["history"]
        weights = self.weights or [1.0 / len(self.members)] * len(self.members)
        out = 0.0
        for m, w, s, h in zip(self.members, weights, self.scales, self.histories):
            xm = x if h == longest else np.concatenate([x[:, :FEATURES], x[:, FEATURES + SENSORS * (longest - h) :]], 1)
            out = out + (w * s / top) * m(xm)
        return out

    def save(self, path: Path) -> Path:
        arrays = {}
        for k, m in enumerate(self.members):
            arrays |= m.arrays(prefix=f"m{k}_")
        return _save_npz(path, arrays, self.meta, members=np.int64(len(self.members)))

    @classmethod
    def load(cls, path: Path) -> ResidualEnsemble:
        """Load a saved ensemble; ``digest`` is the file's sha256, each member's that of the file it came from."""
        path = Path(path)
        try:
            with np.load(path) as z:
                meta = json.loads(str(z["meta"]))
                entries = meta["members"]
                if len(entries) != int(z["members"]):
                    raise ValueError(f"{int(z['members'])} members stored, {len(entries)} described")
                members = []
                for k, entry in enumerate(entries):
                    m = ResidualMLP.from_arrays(z, prefix=f"m{k}_", meta=entry["meta"])
                    m.digest = entry["sha256"]
                    members.append(m)
        except (OSError, KeyError, ValueError, TypeError) as e:
            raise ValueError(
                f"{str(path)!r} is not a readable residual ensemble ({e}); rebuild it with diffuseloco "
                f"ensemble-residuals"
            ) from e
        ens = cls(
            members,
            {k: v for k, v in meta.items() if k != "members"},
            [e.get("file") for e in entries],
            weights=meta.get("weights"),
        )
        ens.digest = hashlib.sha256(path.read_bytes()).hexdigest()
        return ens


def load_residual(path: Path) -> ResidualMLP | ResidualEnsemble:
    """The residual in ``path``: a single :class:`ResidualMLP` or a :class:`ResidualEnsemble`."""
    try:
        with np.load(path) as z:
            ensemble = "members" in z.files
    except (OSError, ValueError) as e:
        raise ValueError(
            f"{str(path)!r} is not a readable residual ({e}); retrain it with diffuseloco train-experts"
        ) from e
    return ResidualEnsemble.load(path) if ensemble else ResidualMLP.load(path)


class ResidualExpert(LocomotionPolicy):
    """A gait expert plus its trained residual (see the module docstring).

    A residual trained with a gyro estimator (``meta["estimator"]``, see
    :mod:`gym_legged.go1.estimator`) runs with it: ``estimator`` if given, else the
    shipped one of the skill; its sha256 must be the one the residual records. Generator
    and residual then both see the estimated gyro.

    A residual trained on a privileged generator (``meta["privileged_velocity"]``, a
    teacher: ``train-experts --privileged-velocity``) runs on one, and ``privileged`` is
    then true: its observations must carry the true base velocity
    (``obs[PRIVILEGED_VELOCITY]``), which distillation and the evaluation give it.
    ``true_velocity`` runs a residual trained on its generator's odometry on a privileged
    generator all the same: a distillation teacher that tracks on the true velocity
    (``distill-expert --teacher-true-velocity``), never a deployable expert.
    """

    def __init__(self, skill: str, residual: ResidualMLP | ResidualEnsemble, expert: GaitExpert | None = None,
                 estimator: GyroEstimator | None = None, true_velocity: bool = False) -> None:  # fmt: skip
        self.skill = check_skill(skill)
        self.name = f"expert:{skill}"
        if not isinstance(true_velocity, bool):
            raise ValueError(f"true_velocity must be True or False, got {true_velocity!r}")
        self.privileged = bool(residual.meta.get("privileged_velocity", False)) or true_velocity
        self.expert = expert or GaitExpert(skill, trained_params(skill), privileged=self.privileged)
        if self.expert.privileged != self.privileged:
            raise ValueError(
                f"the {skill} residual runs on a {'privileged' if self.privileged else 'proprioceptive'} "
                f"generator{' (true_velocity)' if true_velocity else ''}, and the generator given is "
                f"{'privileged' if self.expert.privileged else 'not'}; give GaitExpert(..., "
                f"privileged={self.privileged}) or none"
            )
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
        self.history = SensorHistory(residual.meta.get("history", HISTORY))
        self.estimator = _residual_estimator(skill, residual.meta.get("estimator"), estimator)
        self.reset(1)

    @property
    def params(self):
        """The underlying gait's :class:`~gym_legged.go1.experts.GaitParams`."""
        return self.expert.params

    def reset(self, num_envs: int) -> None:
        self.expert.reset(num_envs)
        self.history.reset(num_envs)
        if self.estimator is not None:
            self.estimator.reset(num_envs)

    def reset_envs(self, idx: np.ndarray) -> None:
        self.expert.reset_envs(idx)
        self.history.reset_envs(idx)
        if self.estimator is not None:
            self.estimator.reset_envs(idx)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if self.estimator is not None:
            obs = self.estimator(obs)
        base = self.expert.act(obs)
        res = self.residual(residual_input(self.expert, self.history, obs, base))
        return np.clip(base + self.scale * res, -1.0, 1.0).astype(np.float32)


def _residual_estimator(skill: str, record: dict | None, given: GyroEstimator | None) -> GyroEstimator | None:
    """The estimator a residual with ``meta["estimator"] = record`` runs with (``None`` for none)."""
    if record is None:
        if given is not None:
            raise ValueError(
                f"the {skill} residual was trained without a gyro estimator; run it without one, or retrain it "
                f"with diffuseloco train-experts --skills {skill} --estimator DIR"
            )
        return None
    if given is None:
        path = estimator_path(skill)
        if not path.exists():
            raise ValueError(
                f"the {skill} residual was trained with a gyro estimator (sha256 {record.get('sha256', '?')[:8]}...), "
                f"and {str(path)!r} does not exist; pass the estimator it was trained with, or retrain the residual "
                f"without --estimator"
            )
        given = GyroEstimator.load(path)
    if given.digest != record.get("sha256") or given.window != record.get("window"):
        raise ValueError(
            f"the {skill} residual was trained with the gyro estimator sha256 {str(record.get('sha256'))[:8]}... "
            f"(window {record.get('window')}), not this one ({str(given.digest)[:8]}..., window {given.window}); "
            f"restore that estimator, or retrain the residual on this one (diffuseloco train-experts --skills "
            f"{skill} --estimator DIR)"
        )
    return given


def residual_path(skill: str, directory: Path = RESIDUAL_DIR) -> Path:
    return Path(directory) / f"{check_skill(skill)}.npz"
