"""The source experts' cost per robot-step, with numpy's BLAS on its default threads or on one.

    .venv/bin/python benchmarks/expert_act.py [--robots 25 64] [--procs 1 2] [--seconds 6] [--json OUT]
    .venv/bin/python benchmarks/expert_act.py --distill 2 [--json OUT]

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

``--distill N`` instead times N pairs of one-round distillations of the shipped trot
teacher (``distill-expert``'s defaults, 128 robots for 10 s and 400 updates, the teacher
driving), alternately on BLAS's default (``distill.__wrapped__``, the function without its
limit) and on one thread (``distill``), in one process, and checks that the two students
are the same bits. The first call of the process (imports, first allocations) is left
out of the medians.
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


def distill_pairs(pairs: int) -> dict:
    """Seconds of each one-round distillation, by setting, and whether the students agree."""
    import tempfile

    import numpy as np

    from gym_legged.go1.distill import TEACHER_DIR, distill
    from gym_legged.go1.residual import load_residual

    runs = {"default": distill.__wrapped__, "one": distill}
    times: dict[str, list[float]] = {s: [] for s in SETTINGS}
    students = []
    with tempfile.TemporaryDirectory(prefix="bench_distill_") as tmp:
        order = ["default", "one"] * pairs
        for k, setting in enumerate(["one", *order]):  # a first call to warm up, not counted
            t0 = time.perf_counter()
            runs[setting]("trot", f"{tmp}/w{k}", f"{tmp}/r{k}", teacher=TEACHER_DIR / "trot.npz", rounds=1,
                          residual_scale=0.6, label=f"{setting} {k}")  # fmt: skip
            if k:
                times[setting].append(time.perf_counter() - t0)
            students.append(load_residual(f"{tmp}/r{k}/trot.npz").arrays())
    same = all(np.array_equal(students[0][key], s[key]) for s in students for key in students[0])
    return {"seconds": times, "same_bits": same}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, nargs="+", default=[25, 64])
    p.add_argument("--procs", type=int, nargs="+", default=[1, 2])
    p.add_argument("--seconds", type=float, default=6.0, help="seconds of alternating blocks per case")
    p.add_argument("--distill", type=int, default=0, metavar="N", help="time N pairs of one-round distillations")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    if args.distill:
        import statistics

        r = distill_pairs(args.distill)
        med = {s: statistics.median(r["seconds"][s]) for s in SETTINGS}
        print(
            "one-round distillations of trot's teacher: "
            + ", ".join(
                f"{s} {' '.join(f'{t:.1f}' for t in r['seconds'][s])} s (median {med[s]:.1f})" for s in SETTINGS
            )
        )
        print(f"default / one: {med['default'] / med['one']:.2f}x; the students the same bits: {r['same_bits']}")
        if args.json:
            with open(args.json, "w") as f:
                json.dump(r, f, indent=1)
        return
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
