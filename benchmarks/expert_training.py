"""Throughput of the residual experts' training (env steps/s) on this machine.

Three figures, each the median over ``--rounds`` blocks timed back to back, interleaved:

- env: the native vector env alone (``--robots`` robots, zero actions; the physics);
- env+expert: :class:`~gym_legged.go1.residual_train.ResidualTrainEnv` stepped with zero
  residuals (physics, the gait expert in numpy, the features and the reward);
- ppo: stable-baselines3 PPO learning on that env with the shipped recipe (rollouts of 32
  steps, 5 epochs of minibatches of 1024), everything on one torch thread (what
  ``diffuseloco train-experts`` ran until its ``--update-threads`` came);
- with ``--update-threads N``, also ppo with its updates (``PPO.train``) on N torch threads,
  the rollouts still on one: the updates run while the physics threads wait (``N`` = the
  cores is what ``train-experts`` runs now);
- with ``--physics-dt DT``, also env+expert and ppo (its updates on ``N`` threads if given)
  on robots of that physics timestep (``train-experts --physics-dt``; the default 0.002).

    .venv/bin/python benchmarks/expert_training.py --json expert_training.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

import gym_legged  # noqa: F401
from gym_legged.go1.constants import PHYSICS_DT
from gym_legged.go1.residual_train import ResidualTrainEnv


def _timed(step, robots: int, steps: int) -> float:
    """Env steps/s of ``steps`` calls of ``step(zero_actions)`` after one warm-up call."""
    zero = np.zeros((robots, 12), dtype=np.float32)
    step(zero)
    t = time.perf_counter()
    for _ in range(steps):
        step(zero)
    return robots * steps / (time.perf_counter() - t)


def env_only(robots: int, steps: int) -> float:
    envs = gym.make_vec("Go1Locomotion-v0", num_envs=robots, randomization="shifted", max_episode_steps=500)
    envs.reset(seed=0)
    rate = _timed(envs.step, robots, steps)
    envs.close()
    return rate


def env_expert(robots: int, steps: int, physics_dt: float = PHYSICS_DT) -> float:
    env = ResidualTrainEnv("trot", num_envs=robots, physics_dt=physics_dt)
    env.reset()
    rate = _timed(env.step, robots, steps)
    env.close()
    return rate


def ppo(robots: int, steps: int, update_threads: int = 1, physics_dt: float = PHYSICS_DT) -> float:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    class _PPO(PPO):
        def train(self) -> None:
            torch.set_num_threads(update_threads)
            try:
                super().train()
            finally:
                torch.set_num_threads(1)

    env = VecNormalize(ResidualTrainEnv("trot", num_envs=robots, physics_dt=physics_dt), gamma=0.98)
    model = _PPO("MlpPolicy", env, n_steps=32, batch_size=min(1024, 32 * robots), n_epochs=5, gamma=0.98,
                policy_kwargs={"net_arch": {"pi": [128, 128], "vf": [256, 256]}, "log_std_init": -1.0,
                               "activation_fn": torch.nn.Tanh}, device="cpu", seed=0)  # fmt: skip
    model.learn(32 * robots)  # warm-up: one rollout and one update
    t = time.perf_counter()
    model.learn(steps * robots, reset_num_timesteps=False)
    dt = time.perf_counter() - t
    env.close()
    return (model.num_timesteps - 32 * robots) / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=128)
    ap.add_argument("--steps", type=int, default=160, help="control steps per block (a multiple of 32)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument(
        "--update-threads",
        type=int,
        default=None,
        metavar="N",
        help="also time PPO with its updates on N torch threads",
    )
    ap.add_argument("--physics-dt", type=float, default=None, metavar="DT",
                    help="also time env+expert and ppo on robots of this physics timestep (s)")  # fmt: skip
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.update_threads is not None and args.update_threads < 1:
        ap.error(f"--update-threads must be a positive number of threads, got {args.update_threads}")
    torch.set_num_threads(1)
    threaded = f"ppo, updates on {args.update_threads} threads" if args.update_threads else None
    runs = {"env": [], "env+expert": [], "ppo": []} | ({threaded: []} if threaded else {})
    dt = args.physics_dt
    coarse = (f"env+expert, physics_dt {dt}", f"{threaded or 'ppo'}, physics_dt {dt}") if dt is not None else ()
    runs |= {k: [] for k in coarse}
    for _ in range(args.rounds):
        runs["env"].append(env_only(args.robots, args.steps))
        runs["env+expert"].append(env_expert(args.robots, args.steps))
        runs["ppo"].append(ppo(args.robots, args.steps))
        if threaded:
            runs[threaded].append(ppo(args.robots, args.steps, args.update_threads))
        if coarse:
            runs[coarse[0]].append(env_expert(args.robots, args.steps, dt))
            runs[coarse[1]].append(ppo(args.robots, args.steps, args.update_threads or 1, dt))
    result = {k: statistics.median(v) for k, v in runs.items()}
    out = {"robots": args.robots, "steps": args.steps, "rounds": args.rounds, "env_steps_per_s": result,
           "ppo_over_env": result["ppo"] / result["env"], "runs": runs}  # fmt: skip
    for k, v in result.items():
        print(f"{k:42s} {v:8.0f} env steps/s  ({v / result['env']:.2f} x env)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
