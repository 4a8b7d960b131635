"""The source experts' cost per robot-step, with numpy's BLAS on its default threads or on one.

    .venv/bin/python benchmarks/expert_act.py [--robots 25 64] [--procs 1 2] [--seconds 6] [--json OUT]

The four shipped experts (``make_expert``) act on one batch of ``--robots`` observations
each call, as the collector runs them (every expert on the whole batch). For each
``--procs`` (processes acting at once: the collector's and ``eval``'s workers), the
processes alternate blocks of 10 calls of the four under the two settings, in step with
one another (a barrier before each block), for ``--seconds``: ``default`` (OpenBLAS's own
thread count, one per core) and ``one`` (``threadpoolctl.threadpool_limits(1, "blas")``,
what the workers set since the thirty-third session). The residuals' matrix products
are small (a batch of 25 to 128 rows by 256), so threads buy little, and on a machine
whose cores are all busy OpenBLAS's spinning threads cost much more than they buy.

It prints microseconds per robot-step (the four experts' calls over the robots, each
process's own clock, averaged) and the ratio of the two settings, measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor

SETTINGS = ("default", "one")


def _probe(robots: int, seconds: float, seed: int, barrier) -> dict[str, float]:
    """One process: the four experts on ``robots`` observations, both settings alternating."""
    import gymnasium as gym
    from threadpoolctl import threadpool_limits

    import gym_legged  # noqa: F401
    from gym_legged.go1.experts import make_expert
    from gym_legged.go1.skills import SKILLS

    env = gym.make_vec("Go1Locomotion-v0", num_envs=robots, num_threads=1, randomization="dataset")
    obs, _ = env.reset(seed=seed)
    experts = [make_expert(s) for s in SKILLS]
    for e in experts:
        e.reset(robots)
        e.act(obs)
    clock = dict.fromkeys(SETTINGS, 0.0)
    calls = dict.fromkeys(SETTINGS, 0)
    barrier.wait()
    t_end = time.perf_counter() + seconds
    while True:
        barrier.wait()  # every process in the same setting at once, and all stop together
        if time.perf_counter() > t_end:
            break
        for setting in SETTINGS:
            with threadpool_limits(limits=None if setting == "default" else 1, user_api="blas"):
                t0 = time.perf_counter()
                for _ in range(10):
                    for e in experts:
                        e.act(obs)
                clock[setting] += time.perf_counter() - t0
            calls[setting] += 10
    env.close()
    return {s: clock[s] / (calls[s] * robots) for s in SETTINGS}  # s per robot-step


def measure(procs: int, robots: int, seconds: float) -> dict[str, float]:
    ctx = multiprocessing.get_context("spawn")
    with ctx.Manager() as manager, ProcessPoolExecutor(max_workers=procs, mp_context=ctx) as pool:
        barrier = manager.Barrier(procs)
        results = list(pool.map(_probe, [robots] * procs, [seconds] * procs, range(procs), [barrier] * procs))
    return {s: sum(r[s] for r in results) / procs for s in SETTINGS}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, nargs="+", default=[25, 64])
    p.add_argument("--procs", type=int, nargs="+", default=[1, 2])
    p.add_argument("--seconds", type=float, default=6.0, help="seconds of alternating blocks per case")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    rows = []
    print(f"machine: {os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.1f} before")
    print(f"{'processes':>9} {'robots':>6} {'default BLAS':>14} {'one thread':>12} {'default / one':>14}")
    for procs in args.procs:
        for robots in args.robots:
            r = measure(procs, robots, args.seconds)
            rows.append({"procs": procs, "robots": robots, **{f"{s}_us_per_robot_step": r[s] * 1e6 for s in SETTINGS}})
            print(f"{procs:>9} {robots:>6} {r['default'] * 1e6:>11.1f} us {r['one'] * 1e6:>9.1f} us "
                  f"{r['default'] / r['one']:>13.2f}x")  # fmt: skip
    print(f"load average {os.getloadavg()[0]:.1f} after")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "cpus": os.cpu_count()}, f, indent=1)


if __name__ == "__main__":
    main()
