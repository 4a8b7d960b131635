"""Step cadence of policies: touchdowns per foot per second, and the share of time in stance.

    python benchmarks/gait_cadence.py SPEC [SPEC ...] [--robots 16] [--seed 0]

SPEC is any ``diffuseloco eval --policy`` spec (``expert:trot``, ``default``, a checkpoint
folder or an exported ``.onnx``). Each policy drives ``--robots`` robots under the
nominal condition at the commands of ``forward_0.3``, ``forward_0.5``, ``forward_0.7``
and ``turn_left`` (50 control steps settling, 250 measured); a robot counts until it
falls. The trot expert steps at 2.4 Hz, pace at 3.1-3.9, the turns at 5 (docs/policy.md,
"With the 2026-12-15 pace in its place").
"""

import argparse

import gymnasium as gym
import numpy as np

import gym_legged  # noqa: F401  (registers the envs)
from gym_legged.go1.constants import CONTROL_DT
from lerobot_diffuseloco.evaluation import CONDITIONS, DEFAULT_ENV, TASKS, make_policy

SETTLE, MEASURE = 50, 250


def cadence(spec: str, task: str, robots: int, seed: int) -> dict:
    policy = make_policy(spec, DEFAULT_ENV)
    envs = gym.make_vec(DEFAULT_ENV, num_envs=robots, fixed_command=TASKS[task].command,
                        randomization=CONDITIONS["nominal"], max_episode_steps=SETTLE + MEASURE + 1)  # fmt: skip
    obs, _ = envs.reset(seed=seed)
    if callable(getattr(policy, "seed", None)):
        policy.seed(seed)
    policy.reset(robots)
    alive = np.ones(robots, bool)
    contacts = np.zeros((MEASURE, robots, 4), bool)
    counted = np.zeros((MEASURE, robots), bool)
    for k in range(SETTLE + MEASURE):
        obs, _, terminated, _, info = envs.step(policy.act(obs))
        alive &= ~terminated
        if k >= SETTLE:
            contacts[k - SETTLE] = info["foot_contacts"]
            counted[k - SETTLE] = alive
    envs.close()
    touchdowns = (contacts[1:] & ~contacts[:-1]) & counted[1:, :, None]
    seconds = counted[1:].sum() * CONTROL_DT
    return {
        "touchdowns_per_foot_per_s": float(touchdowns.sum() / 4 / seconds) if seconds else float("nan"),
        "stance_share": float(contacts[counted].mean()) if counted.any() else float("nan"),
        "standing_at_end": int(alive.sum()),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("specs", nargs="+", metavar="SPEC")
    p.add_argument("--robots", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    print(f"{'policy':40s} {'task':12s} {'Hz':>6s} {'stance':>7s} {'up':>4s}")
    for spec in args.specs:
        for task in ("forward_0.3", "forward_0.5", "forward_0.7", "turn_left"):
            r = cadence(spec, task, args.robots, args.seed)
            print(f"{spec:40s} {task:12s} {r['touchdowns_per_foot_per_s']:6.2f} {r['stance_share']:7.3f} "
                  f"{r['standing_at_end']:4d}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
