"""A learned estimate of the base angular velocity for the experts (the gyro through its noise).

The shifted condition's gyro noise (uniform, +-0.3 rad/s, drawn anew each step) is as
large as a turning expert's yaw-rate command, and a residual answers it step by step
(docs/experts.md). :class:`GyroEstimator` replaces the three gyro readings (robot_io
0-2) by a linear estimate of the true base angular velocity from the last ``window``
robot I/O vectors (42 entries each: gyro, projected gravity, joint positions and
velocities, last action) and the command: ridge regression fitted by
:func:`fit_estimator` to rollouts of the skill's expert in the shifted condition, where
the simulator's exact angular velocity is the target. An expert whose residual was
trained with an estimator (``meta["estimator"]``, ``train-experts --estimator``) feeds
both its gait generator and its residual the estimate; the environment, and so the
datasets, keep the raw readings.

    .venv/bin/diffuseloco fit-estimator --skills turn_right
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from gym_legged.go1.skills import check_skill

__all__ = ["ESTIMATOR_DIR", "IO", "WINDOW", "GyroEstimator", "estimator_path", "fit_estimator", "valid_window"]

#: Where an expert looks for its skill's estimator, one ``<skill>.npz`` each (none ships now:
#: the shipped residuals run on the raw gyro; ``fit-estimator`` writes here by default).
ESTIMATOR_DIR = Path(__file__).with_name("estimators")
#: The robot I/O entries an estimator reads per step (all of robot_io).
IO = 42
#: The default window: the last 8 control steps (0.16 s).
WINDOW = 8


def valid_window(window) -> bool:
    """Whether ``window`` is an estimator window: an integer from 1 to 50 control steps."""
    return isinstance(window, (int, np.integer)) and not isinstance(window, bool) and 1 <= window <= 50


def estimator_path(skill: str, directory: Path = ESTIMATOR_DIR) -> Path:
    return Path(directory) / f"{check_skill(skill)}.npz"


class GyroEstimator:
    """Per robot, the last ``window`` robot I/O readings; each call returns the observation
    with its gyro (robot_io 0-2) replaced by ``features @ weights``.

    ``features`` are the readings newest first, then the command and a constant 1
    (width ``IO * window + 4``). A robot just reset (all after :meth:`reset`, those of
    :meth:`reset_envs`) has its first reading in every slot. ``digest`` is the sha256 of
    the file it was loaded from (a residual trained on it records it).
    """

    def __init__(self, weights: np.ndarray, window: int, meta: dict | None = None) -> None:
        if not valid_window(window):
            raise ValueError(f"an estimator window must be an integer from 1 to 50 control steps, got {window!r}")
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (IO * window + 4, 3):
            raise ValueError(
                f"estimator weights have shape {weights.shape}, expected {(IO * window + 4, 3)} for window {window}; "
                f"refit it with diffuseloco fit-estimator"
            )
        self.weights, self.window = weights, int(window)
        self.meta = dict(meta or {})
        self.digest: str | None = None
        self.reset(0)

    def reset(self, num_envs: int) -> None:
        self.buf = np.zeros((self.window, num_envs, IO))
        self.fresh = np.ones(num_envs, dtype=bool)

    def reset_envs(self, idx: np.ndarray) -> None:
        self.fresh[idx] = True

    def features(self, goal: np.ndarray, rows) -> np.ndarray:
        """The regression's input for robots ``rows`` (their windows as kept, newest first; ``goal`` theirs)."""
        buf = self.buf[:, rows]
        return np.concatenate([*buf, np.asarray(goal, dtype=np.float64), np.ones((buf.shape[1], 1))], axis=1)

    def _estimate(self, goal: np.ndarray, rows) -> np.ndarray:
        return self.features(goal, rows) @ self.weights

    def __call__(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Keep this step's readings; return ``obs`` with robot_io 0-2 the estimate (a new dict and array)."""
        io = np.asarray(obs["robot_io"])
        if len(io) != self.buf.shape[1]:
            self.reset(len(io))
        self.buf = np.roll(self.buf, 1, axis=0)
        self.buf[0] = io
        if self.fresh.any():
            self.buf[:, self.fresh] = io[self.fresh]
            self.fresh[:] = False
        out = io.copy()
        out[:, :3] = self._estimate(obs["goal"], slice(None))
        return {**obs, "robot_io": out}

    def restart(self, obs: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        """Reset robots ``idx`` to this step's readings without moving the others' on.

        Returns the estimate (len(idx), 3) for them; for a vector env that resets
        finished robots after the others' call.
        """
        io = np.asarray(obs["robot_io"])[idx]
        self.buf[:, idx] = io
        self.fresh[idx] = False
        return self._estimate(np.asarray(obs["goal"])[idx], idx)

    def save(self, path: Path) -> Path:
        from gym_legged.go1.residual import _save_npz

        return _save_npz(path, {"weights": self.weights}, {**self.meta, "window": self.window})

    @classmethod
    def load(cls, path: Path) -> GyroEstimator:
        path = Path(path)
        try:
            with np.load(path) as z:
                meta = json.loads(str(z["meta"]))
                est = cls(z["weights"], meta.get("window"), meta)
        except (OSError, KeyError, ValueError, TypeError) as e:
            raise ValueError(
                f"{str(path)!r} is not a readable gyro estimator ({e}); refit it with diffuseloco fit-estimator"
            ) from e
        est.digest = hashlib.sha256(path.read_bytes()).hexdigest()
        return est

    def record(self, path: Path | None = None) -> dict:
        """What a residual trained on this estimator records of it (``meta["estimator"]``)."""
        return {"sha256": self.digest, "window": self.window, **({"file": Path(path).name} if path else {})}


def fit_estimator(skill: str, batches: int = 4, num_envs: int = 64, steps: int = 500, window: int = WINDOW,
                  ridge: float = 1e-6, seed: int = 1000, randomization: str = "shifted",
                  residual_dir: Path | None = None, progress: bool = True) -> GyroEstimator:  # fmt: skip
    """Fit a :class:`GyroEstimator` to rollouts of ``skill``'s expert (its shipped residual by default).

    ``batches`` runs of ``num_envs`` robots for ``steps`` control steps each, the robots
    drawn from ``randomization`` (the shifted condition by default, so that the fit sees
    its sensor noise) with the skill's commands redrawn every 1-4 s; robots that fall are
    left out from that step on, and each robot's first 20 steps. The target is the
    simulator's exact base angular velocity of the step; ``ridge`` times the number of
    samples is added to the normal equations' diagonal.
    """
    import gymnasium as gym
    from tqdm import tqdm

    import gym_legged  # noqa: F401
    from gym_legged.go1.experts import RESIDUAL_DIR
    from gym_legged.go1.residual import ResidualExpert, load_residual, residual_path
    from gym_legged.go1.skills import SKILL_COMMAND_RANGES

    check_skill(skill)
    if not valid_window(window):
        raise ValueError(f"window must be an integer from 1 to 50 control steps, got {window!r}")
    warmup = 20
    if min(batches, num_envs) < 1 or steps <= warmup:
        raise ValueError(f"batches and num_envs must be positive and steps over {warmup}, got {batches=} "
                         f"{num_envs=} {steps=}")  # fmt: skip
    source = residual_path(skill, residual_dir or RESIDUAL_DIR)
    policy = ResidualExpert(skill, load_residual(source))
    vx, vy, wz = SKILL_COMMAND_RANGES[skill]
    width = IO * window + 4
    gram, cross, samples = np.zeros((width, width)), np.zeros((width, 3)), 0
    fitter = GyroEstimator(np.zeros((width, 3)), window)  # only its window and features are used
    bar = tqdm(total=batches * steps, desc=f"estimator {skill}", unit="step", unit_scale=True, disable=not progress)
    for b in range(batches):
        env = gym.make_vec("Go1Locomotion-v0", num_envs=num_envs, randomization=randomization, vx_range=vx,
                           vy_range=vy, wz_range=wz, command_resample_interval=(1.0, 4.0),
                           max_episode_steps=steps + 1)  # fmt: skip
        obs, _ = env.reset(seed=seed + b)
        policy.reset(num_envs)
        fitter.reset(num_envs)
        alive = np.ones(num_envs, dtype=bool)
        for t in range(steps):
            obs, _, fell, _, info = env.step(policy.act(obs))
            alive &= ~fell
            fitter(obs)
            if t >= warmup and alive.any():
                x = fitter.features(obs["goal"][alive], alive)
                gram += x.T @ x
                cross += x.T @ info["base_ang_vel"][alive]
                samples += len(x)
            bar.update()
        env.close()
    bar.close()
    weights = np.linalg.solve(gram + ridge * samples * np.eye(width), cross)
    meta = {"skill": skill, "residual_sha256": policy.residual.digest, "randomization": randomization,
            "batches": batches, "num_envs": num_envs, "steps": steps, "seed": seed, "ridge": ridge,
            "samples": int(samples)}  # fmt: skip
    return GyroEstimator(weights, window, meta)
